#!/usr/bin/env python
"""A real-time flight under a datagram flood (issue 12, "Floods"): how many answers come later than one period.

  python tools/bench_flood.py                                   # 500 Hz, 20 s, without and with the flood
  python tools/bench_flood.py --rate 500 --duration 20 --big-rate 50 --small-rate 20000 --json out/flood.json
  python tools/bench_flood.py --send 127.0.0.1:14560 --seconds 2 --small-rate 2000 --big-rate 20   # the sender alone

Per case, ``mavdob controller`` (udpin) and ``mavdob-sim --clock realtime`` run as shipped
(``benchlib.run_two_process``).  In the "flood" case a sender process of its own aims at the
controller's port, from the moment the simulator starts until it exits (at most --duration + 60 s,
and at most rate x seconds datagrams of each kind: it stops by itself):
  * --big-rate datagrams/s of --big-bytes (default 50/s of 65 000 bytes), each packed full of
    genuine-looking HIL_SENSOR frames from the simulator's ids (1:200): the old guard decoded
    every frame of such a datagram;
  * --small-rate datagrams/s (default 20 000/s) of one HIL_SENSOR frame each from a stranger's
    ids (66:6): wrong_sender.
The sender paces itself in 5 ms ticks.  The report: the simulator's late_answers (samples whose
answer had not arrived by the end of their period: later, or never) as a fraction of the
periods, its missed deadlines, and the controller's drops by reason with their cost (bytes,
time, how many were dropped unread).  Target: at most 2 % of answers later than one period.
Only loopback (127.0.0.1) is used.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from benchlib import HOST, REPO, SIM_IDS, D, codec, make_workdir, run_footer, run_header, run_two_process, table

TARGET_LATE_FRACTION = 0.02
STRANGER_IDS = (66, 6)
TICK_S = 0.005  # the sender's pacing step


def flood_datagrams(big_bytes: int) -> tuple[bytes, bytes]:
    """(one big datagram of back-to-back HIL_SENSOR frames from the simulator's ids, one small
    HIL_SENSOR datagram from a stranger's ids)."""
    import numpy as np

    from mavdob.signals import Measurement

    m = Measurement(0.0, np.array([0.0, 0.0, 9.8]), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.0]), np.zeros(3))
    extras = codec.SensorExtras(mag_frd_gauss=np.array([0.21, 0.016, 0.43]), abs_pressure_hpa=1013.0,
                                diff_pressure_hpa=0.0, pressure_alt_m=0.0, temperature_c=15.0,
                                fields_updated=codec.HIL_SENSOR_ALL)
    sim = D.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    frames = b"".join(bytes(codec.encode_hil_sensor(1 + k * 2000, m, extras).pack(sim)) for k in range(2000))
    stranger = D.MAVLink(None, srcSystem=STRANGER_IDS[0], srcComponent=STRANGER_IDS[1])
    small = bytes(codec.encode_hil_sensor(1, m, extras).pack(stranger))
    return frames[:big_bytes], small


def send_flood(target: tuple[str, int], seconds: float, big_rate: float, small_rate: float, big_bytes: int,
               stop=lambda: False) -> dict:
    """Send the flood for at most ``seconds`` (and at most rate x seconds datagrams of each kind),
    or until ``stop()``."""
    import socket

    big, small = flood_datagrams(big_bytes)
    sent = {"big": 0, "small": 0, "send_errors": 0}
    limits = {"big": int(big_rate * seconds), "small": int(small_rate * seconds)}
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    t0 = time.monotonic()
    tick = 0
    while True:
        now = time.monotonic()
        if now - t0 >= seconds or stop() or (sent["big"] >= limits["big"] and sent["small"] >= limits["small"]):
            break
        tick += 1
        due_t = tick * TICK_S
        for kind, data, rate in (("small", small, small_rate), ("big", big, big_rate)):
            n = min(int(rate * due_t), limits[kind]) - sent[kind]
            for _ in range(max(0, n)):
                try:
                    s.sendto(data, target)
                except OSError:
                    sent["send_errors"] += 1
                sent[kind] += 1
        wait = t0 + due_t - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    sent["seconds"] = time.monotonic() - t0
    sent.update(big_bytes=len(big), small_bytes=len(small))
    s.close()
    return sent


class FloodAttack:
    """``run_two_process``'s relay slot, used for an attack instead: no relay (the simulator talks
    to the controller directly); ``run`` starts the sender process and stops it when the flight ends."""

    def __init__(self, ctl_port: int, a, workdir: Path):
        self.port = ctl_port
        self.a = a
        self.out_path = workdir / "flood-sender.json"
        self.proc: subprocess.Popen | None = None

    def run(self, sim_done, limit_s: float) -> None:
        a = self.a
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--send", f"{HOST}:{self.port}",
             "--seconds", f"{min(limit_s, a.duration + 60.0):g}", "--big-rate", f"{a.big_rate:g}",
             "--small-rate", f"{a.small_rate:g}", "--big-bytes", str(a.big_bytes), "--out", str(self.out_path)],
            cwd=REPO)
        t_end = time.monotonic() + limit_s
        while not sim_done() and time.monotonic() < t_end:
            time.sleep(0.01)
        self.close()

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()  # its SIGTERM handler writes what it sent
            self.proc.wait(30)

    def results(self) -> dict:
        try:
            return json.loads(self.out_path.read_text())
        except (OSError, ValueError) as exc:
            return {"error": str(exc)}


def run_case(a, workdir: Path, flood: bool) -> dict:
    tag = "flood" if flood else "quiet"
    relay = (lambda port: FloodAttack(port, a, workdir)) if flood else None
    out = run_two_process(a.scenario, a.rate, a.duration, a.observer, "realtime", workdir, tag, relay=relay)
    sim, ctl = out.get("sim", {}), out.get("controller", {})
    link = ctl.get("link", {})
    out["summary"] = {
        "case": tag, "status": sim.get("status"), "steps": sim.get("steps"), "periods": sim.get("steps"),
        "late_answers": sim.get("late_answers"), "late_answer_fraction": sim.get("late_answer_fraction"),
        "missed_deadlines": sim.get("missed_deadlines"), "idle_steps": sim.get("idle_steps"),
        "sent": out.get("relay", {}), "dropped": {k: v for k, v in link.get("dropped", {}).items() if v},
        "drop_cost": link.get("drop_cost", {}), "accepted": link.get("accepted"), "datagrams": link.get("datagrams"),
    }
    return out


def report(cases: list[dict]) -> list[str]:
    rows = []
    for c in cases:
        s = c["summary"]
        cost = s["drop_cost"]
        sent = s["sent"]
        frac = s["late_answer_fraction"]
        rows.append([s["case"], s["status"], s["steps"], s["late_answers"], "-" if frac is None else f"{100 * frac:.2f} %",
                     s["missed_deadlines"], s["idle_steps"],
                     f"{sent.get('big', 0)} / {sent.get('small', 0)}" if sent else "-",
                     s["datagrams"], s["accepted"], cost.get("unread_drops", "-"),
                     f"{cost.get('dropped_bytes', 0) / 1e6:.1f}", f"{1e3 * cost.get('drop_time_s', 0.0):.0f}",
                     f"{cost.get('us_per_dropped_datagram', 0.0):.1f}"])
    lines = [table(rows, ["case", "status", "steps", "late answers", "late %", "missed dl", "idle",
                          "sent big/small", "ctl datagrams", "accepted", "dropped unread", "MB dropped",
                          "ms on drops", "us/drop"])]
    for c in cases:
        lines.append(f"   {c['summary']['case']}: controller drops {c['summary']['dropped']}")
    flood = [c for c in cases if c["summary"]["case"] == "flood"]
    if flood:
        frac = flood[0]["summary"]["late_answer_fraction"]
        ok = frac is not None and frac <= TARGET_LATE_FRACTION and flood[0]["summary"]["status"] == "completed"
        lines.append(f"   {'PASS' if ok else 'FAIL'}  under the flood, answers later than one period <= "
                     f"{100 * TARGET_LATE_FRACTION:g} %: {'-' if frac is None else f'{100 * frac:.2f} %'}")
    return lines


def sender_main(a) -> int:
    import signal

    host, port = a.send.rsplit(":", 1)
    if host != HOST:
        raise SystemExit("--send: loopback (127.0.0.1) only")
    stop = {"now": False}

    def _term(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, _term)
    sent = send_flood((host, int(port)), a.seconds, a.big_rate, a.small_rate, a.big_bytes, stop=lambda: stop["now"])
    text = json.dumps(sent)
    if a.out:
        Path(a.out).write_text(text)
    print(text)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=500.0, help="control rate, Hz (default 500)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of the real-time flight (default 20)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--observer", default="proposed")
    ap.add_argument("--big-rate", type=float, default=50.0, help="big datagrams per second (default 50)")
    ap.add_argument("--big-bytes", type=int, default=65_000, help="bytes per big datagram (default 65000)")
    ap.add_argument("--small-rate", type=float, default=20_000.0, help="small wrong-sender datagrams per second (default 20000)")
    ap.add_argument("--no-baseline", dest="baseline", action="store_false", help="skip the case without a flood")
    ap.add_argument("--workdir", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--send", help="HOST:PORT: only send the flood there (the sender process)")
    ap.add_argument("--seconds", type=float, default=10.0, help="--send: at most this long")
    ap.add_argument("--out", help="--send: write what was sent here (JSON)")
    a = ap.parse_args(argv)
    if a.send:
        return sender_main(a)
    if not 0 < a.big_bytes <= 65_507:
        ap.error("--big-bytes: 1 .. 65507 (the largest UDP payload)")
    workdir = make_workdir(a.workdir, "bench_flood-")
    res, head = run_header("mavdob flood benchmark", workdir)
    print("\n".join(head), flush=True)
    cases = []
    for flood in ([False] if a.baseline else []) + [True]:
        print(f"... {'flood' if flood else 'no flood'}: {a.duration:g} s real time at {a.rate:g} Hz", file=sys.stderr, flush=True)
        cases.append(run_case(a, workdir, flood))
    res["cases"] = cases
    print("\n".join(report(cases)) + "\n", flush=True)
    run_footer(res, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
