"""The simulator and the controller as two real processes over loopback MAVLink (UDP and TCP).

Every run is short (3 s of sim time) and every wait has a timeout that only a hang reaches;
processes are killed in ``finally`` blocks.  Ports come from binding port 0; a process is started
after the one it talks to has said it is ready (``--ready-file``: kernels loaded, socket open),
never after a fixed time.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.link.readiness import wait_ready
from mavdob.studies.experiment import run_inprocess

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 3.0
SIM_TIMEOUT_S = 60.0
# Hover bound: in-process the realistic and px4x scenarios stay within 2-3 cm of the set point over
# these 3 s (start at rest on it); 10 cm says "held", with room for the noise realisation.
HOVER_BOUND_M = 0.10
# In-process vs two-process: the wire rounds every measured float to float32 (relative 2^-24 = 6e-8:
# <= 6e-8 m on a 1 m position, <= 6e-7 m/s^2 on the 9.8 m/s^2 specific force) and every rotor
# command to a float32 fraction of omega_max (6e-8 x 450 rad/s).  The closed loop is stable with an
# O(1) gain from measurement errors to the true position, so the trajectories may differ by
# O(1e-7) m; 1e-6 m allows 10x that.  A real difference of the two paths (a sample of delay, a frame
# sign, a different noise draw) shows at the millimetre level or more.
MAX_TILT_DEG = 15.0  # in-process: about 6 deg while the position disturbance is rejected
INPROCESS_TOL_M = 1e-6
INPROCESS_TOL_RAD = 1e-6


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_ready(ready: Path, proc: subprocess.Popen, log: Path) -> None:
    """Until the process has said it is ready (kernels loaded, socket open): mavdob.link.readiness."""
    try:
        wait_ready(ready, proc, log=log)
    except RuntimeError as exc:
        raise AssertionError(str(exc)) from None


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    fh = open(log, "wb")
    try:
        return subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    finally:
        fh.close()  # the child keeps its own descriptor


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(timeout=timeout_s)


def run_pair(
    out: Path,
    scenario: str,
    sim_args: list[str],
    ctl_args: list[str],
    listener: str = "controller",
    transport: str = "udp",
) -> dict:
    """Fly one run with both processes; returns the records, summaries and paths.

    listener: which side binds (udpin:/tcpin:) and is started first; the other speaks first.
    listener="none-yet": the simulator (udpout) starts first and the controller (udpin) only once the
    simulator is ready (and so sending sample 0 into a closed port), so the simulator has to re-send
    sample 0 until the controller is up.
    """
    out.mkdir(parents=True, exist_ok=True)
    kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
    port = _free_port(kind)
    listen, speak = (f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}") if transport == "udp" else (
        f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}")
    files = {k: out / f"{k}" for k in ("sim.npz", "sim.json", "sim.tlog", "ctl.npz", "ctl.json", "ctl.tlog", "sim.log", "ctl.log",
                                       "sim.ready", "ctl.ready")}
    sim_cmd = [sys.executable, "-m", "sim_bridge", "--scenario", scenario, "--duration", str(DURATION_S),
               "--record", str(files["sim.npz"]), "--json", str(files["sim.json"]), "--tlog", str(files["sim.tlog"]),
               "--start-timeout", "30", "--ready-file", str(files["sim.ready"]), *sim_args]
    ctl_cmd = [sys.executable, "-m", "mavdob", "controller", "--scenario", scenario,
               "--record", str(files["ctl.npz"]), "--json", str(files["ctl.json"]), "--tlog", str(files["ctl.tlog"]),
               "--max-runtime", str(SIM_TIMEOUT_S + 30), "--ready-file", str(files["ctl.ready"]), *ctl_args]
    procs: list[subprocess.Popen] = []
    try:
        if listener == "controller":
            ctl = _spawn(ctl_cmd + ["--connect", listen], files["ctl.log"])
            procs.append(ctl)
            _wait_ready(files["ctl.ready"], ctl, files["ctl.log"])
            sim = _spawn(sim_cmd + ["--connect", speak], files["sim.log"])
            procs.append(sim)
        elif listener == "sim":
            sim = _spawn(sim_cmd + ["--connect", listen], files["sim.log"])
            procs.append(sim)
            _wait_ready(files["sim.ready"], sim, files["sim.log"])
            ctl = _spawn(ctl_cmd + ["--connect", speak], files["ctl.log"])
            procs.append(ctl)
        else:
            sim = _spawn(sim_cmd + ["--connect", speak], files["sim.log"])
            procs.append(sim)
            _wait_ready(files["sim.ready"], sim, files["sim.log"])
            ctl = _spawn(ctl_cmd + ["--connect", listen], files["ctl.log"])
            procs.append(ctl)
        sim_rc = sim.wait(timeout=SIM_TIMEOUT_S)
        # The simulator has its last answer: stop the controller the clean way (it writes its outputs).
        ctl_rc = _stop(ctl)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert sim_rc == 0, files["sim.log"].read_text()
    assert ctl_rc == 0, files["ctl.log"].read_text()
    return {
        "sim": dict(np.load(files["sim.npz"])),
        "ctl": dict(np.load(files["ctl.npz"])),
        "sim_json": json.loads(files["sim.json"].read_text()),
        "ctl_json": json.loads(files["ctl.json"].read_text()),
        "files": files,
    }


@pytest.fixture(scope="module")
def realistic_runs(tmp_path_factory):
    """Two identical lockstep runs of the realistic scenario at 1 kHz, started differently:
    A: the controller listens, the simulator speaks first;
    B: the simulator starts alone and re-sends sample 0 until a late controller answers."""
    base = tmp_path_factory.mktemp("realistic")
    ctl_args = ["--observer", "proposed", "--rate", "1000"]
    # A never re-sends (so the tlogs hold each sample once, even on a loaded machine); B re-sends
    # sample 0 until its late controller answers, and any sample unanswered for 0.2 s.
    a = run_pair(base / "a", "realistic", ["--reply-timeout", "10", "--resend-interval", "0"], ctl_args, listener="controller")
    b = run_pair(base / "b", "realistic", ["--reply-timeout", "0.25"], ctl_args, listener="none-yet")
    return a, b


def test_hover_is_reached_and_held(realistic_runs):
    a, _ = realistic_runs
    s, j = a["sim"], a["sim_json"]
    n = int(round(DURATION_S * 1000))
    assert j["status"] == "completed" and j["steps"] == n and j["replies"] == n
    assert j["timeouts"] == 0 and j["stale_replies"] == 0 and j["resends"] == 0
    assert s["pos_nwu"].shape == (n, 3)
    np.testing.assert_array_equal(s["t_usec"], 1 + 1000 * np.arange(n))  # time_usec = 1 + k dt_us
    # every step applied the answer to its own sample: lockstep
    np.testing.assert_array_equal(s["cmd_t_usec"], s["t_usec"])
    err = np.abs(s["pos_nwu"] - s["setpoint_nwu"])
    assert err.max() < HOVER_BOUND_M, err.max(axis=0)
    tilt_deg = float(np.abs(np.degrees(s["euler_nwu"][:, :2])).max())
    assert tilt_deg < MAX_TILT_DEG, tilt_deg
    c = a["ctl_json"]["counters"]
    assert c["samples"] == c["replies"] == c["core_updates"] == n
    assert c["state_from_attitude"] == n and c["state_from_hil_state"] == 0
    assert c["stale_state"] == 0 and c["duplicates"] == 0  # every sample flew on its own state


def test_lockstep_is_deterministic(realistic_runs):
    a, b = realistic_runs
    assert b["sim_json"]["resends"] >= 1  # B really started without a controller
    assert b["sim_json"]["steps"] == a["sim_json"]["steps"]
    for rec in ("sim", "ctl"):
        assert a[rec].keys() == b[rec].keys()
        for key in a[rec]:
            assert a[rec][key].dtype == b[rec][key].dtype and a[rec][key].shape == b[rec][key].shape, (rec, key)
            assert a[rec][key].tobytes() == b[rec][key].tobytes(), (rec, key)


def _tlog_counts(path: Path) -> dict[str, int]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    counts: dict[str, int] = {}
    try:
        for _ in range(10**6):
            m = conn.recv_match()
            if m is None:
                break
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    finally:
        conn.close()
    return counts


def test_tlogs_parse_and_pair_every_sensor_sample_with_one_command(realistic_runs, monkeypatch):
    monkeypatch.setenv("MAVLINK20", "1")
    a, _ = realistic_runs
    n = a["sim_json"]["steps"]
    expected = {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_ACTUATOR_CONTROLS"}
    for name in ("sim.tlog", "ctl.tlog"):
        counts = _tlog_counts(a["files"][name])
        assert expected <= set(counts), (name, counts)
        assert "BAD_DATA" not in counts
        assert counts["HIL_ACTUATOR_CONTROLS"] == counts["HIL_SENSOR"] == n, (name, counts)
        assert counts["ATTITUDE"] == counts["LOCAL_POSITION_NED"] == n
        assert counts["HIL_GPS"] == n // 100  # 10 Hz at 1 kHz


def test_two_process_lockstep_matches_in_process(realistic_runs):
    a, _ = realistic_runs
    scenario = dataclasses.replace(load_scenario("realistic"), duration_s=DURATION_S)
    ref = run_inprocess(scenario, "proposed", seed=a["sim_json"]["seed"])
    s = a["sim"]
    assert s["pos_nwu"].shape == ref.position_m.shape
    dev = np.abs(s["pos_nwu"] - ref.position_m).max()
    assert dev < INPROCESS_TOL_M, dev
    assert np.abs(s["euler_nwu"] - ref.euler_rad).max() < INPROCESS_TOL_RAD
    assert dev > 0.0 or np.array_equal(s["pos_nwu"], ref.position_m)  # (float32 usually leaves a trace)
    # the controller saw float32 measurements: its commands agree to float32-level precision as well
    np.testing.assert_allclose(a["ctl"]["omega_cmd"], ref.omega_rad_s, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(a["ctl"]["euler_d_nwu"], ref.euler_d_rad, atol=1e-6)


def test_x_frame_from_hil_state_quaternion_with_px4_profile(tmp_path):
    """PX4-style: the simulator listens on TCP and sends only HEARTBEAT, HIL_SENSOR, HIL_GPS and
    (on request) HIL_STATE_QUATERNION; the controller flies the quad-X from it, discovering the rate."""
    r = run_pair(tmp_path, "px4x", ["--profile", "px4", "--reply-timeout", "10", "--resend-interval", "0"],
                 ["--observer", "proposed", "--state-source", "hil-state"], listener="sim", transport="tcp")
    j, c, s = r["sim_json"], r["ctl_json"], r["sim"]
    n = int(round(DURATION_S * 250))
    assert j["status"] == "completed" and j["steps"] == n and j["rate_hz"] == 250.0
    sent = j["counters"]["sent"]
    assert "ATTITUDE" not in sent and "LOCAL_POSITION_NED" not in sent
    assert sent["HIL_STATE_QUATERNION"] == n - 1  # requested before the first answer: from sample 1 on
    assert sent["COMMAND_ACK"] >= 1  # (the controller repeats its request if no ACK came within 1 s)
    assert c["hil_state_request_acked"] and c["dt_us"] == 4000
    k = c["counters"]
    assert k["hover_replies_no_rate"] == 1  # the first sample, before the period is known
    assert k["core_updates"] == k["state_from_hil_state"] == n - 1 and k["state_from_attitude"] == 0
    assert k["saturated"] == 0 and k["stale_state"] == 0
    err = np.abs(s["pos_nwu"] - s["setpoint_nwu"])
    assert err.max() < HOVER_BOUND_M, err.max(axis=0)
    tilt_deg = float(np.abs(np.degrees(s["euler_nwu"][:, :2])).max())
    assert tilt_deg < MAX_TILT_DEG, tilt_deg
    # ordinary rotors, in PX4 motor order, all spinning between idle and full
    assert np.all((s["omega_applied"] >= 100.0) & (s["omega_applied"] <= 900.0))
