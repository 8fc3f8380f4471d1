"""``mavdob replay CAPTURE.tlog``: re-run the controller on a capture, analyse an autopilot's, or play one.

The logic is in :mod:`mavdob.captures.replay`; this module only parses arguments and prints.
Exit status: 0 done; 1 an own-link capture replayed with its recorded config did not reproduce
the recorded commands; 2 bad arguments, or a file that cannot be read.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavdob.commands.common import positive_arg
from mavdob.config import OBSERVER_NAMES, ConfigError

HELP = "replay a MAVLink capture (.tlog): re-run the controller on our own link, or the observers on an autopilot's"
EXAMPLE = """modes (chosen from the capture's contents):
  own link   (HIL_SENSOR present)  re-run a fresh controller (ControllerNode + ControllerCore) on the
             recorded simulator messages and compare its HIL_ACTUATOR_CONTROLS with the recorded ones
             (max |difference| 0.0 = identical); --scenario/--observer/--rate name the recorded config
  autopilot  (ArduPilot/PX4 telemetry) run the observers on the recorded signals; report what the
             capture lacks, the assumptions made without it, and the estimates' dominant frequencies
  --play     send the capture's packets to a live link with the recorded timing (like MAVProxy)

examples (from the repository root):
  mavdob replay ../shared/tlogs/Punit-154_BlackBox-Parser_mav.tlog
  mavdob replay ../shared/tlogs/Punit-154_BlackBox-Parser_mav.tlog --observers proposed,conventional --plots out/punit --json out/punit.json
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


def _home(text: str):
    from mavdob.commands.controller import _home as controller_home

    return controller_home(text)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mavdob.link.args import non_negative_arg

    p.add_argument("capture", type=Path, metavar="CAPTURE.tlog", help="the telemetry log to replay")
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
    p.add_argument("--dialect", default="ardupilotmega", help="pymavlink dialect to decode with (default: ardupilotmega)")
    p.add_argument("--json", type=Path, metavar="PATH", help="write a machine-readable summary here")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures to this folder (needs matplotlib)")
    p.add_argument("--play", metavar="CONNECTION",
                   help="play the capture into a pymavlink connection instead, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--speed", type=non_negative_arg, default=1.0, metavar="X",
                   help="with --play: 1 = recorded speed (default), 2 = twice as fast, 0 = as fast as possible")


def run(args) -> int:
    from mavdob.captures import replay
    from mavdob.captures.reader import read_tlog

    try:
        cap = read_tlog(args.capture, dialect=args.dialect)
    except (OSError, ValueError) as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    ov = replay.overview(cap)
    for line in replay.format_overview(ov):
        print(line)

    if args.play:
        return _play(args, cap, ov)

    kind = replay.capture_kind(cap)
    try:
        scenario, label = replay.resolve_scenario(args.scenario, kind)
    except ConfigError as exc:
        print(f"mavdob replay: {exc}", file=sys.stderr)
        return 2
    status = 0
    if kind == "own-link":
        recorded = args.observer or replay.DEFAULT_OBSERVER
        res = replay.replay_own_link(cap, scenario, label, recorded, args.observers or [recorded], args.rate,
                                     args.state_source, args.home)
        lines = replay.format_own_link(res)
        rec = res["runs"][recorded]
        if rec["matched"] and not rec["identical"] and not rec["identical_before_first_lost_sample"]:
            status = 1
    else:
        if args.rate == "samples":
            print("mavdob replay: --rate samples applies to own-link captures only", file=sys.stderr)
            return 2
        observers = args.observers or [args.observer or replay.DEFAULT_OBSERVER]
        res = replay.analyse_autopilot(cap, scenario, label, observers, args.rate, args.frame)
        lines = replay.format_autopilot(res)
    res["file"] = str(cap.path)
    for line in lines:
        print(line)

    if args.plots:
        try:
            paths = replay.write_replay_figures(res, args.plots)
        except Exception as exc:  # figures are optional: report, never a traceback
            print(f"mavdob replay: no figures ({type(exc).__name__}: {exc})", file=sys.stderr)
        else:
            print(f"figures: {len(paths)} PNG files in {args.plots}/")
    if args.json:
        summary = {**ov, **replay.strip_private(res)}
        _write_json(args.json, summary)
        print(f"summary: {args.json}")
    return status


def _play(args, cap, ov) -> int:
    from mavdob.captures import replay
    if args.play.startswith("udpin:"):
        print("note: a udpin connection sends only after a peer has sent to it; use udpout: to push to a listener",
              file=sys.stderr)
    speed = "as fast as possible" if args.speed == 0 else f"at {args.speed:g}x the recorded speed"
    print(f"playing {len(cap.records)} packets into {args.play} {speed} "
          f"(capture span {cap.duration_s:.2f} s) ...", flush=True)
    try:
        out = replay.play_capture(cap, args.play, args.speed)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError) as exc:
        print(f"mavdob replay: cannot play into {args.play}: {exc}", file=sys.stderr)
        return 2
    print(f"sent {out['sent']} packets in {out['elapsed_s']:.2f} s")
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
