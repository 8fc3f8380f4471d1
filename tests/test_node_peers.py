"""The controller node wired to a peer's conventions (issue 7): who may speak, which state, whose
altitude, arming.  Our own simulator, set to each convention, is the peer: real UDP sockets, real
MAVLink bytes, and for the command-line paths real processes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from link_harness import REPO, ControllerHarness, free_udp_port, pack, packer, spawn, spawn_ready, stop, wait_until

from mavdob.link.identity import AllowList, FirstSender, parse_allow, peer_allow
from mavdob.config import load_scenario

SCENARIOS = REPO / "mavdob" / "scenarios"


def scenario_file(tmp_path: Path, base: str, extra: str, name: str = "variant") -> Path:
    """A built-in scenario's TOML with tables appended (a file holds only what differs from the
    defaults, so a copy plus a table is that scenario with the table changed)."""
    text = (SCENARIOS / f"{base}.toml").read_text()
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "\n" + extra)
    return path


# --------------------------------------------------------------------------------------------
# Identity


def test_allow_list_text_and_the_profiles_peer():
    assert isinstance(parse_allow("1:200"), AllowList)
    first = parse_allow("first:51")
    assert isinstance(first, FirstSender) and first.component == 51 and str(first) == "first:51"
    with pytest.raises(ValueError, match="first:COMP"):
        parse_allow("first:x")
    assert str(peer_allow(load_scenario("jmavsim").peer)) == "first:51"
    assert str(peer_allow(load_scenario("gazebo-iris").peer)) == "1:200"
    assert str(peer_allow(load_scenario("realistic").peer)) == "1:200"  # no [peer]: our simulator


def test_first_sensor_sender_is_pinned_and_nobody_else_is_heard():
    """Unpinned, a stranger's HEARTBEAT is not used; the first HIL_SENSOR (from 7:51, component 51
    as the profile asks) pins its sender, which is said on the log; afterwards samples from our
    usual 1:200 get no answer and are counted as wrong_sender."""
    h = ControllerHarness(allow="first:51", scenario="realistic")
    try:
        stranger = packer(9, 51)
        from mavdob.link import codec

        hb = codec.DIALECT.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)
        h.send(pack(stranger, hb))
        wrong_comp = packer(7, 50)
        h.send(*h.bundle(0, wrong_comp))  # component 50: not the profile's peer
        wait_until(lambda: h.dropped("wrong_sender") >= 2, what="the unpinned drops")
        assert h.node.counters.sim_heartbeats == 0 and h.node.counters.samples == 0
        peer = packer(7, 51)
        h.send(*h.bundle(0, peer))
        assert h.answer_to(h.t(0)) is not None
        assert h.node.peer_ids == (7, 51)
        assert any("peer 7:51 pinned" in line for line in h.logs), h.logs
        # the peer's own HEARTBEAT of sample 0, held until the pin, is used; the stranger's is not
        assert h.node.counters.sim_heartbeats == 1 and h.node.sim_address == (7, 51)
        before = h.dropped("wrong_sender")
        h.send(*h.bundle(1, packer(1, 200)))
        wait_until(lambda: h.dropped("wrong_sender") > before, what="the stranger's drop")
        assert h.collect(0.2) == [] and h.node.counters.samples == 1
        h.send(*h.bundle(1, peer))
        assert h.answer_to(h.t(1)) is not None
        assert h.node.summary()["peer"] == {"allow": "first:51=7:51", "pinned": [7, 51]}
    finally:
        h.close()


def test_a_profile_with_system_id_0_flies_a_simulator_speaking_as_another_id(tmp_path):
    """Two processes: the scenario's [peer] says system_id = 0, component 51 (jMAVSim's way); our
    simulator speaks as 7:51.  With no --allow-peer the controller pins 7:51 and says so on stderr
    and in its JSON; the flight completes with every sample answered."""
    scenario = scenario_file(tmp_path, "px4x", "[peer]\nsystem_id = 0\ncomponent_id = 51\n")
    port = free_udp_port()
    ctl_json, sim_json = tmp_path / "ctl.json", tmp_path / "sim.json"
    ctl = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", str(scenario),
                       "--observer", "conventional", "--json", str(ctl_json), "--status-every", "0"], tmp_path / "ctl.log")
    try:
        sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", str(scenario),
                     "--duration", "1", "--source-id", "7:51", "--json", str(sim_json), "--status-every", "0"],
                    tmp_path / "sim.log")
        assert sim.wait(timeout=120) == 0, (tmp_path / "sim.log").read_text()
    finally:
        assert stop(ctl) == 0
    log = (tmp_path / "ctl.log").read_text()
    assert "peer 7:51 pinned" in log, log
    c, s = json.loads(ctl_json.read_text()), json.loads(sim_json.read_text())
    assert c["peer"]["pinned"] == [7, 51]
    assert s["status"] == "completed" and c["counters"]["replies"] == c["counters"]["samples"] >= s["steps"]
    assert c["link"]["dropped"]["wrong_sender"] == 0


# --------------------------------------------------------------------------------------------
# State sources


def test_auto_asks_for_hil_state_when_the_peer_sends_no_attitude(tmp_path):
    """--state-source auto (the default) against a PX4-protocol simulator (no ATTITUDE, no
    LOCAL_POSITION_NED): the controller asks for HIL_STATE_QUATERNION at the first sample and flies
    on it; against our default simulator it asks for nothing."""
    from test_processes import DURATION_S, run_pair

    r = run_pair(tmp_path / "px4", "px4x", ["--profile", "px4"], ["--observer", "conventional"])
    c, j = r["ctl_json"], r["sim_json"]
    n = int(round(DURATION_S * 250))
    assert c["hil_state_requested"] and c["hil_state_request_acked"]
    assert j["counters"]["sent"]["HIL_STATE_QUATERNION"] == n - 1
    k = c["counters"]
    assert k["state_from_hil_state"] == k["core_updates"] == n - 1 and k["state_from_attitude"] == 0
    err = np.abs(r["sim"]["pos_nwu"] - r["sim"]["setpoint_nwu"]).max()
    assert err < 0.1, err
    r = run_pair(tmp_path / "default", "px4x", [], ["--observer", "conventional"])
    assert not r["ctl_json"]["hil_state_requested"]
    assert "HIL_STATE_QUATERNION" not in r["sim_json"]["counters"]["sent"]


def test_fly_px4_profile_from_raw_sensors_alone(tmp_path):
    """Issue 7's done-when: ``mavdob fly --scenario realistic --profile px4 --state-source estimate
    --observers conventional,proposed``: the simulator sends only HEARTBEAT, HIL_SENSOR and HIL_GPS,
    the controller estimates its state from them, and both observers hold the set point within
    5 cm RMS per axis and 2 deg RMS of attitude error (whole run, as Table II counts it)."""
    import subprocess

    out, table = tmp_path / "fly", tmp_path / "fly.json"
    subprocess.run([sys.executable, "-m", "mavdob", "fly", "--scenario", "realistic", "--profile", "px4",
                    "--state-source", "estimate", "--observers", "conventional,proposed", "--out", str(out),
                    "--no-plots", "--json", str(table)], cwd=REPO, check=True, timeout=600, capture_output=True)
    rows = json.loads(table.read_text())["observers"]
    for observer in ("conventional", "proposed"):
        r = rows[observer]
        assert r["status"] == "ok"
        assert max(r["rms_x_m"], r["rms_y_m"], r["rms_z_m"]) <= 0.05, (observer, r)
        assert max(r["rms_phi_deg"], r["rms_theta_deg"], r["rms_psi_deg"]) <= 2.0, (observer, r)
        sim, ctl = (json.loads((out / f"{observer}-{k}.json").read_text()) for k in ("sim", "ctl"))
        assert set(sim["counters"]["sent"]) == {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS"}
        k = ctl["counters"]
        assert k["state_from_estimate"] == k["core_updates"] > 0.99 * k["samples"]


# --------------------------------------------------------------------------------------------
# Arming


def test_our_simulator_as_jmavsim_obeys_only_an_armed_heartbeat():
    """[peer] needs_armed_heartbeat on the simulator side (jMAVSim's MAVLinkHILSystem): no
    HEARTBEAT yet, or one without MAV_MODE_FLAG_SAFETY_ARMED, and an armed command stops the rotors."""
    import dataclasses

    from mavdob.link import codec
    from sim_bridge.bridge import SimBridge

    sc = load_scenario("jmavsim")
    bridge = SimBridge(None, dataclasses.replace(sc, duration_s=1.0), seed=1)
    d = codec.DIALECT
    assert not bridge._heartbeat_arms()
    bridge.handle(d.MAVLink_heartbeat_message(2, 0, d.MAV_MODE_FLAG_HIL_ENABLED, 0, 4, 3))
    assert not bridge._heartbeat_arms()
    bridge.handle(d.MAVLink_heartbeat_message(2, 0, d.MAV_MODE_FLAG_HIL_ENABLED | d.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4, 3))
    assert bridge._heartbeat_arms()
    cmd = codec.ActuatorCommand(0, np.full(4, 900.0), armed=True, lockstep=True)
    bridge._apply(cmd)
    assert bridge.counters.disarmed_steps == 0
    bridge.handle(d.MAVLink_heartbeat_message(2, 0, d.MAV_MODE_FLAG_HIL_ENABLED, 0, 3, 3))
    bridge._apply(cmd)
    assert bridge.counters.disarmed_steps == 1


def test_a_peer_that_needs_an_armed_heartbeat_gets_one_every_wall_second_while_samples_come_slowly(tmp_path):
    """jMAVSim resets after 3 s of wall time without an armed HEARTBEAT.  The node's HEARTBEATs
    follow the samples' clock (1 Hz of sim time), so a lockstep flight slower than real time would
    starve it: with [peer] needs_armed_heartbeat one also goes out once a wall second has passed
    since the last, while samples still come (the last 0.25 s ago).  The node's wall-clock duty
    (``_housekeeping``) is driven with chosen times; the HEARTBEAT goes out on a real socket."""
    import socket

    from mavdob.link.connection import open_link
    from mavdob.link.node import ControllerNode

    needy = load_scenario(scenario_file(tmp_path, "realistic", "[peer]\nneeds_armed_heartbeat = true\n"))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    sent = {}
    try:
        for name, scenario in (("needs", needy), ("plain", load_scenario("realistic"))):
            conn = open_link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 1, 1)
            try:
                node = ControllerNode(conn, scenario, "conventional", rate_hz=1000.0, log=lambda text: None)
                now = 1000.0
                node.last_sample_wall, node.last_heartbeat_wall = now - 0.25, now - 1.1
                node._housekeeping(now)
                sent[name] = node.counters.heartbeats_sent
            finally:
                conn.close()
        data = rx.recv(300)  # the one HEARTBEAT, as pymavlink framed it
        assert data[7] == 0 and data[0] == 0xFD  # msgid 0 (HEARTBEAT), MAVLink 2
    finally:
        rx.close()
    assert sent == {"needs": 1, "plain": 0}


def test_take_off_land_after_and_disarm_against_a_peer_that_needs_an_armed_heartbeat(tmp_path):
    """From the ground: the takeoff scenario, our simulator needing an armed HEARTBEAT (as
    jMAVSim).  The controller arms it, climbs to 1 m, lands after --land-after 5 s, touches down
    slowly, and disarms: the simulator hears a disarmed HEARTBEAT, its rotors stop, the vehicle rests
    on the ground, level."""
    scenario = scenario_file(tmp_path, "takeoff", "[peer]\nneeds_armed_heartbeat = true\nheartbeat_timeout_s = 3.0\n")
    port = free_udp_port()
    ctl_json, sim_json, sim_npz = tmp_path / "ctl.json", tmp_path / "sim.json", tmp_path / "sim.npz"
    ctl = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", str(scenario),
                       "--observer", "conventional", "--rate", "1000", "--land-after", "5", "--json", str(ctl_json),
                       "--status-every", "0"], tmp_path / "ctl.log")
    try:
        sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", str(scenario),
                     "--duration", "11", "--json", str(sim_json), "--record", str(sim_npz), "--status-every", "0"],
                    tmp_path / "sim.log")
        assert sim.wait(timeout=300) == 0, (tmp_path / "sim.log").read_text()
    finally:
        assert stop(ctl) == 0
    c, r = json.loads(ctl_json.read_text()), np.load(sim_npz)
    t = (r["t_usec"] - 1) * 1e-6
    z = r["pos_nwu"][:, 2]
    assert z.max() > 0.9 and z[t < 4.0].max() < 1.2  # it took off to its set point
    assert c["landing_usec"] == 5_000_001 and c["disarmed_usec"] > c["landing_usec"] and not c["armed"]
    assert "controller HEARTBEAT: disarmed" in (tmp_path / "sim.log").read_text()
    end = t >= c["disarmed_usec"] * 1e-6 + 0.5
    assert end.sum() > 100
    assert np.all(z[end] == 0.0)  # resting on the ground
    assert not r["armed"][end].any() and np.all(r["omega_applied"][end] == 0.0)
    touchdown = np.argmax(z[t > 5.0] <= 1e-9)
    assert abs(r["vel_nwu"][t > 5.0][max(touchdown - 1, 0), 2]) < 1.0  # below 1 m/s
    assert np.degrees(np.abs(r["euler_nwu"][end, :2])).max() < 10.0


# --------------------------------------------------------------------------------------------
# Altitude conventions and the cross-check


def test_cross_check_sides_with_the_agreeing_heights():
    from mavdob.link.altitude_check import AGREEMENT_M, cross_check

    v = cross_check({"HIL_STATE_QUATERNION": -488.0, "HIL_GPS": 0.02, "barometer": -0.4})
    assert v.consistent == ["HIL_GPS", "barometer"] and v.outliers == ["HIL_STATE_QUATERNION"]
    assert v.reference_m == pytest.approx(-0.19)
    assert "-488.00 m" in v.text() and f"{AGREEMENT_M:g} m" in v.text()
    ok = cross_check({"HIL_GPS": 1.0, "barometer": 1.0 + 0.9 * AGREEMENT_M})
    assert ok.outliers == [] and len(ok.consistent) == 2
    split = cross_check({"HIL_GPS": 0.0, "barometer": 2 * AGREEMENT_M})  # two that disagree: no side to take
    assert split.consistent == [] and split.outliers == [] and "left as it is" in split.text()


NED_DOWN = '[peer]\nhil_state_alt = "ned-down"\n'


@pytest.mark.parametrize("told", ["ned-down", "msl"])
def test_hil_state_alt_in_jmavsims_convention(tmp_path, told):
    """Our simulator fills HIL_STATE_QUATERNION.alt as jMAVSim does (1000 x NED down).  Told so by
    its profile, the controller reads it so; told nothing (the spec's mm MSL), its cross-check at
    start finds the HIL_STATE_QUATERNION 488 m off the GPS and barometer, which agree, reads it in
    the other convention and says so.  Either way the vehicle holds its set point (read as MSL, a
    climb would read as a descent: the issue's climb-away)."""
    from test_processes import run_pair

    sim_scenario = scenario_file(tmp_path, "px4x", NED_DOWN, "sim")
    ctl_scenario = sim_scenario if told == "ned-down" else SCENARIOS / "px4x.toml"
    r = run_pair(tmp_path / "run", str(sim_scenario), ["--profile", "px4"],
                 ["--observer", "conventional", "--state-source", "hil-state", "--scenario", str(ctl_scenario)])
    c = r["ctl_json"]
    check = c["altitude_check"]
    assert c["hil_state_alt"] == "ned-down"
    assert set(check["heights_m"]) == {"HIL_STATE_QUATERNION", "HIL_GPS", "barometer"}
    if told == "ned-down":
        assert check["outliers"] == [] and check["resolution"] == []
    else:
        assert check["outliers"] == ["HIL_STATE_QUATERNION"] and check["consistent"] == ["HIL_GPS", "barometer"]
        assert check["heights_m"]["HIL_STATE_QUATERNION"] == pytest.approx(-489.0, abs=0.1)  # 1 m up: alt -1000, read as -1 m MSL
        (said,) = check["resolution"]
        assert said.startswith("HIL_STATE_QUATERNION.alt read as 'ned-down' (then 1.0")
        assert "disagree(s) by more than 5 m" in r["files"]["ctl.log"].read_text()
    err = np.abs(r["sim"]["pos_nwu"] - r["sim"]["setpoint_nwu"]).max()
    assert err < 0.1, err


# --------------------------------------------------------------------------------------------
# Everything at once: our simulator as jMAVSim, the controller told only the profile


def test_the_jmavsim_profile_with_no_other_flag_flies_our_simulator_set_to_jmavsim(tmp_path):
    """``mavdob controller --connect udpout:... --scenario jmavsim`` and nothing else, against our
    simulator with jMAVSim's conventions (listening, speaking as 1:51, only HIL_SENSOR, HIL_GPS and
    requested HIL_STATE_QUATERNION, alt as 1000 x NED down, controls only under an armed
    HEARTBEAT, thrust linear in c): it pins 1:51, asks for HIL_STATE_QUATERNION, finds the heights
    agree, and takes the vehicle from the ground to 1 m: within 0.5 m (3-D) from 10 s on, tilt under
    30 deg (issue 7's done-when for jMAVSim, here against our own simulator)."""
    port = free_udp_port()
    sim_json, sim_npz, ctl_json = tmp_path / "sim.json", tmp_path / "sim.npz", tmp_path / "ctl.json"
    sim = spawn_ready(["-m", "sim_bridge", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "jmavsim",
                       "--profile", "px4", "--duration", "12", "--json", str(sim_json), "--record", str(sim_npz),
                       "--status-every", "0", "--start-timeout", "60"], tmp_path / "sim.log")
    try:
        ctl = spawn(["-m", "mavdob", "controller", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "jmavsim",
                     "--json", str(ctl_json)], tmp_path / "ctl.log")
        try:
            assert sim.wait(timeout=300) == 0, (tmp_path / "sim.log").read_text()
        finally:
            assert stop(ctl) == 0
    finally:
        stop(sim)
    c, s, r = json.loads(ctl_json.read_text()), json.loads(sim_json.read_text()), np.load(sim_npz)
    assert c["peer"]["pinned"] == [1, 51] and c["hil_state_requested"] and c["hil_state_alt"] == "ned-down"
    assert c["altitude_check"]["outliers"] == [] and c["link"]["dropped"]["wrong_sender"] == 0
    assert s["source_id"] == [1, 51] and s["hil_state_alt"] == "ned-down" and s["needs_armed_heartbeat"]
    assert s["disarmed_steps"] == 0 and "controller HEARTBEAT: armed" in (tmp_path / "sim.log").read_text()
    t = (r["t_usec"] - 1) * 1e-6
    err = np.linalg.norm(r["pos_nwu"] - r["setpoint_nwu"], axis=1)
    assert r["pos_nwu"][0, 2] == 0.0  # from the ground
    assert err[t >= 10.0].max() < 0.5, err[t >= 10.0].max()
    assert np.degrees(np.abs(r["euler_nwu"][:, :2])).max() < 30.0


def test_bad_ids_on_the_command_line_are_refused_with_the_reason(tmp_path):
    import subprocess

    sim = subprocess.run([sys.executable, "-m", "sim_bridge", "--source-id", "0:51", "--scenario", "jmavsim"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert sim.returncode == 2 and "--source-id: expected SYS:COMP with SYS 1-255" in sim.stderr
    ctl = subprocess.run([sys.executable, "-m", "mavdob", "controller", "--allow-peer", "first:x"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert ctl.returncode == 2 and "first:COMP" in ctl.stderr


def test_the_estimate_starts_at_the_attitude_the_accelerometer_and_magnetometer_give():
    """estimate_source.initial_attitude: at rest the specific force is gravity's reaction (+g on
    the world's up axis) and the field is the Earth's, both seen in the body; from them alone the
    roll, pitch and heading of any attitude come back."""
    from mavdob.frames import flip_yz, rotation_zyx
    from mavdob.link.estimate_source import initial_attitude
    from mavdob.params import EARTH_FIELD_NED_GAUSS

    field_nwu = flip_yz(EARTH_FIELD_NED_GAUSS)
    for euler in [(0.0, 0.0, 0.0), (0.2, -0.1, 1.0), (-0.3, 0.25, -2.5), (0.05, 0.4, 3.0)]:
        R = rotation_zyx(*euler)  # body -> world
        f_body = R.T @ np.array([0.0, 0.0, 9.81])
        mag_body = R.T @ field_nwu
        got = np.array(initial_attitude(f_body, mag_body))
        np.testing.assert_allclose(got, euler, atol=1e-9)
