"""``mavdob-sim``: the quadrotor simulator behind a MAVLink link (see ``sim_bridge/bridge.py``)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

EXAMPLE = """examples:
  # two terminals, lockstep over UDP: the controller listens, the simulator speaks first
  mavdob controller --connect udpin:127.0.0.1:14560 --scenario paper --observer proposed
  mavdob-sim --connect udpout:127.0.0.1:14560 --scenario paper --duration 10 --record sim.npz

  # the other way round, PX4-style: the simulator listens on TCP, the controller connects
  mavdob-sim --connect tcpin:127.0.0.1:4560 --scenario px4x --profile px4 --json sim.json
  mavdob controller --connect tcp:127.0.0.1:4560 --scenario px4x --state-source hil-state

  # a signed link: both processes read the same key file (32 random bytes here)
  head -c 32 /dev/urandom > link.key && chmod 600 link.key
  mavdob controller --connect udpin:127.0.0.1:14560 --signing-key link.key --json ctl.json
  mavdob-sim --connect udpout:127.0.0.1:14560 --signing-key link.key --duration 5 --json sim.json

The two default --connect strings both listen (udpin:127.0.0.1:14560): one side must be given
udpout: (or tcp:) so that it speaks first.

start-up: a listening (udpin:/tcpin:) simulator waits for the controller's first packet.  Then it
sends sample 0 and, until the first HIL_ACTUATOR_CONTROLS answers it, re-sends it every
--reply-timeout seconds; with no answer after --start-timeout seconds it exits with status 3.
After that, an unanswered sample is re-sent every --resend-interval seconds and, after
--reply-timeout, the simulator warns and steps on with the last command.
no answer: the newest command is held until the current sample is --hold-time (sim) seconds newer
than the sample it answered; then the rotors idle (omega_min, or 0 for reversible rotors) until
an answer comes.  In real time that is wall time; in lockstep the flight advances one step per
--reply-timeout meanwhile.  With nothing from the controller for --controller-timeout (wall)
seconds the run ends with status 5.  A restarted controller answers the re-sent current sample
and the flight goes on.
input: only messages from --allow-peer (default 1:1, our controller), signed with the key if
--signing-key is given, may command the rotors.  Answers must echo a sample that was sent and
carry finite controls in [-1, 1].  Of COMMAND_LONG only SET_MESSAGE_INTERVAL for the streams
above is honoured.  Everything else is dropped and counted by reason: see the status line (every
--status-every s), the final line and "link" in --json.
time_usec of sample k is 1 + k * round(1e6 / rate) µs (never 0: MAVLink's "no time stamp").
ready: once every kernel is loaded and the link is open it prints 'mavdob-sim: ready, ...' on stderr
and creates --ready-file (what a starter waits for).  --after-ready PATH: open the link only once
PATH exists (the controller's --ready-file), so the two can be started together.
exit status: 0 done (or stopped by SIGINT/SIGTERM, outputs written), 1 diverged, 2 bad arguments,
3 no controller, 4 the controller closed the TCP connection, 5 the controller was lost.
"""


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from mavdob.link.args import add_link_arguments, add_ready_file_argument, connect_arg, non_negative_arg
    from mavdob.link.identity import DEFAULT_SIMULATOR_ALLOW

    p = argparse.ArgumentParser(
        prog="mavdob-sim",
        description="Quadrotor simulator of Zaki & Unel eq. (1)-(13) speaking MAVLink HIL "
        "(HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED out; "
        "HIL_ACTUATOR_CONTROLS in), lockstep or real time.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--connect", default="udpin:127.0.0.1:14560", type=connect_arg,
                   help="udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT with HOST a numeric "
                        "IPv4 address or localhost, nothing else (default: udpin:127.0.0.1:14560)")
    p.add_argument("--scenario", default="paper", help="built-in name (paper, realistic, px4x) or a TOML file (default: paper)")
    p.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    p.add_argument("--duration", type=_positive, help="seconds of sim time (default: the scenario's)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: step when the answer to the current sample arrives; realtime: step on the "
                        "wall clock with the newest command (default: lockstep)")
    p.add_argument("--rate", type=_positive, help="control/sensor rate, Hz: one HIL_SENSOR per step "
                   "(default: the scenario's control_rate_hz)")
    p.add_argument("--attitude-rate", type=_positive,
                   help="ATTITUDE rate, Hz, rounded to a whole number of samples (default: --rate)")
    p.add_argument("--position-rate", type=_positive,
                   help="LOCAL_POSITION_NED rate, Hz, rounded to a whole number of samples (default: --rate)")
    p.add_argument("--gps-rate", type=_positive, default=10.0, help="HIL_GPS rate, Hz (default: 10)")
    p.add_argument("--profile", choices=("default", "px4"), default="default",
                   help="px4: send only what PX4's simulators send (HEARTBEAT, HIL_SENSOR, HIL_GPS, and "
                        "HIL_STATE_QUATERNION on request); default: also ATTITUDE and LOCAL_POSITION_NED")
    p.add_argument("--one-frame-per-datagram", action="store_true",
                   help="send each message in a UDP datagram of its own (default: a sample's messages in one "
                        "datagram, as MAVLink over UDP allows; a mavdob controller older than that drops them)")
    p.add_argument("--tlog", type=Path, help="write every message sent and received to this .tlog (wall-clock stamps)")
    p.add_argument("--json", type=Path, help="write the run's summary (steps, replies, timeouts, late commands, "
                   "missed deadlines, message counters) here")
    p.add_argument("--record", type=Path, help="write the true state per step to this .npz (t_usec, pos_nwu, "
                   "vel_nwu, euler_nwu, omega_rotor, omega_applied, cmd_t_usec, armed)")
    p.add_argument("--reply-timeout", type=_positive, default=1.0,
                   help="lockstep: seconds to wait for each answer before warning and holding the last "
                        "command; before the first answer, the period at which sample 0 is re-sent (default: 1)")
    p.add_argument("--resend-interval", type=float, default=0.2,
                   help="lockstep: re-send a sample still unanswered after this many seconds, within "
                        "--reply-timeout (0: never; default: 0.2)")
    p.add_argument("--start-timeout", type=_positive, default=30.0,
                   help="seconds to wait for the controller's first contact and first answer (default: 30)")
    p.add_argument("--hold-time", type=non_negative_arg, default=0.2, metavar="S",
                   help="sim seconds a command is held without a newer answer; then the rotors idle (default: 0.2)")
    p.add_argument("--controller-timeout", type=_positive, default=30.0, metavar="S",
                   help="after the first answer, stop with status 5 when nothing has come from the controller "
                        "for this many wall seconds (default: 30)")
    p.add_argument("--source-id", metavar="SYS:COMP",
                   help="the system:component ids this simulator sends as (default: the scenario's [peer], 1:200; "
                        "a [peer] system_id of 0 gives 1, the controller's, as jMAVSim takes the autopilot's)")
    add_link_arguments(p, DEFAULT_SIMULATOR_ALLOW, "controller (who may command the rotors)")
    add_ready_file_argument(p)
    p.add_argument("--after-ready", type=Path, metavar="PATH",
                   help="load the kernels, then wait until PATH exists (the listening controller's --ready-file) "
                        "before opening the link: both processes can be started at once and compile side by side")
    return p


def source_ids(text: str | None, peer) -> tuple[int, int]:
    """--source-id SYS:COMP, or the scenario's [peer] ids (system_id 0: 1, our controller's, which is
    what jMAVSim ends up with: it takes the system id of the first HEARTBEAT it hears)."""
    if text is None:
        return (peer.system_id or 1, peer.component_id)
    sys_text, sep, comp_text = str(text).partition(":")
    try:
        ids = (int(sys_text), int(comp_text)) if sep else None
    except ValueError:
        ids = None
    if ids is None or not (1 <= ids[0] <= 255 and 0 <= ids[1] <= 255):
        raise ValueError(f"expected SYS:COMP with SYS 1-255 and COMP 0-255, got {text!r}")
    return ids


def load_simulator_kernels(scenario) -> float:
    """Load (or, on a fresh install, compile) the simulator's kernels now; returns the seconds taken.

    A throwaway ``Simulator`` preloads the ones it calls (``simulator.sample`` and ``advance``,
    ``disturbances.periodic``); ``frames.preload_kernels`` the codec's (``rotation_zyx``,
    ``wrap_pi``); ``outgoing.preload_kernels`` those of the messages of every sample
    (``frames.measurement_nwu_to_ned``, ``sensors.hil_sensor_extras``).  Its own generator: the
    flight's noise draws are untouched."""
    import time

    import numpy as np

    start = time.perf_counter()
    from mavdob.frames import preload_kernels as preload_frame_kernels

    from .outgoing import preload_kernels as preload_message_kernels
    from .simulator import Simulator

    Simulator(scenario, np.random.default_rng(0))
    preload_frame_kernels()
    preload_message_kernels()
    return time.perf_counter() - start


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from mavdob.config import ConfigError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"mavdob-sim: {exc}", file=sys.stderr)
        return 2
    if args.duration is not None:
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    rate = args.rate if args.rate is not None else scenario.control_rate_hz
    if not 10.0 <= rate <= 20000.0:
        print(f"mavdob-sim: --rate must be in [10, 20000] Hz, got {rate:g}", file=sys.stderr)
        return 2

    from mavdob.link.connection import open_process_link, serve
    from mavdob.link.guard import SIMULATOR
    from mavdob.link.readiness import announce_ready
    from mavdob.link.signing import SIMULATOR_LINK_ID

    from .bridge import BridgeOptions, SimBridge

    def log(text: str) -> None:
        print(f"mavdob-sim: {text}", file=sys.stderr, flush=True)

    options = BridgeOptions(
        clock=args.clock,
        rate_hz=rate,
        attitude_rate_hz=args.attitude_rate,
        position_rate_hz=args.position_rate,
        gps_rate_hz=args.gps_rate,
        profile=args.profile,
        reply_timeout_s=args.reply_timeout,
        start_timeout_s=args.start_timeout,
        resend_interval_s=max(0.0, args.resend_interval),
        hold_time_s=args.hold_time,
        controller_timeout_s=args.controller_timeout,
        status_every_s=args.status_every,
        one_frame_per_datagram=args.one_frame_per_datagram,
    )
    # Every kernel first (a fresh install compiles them here), then the socket, then "ready".
    kernels_s = load_simulator_kernels(scenario)
    if args.after_ready is not None:
        from mavdob.link.readiness import READY_TIMEOUT_S, wait_ready

        try:
            wait_ready(args.after_ready, None)
        except RuntimeError:
            log(f"{args.after_ready} did not appear within {READY_TIMEOUT_S:g} s: no controller")
            return 3
    try:
        ids = source_ids(args.source_id, scenario.peer)
    except ValueError as exc:
        print(f"mavdob-sim: --source-id: {exc}", file=sys.stderr)
        return 2
    opened = open_process_link(args, *ids, SIMULATOR, SIMULATOR_LINK_ID, log, "mavdob-sim")
    if opened is None:
        return 2
    conn, guard = opened
    bridge = SimBridge(conn, scenario, scenario.seed if args.seed is None else args.seed, options, log=log, guard=guard)

    def fly() -> int:
        # inside serve: the signal handlers are in place before anyone is told to start
        announce_ready("mavdob-sim", args.connect, kernels_s, args.ready_file,
                       lambda text: print(text, file=sys.stderr, flush=True))
        return bridge.run()

    code, summary = serve(conn, bridge, fly, args.tlog, args.json, args.record)
    rate_text = f"{summary['steps_per_s']:.0f} steps/s" if summary["steps_per_s"] else "-"
    print(
        f"mavdob-sim: {summary['status']}: {summary['steps']}/{summary['steps_planned']} steps in "
        f"{summary['flight_time_s']:.2f} s after the first answer ({rate_text}); stale {summary['stale_replies']}, timeouts "
        f"{summary['timeouts']}, late {summary['late_commands']}, missed deadlines {summary['missed_deadlines']}, "
        f"idle steps {summary['idle_steps']}; {guard.status_text()}",
        file=sys.stderr,
    )
    return code


if __name__ == "__main__":
    raise SystemExit(main())
