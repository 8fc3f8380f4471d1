"""``mavdob proxy``: the fault-injecting UDP relay between simulator and controller."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

HELP = "relay a MAVLink UDP link with seeded loss, bursts, duplication, reordering, delay, corruption, blackout"
EXAMPLE = """faults: KEY=VALUE,... with KEY in loss, burst_enter, burst_exit, duplicate, reorder,
reorder_delay_ms, delay_ms, jitter_ms, corrupt, corrupt_bytes, blackout_start_s, blackout_s
('forward' = listen side -> target, e.g. sensors; 'back' = the replies)

example (10 % loss both ways, 2 +- 1 ms delay on the replies):
  mavdob controller --connect udpin:127.0.0.1:14561 &
  mavdob proxy --listen 127.0.0.1:14560 --target 127.0.0.1:14561 --faults loss=0.1 \\
               --back delay_ms=2,jitter_ms=1 --seed 7 --json out/proxy.json &
  mavdob-sim --connect udpout:127.0.0.1:14560 --clock realtime --duration 20
"""


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        value = int(port)
    except ValueError:
        value = -1
    if not sep or not host or not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with PORT in 0..65535, got '{text}'")
    return host, value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", type=_hostport, required=True, help="HOST:PORT the first-speaking side sends to")
    p.add_argument("--target", type=_hostport, required=True, help="HOST:PORT of the other side (it listens)")
    p.add_argument("--peer", type=_hostport, help="HOST:PORT of the listen side's sender: only it is relayed and "
                   "answered (default: the first address that writes to --listen)")
    p.add_argument("--faults", default="", help="faults of both directions")
    p.add_argument("--forward", default="", help="faults of the listen -> target direction (on top of --faults)")
    p.add_argument("--back", default="", help="faults of the target -> listen direction (on top of --faults)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--status-every", type=float, default=5.0, help="seconds between status lines on stderr (0: none)")
    p.add_argument("--json", type=Path, help="write the final counters here")
    p.add_argument("--ready-file", type=Path, metavar="PATH",
                   help="once the listen socket is open, create this file (atomically): what a starter waits for")


def run(args) -> int:
    from mavdob.link.proxy import FaultProxy, parse_faults

    try:
        both = parse_faults(args.faults)
        forward, back = parse_faults(args.forward, both), parse_faults(args.back, both)
    except ValueError as exc:
        print(f"mavdob proxy: {exc}", file=sys.stderr)
        return 2
    proxy = FaultProxy(args.listen, args.target, forward, back, seed=args.seed, peer=args.peer)
    signal.signal(signal.SIGTERM, lambda *_: proxy.stop())
    signal.signal(signal.SIGINT, lambda *_: proxy.stop())
    from mavdob.link.readiness import announce_ready

    host, port = args.listen
    announce_ready("mavdob proxy", f"udpin:{host}:{port}", None, args.ready_file,
                   lambda text: print(text, file=sys.stderr, flush=True))
    try:
        stats = proxy.run(args.duration, args.status_every or None, lambda line: print(line, file=sys.stderr, flush=True))
    finally:
        proxy.close()
    print(stats.status_line(), file=sys.stderr)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(stats.as_dict(), indent=2))
    return 0
