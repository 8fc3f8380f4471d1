"""``mavdob replay CAPTURE``: re-run the controller on a capture, analyse an autopilot's, or play one.

The logic is in :mod:`mavdob.captures` (replay, analysis, playback, ulog); this module only parses
arguments and prints.  Exit status: 0 done; 1 an own-link capture replayed with its recorded config
did not reproduce the recorded commands; 2 bad arguments, or a file that cannot be read; 3 an
autopilot capture with nothing to estimate (not a multirotor this can analyse, or nothing flew):
its summary and the one-line reason are printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavdob.commands.common import positive_arg
from mavdob.config import OBSERVER_NAMES, ConfigError

# (repeated in commands/cli.py COMMANDS; the capture may also be a PX4 .ulg, see EXAMPLE)
HELP = "replay a capture (.tlog, or a PX4 .ulg): re-run the controller on our own link, or the observers on an autopilot's"
EXAMPLE = """modes (chosen from the capture's contents):
  own link   (HIL_SENSOR present)  re-run a fresh controller (ControllerNode + ControllerCore) on the
             recorded simulator messages and compare its HIL_ACTUATOR_CONTROLS with the recorded ones
             (max |difference| 0.0 = identical); --scenario/--observer/--rate name the recorded config
  autopilot  (ArduPilot/PX4 telemetry, or a PX4 ULog) say what vehicle flew and when (flights), run the
             observers on each flight; report what the capture lacks, the assumptions made without
             it, and the estimates' dominant frequencies.  Exit 3: not a quadrotor, or nothing flew
  --play     send the capture's packets to a live link with the recorded timing (like MAVProxy)

examples (from the repository root):
  mavdob replay ../shared/tlogs/Punit-154_BlackBox-Parser_mav.tlog
  mavdob replay ../shared/tlogs/Punit-154_BlackBox-Parser_mav.tlog --observers proposed,conventional --plots out/punit --json out/punit.json
  mavdob replay ../shared/tlogs/mbiuki_Phoenix_mission1.tlog     # six real flights, estimates per flight
  mavdob replay ../shared/ulogs/PX4_pyulog_sample.ulg            # a PX4 on-board log (pyulog)
  mavdob fly --observers proposed --duration 2 --no-plots      # writes out/fly/proposed-ctl.tlog
  mavdob replay out/fly/proposed-ctl.tlog                       # recorded with scenario paper, observer proposed
  mavdob replay out/fly/proposed-ctl.tlog --observers conventional,none --json out/replay.json
  mavdob replay ../shared/tlogs/ahmadkhanfar_TLOG_test.tlog --play udpout:127.0.0.1:14550 --speed 4
"""


def _observers(text: str) -> list[str]:
    from mavdob.commands.common import parse_observers

    return parse_observers(text)


def _observer(text: str) -> str:
    if text not in OBSERVER_NAMES:
        raise argparse.ArgumentTypeError(f"unknown observer {text!r}; allowed: {', '.join(OBSERVER_NAMES)}")
    return text


def _rate(text: str):
    return "samples" if text == "samples" else positive_arg(text)


def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"a MAVLink system id is 1..255, got {value}")
    return value


def _home(text: str):
    from mavdob.commands.controller import _home as controller_home

    return controller_home(text)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mavdob.link.args import non_negative_arg

    p.add_argument("capture", type=Path, metavar="CAPTURE", help="the telemetry log (.tlog) or PX4 flight log (.ulg)")
    p.add_argument("--scenario", metavar="NAME|PATH",
                   help="own link: the scenario the capture was recorded with (default: paper); "
                        "autopilot: the vehicle's mass, inertia, arm and observer tuning (default: px4x)")
    p.add_argument("--observer", type=_observer, metavar="NAME",
                   help=f"own link: the observer the capture was recorded with (default: proposed); "
                        f"autopilot: the observer to run. One of {', '.join(OBSERVER_NAMES)}")
    p.add_argument("--observers", type=_observers, metavar="a,b",
                   help="own link: also replay with these observers and compare; autopilot: run each of these")
    p.add_argument("--rate", type=_rate, metavar="HZ",
                   help="own link: the controller's --rate, or 'samples' for a controller run without one (default: "
                        "the scenario's control_rate_hz, then 'samples' if that does not reproduce the capture); "
                        "autopilot: the resampling rate (default: each stream's median sample rate)")
    p.add_argument("--state-source", choices=("auto", "attitude", "hil-state"), default="auto",
                   help="own link: the controller's --state-source (default: auto)")
    p.add_argument("--home", type=_home, metavar="LAT,LON,ALT_M|first",
                   help="own link: the controller's --home (default: its default)")
    p.add_argument("--frame", choices=("auto", "x", "plus"), default="auto",
                   help="autopilot: motor layout for the PWM -> torque estimate (default auto: the capture's "
                        "FRAME_TYPE parameter, else quad-X)")
    p.add_argument("--sysid", type=_sysid, metavar="N",
                   help="autopilot: the system id of the vehicle to analyse (default: the one sending most telemetry)")
    p.add_argument("--dialect", default="ardupilotmega", help="pymavlink dialect to decode with (default: ardupilotmega)")
    p.add_argument("--json", type=Path, metavar="PATH", help="write a machine-readable summary here")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures to this folder (needs matplotlib)")
    p.add_argument("--play", metavar="CONNECTION",
                   help="play the capture into a pymavlink connection instead, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--speed", type=non_negative_arg, default=1.0, metavar="X",
                   help="with --play: 1 = recorded speed (default), 2 = twice as fast, 0 = as fast as possible")
    p.add_argument("--max-gap", type=positive_arg, default=2.0, metavar="S",
                   help="with --play: the longest wait between two packets, in capture seconds (default 2): a longer "
                        "pause or a damaged timestamp is shortened to it, and counted")


def run(args) -> int:
    from mavdob.captures import logs, summary

    if logs.is_ulog(args.capture):
        return _run_ulog(args)
    from mavdob.captures.reader import read_tlog

    try:
        cap = read_tlog(args.capture, dialect=args.dialect)
    except (OSError, ValueError) as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    ov = summary.overview(cap)
    for line in summary.format_overview(ov):
        print(line)

    if args.play:
        return _play(args, cap, ov)

    kind = summary.capture_kind(cap)
    try:
        scenario, label = summary.resolve_scenario(args.scenario, kind)
    except ConfigError as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    if kind == "own-link":
        from mavdob.captures import replay

        recorded = args.observer or summary.DEFAULT_OBSERVER
        res = replay.replay_own_link(cap, scenario, label, recorded, args.observers or [recorded], args.rate,
                                     args.state_source, args.home)
        lines = replay.format_own_link(res)
        rec = res["runs"][recorded]
        status = 1 if rec["matched"] and not rec["identical"] and not rec["identical_before_first_lost_sample"] else 0
        return _finish(args, ov, res, lines, status)
    try:
        log = logs.tlog_flight_log(cap, args.sysid, args.frame)
    except ValueError as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    return _analyse(args, ov, log, scenario, label)


def _run_ulog(args) -> int:
    from mavdob.captures import summary, ulog

    if args.play:
        print("mavdob replay: --play sends MAVLink packets; a ULog holds none (play a .tlog)", file=sys.stderr)
        return 2
    try:
        cap = ulog.read_ulog(args.capture)
    except (OSError, ValueError) as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    ov = ulog.overview(cap)
    for line in ulog.format_overview(ov):
        print(line)
    try:
        scenario, label = summary.resolve_scenario(args.scenario, "autopilot")
    except ConfigError as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    log = ulog.ulog_flight_log(cap, args.frame)
    if args.sysid is not None and log.signals.system_id not in (None, args.sysid):
        print(f"mavdob replay: the ULog is of system id {log.signals.system_id}, not {args.sysid}", file=sys.stderr)
        return 2
    return _analyse(args, ov, log, scenario, label)


def _analyse(args, ov, log, scenario, label) -> int:
    from mavdob.captures import analysis, summary

    if args.rate == "samples":
        print("mavdob replay: --rate samples applies to own-link captures only", file=sys.stderr)
        return 2
    observers = args.observers or [args.observer or summary.DEFAULT_OBSERVER]
    res = analysis.analyse(log, scenario, label, observers, args.rate)
    return _finish(args, ov, res, analysis.format_analysis(res), 3 if res["no_estimate"] else 0)


def _finish(args, ov: dict, res: dict, lines: list[str], status: int) -> int:
    from mavdob.captures import summary

    res["file"] = ov["file"]
    for line in lines:
        print(line)
    if args.plots and status != 3:
        try:
            from mavdob.captures.figures import write_replay_figures

            paths = write_replay_figures(res, args.plots)
        except Exception as exc:  # figures are optional: report, never a traceback
            print(f"mavdob replay: no figures ({type(exc).__name__}: {exc})", file=sys.stderr)
        else:
            print(f"figures: {len(paths)} PNG files in {args.plots}/")
    if args.json:
        _write_json(args.json, {**ov, **summary.strip_private(res)})
        print(f"summary: {args.json}")
    return status


def _play(args, cap, ov) -> int:
    from mavdob.captures import playback

    if args.play.startswith("udpin:"):
        print("note: a udpin connection sends only after a peer has sent to it; use udpout: to push to a listener",
              file=sys.stderr)
    speed = "as fast as possible" if args.speed == 0 else f"at {args.speed:g}x the recorded speed"
    print(f"playing {len(cap.records) + len(cap.unknown_records)} packets into {args.play} {speed} "
          f"(capture span {cap.duration_s:.2f} s, waits capped at {args.max_gap:g} s) ...", flush=True)
    try:
        out = playback.play_capture(cap, args.play, args.speed, max_gap_s=args.max_gap)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError) as exc:
        print(f"mavdob replay: cannot play into {args.play}: {exc}", file=sys.stderr)
        return 2
    print(f"sent {out['sent']} packets in {out['elapsed_s']:.2f} s "
          f"({out['unknown_forwarded']} of message ids the dialect does not know, forwarded as recorded)")
    print(f"  gaps shortened to {out['max_gap_s']:g} s: {out['gaps_shortened']}; records behind the record clock "
          f"(late, sent at once): {out['late_records']}")
    top = sorted(out["counts"].items(), key=lambda kv: (-kv[1], kv[0]))
    print("  sent by type: " + ", ".join(f"{k} {v}" for k, v in top))
    if args.json:
        _write_json(args.json, {**ov, "kind": "play", "connection": args.play, "speed": args.speed, **out})
        print(f"summary: {args.json}")
    return 0


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, allow_nan=False, default=_jsonable))


def _jsonable(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, set):
        return sorted(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
