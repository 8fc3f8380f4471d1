"""The controller node answers first and does the rest after (``node.py``, ``on_hil_sensor``).

Its --tlog records (of what came in, and of what it sent), its record rows, its HEARTBEATs and
its counters come after the answer's sendto, so that they run while the simulator steps.  Here a
real node on a real udpin socket, signed, with a real tlog recorder, is driven sample by sample
through ``serve_once`` (the read of its ``run`` loop) by a test playing the simulator: every one of
those things must still happen, and the tlog must hold the frames in the order they crossed the
link, byte for byte.
"""

from __future__ import annotations

import select
import socket

import numpy as np

from mavdob.captures.reader import read_tlog
from mavdob.captures.tlog import TlogWriter, record_connection
from mavdob.config import load_scenario
from mavdob.link import codec
from mavdob.link.connection import link_setup, open_link
from mavdob.link.guard import CONTROLLER, AllowList
from mavdob.link.node import ControllerNode
from mavdob.link.signing import CONTROLLER_LINK_ID, SIMULATOR_LINK_ID
from sim_bridge.simulator import Simulator
from link_harness import free_udp_port, pack, packer, parse_all, parser

KEY = bytes(range(1, 33))
SAMPLES = 40
WAIT_S = 30.0  # only for a hang: every wait below ends as soon as its datagram is there


def _sample_frames(tx, sim: Simulator, k: int) -> list[bytes]:
    """Sample k as the simulator sends it (HEARTBEAT and HIL_GPS on their streams, HIL_SENSOR last)."""
    t, m = 1 + k * 1000, sim.measure()
    msgs = [codec.DIALECT.MAVLink_heartbeat_message(2, 8, 32, 0, 4, 3)] if k == 0 else []
    if k % 10 == 0:
        msgs.append(codec.encode_hil_gps(t, m.pos_world_m, m.vel_world_m_s))
    msgs += [codec.encode_attitude(t, m), codec.encode_local_position_ned(t, m),
             codec.encode_hil_sensor(t, m, codec.SensorExtras())]
    return [pack(tx, msg) for msg in msgs]


def test_after_the_answer_tlog_record_heartbeat_and_counters_all_happen_in_link_order(tmp_path):
    scenario = load_scenario("paper")
    port = free_udp_port()
    logs: list[str] = []
    conn = open_link(f"udpin:127.0.0.1:{port}", 1, 1)
    guard = link_setup(KEY, conn, AllowList.parse("1:200"), CONTROLLER, CONTROLLER_LINK_ID, logs.append)
    node = ControllerNode(conn, scenario, "proposed", rate_hz=1000.0, log=logs.append, guard=guard)
    writer = TlogWriter(tmp_path / "ctl.tlog")
    record_connection(conn, writer)
    node.open_receiver()
    sim = Simulator(scenario, np.random.default_rng(5))
    tx, rx = packer(1, 200, KEY, link_id=SIMULATOR_LINK_ID), parser(KEY)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    expected: list[tuple[str, bytes]] = []  # (direction, frame) in the order they crossed the link
    answers = []
    try:
        for k in range(SAMPLES):
            frames = _sample_frames(tx, sim, k)
            sock.sendto(b"".join(frames), ("127.0.0.1", port))
            expected += [("in", f) for f in frames]
            node.serve_once(WAIT_S)
            assert select.select([sock], [], [], WAIT_S)[0], f"no answer to sample {k}"
            data, _ = sock.recvfrom(65535)
            got = parse_all(rx, data)
            assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"], got
            answers.append(got[0])
            expected.append(("out", bytes(got[0].get_msgbuf())))
            if k == 0:  # the first HEARTBEAT (1 Hz of the samples' clock) goes out right after the answer
                assert select.select([sock], [], [], WAIT_S)[0], "no HEARTBEAT after the first answer"
                data, _ = sock.recvfrom(65535)
                beat = parse_all(rx, data)
                assert [m.get_type() for m in beat] == ["HEARTBEAT"], beat
                expected.append(("out", bytes(beat[0].get_msgbuf())))
            if k == 7:  # a datagram no answer follows: its record is written when the read is over
                hb = pack(tx, codec.DIALECT.MAVLink_heartbeat_message(2, 8, 32, 0, 4, 3))
                sock.sendto(hb, ("127.0.0.1", port))
                expected.append(("in", hb))
                node.serve_once(WAIT_S)
            sim.step(codec.decode_actuator_controls(got[0], scenario.vehicle).omega_rad_s)
    finally:
        writer.close()
        conn.close()
        sock.close()

    # every frame in the tlog once, byte for byte, in the order it crossed the link
    cap = read_tlog(tmp_path / "ctl.tlog")
    logged = [("in" if m.get_srcComponent() == 200 else "out", bytes(m.get_msgbuf())) for _, m in cap.records]
    assert logged == expected
    assert sum(m.get_type() == "HIL_ACTUATOR_CONTROLS" for _, m in cap.records) == SAMPLES

    # one record row per sample, with the rotor speeds that were answered
    rec = node.record_arrays()
    assert rec["t_usec"].tolist() == [int(a.time_usec) for a in answers] == [1 + k * 1000 for k in range(SAMPLES)]
    assert rec["core_updated"].all() and (rec["mode"] == 0).all()
    sent_controls = np.array([a.controls[:4] for a in answers])
    np.testing.assert_allclose(codec.omega_to_control(rec["omega_cmd"], scenario.nominal_vehicle()), sent_controls,
                               atol=1e-6)
    assert np.abs(rec["f_hat"]).sum() > 0.0  # the core's telemetry, not the hover placeholder

    c = node.counters
    assert (c.samples, c.replies, c.core_updates, c.heartbeats_sent) == (SAMPLES, SAMPLES, SAMPLES, 1)
    assert c.received["HEARTBEAT"] == 2 and c.sim_heartbeats == 2
    assert node.answers[answers[-1].time_usec] is node.last_omega  # a re-sent sample gets this answer again
    assert guard.counters.accepted == len([d for d, _ in expected if d == "in"]) and not any(guard.counters.dropped.values())
