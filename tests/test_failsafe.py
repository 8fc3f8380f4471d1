"""Faults on the link: defined behaviour at both processes.

* controller: stale or missing state -> hold the last command, then the failsafe (level attitude,
  0.5 m/s descent on the IMU alone), then recover by itself when fresh state returns;
* simulator: no answer -> hold the last command for --hold-time, then idle the rotors (real time and
  lockstep), and give up after --controller-timeout;
* a process killed (SIGKILL) mid-flight and started again: the survivor reports the peer lost and
  back, and the pair flies on without restarting the survivor.
"""

from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.link import codec
from mavdob.link.node import FailsafeParams, MODE_FAILSAFE, MODE_HOLD, MODE_NORMAL, MODE_STARTUP
from pymavlink.dialects.v20 import common
from sim_bridge.bridge import MSG_HIL_STATE_QUATERNION, SimBridge
from link_harness import (ControllerHarness, Relay, SimHarness, free_udp_port, pack, parse_all, parser, spawn, spawn_ready,
                        stop, wait_until)

BLACKOUT_MS = (1000, 2200)  # ATTITUDE and LOCAL_POSITION_NED stamped in [1.0, 2.2) s of sim time are lost


def _state_blackout_hook():
    rx = parser()

    def lost(m) -> bool:
        return m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED") and BLACKOUT_MS[0] <= m.time_boot_ms < BLACKOUT_MS[1]

    def hook(direction, data, relay):
        if direction == "forward":
            # a sample's messages travel in one datagram: only the state frames are taken out of it
            msgs = parse_all(rx, data)
            if any(lost(m) for m in msgs):
                kept = b"".join(bytes(m.get_msgbuf()) for m in msgs if not lost(m))
                return [kept] if kept else []
        return [data]

    return hook


def test_controller_holds_then_fails_safe_then_recovers_when_state_is_lost(tmp_path):
    """Lockstep at 1 kHz through a relay that loses 1.2 s of ATTITUDE and LOCAL_POSITION_NED.

    The last fresh state is stamped 0.999 s.  Past the 0.05 s state timeout the controller holds
    its last command (from t = 1.050 s); after the 0.2 s hold it flies the failsafe (from
    t = 1.250 s): level, descending at 0.5 m/s.  The state is back at 2.200 s: the failsafe brakes
    to a stop on it, and once it has been fresh for 0.05 s and the speed is below 0.1 m/s a fresh
    core takes over where the vehicle is.  Every step is deterministic: lockstep, and a loss defined
    on the sim clock."""
    ctl_port = free_udp_port()
    relay = Relay(ctl_port, _state_blackout_hook())
    f = {k: tmp_path / k for k in ("ctl.json", "ctl.npz", "sim.json", "sim.npz", "ctl.log", "sim.log")}
    ctl = sim = None
    try:
        ctl = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{ctl_port}", "--scenario",
                           "realistic", "--rate", "1000", "--json", str(f["ctl.json"]), "--record", str(f["ctl.npz"]),
                           "--max-runtime", "90"], f["ctl.log"])
        sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{relay.port}", "--scenario", "realistic",
                     "--duration", "4.0", "--json", str(f["sim.json"]), "--record", str(f["sim.npz"]),
                     "--reply-timeout", "10"], f["sim.log"])
        sim_rc = sim.wait(timeout=90)
        ctl_rc = stop(ctl)
    finally:
        for p in (ctl, sim):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(5)
        relay.close()
    assert sim_rc == 0 and ctl_rc == 0, f["ctl.log"].read_text() + f["sim.log"].read_text()
    c = json.loads(f["ctl.json"].read_text())
    fs = c["failsafe"]
    assert (fs["hold_entries"], fs["entries"], fs["recoveries"], fs["mode"]) == (1, 1, 1, "normal"), fs
    assert c["link"]["dropped_total"] == 0
    rec = np.load(f["ctl.npz"])
    t_ms = np.round((rec["t_usec"] - 1) / 1000.0)
    mode = rec["mode"]
    handover = t_ms[(t_ms > 1250) & (mode == MODE_NORMAL)].min()
    assert 2250 <= handover <= 3400, handover  # braking from 0.5 m/s takes most of a second
    assert set(mode[t_ms <= 1049]) == {MODE_NORMAL}
    assert set(mode[(t_ms >= 1050) & (t_ms <= 1249)]) == {MODE_HOLD}
    assert set(mode[(t_ms >= 1250) & (t_ms < handover)]) == {MODE_FAILSAFE}
    assert set(mode[t_ms >= handover]) == {MODE_NORMAL}
    assert fs["hold_samples"] == 200 and fs["samples"] == handover - 1250
    # the hold repeats the last command flown on fresh data
    last_fresh = rec["omega_cmd"][t_ms == 1049][0]
    np.testing.assert_array_equal(rec["omega_cmd"][(t_ms >= 1050) & (t_ms <= 1249)], np.tile(last_fresh, (200, 1)))
    assert rec["core_updated"][t_ms >= handover].all() and not rec["core_updated"][(t_ms >= 1050) & (t_ms < handover)].any()
    # what the vehicle did (the simulator's truth)
    s = json.loads(f["sim.json"].read_text())
    assert s["status"] == "completed" and s["steps"] == 4000 and s["timeouts"] == 0
    truth = np.load(f["sim.npz"])
    ts = np.round((truth["t_usec"] - 1) / 1000.0)
    tilt_deg = np.degrees(np.abs(truth["euler_nwu"][:, :2])).max(axis=1)
    vz = truth["vel_nwu"][:, 2]
    # The hold flies the last command open loop for 0.2 s.  Its torques are one sample of the
    # attitude law's output, whose standard deviation on this vehicle (proposed DOB, first second)
    # is about 0.2 N m: the feed-forward I theta_d'' of the command filter and the observer's
    # estimate of the 5-25 Hz disturbance at that instant (flown in process, the last fresh U3 is
    # -0.33 N m, of which I theta_d'' -0.20 and -I tau_hat -0.12; here U2, U3 = -0.17, -0.30 N m).
    # Held, a torque U on I = 0.09 kg m^2 tilts the vehicle by (U/I) T^2 / 2 (2.5 deg per
    # 0.2 N m) and leaves it turning at (U/I) T, so the failsafe starts from the angle the hold left
    # (here 5.3 deg of roll) and its level-attitude PD (critically damped at 10 rad/s) arrests the
    # rate within about 0.1 s.  Bounds: the vehicle it was handed plus two such samples (2 deg +
    # 2 x (2.5 deg + the rate's overshoot)) while it takes over, and level after three of its time
    # constants (0.3 s), where (1 + 3) e^-3 = 0.2 of the entry tilt is left.
    assert tilt_deg[(ts >= 1050) & (ts < 1550)].max() < 10.0  # the hold and the failsafe's entry
    assert tilt_deg[(ts >= 1550) & (ts < 2200)].max() < 5.0  # level in the failsafe
    assert -0.6 < vz[(ts >= 1900) & (ts < 2200)].mean() < -0.4  # descending at 0.5 m/s
    assert tilt_deg[(ts >= 2200) & (ts < handover)].max() < 12.0  # braking: at most 0.2 rad
    assert np.linalg.norm(truth["vel_nwu"][ts == handover]) < 0.15  # stopped when the core takes over
    assert tilt_deg[ts >= handover].max() < 8.0 and np.abs(vz[ts >= 3700]).max() < 0.1  # flying normally again
    assert np.abs(truth["pos_nwu"] - truth["setpoint_nwu"]).max() < 0.7


def test_controller_without_any_state_hovers_then_fails_safe():
    h = ControllerHarness()
    try:
        sensor_only = lambda k: h.bundle(k)[-1]  # noqa: E731  (HIL_SENSOR, no ATTITUDE/LOCAL_POSITION_NED)
        for k in range(0, 300, 1):
            h.send(sensor_only(k))
            h.answer_to(h.t(k))
        modes = h.node.record_arrays()["mode"]
        assert set(modes[:251]) == {MODE_STARTUP}  # 0.25 s: the state timeout + the hold time, on hover
        assert set(modes[251:]) == {MODE_FAILSAFE}
        assert h.node.counters.failsafe_entries == 1
        for k in range(300, 360):  # state again: failsafe for 0.05 s more, then normal with a fresh core
            h.step(k)
        modes = h.node.record_arrays()["mode"]
        assert set(modes[300:350]) == {MODE_FAILSAFE} and set(modes[350:]) == {MODE_NORMAL}
        assert h.node.counters.recoveries == 1
    finally:
        h.close()


# --------------------------------------------------------------------------------------------
# The simulator without answers


def test_realtime_simulator_holds_then_idles_then_resumes():
    """Real time, 250 Hz: answers stop at 0.3 s and come back at 0.9 s.  The held command flies
    until the sample is 0.2 s newer than the one it answered, then the rotors idle at omega_min,
    and the next answer ends that."""
    h = SimHarness(scenario="px4x", duration_s=1.2, clock="realtime", controller_timeout_s=20.0)
    try:
        while True:
            s = h.recv()
            t = (s.time_usec - 1) * 1e-6
            if t >= 1.1:
                break
            if t < 0.3 or t >= 0.9:
                h.send(h.answer(s.time_usec))
        h.thread.join(20)
    finally:
        h.close()
    assert h.code == 0, h.logs[-5:]
    rec = h.bridge.record_arrays()
    t = (rec["t_usec"] - 1) * 1e-6
    idle = rec["idle"]
    assert h.bridge.counters.idle_episodes == 1 and idle.any()
    first, last = t[idle].min(), t[idle].max()
    assert 0.45 <= first <= 0.6, first  # the last answer (t < 0.3 s, a little later in real time) + 0.2 s
    assert 0.85 <= last <= 1.0, last  # until answers come back
    assert not idle[t < 0.45].any() and not idle[t > 1.0].any()
    np.testing.assert_array_equal(rec["omega_applied"][idle], 100.0)  # px4x's omega_min
    assert any("idling the rotors" in line for line in h.logs) and any("answers again" in line for line in h.logs)


def test_lockstep_simulator_waits_holds_idles_and_gives_up():
    h = SimHarness(scenario="px4x", duration_s=2.0, reply_timeout_s=0.02, hold_time_s=0.02, controller_timeout_s=0.6)
    try:
        h.fly(10)
        h.thread.join(20)
    finally:
        h.close()
    b = h.bridge
    assert h.code == 5 and b.status == "controller lost"
    c = b.counters
    assert c.timeouts >= 10 and c.idle_steps >= 1 and c.steps == 10 + c.timeouts
    rec = b.record_arrays()
    # 0.02 s at 250 Hz = 5 samples: samples 10..14 fly the answer to sample 9, later ones idle
    assert not rec["idle"][:15].any() and rec["idle"][15:].all()
    assert (rec["cmd_t_usec"][10:] == rec["t_usec"][9]).all()


# --------------------------------------------------------------------------------------------
# Restarts


def _wait_for_step(log: Path, proc, at_least: int, timeout_s: float = 60.0) -> int:
    """Wait until the simulator's status line says it is past ``at_least`` steps."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        steps = [int(m) for m in re.findall(r"status: step (\d+)/", log.read_text(errors="replace"))]
        if steps and steps[-1] >= at_least:
            return steps[-1]
        if proc.poll() is not None:
            raise AssertionError(f"simulator exited early: {log.read_text()}")
        time.sleep(0.05)
    raise AssertionError(f"the simulator did not reach step {at_least}: {log.read_text()}")


def _controller(port: int, f: dict, name: str, extra=()) -> list[str]:
    return ["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "realistic",
            "--rate", "1000", "--json", str(f[f"{name}.json"]), "--record", str(f[f"{name}.npz"]),
            "--max-runtime", "120", *extra]


def _simulator(port: int, f: dict, name: str, duration: float, extra=()) -> list[str]:
    return ["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "realistic",
            "--duration", str(duration), "--json", str(f[f"{name}.json"]), "--record", str(f[f"{name}.npz"]),
            "--status-every", "0.1", *extra]


def _files(tmp_path, names):
    out = {}
    for n in names:
        for ext in ("json", "npz", "log"):
            out[f"{n}.{ext}"] = tmp_path / f"{n}.{ext}"
    return out


def test_controller_killed_mid_flight_and_restarted_the_simulator_flies_on(tmp_path):
    port = free_udp_port()
    f = _files(tmp_path, ("ctl1", "ctl2", "sim"))
    procs = []
    try:
        ctl1 = spawn_ready(_controller(port, f, "ctl1"), f["ctl1.log"])
        procs.append(ctl1)
        sim = spawn(_simulator(port, f, "sim", 4.0, ["--reply-timeout", "30"]), f["sim.log"])
        procs.append(sim)
        _wait_for_step(f["sim.log"], sim, 300)
        ctl1.send_signal(signal.SIGKILL)
        ctl1.wait(10)
        killed_at = _wait_for_step(f["sim.log"], sim, 0)
        time.sleep(2.6)  # longer than the 2 s after which the simulator declares its peer lost
        assert sim.poll() is None  # the simulator waits (lockstep), re-sending the current sample
        ctl2 = spawn(_controller(port, f, "ctl2"), f["ctl2.log"])
        procs.append(ctl2)
        sim_rc = sim.wait(timeout=90)
        ctl2_rc = stop(ctl2)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
    assert sim_rc == 0, f["sim.log"].read_text()
    assert ctl2_rc == 0, f["ctl2.log"].read_text()
    s = json.loads(f["sim.json"].read_text())
    assert s["status"] == "completed" and s["steps"] == 4000 and s["timeouts"] == 0
    peer = s["link"]["peer"]
    assert peer["lost"] >= 1 and peer["back"] >= 1 and peer["longest_silence_s"] >= 2.6
    log = f["sim.log"].read_text()
    assert "lost: nothing accepted" in log and "back after" in log
    c2 = json.loads(f["ctl2.json"].read_text())
    assert c2["first_sample_usec"] > killed_at * 1000  # the new controller joined mid-flight
    k2 = c2["counters"]
    # every new sample flown by the core, or (when the vehicle it found was moving faster than 0.1 m/s,
    # the disturbance can do that in hover) first braked and recaptured
    assert k2["hold_samples"] == 0 and k2["recoveries"] == k2["recapture_starts"] <= 1
    assert k2["core_updates"] + k2["failsafe_samples"] == k2["samples"] - k2["duplicates"]
    truth = np.load(f["sim.npz"])
    np.testing.assert_array_equal(truth["cmd_t_usec"], truth["t_usec"])  # no step without its answer
    assert np.abs(truth["pos_nwu"] - truth["setpoint_nwu"]).max() < 0.2


def test_simulator_killed_mid_flight_and_restarted_the_controller_starts_a_new_session(tmp_path):
    port = free_udp_port()
    f = _files(tmp_path, ("ctl", "sim1", "sim2"))
    procs = []
    try:
        ctl = spawn_ready(_controller(port, f, "ctl", ["--link-timeout", "20", "--status-every", "0.5"]), f["ctl.log"])
        procs.append(ctl)
        sim1 = spawn(_simulator(port, f, "sim1", 4.0), f["sim1.log"])
        procs.append(sim1)
        _wait_for_step(f["sim1.log"], sim1, 300)
        sim1.send_signal(signal.SIGKILL)
        sim1.wait(10)
        time.sleep(2.6)  # the controller declares its peer lost after 2 s
        sim2 = spawn(_simulator(port, f, "sim2", 1.0), f["sim2.log"])
        procs.append(sim2)
        sim2_rc = sim2.wait(timeout=90)
        assert ctl.poll() is None  # the controller survived it all
        ctl_rc = stop(ctl)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
    assert sim2_rc == 0, f["sim2.log"].read_text()
    assert ctl_rc == 0, f["ctl.log"].read_text()
    s2 = json.loads(f["sim2.json"].read_text())
    assert s2["status"] == "completed" and s2["steps"] == 1000 and s2["timeouts"] == 0
    c = json.loads(f["ctl.json"].read_text())
    link = c["link"]
    assert link["notes"]["new_session"] == 1 and c["counters"]["session_resets"] == 1
    # lost once by the kill and back with the new session; a machine busy enough to starve a process
    # for 2 s (the end of the run, before our SIGTERM is handled) may add a silence, never a session
    peer = link["peer"]
    assert peer["sessions"] == 2 and peer["back"] >= 1 and peer["lost"] in (peer["back"], peer["back"] + 1)
    assert peer["longest_silence_s"] >= 2.6
    assert link["dropped"]["time_backwards"] == 0  # the restart was recognised, not taken for old data
    log = f["ctl.log"].read_text()
    assert "lost: nothing accepted" in log and "new session" in log
    rec = np.load(f["ctl.npz"])
    second = rec["session"] == 1
    assert rec["t_usec"][second][0] == 1 and second.sum() == 1000  # the new session from its first sample
    assert rec["core_updated"][second].sum() == 1000  # sample 0 too: its ATTITUDE came before it
    truth = np.load(f["sim2.npz"])
    assert np.abs(truth["pos_nwu"] - truth["setpoint_nwu"]).max() < 0.1


# --------------------------------------------------------------------------------------------
# A controller restarted mid-flight (issue 12, item 5)


def _restart_mid_flight(failsafe: FailsafeParams, steps_after: int, flown: int = 500, idle_steps: int = 600,
                        seed: int | None = None):
    """realistic at 1 kHz over loopback: controller A flies ``flown`` samples (0.5 s); then no
    controller for ``idle_steps`` (0.6 s), the rotors idle as the simulator's do after its hold
    time (the vehicle falls); then controller B, a fresh node on its own socket, gets the flight.
    The simulator is stepped here, sample by sample, on the answers' rotor speeds (decoded as
    mavdob-sim decodes them), with the harness's noise seed or ``seed``.  Returns (B's harness,
    the true positions, velocities and Euler angles of B's samples)."""
    a = ControllerHarness(scenario="realistic")
    if seed is not None:
        a.sim = SimBridge(None, a.scenario, seed=seed)
    sim, vehicle = a.sim.sim, a.scenario.vehicle
    try:
        for k in range(flown):
            sim.step(codec.decode_actuator_controls(a.step(k), vehicle).omega_rad_s)
    finally:
        a.close()
    idle = np.full(4, max(vehicle.omega_min_rad_s, 0.0))
    for k in range(flown, flown + idle_steps):
        sim.measure()  # the noise draws the simulator makes while nobody answers
        sim.step(idle)
    b = ControllerHarness(scenario="realistic", failsafe=failsafe)
    b.sim = a.sim  # the same flight goes on
    truth = []
    for k in range(flown + idle_steps, flown + idle_steps + steps_after):
        truth.append(np.concatenate([sim.state[0:3], sim.state[3:6], sim.state[6:9]]))
        sim.step(codec.decode_actuator_controls(b.step(k), vehicle).omega_rad_s)
        if np.linalg.norm(sim.state[0:3] - b.scenario.reference.setpoint_m) > 20.0:
            break  # diverged: no need to fly on
    return b, np.array(truth)


def test_controller_restarted_mid_flight_brakes_and_recaptures_before_its_core_takes_over():
    """B's first state is about 1.5 m low and falling at 5 m/s: it brakes first (the failsafe, fresh
    state; it stops some 6 m low after about 4 s), hands over below 0.1 m/s with the set point where
    the vehicle stopped, and that set point climbs back at 0.05 m/s.  The same restart with a core
    taking over at once diverged (17 m off within 2.7 s) with the second-order command filter; with
    the third-order one, which starts at the vehicle's attitude, it no longer diverges but throws
    the vehicle 1.8 m sideways and is still moving at 1.7 m/s after 6 s (when we ran it), where the
    recapture keeps it within 0.25 m horizontally."""
    b, truth = _restart_mid_flight(FailsafeParams(), 6000)
    b.close()  # the node's thread stopped: its record is complete
    rec, c = b.node.record_arrays(), b.node.counters
    pos, vel = truth[:, 0:3], truth[:, 3:6]
    setpoint = np.array(b.scenario.reference.setpoint_m)
    assert setpoint[2] - pos[0, 2] > 1.0 and vel[0, 2] < -3.0  # the state B starts from
    assert c.recapture_starts == 1 and c.recoveries == 1 and c.failsafe_entries == 1
    mode = rec["mode"]
    handover = int(np.argmax(mode == MODE_NORMAL))
    assert set(mode[:handover]) == {MODE_FAILSAFE} and set(mode[handover:]) == {MODE_NORMAL}
    assert 1000 < handover < 5000  # braking from 5 m/s at 0.2 g takes seconds
    assert np.linalg.norm(vel[handover]) < 0.15
    stop = pos[handover]
    # after the hand-over the vehicle stays close to where it stopped, climbing back slowly:
    # the fresh core never sees a large error
    after = pos[handover:]
    assert np.abs(after[:, 0:2] - stop[0:2]).max() < 0.2
    assert np.abs(pos[:, 0:2] - setpoint[0:2]).max() < 0.3  # horizontally, braking included
    assert np.all(np.abs(vel[handover:]) < 0.3)
    flown_s = (len(truth) - handover) * 1e-3
    climbed = after[-1, 2] - stop[2]
    assert 0.05 * flown_s - 0.1 < climbed < 0.05 * flown_s + 0.1, (climbed, flown_s)
    assert b.node.core.setpoint_m[2] == pytest.approx(stop[2] + 0.05 * flown_s, abs=0.02)
    # without the recapture (a core at the nominal set point at once) the same restart is lost
    anywhere = FailsafeParams(takeover_offset_m=1e9, takeover_speed_m_s=1e9, takeover_tilt_rad=np.pi)
    b, truth = _restart_mid_flight(anywhere, 6000)
    b.close()
    assert b.node.counters.recapture_starts == 0 and b.node.counters.failsafe_entries == 0
    assert np.abs(truth[:, 0:2] - b.scenario.reference.setpoint_m[0:2]).max() > 1.0


def test_controller_restarted_while_the_vehicle_is_tilted_levels_it_before_its_core_takes_over():
    """The intermittent failure of the restart test above (the vehicle 2.5 m off after the new
    controller took over), made deterministic: lockstep, so the simulator waits for the new
    controller and no sim time passes; mavdob-sim's noise seed (the scenario's); the new
    controller's first sample is sample 411, where _wait_for_step let the kill land on some runs.
    There the vehicle is 0.02 m from the set point at 0.01 m/s, which the position and speed rule
    let a fresh core take, but rolled 4.9 deg and pitched -4.5 deg by A's start-up transient: that
    fresh core, knowing no disturbance, commanded level at once and was 1 m off within 1.1 s.
    Now it levels the vehicle first (the failsafe, fresh state) and hands over level and slow."""
    scenario_seed = load_scenario("realistic").seed
    fs = FailsafeParams()
    b, truth = _restart_mid_flight(fs, 3000, flown=411, idle_steps=0, seed=scenario_seed)
    b.close()  # the node's thread stopped: its record is complete
    pos, vel, euler = truth[:, 0:3], truth[:, 3:6], truth[:, 6:9]
    tilt = np.arccos(np.cos(euler[:, 0]) * np.cos(euler[:, 1]))
    setpoint = np.array(b.scenario.reference.setpoint_m)
    assert np.linalg.norm(pos[0] - setpoint) < fs.takeover_offset_m and np.linalg.norm(vel[0]) < fs.takeover_speed_m_s
    assert tilt[0] > 2 * fs.takeover_tilt_rad  # B's first state: near and slow, but tilted
    c, mode = b.node.counters, b.node.record_arrays()["mode"]
    assert c.recapture_starts == 1 and c.recoveries == 1 and c.failsafe_entries == 1
    assert any(re.search(r"tilted 6\.\d deg.*braking to a stop", line) for line in b.logs), b.logs
    handover = int(np.argmax(mode == MODE_NORMAL))
    assert set(mode[:handover]) == {MODE_FAILSAFE} and set(mode[handover:]) == {MODE_NORMAL}
    # the truth, not the noisy state the supervisor saw
    assert tilt[handover] < 1.5 * fs.takeover_tilt_rad and np.linalg.norm(vel[handover]) < 0.15
    assert np.abs(pos - setpoint).max() < 0.1  # the restart test's bound is 0.2 m
    # the rule that was: a fresh core at once, from that tilted state, loses the vehicle
    b, truth = _restart_mid_flight(FailsafeParams(takeover_tilt_rad=np.pi), 3000, flown=411, idle_steps=0,
                                   seed=scenario_seed)
    b.close()
    assert b.node.counters.recapture_starts == 0 and b.node.counters.failsafe_entries == 0
    assert np.abs(truth[:, 0:3] - setpoint).max() > 1.0


# --------------------------------------------------------------------------------------------
# Where the state comes from, and whose COMMAND_ACK counts (issue 12, items 6 and 8)


def _send_without(h, k: int, dropped: tuple[str, ...]):
    h.send(*[pack(h.tx, m) for m in h.bundle_msgs(k) if m.get_type() not in dropped])
    return h.answer_to(h.t(k))


def test_auto_state_source_falls_back_to_attitude_when_hil_state_goes_stale_and_comes_back():
    """realistic at 1 kHz, every sample carrying ATTITUDE + LOCAL_POSITION_NED and, for k < 100 and
    k >= 400, HIL_STATE_QUATERNION.  Without it the controller flies on the other two once it is
    older than the 50 ms state timeout, so it never holds; with it back it returns to it."""
    h = ControllerHarness(scenario="realistic")
    h.sim.streams[MSG_HIL_STATE_QUATERNION].period = 1  # as a SET_MESSAGE_INTERVAL would
    try:
        for k in range(500):
            _send_without(h, k, ("HIL_STATE_QUATERNION",) if 100 <= k < 400 else ())
    finally:
        h.close()
    c = h.node.counters
    assert set(h.node.record_arrays()["mode"]) == {MODE_NORMAL} and c.hold_entries == 0
    # HIL_STATE_QUATERNION for k < 150 (stamped 99 ms, fresh to 149 ms) and k >= 400: 250 samples
    assert c.state_from_hil_state == 250 and c.state_from_attitude == 250
    assert c.state_source_switches == 2 and c.core_updates == 500


def test_only_an_ack_for_our_own_outstanding_request_stops_its_retries():
    h = ControllerHarness(scenario="realistic", request_hil_state_us=0)
    d = common

    def ack(command=d.MAV_CMD_SET_MESSAGE_INTERVAL, target=(1, 1)):
        h.send(pack(h.tx, d.MAVLink_command_ack_message(command, d.MAV_RESULT_ACCEPTED, 0, 0, *target)))

    req = h.node.request
    try:
        ack()  # before we asked for anything: unsolicited
        wait_until(lambda: h.node.counters.unsolicited_acks == 1, what="the unsolicited ACK")
        assert req.sent == 0 and not req.acked
        h.step(0)  # the request goes out with the first answer
        assert req.sent == 1
        ack(command=d.MAV_CMD_REQUEST_MESSAGE)  # another command
        ack(target=(42, 1))  # our command, but for another system
        wait_until(lambda: h.node.counters.unsolicited_acks == 3, what="two foreign ACKs")
        assert req.outstanding
        wait_until(lambda: req.sent >= 2, timeout_s=60, what="a retry (1 s of wall time after the first)")
        ack()  # the answer
        wait_until(lambda: req.acked, what="the right ACK")
        ack()  # once answered, a second one answers nothing
        wait_until(lambda: h.node.counters.unsolicited_acks == 4, what="the second ACK")
    finally:
        h.close()
    s = h.node.summary()
    assert s["hil_state_request_acked"] and s["counters"]["command_acks"] == {
        str(d.MAV_CMD_SET_MESSAGE_INTERVAL): d.MAV_RESULT_ACCEPTED, str(d.MAV_CMD_REQUEST_MESSAGE): d.MAV_RESULT_ACCEPTED}


# --------------------------------------------------------------------------------------------
# Readiness: every kernel a process calls is loaded before it says it is ready


_KERNELS_USED = r'''
import json, sys
import numpy as np
from numba.core.registry import CPUDispatcher

def loaded():
    return {f"{v.py_func.__module__}.{v.py_func.__name__}" for name, mod in list(sys.modules.items())
            if name.startswith(("mavdob", "sim_bridge")) for v in vars(mod).values()
            if isinstance(v, CPUDispatcher) and v.signatures}

from mavdob.config import load_scenario
scen = load_scenario("realistic")
if sys.argv[1] == "controller":
    from mavdob.control.kernels import load_controller_kernels
    load_controller_kernels(scen, "proposed")
else:
    from sim_bridge.cli import load_simulator_kernels
    load_simulator_kernels(scen)
before = loaded()
from mavdob.captures.replay import CapturedLink
from mavdob.link.node import ControllerNode
from sim_bridge.bridge import SimBridge
sim = SimBridge(CapturedLink(1, 200), scen, seed=1)
node = ControllerNode(CapturedLink(), scen, "proposed", rate_hz=None, log=lambda text: None)
for k in range(700):  # normal, then a state one sample old (brought forward), then hold and failsafe
    for m in sim.sample_messages(k, sim.sim.measure()):
        if not (k > 100 and m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED")):
            node.handle(m)
    sim.sim.step(node.last_omega)
print(json.dumps({"before": sorted(before), "new": sorted(loaded() - before),
                  "failsafe_samples": node.counters.failsafe_samples, "propagated": node.counters.propagated_state}))
'''


def test_each_process_loads_every_kernel_it_calls_before_it_is_ready():
    """In a fresh interpreter: after the process's own loader (what `mavdob controller` and
    `mavdob-sim` run before 'ready'), a flight through normal, propagated state, hold and failsafe
    loads no further kernel of that process.  (Without the loader the first failsafe sample took
    9-19 ms and the first propagated state 3.5 ms in process; with it 0.1 ms.)"""
    import subprocess
    import sys

    from link_harness import REPO

    got = {}
    for which in ("controller", "simulator"):
        out = subprocess.run([sys.executable, "-c", _KERNELS_USED, which], cwd=REPO, capture_output=True, text=True,
                             check=True)
        got[which] = json.loads(out.stdout)
    ctl, sim = got["controller"], got["simulator"]
    assert ctl["failsafe_samples"] > 0 and ctl["propagated"] > 0  # the flight went through both
    assert {"mavdob.control.core.core_step", "mavdob.control.mixer.mix", "mavdob.control.laws.euler_rates"} <= set(ctl["before"])
    # the simulator's (those its loader loads) are not the controller's own
    assert not [k for k in ctl["new"] if not k.startswith("sim_bridge.") and k not in sim["before"]], ctl["new"]
    assert {"sim_bridge.simulator.sample", "sim_bridge.simulator.advance"} <= set(sim["before"])
    assert not [k for k in sim["new"] if k.startswith(("sim_bridge.", "mavdob.frames"))], sim["new"]
