#!/usr/bin/env python
"""The controller process's critical path, in one process: from a sample's datagram in the socket
to the reply's sendto, and the work the node does after it.

  python tools/bench_node.py --steps 5000 --repeats 3 [--unsigned] [--no-tlog] [--trees /tmp/base,.]

A real ``ControllerNode`` (the one ``mavdob controller`` runs) on a real pymavlink udpin: link,
with its real ``InboundGuard``, signing and a --tlog writer, exactly as ``mavdob fly`` starts it;
at the other end of loopback UDP a real ``Simulator`` (paper scenario, 1 kHz) whose samples are
built with ``codec.encode_*`` and sent as the simulator sends them: ATTITUDE, LOCAL_POSITION_NED
and HIL_SENSOR in one signed datagram (``connection.send_frames``), HIL_GPS at 10 Hz, HEARTBEAT at
1 Hz.  The loop is closed: the reply's rotor speeds step the simulator.  Both ends are in this
process, so the wait for the other process (the wake-up) is not in the figures: per step

  * ``path``: the node's Python from just before its ``Receiver.poll`` (the datagram is already in
    the socket) to the reply's ``sendto`` (the socket's sendto is wrapped to stamp it);
  * ``after``: from the sendto to the node's return to its loop (what overlaps with the simulator);
  * ``pymavlink``: pymavlink's share of ``path``, timed where it runs (the guard parser's decode of
    the sample's frames and the answer's pack: CRC, signature); ``rest``: path less that, the
    Python of ours and the socket calls; ``socket``: the Receiver's select and recvfrom_into;
    ``python``: path less pymavlink and those; ``pm alone``: the decode and pack timed apart.

``--trees`` runs the same measurement in a subprocess per tree, repeats interleaved (A B A B ..),
so that two trees (a base commit's copy and this one) are compared side by side in one run.
The load average is printed with every run.  Not a test: speed is never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(tree: Path, steps: int, signed: bool, tlog: bool, workdir: Path) -> dict:
    sys.path.insert(0, str(tree))
    os.environ["MAVLINK20"] = "1"
    import numpy as np

    from mavdob.config import load_scenario
    from mavdob.link import codec
    from mavdob.link.connection import link_setup, open_link, send_frames
    from mavdob.link.guard import CONTROLLER
    from mavdob.link.node import ControllerNode
    from mavdob.link.connection import Receiver
    from mavdob.link import signing
    from sim_bridge.simulator import Simulator

    assert Path(codec.__file__).resolve().is_relative_to(tree.resolve()), codec.__file__
    scenario = load_scenario("paper")
    key = bytes(range(32)) if signed else None
    port = _free_port()
    log = lambda text: None  # noqa: E731
    ctl = open_link(f"udpin:127.0.0.1:{port}", 1, 1)
    guard = link_setup(key, ctl, _allow(scenario), CONTROLLER, signing.CONTROLLER_LINK_ID, log)
    node = ControllerNode(ctl, scenario, "proposed", rate_hz=1000.0, log=log, guard=guard)
    sim_conn = open_link(f"udpout:127.0.0.1:{port}", 1, 200)
    if key is not None:
        signing.enable(sim_conn, key, signing.SIMULATOR_LINK_ID)
    writer = None
    if tlog:
        from mavdob.captures.tlog import TlogWriter, record_connection

        writer = TlogWriter(workdir / f"ctl-{os.getpid()}.tlog")
        record_connection(ctl, writer)
    sim = Simulator(scenario, np.random.default_rng(1))
    if hasattr(node, "serve_once"):  # the node's own read (its tlog records after the answer)
        node.open_receiver()
        serve = node.serve_once
    else:  # a tree from before it: run's loop as it was
        receiver = Receiver(ctl, guard)

        def serve(timeout_s):
            for msg in receiver.poll(timeout_s):
                node.deliver(msg)
    clock = time.perf_counter_ns
    stamp = [0]
    sock = ctl.port
    sendto = sock.sendto

    def stamped_sendto(*a):
        stamp[0] = clock()
        return sendto(*a)

    sock.sendto = stamped_sendto
    # pymavlink's share of the path, timed where it runs: the guard parser's decode (CRC, signature)
    # and the answer's pack (CRC, signature), summed per step until the sendto
    in_pm, in_sys = [0], [0]

    def timed(fn, total):
        """fn, its time added to total[0] while the step's sendto has not been stamped yet."""
        def call(*a, **k):
            t = clock()
            try:
                return fn(*a, **k)
            finally:
                if stamp[0] == 0:
                    total[0] += clock() - t
        return call

    decode = guard.parser.decode
    guard.parser.decode = timed(decode, in_pm)
    reply_cls = codec.DIALECT.MAVLink_hil_actuator_controls_message
    pack = reply_cls.pack
    reply_cls.pack = timed(pack, in_pm)  # a plain function: self comes in *a
    pm_path = np.zeros(steps, dtype=np.int64)
    # the socket calls on the path (the Receiver's select and recvfrom_into), timed the same way
    import types

    import mavdob.link.connection as connection
    real_select = connection.select
    connection.select = types.SimpleNamespace(select=timed(real_select.select, in_sys))
    sock.recvfrom_into = timed(sock.recvfrom_into, in_sys)
    sys_path = np.zeros(steps, dtype=np.int64)
    path = np.zeros(steps, dtype=np.int64)
    after = np.zeros(steps, dtype=np.int64)
    dt_us = 1000
    home = codec.DEFAULT_HOME
    sample_frames: list = []
    for k in range(steps):
        t = 1 + k * dt_us
        m = sim.measure()
        msgs = []
        if k % 1000 == 0:
            msgs.append(codec.DIALECT.MAVLink_heartbeat_message(2, 8, 32, 0, 4, 3))
        if k % 100 == 0:
            msgs.append(codec.encode_hil_gps(t, m.pos_world_m, m.vel_world_m_s, home))
        msgs += [codec.encode_attitude(t, m), codec.encode_local_position_ned(t, m),
                 codec.encode_hil_sensor(t, m, codec.SensorExtras())]
        send_frames(sim_conn, msgs)
        if k == steps // 2:
            sample_frames = [bytes(x.get_msgbuf()) for x in msgs]
        stamp[0] = in_pm[0] = in_sys[0] = 0
        t0 = clock()
        serve(1.0)
        t1 = clock()
        if stamp[0] == 0:
            raise RuntimeError(f"no reply at step {k}")
        path[k], after[k], pm_path[k], sys_path[k] = stamp[0] - t0, t1 - stamp[0], in_pm[0], in_sys[0]
        reply = None
        while reply is None:
            r = sim_conn.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=1.0)
            if r is None:
                raise RuntimeError("the reply was lost")
            if r.time_usec == t:
                reply = r
        sim.step(codec.decode_actuator_controls(reply, scenario.vehicle).omega_rad_s)
    reply_cls.pack = pack
    guard.parser.decode = decode
    connection.select = real_select
    if writer is not None:
        writer.close()
    pm = _pymavlink_share(sample_frames, key, node)
    skip = min(500, steps // 4)  # the first steps: caches, the first core update
    return {"tree": str(tree), "steps": steps, "signed": signed, "tlog": tlog,
            "path_us": _stats(path[skip:]), "after_us": _stats(after[skip:]), "pymavlink_us": pm,
            "pymavlink_in_path_us": _stats(pm_path[skip:]), "python_in_path_us": _stats((path - pm_path)[skip:]),
            "socket_in_path_us": _stats(sys_path[skip:]), "python_only_us": _stats((path - pm_path - sys_path)[skip:]),
            "core_updates": node.counters.core_updates, "replies": node.counters.replies,
            "accepted": guard.counters.accepted, "load": os.getloadavg()}


def _allow(scenario):
    from mavdob.link.identity import peer_allow

    return peer_allow(scenario.peer)


def _pymavlink_share(frames: list, key, node) -> dict:
    """pymavlink's decode of one sample's frames and pack of one reply, timed alone (µs)."""
    import timeit

    from mavdob.link import codec, signing

    D = codec.DIALECT
    parser = D.MAVLink(None, srcSystem=0, srcComponent=0)
    packer = D.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        signing.enable_on_parser(parser, key)
        signing.enable_on_parser(packer, key, link_id=1, sign_outgoing=True)
    parser.signing.stream_timestamps.clear()
    parser.signing.sig_count = 0

    def decode():
        parser.signing.stream_timestamps.clear()  # the same frames again: not a replay for this timing
        for f in frames:
            parser.decode(bytearray(f))

    reply = codec.encode_actuator_controls(1, node.last_omega, node.vehicle)
    n = 2000
    return {"decode_sample": min(timeit.repeat(decode, number=n, repeat=3)) / n * 1e6,
            "pack_reply": min(timeit.repeat(lambda: reply.pack(packer), number=n, repeat=3)) / n * 1e6}


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(ns) -> dict:
    import numpy as np

    us = np.asarray(ns, dtype=float) * 1e-3
    return {"mean": float(us.mean()), "p50": float(np.percentile(us, 50)), "p90": float(np.percentile(us, 90)),
            "p99": float(np.percentile(us, 99))}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=5000, help="samples per run (default 5000)")
    p.add_argument("--repeats", type=int, default=3, help="runs per tree, interleaved (default 3)")
    p.add_argument("--trees", default=str(HERE.parent), help="comma-separated source trees (default: this one)")
    p.add_argument("--unsigned", action="store_true", help="no MAVLink 2 signing (default: signed, as the target asks)")
    p.add_argument("--no-tlog", action="store_true", help="no --tlog writer on the controller (mavdob fly has one)")
    p.add_argument("--json", type=Path, help="write the runs here")
    p.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--workdir", type=Path, default=Path("/tmp"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker is not None:
        print(json.dumps(worker(a.worker, a.steps, not a.unsigned, not a.no_tlog, a.workdir)))
        return 0
    trees = [Path(t).resolve() for t in a.trees.split(",")]
    runs = []
    print(f"{'tree':40s} {'path p50':>9s} {'mean':>7s} {'p90':>7s} {'pymavlink':>9s} {'rest p50':>9s} "
          f"{'socket':>7s} {'python':>7s} {'after p50':>9s} {'pm alone':>8s}  load")
    for r in range(a.repeats):
        for tree in trees:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(tree), "--steps", str(a.steps)]
            cmd += ["--unsigned"] * a.unsigned + ["--no-tlog"] * a.no_tlog
            out = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
            if out.returncode != 0:
                print(out.stderr, file=sys.stderr)
                return 1
            res = json.loads(out.stdout.strip().splitlines()[-1])
            runs.append(res)
            pm = res["pymavlink_us"]
            print(f"{str(tree)[-40:]:40s} {res['path_us']['p50']:9.1f} {res['path_us']['mean']:7.1f} "
                  f"{res['path_us']['p90']:7.1f} {res['pymavlink_in_path_us']['p50']:9.1f} "
                  f"{res['python_in_path_us']['p50']:9.1f} {res['socket_in_path_us']['p50']:7.1f} "
                  f"{res['python_only_us']['p50']:7.1f} {res['after_us']['p50']:9.1f} "
                  f"{pm['decode_sample'] + pm['pack_reply']:8.1f}  {' '.join(f'{x:.1f}' for x in res['load'])}",
                  flush=True)
    if a.json:
        a.json.write_text(json.dumps(runs, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
