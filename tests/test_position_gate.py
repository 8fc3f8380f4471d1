"""The position-innovation gate (mavdob/control/position_gate.py): a jump of the position source
that its own velocity does not explain is absorbed, the source's return is followed, the rest
bleeds out; and over real UDP, our simulator with jMAVSim's conventions and a jump injected into
HIL_STATE_QUATERNION: chased without the gate, held with it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from link_harness import REPO, Relay, free_udp_port, pack, packer, parse_all, parser, spawn, spawn_ready, stop

from mavdob.config import ConfigError, load_scenario
from mavdob.control.position_gate import PositionGate
from mavdob.link.codec import EARTH_RADIUS_M

STEP_US = 4000  # jMAVSim's 250 Hz


def _walk(rng, n, stall_at, stall_s, gate):
    """jMAVSim's GPS random walk (SimpleSensors.java:175-184) on a vehicle at rest, one stalled
    step; the gate's output (the position the controller flies on) per step."""
    w, t, out = np.zeros(3), 0, []
    for k in range(n):
        dt = stall_s if k == stall_at else STEP_US * 1e-6
        t += int(round(dt * 1e6))
        w[:2] += 10.0 * math.sqrt(dt) * rng.standard_normal(2) * dt - w[:2] / 30.0
        out.append(gate.apply(t, w.copy(), np.zeros(3)) if gate is not None else w.copy())
    return np.array(out)


def test_a_stalled_step_of_jmavsims_walk_is_absorbed_and_its_return_followed():
    """A 243 ms stall moves the walk by about 1.2 m (1 sigma), which then decays with 30 steps: raw,
    the controller would see the jump; through the gate a tenth of it at most (what passes: the bleed
    while the walk returns, 0.12 s / 2 s, and the walk's own noise while it does), one reset."""
    raw = _walk(np.random.default_rng(3), 1500, 1000, 0.243, None)
    logs = []
    gate = PositionGate(0.1, 2.0, logs.append)
    held = _walk(np.random.default_rng(3), 1500, 1000, 0.243, gate)
    jump = np.linalg.norm(raw[1000] - raw[999])
    assert jump > 0.5, jump  # the draw is a large one: the test means something
    assert np.linalg.norm(held[1000:], axis=1).max() < 0.1 * jump
    assert np.linalg.norm(held[:1000], axis=1).max() < 0.05  # untouched before: only a 1 cm walk
    s = gate.summary()
    assert s["resets"] == 1 and s["largest_jump_m"] == pytest.approx(jump, rel=0.05)
    assert s["first_resets"][0]["step_s"] == pytest.approx(0.243)
    assert "position jump of" in logs[0] and len(logs) == 1
    assert np.linalg.norm(gate.offset_m) < 0.02  # the return was followed: no offset left over


def test_motion_the_velocity_explains_passes_and_a_lasting_jump_bleeds_out():
    """A vehicle moving at 1 m/s accelerating at 2 m/s^2 with 250 ms gaps: no reset, position as
    reported.  A lasting 1 m re-reference: the flown position is continuous, then follows the new
    reference with the bleed's time constant (1 - e^-1 of it after tau)."""
    gate = PositionGate(0.1, 2.0)
    for k in range(40):
        t = k * 250_000
        ts = t * 1e-6
        p = np.array([ts + ts**2, 0.0, 0.0])
        v = np.array([1.0 + 2.0 * ts, 0.0, 0.0])
        np.testing.assert_allclose(gate.apply(t, p, v), p, atol=1e-12)
    assert gate.summary()["resets"] == 0
    gate = PositionGate(0.1, 2.0)
    zero = np.zeros(3)
    gate.apply(0, zero, zero)
    flown = [gate.apply(k * STEP_US, np.array([0.0, 1.0, 0.0]), zero) for k in range(1, 2 + 500)]
    assert abs(flown[0][1]) < 1e-12  # the jump is absorbed at once
    after_tau = flown[500]  # 2.0 s after the jump
    assert after_tau[1] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-6)
    assert gate.summary()["resets"] == 1
    # the same message twice changes nothing; a new session starts from no offset
    np.testing.assert_array_equal(gate.apply(501 * STEP_US, np.array([0.0, 1.0, 0.0]), zero), after_tau)
    gate.reset()
    np.testing.assert_array_equal(gate.apply(10**7, np.array([0.0, 1.0, 0.0]), zero), [0.0, 1.0, 0.0])


def test_bad_gate_parameters_are_refused(tmp_path):
    with pytest.raises(ValueError, match="position gate must be"):
        PositionGate(0.0, 2.0)
    with pytest.raises(ValueError, match="bleed time constant"):
        PositionGate(0.1, 0.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("[peer]\nposition_gate_tau_s = 0.0\n")
    with pytest.raises(ConfigError, match="peer.position_gate_tau_s"):
        load_scenario(bad)
    assert load_scenario("jmavsim").peer.position_gate_m == 0.1
    assert load_scenario("realistic").peer.position_gate_m == 0.0  # off elsewhere: `mavdob fly` unchanged


# --------------------------------------------------------------------------------------------
# Over real UDP: our simulator as jMAVSim, a jMAVSim-like jump injected into HIL_STATE_QUATERNION

# 1.5 m north, decaying as jMAVSim's walk does (1/30 per step): its largest jump measured was 1.8 m
JUMP_AT_S, JUMP_M, DECAY_STEPS = 7.0, 1.5, 30.0
DURATION_S = 11.0
BOUND_M = 0.1


def _jump_hook():
    """Back (simulator -> controller): HIL_STATE_QUATERNION from JUMP_AT_S on gets JUMP_M north,
    decaying by 1/30 per 4 ms step; every other frame passes byte for byte."""
    rx = parser()
    tx = {}
    deg_e7_per_m = math.degrees(1.0 / EARTH_RADIUS_M) * 1e7

    def hook(direction, data, relay):
        if direction != "back":
            return [data]
        msgs = parse_all(rx, data)
        if not any(m.get_type() == "HIL_STATE_QUATERNION" and m.time_usec * 1e-6 >= JUMP_AT_S for m in msgs):
            return [data]
        out = b""
        for m in msgs:
            if m.get_type() == "HIL_STATE_QUATERNION" and m.time_usec * 1e-6 >= JUMP_AT_S:
                steps = (m.time_usec * 1e-6 - JUMP_AT_S) / (STEP_US * 1e-6)
                m.lat += int(round(JUMP_M * (1.0 - 1.0 / DECAY_STEPS) ** steps * deg_e7_per_m))
                mav = tx.setdefault((m.get_srcSystem(), m.get_srcComponent()), packer(m.get_srcSystem(), m.get_srcComponent()))
                mav.seq = m.get_seq()
                out += pack(mav, m)
            else:
                out += bytes(m.get_msgbuf())
        return [out]

    return hook


def _fly_with_jump(tmp_path, gate_m: float):
    scenario = tmp_path / "jmavsim-gate.toml"
    text = (REPO / "mavdob" / "scenarios" / "jmavsim.toml").read_text()
    assert "position_gate_m = 0.1\n" in text
    scenario.write_text(text.replace("position_gate_m = 0.1\n", f"position_gate_m = {gate_m}\n"))
    port = free_udp_port()
    sim_json, sim_npz, ctl_json = tmp_path / "sim.json", tmp_path / "sim.npz", tmp_path / "ctl.json"
    sim = spawn_ready(["-m", "sim_bridge", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "jmavsim",
                       "--profile", "px4", "--duration", str(DURATION_S), "--json", str(sim_json), "--record",
                       str(sim_npz), "--status-every", "0", "--start-timeout", "60"], tmp_path / "sim.log")
    relay, ctl, sim_rc = Relay(port, _jump_hook()), None, None
    try:
        ctl = spawn(["-m", "mavdob", "controller", "--connect", f"udpout:127.0.0.1:{relay.port}", "--scenario",
                     str(scenario), "--json", str(ctl_json)], tmp_path / "ctl.log")
        sim_rc = sim.wait(timeout=300)
    finally:
        ctl_rc = None if ctl is None else stop(ctl)
        stop(sim)
        relay.close()
    assert sim_rc == 0 and ctl_rc == 0, (tmp_path / "sim.log").read_text() + (tmp_path / "ctl.log").read_text()
    r = np.load(sim_npz)
    t = (r["t_usec"] - 1) * 1e-6
    err = np.linalg.norm(r["pos_nwu"] - r["setpoint_nwu"], axis=1)  # the simulator's truth
    return json.loads(ctl_json.read_text()), t, err, np.degrees(np.abs(r["euler_nwu"][:, :2])).max(axis=1)


def test_over_udp_a_jump_in_hil_state_is_chased_without_the_gate_and_held_with_it(tmp_path):
    """Lockstep, our simulator with jMAVSim's conventions through a relay that adds 0.8 m north to
    HIL_STATE_QUATERNION's lat from 7 s on, decaying as jMAVSim's walk does after a stall.  The
    vehicle does not move; the message says it did.  Without the gate the controller flies it
    after the jump (more than BOUND_M off, truth); with the gate it stays within a few cm, and the
    node's JSON counts the one reset."""
    (tmp_path / "off").mkdir()
    (tmp_path / "on").mkdir()
    c_off, t_off, err_off, _ = _fly_with_jump(tmp_path / "off", 0.0)
    c_on, t_on, err_on, tilt_on = _fly_with_jump(tmp_path / "on", 0.1)
    print('chase without, with the gate:', err_off[t_off >= JUMP_AT_S].max(), err_on[t_on >= JUMP_AT_S].max())
    assert c_off["position_gate"] is None
    before_off = err_off[(t_off >= 5.0) & (t_off < JUMP_AT_S)].max()
    assert before_off < 0.1, before_off  # hovering at the set point before the jump
    assert err_off[t_off >= JUMP_AT_S].max() > BOUND_M, err_off[t_off >= JUMP_AT_S].max()
    g = c_on["position_gate"]
    assert g["resets"] == 1 and g["largest_jump_m"] == pytest.approx(JUMP_M, rel=0.1), g
    assert g["first_resets"][0]["time_usec"] * 1e-6 == pytest.approx(JUMP_AT_S, abs=0.005)
    assert err_on[t_on >= JUMP_AT_S].max() < BOUND_M / 2, err_on[t_on >= JUMP_AT_S].max()
    assert err_on[t_on >= 10.0].max() < 0.5 and tilt_on.max() < 30.0
