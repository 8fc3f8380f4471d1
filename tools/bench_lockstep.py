#!/usr/bin/env python
"""Part 1 of the link benchmark: lockstep steps/s, against its floor, in one run.

  python tools/bench_lockstep.py --duration 10 --repeats 3 [--profile] [--json out/link_lockstep.json]
  (the same as python tools/bench_link.py --lockstep ...)

1. ``--lockstep``: steps per second of the lockstep loop at --rate (default 1000 Hz).
   Per repeat, interleaved so that a change of machine load hits every row alike:
   * in-process: ``mavdob.studies.experiment.run_inprocess`` (no link), steps / wall time;
   * two-process: ``python -m mavdob.commands.cli controller --connect udpin:127.0.0.1:P --rate R --json ..``
     and ``python -m sim_bridge.cli --connect udpout:127.0.0.1:P --clock lockstep --duration D
     --json ..``; steps/s is the sim's own ``steps_per_s`` (steps after the first answer over
     ``flight_time_s``);
   * floor: this process (side A, the simulator's role) and a peer process (side B, the
     controller's) over loopback UDP through pymavlink ``mavutil`` connections, no simulator and
     no controller.  Per step A builds ATTITUDE + LOCAL_POSITION_NED + HIL_SENSOR with
     ``codec.encode_*`` from a fixed Measurement (MAVLink 2, common dialect), sends them
     (``conn.mav.send``: pack + sendto, one datagram each, as the simulator did before issue 10;
     the "1 datagram" floor packs the three and sends them in one datagram with
     ``connection.send_frames``, as the simulator does now); B reads them
     with ``recv_msg`` (pymavlink decode), builds and sends one HIL_ACTUATOR_CONTROLS echoing
     time_usec (``codec.encode_actuator_controls``); A reads it with ``recv_msg``.  The variant
     "pymavlink only" builds the same messages with the pymavlink constructors from field values
     computed once (no numpy, no frame conversion per step);
   * codec: pymavlink build / pack / decode (``MAVLink.parse_char``) per message type, timeit,
     in this process;
   * bare UDP: raw sockets, no MAVLink, between this process and an echo peer: the same
     datagram sizes (3 out, 1 back) and a single datagram each way.
   Targets: two-process lockstep >= 4x real time; floor / two-process <= 1.5 (against both floors:
   the 3-datagram one the target was set against, and the 1-datagram one that matches the link).
"""

from __future__ import annotations

import sys

from benchlib import *  # noqa: F401,F403  (the shared timing code)
from benchlib import _children_cpu_s, _load_text  # noqa: F401
from bench_peers import StepMessages, mavutil_connection  # noqa: F401


# =============================================================================================
# part 1: lockstep


def bench_inprocess(scenario_name: str, rate: float, duration: float, observer: str) -> dict:
    from mavdob.studies.experiment import run_inprocess

    sc = scenario_for(scenario_name, rate, duration)
    gc.collect()
    meter = CpuMeter()
    t0 = time.perf_counter()
    r = run_inprocess(sc, observer)
    wall = time.perf_counter() - t0
    steps = int(r.t_s.size)
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, "diverged_at_s": r.diverged_at_s,
            "machine": meter.stop()}


def bench_floor(scenario_name: str, rate: float, steps: int, variant: str, one_datagram: bool = False) -> dict:
    """Side A here (the simulator's role), side B in a peer process: steps/s of pymavlink + UDP alone.
    one_datagram: the step's 3 messages in one datagram (``connection.send_frames``, as the simulator
    sends them), else one datagram each (``conn.mav.send``)."""
    from mavdob.link.connection import send_frames
    dt_us = int(round(1e6 / rate))
    msgs = StepMessages(scenario_name, variant)
    port = free_udp_port()
    total = steps + WARMUP_STEPS
    peer = start_peer("b", "floor", "--port", str(port), "--steps", str(total), "--scenario", scenario_name,
                      "--variant", variant)
    out = {"variant": variant, "steps": steps, "one_datagram": one_datagram}

    def send(batch) -> None:
        if one_datagram:
            send_frames(conn, batch)
        else:
            for msg in batch:
                conn.mav.send(msg)

    try:
        wait_bound(port, peer)
        conn = mavutil_connection(f"udpout:{HOST}:{port}", SIM_IDS)
        fd = conn.port.fileno()
        clock = time.perf_counter_ns
        per_step = np.zeros(total, dtype=np.int64)
        timeouts = 0
        meter = None
        t_begin = 0
        for k in range(total):
            if k == WARMUP_STEPS:
                meter = CpuMeter(track=[peer])
                t_begin = clock()
            t = 1 + k * dt_us
            t0 = clock()
            send(msgs.sensor(t))
            while True:
                r = conn.recv_msg()
                if r is None:
                    if not select.select([fd], [], [], 1.0)[0]:
                        timeouts += 1
                        if timeouts > 5:
                            raise RuntimeError("floor peer does not answer")
                        send(msgs.sensor(t))  # lost on loopback: send again
                    continue
                if r.get_msgId() == MSG_HIL_ACTUATOR_CONTROLS and r.time_usec == t:
                    break
            per_step[k] = clock() - t0
        wall = (clock() - t_begin) * 1e-9
        conn.close()
        out.update({"wall_s": wall, "steps_per_s": steps / wall, "timeouts": timeouts,
                    "step_us": stats(per_step[WARMUP_STEPS:], 1e-3), "machine": meter.stop()})
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        stop_process(peer, 5.0)
    return out


def bench_raw_udp(out_sizes: list[int], back_size: int, rounds: int) -> dict:
    """Round trips of raw datagrams to an echo process: ``out_sizes`` out (the last one marked), one
    of ``back_size`` back.  Blocking sockets, no MAVLink."""
    port = free_udp_port()
    peer = start_peer("b", "echo", "--port", str(port), "--mode", "marker", "--reply-len", str(back_size),
                      "--idle-timeout", "10")
    out = {"out_bytes": out_sizes, "back_bytes": back_size, "rounds": rounds}
    try:
        wait_bound(port, peer)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect((HOST, port))
        s.settimeout(1.0)
        payloads = [bytes([0]) + b"\x00" * (n - 1) for n in out_sizes[:-1]] + [bytes([1]) + b"\x00" * (out_sizes[-1] - 1)]
        clock = time.perf_counter_ns
        rtt = np.zeros(rounds + WARMUP_STEPS, dtype=np.int64)
        lost = 0
        t_begin = 0
        for k in range(rounds + WARMUP_STEPS):
            if k == WARMUP_STEPS:
                t_begin = clock()
            t0 = clock()
            for p in payloads:
                s.send(p)
            try:
                s.recv(4096)
            except socket.timeout:
                lost += 1
            rtt[k] = clock() - t0
        wall = (clock() - t_begin) * 1e-9
        s.close()
        out.update({"wall_s": wall, "round_trips_per_s": rounds / wall, "lost": lost,
                    "rtt_us": stats(rtt[WARMUP_STEPS:], 1e-3)})
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        stop_process(peer, 5.0)
    return out


def bench_codec(scenario_name: str, number: int = 2000, repeat: int = 5) -> dict:
    """Per message type, microseconds per call (best of ``repeat``): build with codec.encode_* (ours),
    build with the pymavlink constructor (fields given), pack (MAVLink 2 framing + CRC), decode
    (a MAVLink parser's parse_char on one packed message)."""
    link_msgs = StepMessages(scenario_name, "link")
    pm_msgs = StepMessages(scenario_name, "pymavlink")
    t = 1_000_001
    mav = D.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    rows = {}
    # a mavutil connection for post_message, the bookkeeping recv_msg does after each decode (bound, never read)
    mavfile = mavutil_connection(f"udpin:{HOST}:{free_udp_port()}", CTL_IDS)

    def best(fn) -> float:
        return 1e6 * min(timeit.repeat(fn, number=number, repeat=repeat)) / number

    for msg in [*link_msgs.sensor(t), link_msgs.answer(t)]:
        name = msg.get_type()
        buf = msg.pack(mav)
        parser = D.MAVLink(None)
        back = parser.parse_char(buf)
        assert back is not None and back.get_type() == name
        rows[name] = {
            "bytes": len(buf),
            "pack_us": best(lambda: msg.pack(mav)),
            "decode_us": best(lambda: parser.parse_char(buf)),
            "post_message_us": best(lambda: (back.__dict__.pop("_posted", None), mavfile.post_message(back))),
        }
    # the builders, per message
    m, ex = link_msgs.m, link_msgs.extras
    own = {
        "ATTITUDE": (lambda: codec.encode_attitude(t, m), lambda: D.MAVLink_attitude_message(t // 1000, *pm_msgs._att)),
        "LOCAL_POSITION_NED": (lambda: codec.encode_local_position_ned(t, m),
                               lambda: D.MAVLink_local_position_ned_message(t // 1000, *pm_msgs._lpn)),
        "HIL_SENSOR": (lambda: codec.encode_hil_sensor(t, m, ex), lambda: D.MAVLink_hil_sensor_message(t, *pm_msgs._hs)),
        "HIL_ACTUATOR_CONTROLS": (lambda: codec.encode_actuator_controls(t, link_msgs.omega, link_msgs.vehicle),
                                  lambda: D.MAVLink_hil_actuator_controls_message(t, *pm_msgs._act)),
    }
    for name, (fl, fp) in own.items():
        rows[name]["build_link_us"] = best(fl)
        rows[name]["build_pymavlink_us"] = best(fp)
        r = rows[name]
        r["pymavlink_us"] = r["build_pymavlink_us"] + r["pack_us"] + r["decode_us"]
        r["with_link_us"] = r["build_link_us"] + r["pack_us"] + r["decode_us"]
    mavfile.close()
    crc = bench_crc([*link_msgs.sensor(t), link_msgs.answer(t)], mav, best)
    per_step = {k: sum(r[k] for r in rows.values())
                for k in ("pymavlink_us", "with_link_us", "pack_us", "decode_us", "post_message_us", "build_link_us",
                          "build_pymavlink_us")}
    return {"messages": rows, "per_step": per_step, "number": number, "repeat": repeat, "crc": crc}


def bench_crc(msgs: list, mav, best) -> dict:
    """pack + decode of one step's 4 messages with pymavlink's CRC as installed (fastcrc, a
    dependency) and with its pure-Python fallback (what a machine without fastcrc gets)."""
    buf = [bytes(m.pack(mav)) for m in msgs]
    parser = D.MAVLink(None)

    def step_us() -> float:
        return sum(best(lambda: m.pack(mav)) + best(lambda: parser.decode(bytearray(b))) for m, b in zip(msgs, buf))

    installed = D.x25crc
    out = {"installed": installed.__name__, "installed_us": step_us()}
    D.x25crc = D._x25crc_slow
    try:
        out["pure_python_us"] = step_us()
    finally:
        D.x25crc = installed
    return out


def part_lockstep(a, workdir: Path) -> dict:
    log("codec timeit")
    codec = bench_codec(a.scenario)
    from mavdob.studies.experiment import run_inprocess

    run_inprocess(scenario_for(a.scenario, a.rates[0], 0.05), a.observer)  # warm imports
    out = {"modes": {}}
    for mode in a.affinity:
        set_affinity_mode(mode)
        try:
            out["modes"][mode] = lockstep_mode(a, workdir, mode, codec)
        finally:
            set_affinity_mode("none")
    if a.profile:
        log("two-process lockstep under cProfile")
        out["profile"] = run_two_process(a.scenario, a.rates[0], a.lockstep_duration, a.observer, "lockstep", workdir,
                                         "lockstep-profile", profile=True, signing=a.signing)
    return out


def lockstep_mode(a, workdir: Path, mode: str, codec: dict) -> dict:
    rate = a.rates[0]
    steps = int(round(a.lockstep_duration * rate))
    out_sizes, back_size = StepMessages(a.scenario, "link").wire_sizes()
    res = {"rate_hz": rate, "duration_s": a.lockstep_duration, "steps": steps, "repeats": a.repeats,
           "scenario": a.scenario, "observer": a.observer, "wire": {"out_bytes": out_sizes, "back_bytes": back_size},
           "affinity": mode, "affinity_text": affinity_text(mode), "codec": codec, "runs": [], "signed": a.signing}
    for i in range(a.repeats):
        run = {}
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: in-process")
        run["inprocess"] = bench_inprocess(a.scenario, rate, a.lockstep_duration, a.observer)
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: two-process lockstep")
        run["two_process"] = run_two_process(a.scenario, rate, a.lockstep_duration, a.observer, "lockstep", workdir,
                                             f"lockstep-{mode}-{i + 1}", signing=a.signing)
        if a.base is not None:
            log(f"[{mode}] repeat {i + 1}/{a.repeats}: two-process lockstep, base tree {a.base}")
            run["two_process_base"] = run_two_process(a.scenario, rate, a.lockstep_duration, a.observer, "lockstep",
                                                      workdir, f"lockstep-base-{mode}-{i + 1}", signing=a.signing,
                                                      repo=a.base.resolve())
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: floor (codec.encode_* + pymavlink + UDP)")
        run["floor"] = bench_floor(a.scenario, rate, steps, "link")
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: floor (codec.encode_* + pymavlink + UDP, one datagram out)")
        run["floor_1dg"] = bench_floor(a.scenario, rate, steps, "link", one_datagram=True)
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: floor (pymavlink only + UDP)")
        run["floor_pymavlink"] = bench_floor(a.scenario, rate, steps, "pymavlink")
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: bare UDP")
        run["udp_3x1"] = bench_raw_udp(out_sizes, back_size, steps)
        run["udp_1x1"] = bench_raw_udp([out_sizes[-1]], back_size, steps)
        res["runs"].append(run)
    # summaries: median over repeats
    def med(path):
        vals = []
        for r in res["runs"]:
            v = r
            for p in path:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, (int, float)):
                vals.append(float(v))
        return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "values": vals} if vals else None

    summ = {
        "inprocess": med(("inprocess", "steps_per_s")),
        "two_process": med(("two_process", "sim", "steps_per_s")),
        "two_process_base": med(("two_process_base", "sim", "steps_per_s")),
        "floor": med(("floor", "steps_per_s")),
        "floor_1dg": med(("floor_1dg", "steps_per_s")),
        "floor_pymavlink": med(("floor_pymavlink", "steps_per_s")),
        "udp_3x1": med(("udp_3x1", "round_trips_per_s")),
        "udp_1x1": med(("udp_1x1", "round_trips_per_s")),
    }
    res["summary"] = summ
    tp, fl = summ["two_process"], summ["floor"]
    targets = []
    if tp:
        x = tp["median"] / rate
        targets.append({"name": f"[{mode}] two-process lockstep >= {TARGET_X_REAL_TIME:g}x real time", "value": x,
                        "text": f"{x:.2f}x", "pass": x >= TARGET_X_REAL_TIME})
    for key, what in (("floor", "floor (3 datagrams out)"), ("floor_1dg", "floor (1 datagram out, as the link sends)")):
        fl = summ.get(key)
        if tp and fl:
            ratio = fl["median"] / tp["median"]
            targets.append({"name": f"[{mode}] {what} / two-process <= {TARGET_FLOOR_RATIO:g}", "value": ratio,
                            "text": f"{ratio:.2f}", "pass": ratio <= TARGET_FLOOR_RATIO})
    res["targets"] = targets
    return res


def report_lockstep(part: dict) -> list[str]:
    out = []
    for i, res in enumerate(part["modes"].values()):
        out += report_lockstep_mode(res, codec=(i == 0))
        out.append("")
    pr = part.get("profile")
    if pr:
        sim = pr.get("sim", {})
        n = sim.get("steps") or 0
        out.append(f"   cProfile of one two-process lockstep run, both processes profiled by CPU time (time.process_time; "
                   f"profiling inflates per-call cost: {sim.get('steps_per_s') or 0:.0f} steps/s here), {n} steps; top "
                   f"{PROFILE_TOP} by tottime of the flight's code (mavdob, sim_bridge, pymavlink, numpy, sockets; "
                   "start-up imports filtered out, their CPU is in the total)")
        for who in ("sim", "controller"):
            total = pr.get("profiles", {}).get(who + "_total_s")
            head = f"   --- {who}" + (f": {total:.2f} s of CPU profiled in all (start-up included), "
                                     f"{1e6 * total / max(n, 1):.0f} us per step" if total else "")
            out += [head, pr.get("profiles", {}).get(who, pr.get("error", "no profile")).rstrip(), ""]
    if len(part["modes"]) > 1:
        out.append("   all targets:")
        for res in part["modes"].values():
            for t in res["targets"]:
                out.append(f"   {'PASS' if t['pass'] else 'FAIL'}  {t['name']}: {t['text']}")
    return out


def _steps_cpu_text(tp: dict) -> str:
    """steps/s and the CPU µs per step of each process of one two-process run: "1500, 260 / 265 us"."""
    if tp.get("error"):
        return f"ERROR {tp['error'][:40]}"
    sps = (tp.get("sim") or {}).get("steps_per_s") or math.nan
    fc = tp.get("flight_cores") or {}
    return f"{sps:.0f}, {1e6 * fc.get('sim', math.nan) / sps:.0f} / {1e6 * fc.get('controller', math.nan) / sps:.0f} us"


def report_lockstep_mode(res: dict, codec: bool = True) -> list[str]:
    rate = res["rate_hz"]
    s = res["summary"]
    out = [f"1. LOCKSTEP at {rate:g} Hz: scenario '{res['scenario']}', observer {res['observer']}, "
           f"{res['duration_s']:g} s of sim time = {res['steps']} steps, {res['repeats']} repeat(s); "
           f"{res['affinity_text']}; median [min - max] over the repeats"]

    def cell(entry):
        if not entry:
            return ["-", "-", "-", "-"]
        m = entry["median"]
        return [f"{m:.0f}", f"[{entry['min']:.0f} - {entry['max']:.0f}]", f"{m / rate:.2f}x", f"{1e6 / m:.1f}"]

    rows = [
        ["in-process (experiment.run_inprocess)", *cell(s["inprocess"])],
        [f"two-process lockstep (controller + mavdob-sim, UDP{', signed' if res.get('signed') else ''})", *cell(s["two_process"])],
        *([["the same, base tree (--base), right after each", *cell(s["two_process_base"])]] if s.get("two_process_base") else []),
        ["floor: codec.encode_* + pymavlink + UDP, 3 out / 1 back", *cell(s["floor"])],
        ["floor: the same, 3 frames in 1 datagram out / 1 back", *cell(s.get("floor_1dg"))],
        ["floor: pymavlink only + UDP (fields precomputed)", *cell(s["floor_pymavlink"])],
        [f"bare UDP, {len(res['wire']['out_bytes'])} datagrams out / 1 back (raw sockets)", *cell(s["udp_3x1"])],
        ["bare UDP, 1 datagram out / 1 back (raw sockets)", *cell(s["udp_1x1"])],
    ]
    out.append(table(rows, ["loop", "steps/s", "range", "x real time", "us/step"]))
    ratios = [((r["two_process"].get("sim") or {}).get("steps_per_s") or math.nan)
              / ((r["two_process_base"].get("sim") or {}).get("steps_per_s") or math.nan)
              for r in res["runs"] if "two_process_base" in r]
    if ratios:
        out.append(f"   this tree / base tree, steps/s per repeat (each pair flown back to back): "
                   f"{', '.join(f'{x:.2f}' for x in ratios)}; median {statistics.median(ratios):.2f}")
    out.append(f"   wire: {'+'.join(str(b) for b in res['wire']['out_bytes'])} bytes out "
               f"(ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR; the simulator sends them in one datagram), "
               f"{res['wire']['back_bytes']} back (HIL_ACTUATOR_CONTROLS)")
    # per repeat, with load
    rows = []
    for i, r in enumerate(res["runs"]):
        tp = r["two_process"]
        sim = tp.get("sim", {})
        fc = tp.get("flight_cores") or {}
        sps = sim.get("steps_per_s") or math.nan
        fl = r["floor"]
        rows.append([
            f"#{i + 1}",
            f"{r['inprocess']['steps_per_s']:.0f}",
            (f"{sim.get('steps_per_s') or 0:.0f}" if not tp.get("error") else f"ERROR {tp['error'][:60]}")
            + (f" (base {_steps_cpu_text(r['two_process_base'])})" if "two_process_base" in r else ""),
            f"{sim.get('flight_time_s', float('nan')):.2f}",
            f"{1e6 * fc.get('sim', math.nan) / sps:.0f} / {1e6 * fc.get('controller', math.nan) / sps:.0f}",
            f"{sim.get('timeouts', '-')}/{sim.get('resends', '-')}",
            f"{fl.get('steps_per_s', 0):.0f} / {r.get('floor_1dg', {}).get('steps_per_s', 0):.0f}" if "error" not in fl else "ERROR",
            f"{r['floor_pymavlink'].get('steps_per_s', 0):.0f}",
            f"{r['udp_3x1'].get('rtt_us', {}).get('p50', math.nan):.0f} / {r['udp_1x1'].get('rtt_us', {}).get('p50', math.nan):.0f}",
            _load_text(tp.get("machine")),
        ])
    out += ["", "   per repeat (two-process: steps/s from the sim's --json; CPU us per step of each process over the "
                "flight, from /proc/PID/stat, start-up left out)"]
    out.append(table(rows, ["rep", "in-proc/s", "2-proc/s", "flight s", "CPU us/step sim / ctl", "tmo/resend",
                            "floor/s 3 / 1 dgram", "floor pm/s", "UDP RTT p50 us 3x1 / 1x1", "during the 2-proc run"]))
    c = res["codec"]
    rows = []
    for name, r in (c["messages"].items() if codec else ()):
        rows.append([name, r["bytes"], f"{r['build_link_us']:.1f}", f"{r['build_pymavlink_us']:.1f}", f"{r['pack_us']:.1f}",
                     f"{r['decode_us']:.1f}", f"{r['pymavlink_us']:.1f}", f"{r['with_link_us']:.1f}",
                     f"{r['post_message_us']:.1f}"])
    p = c["per_step"]
    rows.append(["per step (3 + 1 messages)", "", f"{p['build_link_us']:.1f}", f"{p['build_pymavlink_us']:.1f}",
                 f"{p['pack_us']:.1f}", f"{p['decode_us']:.1f}", f"{p['pymavlink_us']:.1f}", f"{p['with_link_us']:.1f}",
                 f"{p['post_message_us']:.1f}"])
    if codec:
        out += ["", f"   codec, in-process, us per call (timeit, best of {c['repeat']} x {c['number']}): 'pymavlink' = "
                "build (pymavlink constructor) + pack (MAVLink 2 frame + CRC) + decode (MAVLink.parse_char); "
                "'with link' = the same with mavdob.link.codec.encode_* as the builder; post_message = mavutil's "
                "bookkeeping after each recv_msg decode"]
        out.append(table(rows, ["message", "bytes", "link build", "pm build", "pack", "decode", "pymavlink",
                                "with link", "post_message"]))
        crc = c.get("crc")
        if crc:
            out.append(f"   CRC: pack + decode of the step's 4 messages, pymavlink's CRC as installed ({crc['installed']}): "
                       f"{crc['installed_us']:.1f} us; with its pure-Python CRC (no fastcrc): {crc['pure_python_us']:.1f} us "
                       f"({crc['pure_python_us'] / crc['installed_us']:.2f}x)")
    # budget
    if s["two_process"] and s["floor"] and s["inprocess"]:
        us = lambda e: 1e6 / e["median"] if e else math.nan  # noqa: E731
        us_tp, us_fl, us_fp, us_ip, us_u3 = (us(s[k]) for k in ("two_process", "floor", "floor_pymavlink", "inprocess", "udp_3x1"))
        cpu = {"sim": [], "controller": []}
        for r in res["runs"]:
            fc = r["two_process"].get("flight_cores") or {}
            sps = (r["two_process"].get("sim") or {}).get("steps_per_s")
            for k in cpu:
                if sps and k in fc:
                    cpu[k].append(1e6 * fc[k] / sps)
        cs, cc = (statistics.median(v) if v else math.nan for v in (cpu["sim"], cpu["controller"]))
        p = c["per_step"]
        out += ["", "   where the time per step goes (medians over the repeats, us per step):",
                f"     bare UDP round trip, 3 out / 1 back, raw sockets       {us_u3:7.1f}",
                f"     pymavlink codec of the 4 messages (timeit)             {p['pymavlink_us']:7.1f}   "
                f"(+ {p['post_message_us']:.1f} mavutil post_message; + {p['build_link_us'] - p['build_pymavlink_us']:.1f}"
                " with codec.encode_* as builders)",
                f"     floor, pymavlink only                                  {us_fp:7.1f}   (UDP + codec + mavutil send/recv_msg,"
                " select, wake-ups)",
                f"     floor, codec.encode_*                                   {us_fl:7.1f}",
                f"     in-process step (plant + sensors + core + recording)   {us_ip:7.1f}",
                f"     floor + in-process                                     {us_fl + us_ip:7.1f}",
                f"     two-process lockstep                                   {us_tp:7.1f}   = floor + in-process "
                f"+ {us_tp - us_fl - us_ip:.1f}",
                f"     CPU per step over the flight: sim {cs:.0f} + controller {cc:.0f} = {cs + cc:.0f}   (lockstep alternates "
                "the two: wall per step >= the sum less any overlap; sum ~ wall means each process is busy in its own "
                "code, not waiting on the wire)"]
    out += ["", "   targets:"]
    for t in res["targets"]:
        out.append(f"   {'PASS' if t['pass'] else 'FAIL'}  {t['name']}: {t['text']}")
    return out


if __name__ == "__main__":
    import bench_link

    sys.exit(bench_link.main(["--lockstep", *sys.argv[1:]]))
