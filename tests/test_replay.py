"""``mavdob replay``: the shared autopilot captures, a synthetic own-link capture, damage, playback over UDP."""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from mavdob.captures import playback, spectra, summary
from mavdob.captures.analysis import analyse
from mavdob.captures.logs import tlog_flight_log
from mavdob.captures.thrust import thrust_torque_map
from mavdob.commands import cli
from mavdob.link import codec
from mavdob.captures.reader import Capture, read_tlog
from mavdob.config import load_scenario
from mavdob.control.core import ControllerCore
from mavdob.captures.tlog import TlogWriter

PUNIT = "Punit-154_BlackBox-Parser_mav.tlog"
AHMAD = "ahmadkhanfar_TLOG_test.tlog"
IAN = "Ian-McConachie-CU_drone_position_hold_ros2_ws_mav.tlog"
SHARED = [PUNIT, AHMAD, IAN]
SYNTH_SECONDS = 0.5


def _run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


# --------------------------------------------------------------------------------------------
# a synthetic capture of our own link: simulator -> link codec -> ControllerCore -> link codec


def build_own_link_capture(path: Path, scenario_name: str = "paper", observer: str = "proposed",
                           duration_s: float = SYNTH_SECONDS, rate_from_samples: bool = False) -> int:
    """Fly the in-process simulator for ``duration_s`` with a ControllerCore answering over the link codec.

    Per step, as the simulator process sends them: ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR; then the
    controller's HIL_ACTUATOR_CONTROLS for that time_usec.  Every message is packed by pymavlink and
    decoded back from its bytes before use, so the core sees exactly what a receiver would (float32).
    rate_from_samples: as a controller run without --rate: the first sample is answered with the
    hover command and the core first runs on the second one.
    Returns the number of HIL_SENSOR written.
    """
    from sim_bridge.simulator import Simulator

    sc = load_scenario(scenario_name)
    sim = Simulator(sc, np.random.default_rng(sc.seed))
    dt_us = int(round(1e6 / sc.control_rate_hz))
    core = ControllerCore.from_scenario(sc, observer, dt_us * 1e-6)
    sim_mav = codec.DIALECT.MAVLink(None, srcSystem=2, srcComponent=1)
    ctl_mav = codec.DIALECT.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = codec.DIALECT.MAVLink(None)

    def wire(msg, mav, writer, t_usec):
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        writer.write(buf, t_usec)
        return parser.decode(bytearray(buf))

    n = int(round(duration_s * sc.control_rate_hz))
    with TlogWriter(path) as w:
        for k in range(n):
            t_us = k * dt_us
            m = sim.measure()
            att = wire(codec.encode_attitude(t_us, m), sim_mav, w, t_us)
            pos = wire(codec.encode_local_position_ned(t_us, m), sim_mav, w, t_us)
            hs = wire(codec.encode_hil_sensor(t_us, m, codec.SensorExtras()), sim_mav, w, t_us)
            meas = codec.measurement_from(codec.decode_hil_sensor(hs), codec.state_from_attitude_position(att, pos))
            if rate_from_samples and k == 0:
                omega = np.full(4, core.nominal.hover_omega_rad_s())
            else:
                omega = core.update(meas).omega_rad_s
            reply = wire(codec.encode_actuator_controls(t_us, omega, core.nominal), ctl_mav, w, t_us + 40)
            sim.step(codec.decode_actuator_controls(reply, sc.vehicle).omega_rad_s)
    return n


@pytest.fixture(scope="module")
def own_link_tlog(tmp_path_factory) -> tuple[Path, int]:
    path = tmp_path_factory.mktemp("own") / "own-codec.tlog"
    return path, build_own_link_capture(path)


# --------------------------------------------------------------------------------------------
# the shared autopilot captures


@pytest.mark.parametrize("name", SHARED)
def test_shared_capture_replays_with_its_counts_and_spectra(shared_tlogs_dir, tmp_path, capsys, name):
    path = shared_tlogs_dir / name
    cap = read_tlog(path)
    out_json = tmp_path / "summary.json"
    rc, out, err = _run_cli(capsys, path, "--json", out_json)
    assert rc == 0, err
    assert "Traceback" not in out + err
    s = json.loads(out_json.read_text())

    assert s["kind"] == "autopilot"
    assert s["counts"] == cap.counts
    assert s["records"] == len(cap.records)
    assert s["skipped"] == cap.skipped
    assert s["mavlink_versions"] == sorted(cap.versions)
    # the printed overview carries the same counts
    for msg_type in ("ATTITUDE", "RAW_IMU", "SERVO_OUTPUT_RAW", "LOCAL_POSITION_NED"):
        assert f"{msg_type} {cap.counts[msg_type]}" in out

    # what the capture lacks, said in the output and in the summary
    assert "no HIL_SENSOR" in s["missing"] and "no thrust command" in s["missing"]
    assert "lacks:" in out and "no HIL_SENSOR" in out
    assert "thrust from SERVO_OUTPUT_RAW" in out and "an assumption" in out
    assert "Nyquist" in out

    # an ArduCopter quad, flown once, calibrated by its own hover thrust
    assert s["vehicle"]["mav_type"] == 2 and s["vehicle"]["multirotor"] and s["vehicle"]["layout"] in ("x", "plus")
    assert len(s["flights"]) == 1 and s["thrust_model"]["calibration"].startswith("MOT_THST_HOVER")
    est = s["estimates"]["proposed"]
    assert set(est) == {"x", "y", "z", "phi", "theta", "psi"}
    for axis, e in est.items():
        # these captures stream at 2-4 Hz of the vehicle clock
        assert 0.5 <= e["nyquist_hz"] <= 3.0, (axis, e["nyquist_hz"])
        assert math.isfinite(e["rms"]) and e["rms"] > 0.0
        assert len(e["dominant_hz"]) <= spectra.N_PEAKS
        for f in e["dominant_hz"]:
            assert math.isfinite(f) and spectra.SKIP_BINS * e["resolution_hz"] <= f < e["nyquist_hz"]
        # sorted by peak height, each one 10 dB above the floor
        assert e["peak_psd"] == sorted(e["peak_psd"], reverse=True)
        assert all(snr >= spectra.MIN_SNR_DB for snr in e["peak_snr_db"])


def test_damaged_shared_capture_reports_its_zero_tail(shared_tlogs_dir, capsys, tmp_path):
    rc, out, err = _run_cli(capsys, shared_tlogs_dir / IAN, "--json", tmp_path / "s.json")
    assert rc == 0, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["skipped"].get("zero_fill") == 1 and s["skipped_bytes"]["zero_fill"] == 3794
    assert "zero_fill 1 (3794 bytes)" in out


def test_thrust_calibration_and_frame_from_parameters(shared_tlogs_dir):
    cap = read_tlog(shared_tlogs_dir / PUNIT)
    sc, label = summary.resolve_scenario(None, "autopilot")
    res = analyse(tlog_flight_log(cap), sc, label, ["proposed"])
    # Punit's ArduCopter says FRAME_TYPE 0: the "+" quad, motors 1 right, 2 left, 3 front, 4 back
    assert res["vehicle"]["layout"] == "plus" and res["thrust_model"]["frame"] == "plus"
    # k from its MOT_THST_HOVER (0.39): four motors at the hover thrust carry m g
    assert res["thrust_model"]["k_n"] == pytest.approx(sc.vehicle.mass_kg * sc.vehicle.gravity_m_s2 / (4 * 0.39), rel=1e-6)
    # the "+" map: motor 3 (front) alone pitches the nose up, which is -U3 in FLU (U3 = -x T)
    M = thrust_torque_map("plus", 0.25, 0.016)
    assert M @ np.array([0, 0, 1.0, 0]) == pytest.approx([1.0, 0.0, -0.25, 0.016])
    # the right rotor (1, CCW) lifts the right side: a negative roll torque in FLU, and a CW reaction torque
    assert M @ np.array([1.0, 0, 0, 0]) == pytest.approx([1.0, -0.25, 0.0, -0.016])


def test_help_has_working_examples(capsys, shared_tlogs_dir):
    import argparse
    import shlex

    from mavdob.commands import replay as cmd_replay

    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "examples (from the repository root):" in out and "--play" in out
    examples = [line.split("#")[0].strip() for line in out.splitlines() if line.strip().startswith("mavdob replay ")]
    assert len(examples) >= 4
    parser = argparse.ArgumentParser()
    cmd_replay.add_arguments(parser)
    for line in examples:
        args = parser.parse_args(shlex.split(line)[2:])  # every example parses
        if str(args.capture).startswith("../shared/tlogs/"):
            assert (shared_tlogs_dir / args.capture.name).is_file(), line


def test_missing_file_is_an_error_not_a_traceback(capsys, tmp_path):
    rc, out, err = _run_cli(capsys, tmp_path / "nope.tlog")
    assert rc == 2 and "not found" in err and "Traceback" not in err


def test_garbage_file_replays_and_says_what_it_lacks(capsys, tmp_path):
    path = tmp_path / "garbage.tlog"
    path.write_bytes(bytes(range(256)) * 20 + b"\x00" * 500)
    out_json = tmp_path / "g.json"
    rc, out, err = _run_cli(capsys, path, "--json", out_json)
    assert rc == 3, err  # nothing to estimate: the summary, and why
    s = json.loads(out_json.read_text())
    assert s["records"] == 0 and sum(s["skipped"].values()) > 0
    assert "no ATTITUDE" in s["missing"] and "no HIL_SENSOR" in s["missing"]
    assert s["estimates"] == {} and s["no_estimate"] and "no estimate: " in out


# --------------------------------------------------------------------------------------------
# own link


def test_own_link_replay_with_the_recorded_config_is_identical(own_link_tlog, capsys, tmp_path):
    path, n_sensor = own_link_tlog
    out_json = tmp_path / "own.json"
    rc, out, err = _run_cli(capsys, path, "--scenario", "paper", "--observer", "proposed", "--json", out_json)
    assert rc == 0, err
    s = json.loads(out_json.read_text())
    assert s["kind"] == "own-link"
    assert s["counts"]["HIL_SENSOR"] == n_sensor == s["counts"]["HIL_ACTUATOR_CONTROLS"]
    r = s["runs"]["proposed"]
    assert r["matched"] == n_sensor == r["steps"] == r["recorded_replies"]
    assert r["max_abs_difference"] == 0.0 and r["identical"]
    assert "max |difference| of the rotor commands: 0.0 -> identical" in out
    assert f"{n_sensor} of {n_sensor} recorded HIL_ACTUATOR_CONTROLS matched" in out


def test_own_link_replay_with_other_observers_reports_the_differences(own_link_tlog, capsys, tmp_path):
    path, n_sensor = own_link_tlog
    out_json = tmp_path / "own.json"
    # defaults: recorded with scenario paper, observer proposed
    rc, out, err = _run_cli(capsys, path, "--observers", "conventional,none", "--json", out_json)
    assert rc == 0, err
    s = json.loads(out_json.read_text())
    assert s["recorded_observer"] == "proposed"
    assert s["runs"]["proposed"]["identical"]
    for obs in ("conventional", "none"):
        r = s["runs"][obs]
        assert r["matched"] == n_sensor
        assert r["max_abs_difference"] > 0.0 and not r["identical"]
        assert all(ro["rms"] > 0 and ro["max_abs"] >= ro["rms"] for ro in r["rotors"])
        est = r["estimates_vs_recorded_config"]
        assert set(est) == {"x", "y", "z", "phi", "theta", "psi"}
        assert all(e["max_abs"] > 0 for e in est.values())
    assert "replay 'conventional'" in out and "estimated disturbances vs the recorded config's ('proposed')" in out


def test_own_link_capture_of_a_controller_run_without_rate(tmp_path, capsys):
    path = tmp_path / "norate.tlog"
    n = build_own_link_capture(path, observer="conventional", duration_s=0.1, rate_from_samples=True)
    out_json = tmp_path / "n.json"
    rc, out, err = _run_cli(capsys, path, "--observer", "conventional", "--json", out_json)
    assert rc == 0, err
    s = json.loads(out_json.read_text())
    assert s["rate_from_samples"] and s["dt_us"] == 1000
    r = s["runs"]["conventional"]
    assert r["identical"] and r["matched"] == n and r["hover_replies"] == 1
    assert "did not reproduce the recorded replies" in out
    # told the rate explicitly, the replay does not reproduce it: the first sample differs
    rc, out, _ = _run_cli(capsys, path, "--observer", "conventional", "--rate", "1000")
    assert rc == 1 and "DIFFERS from time_usec 0" in out


def test_own_link_figures(own_link_tlog, capsys, tmp_path):
    pytest.importorskip("matplotlib")  # figures are the 'plot' extra, not a test dependency
    path, _ = own_link_tlog
    rc, out, err = _run_cli(capsys, path, "--observers", "conventional", "--plots", tmp_path / "figs")
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert names == ["estimate_conventional.png", "estimate_proposed.png", "rotors_conventional.png", "rotors_proposed.png"]


def test_own_link_replay_with_a_wrong_recorded_config_fails(own_link_tlog, capsys):
    path, _ = own_link_tlog
    rc, out, _ = _run_cli(capsys, path, "--observer", "conventional")
    assert rc == 1 and "DIFFERS" in out


def test_damaged_own_link_capture_still_replays_and_counts_the_skips(own_link_tlog, capsys, tmp_path):
    path, n_sensor = own_link_tlog
    data = path.read_bytes()
    cut = int(len(data) * 0.7)
    damaged = tmp_path / "damaged.tlog"
    damaged.write_bytes(data[:cut] + b"\x00" * 4096)
    cap = read_tlog(damaged)
    assert cap.total_skipped > 0
    out_json = tmp_path / "d.json"
    rc, out, err = _run_cli(capsys, damaged, "--json", out_json)
    assert rc == 0, err
    assert "Traceback" not in out + err
    s = json.loads(out_json.read_text())
    assert s["skipped"] == cap.skipped and s["counts"] == cap.counts
    assert "skipped (damage): " in out and "nothing" not in out.split("skipped (damage): ")[1].splitlines()[0]
    r = s["runs"]["proposed"]
    # every surviving sample is answered and the answers that survived match exactly
    assert r["steps"] == cap.counts["HIL_SENSOR"] < n_sensor
    assert r["matched"] == cap.counts["HIL_ACTUATOR_CONTROLS"] and r["max_abs_difference"] == 0.0


def test_own_link_capture_with_a_lost_sample_in_the_middle(own_link_tlog, capsys, tmp_path):
    """A corrupted HIL_SENSOR mid-file: skipped as bad_crc, the replay is identical up to it."""
    path, n_sensor = own_link_tlog
    cap = read_tlog(path)
    data = bytearray(path.read_bytes())
    # find the byte offset of the 200th HIL_SENSOR record by walking the good records
    ofs, seen = 0, 0
    for _, msg in cap.records:
        size = 8 + len(msg.get_msgbuf())
        if msg.get_type() == "HIL_SENSOR":
            seen += 1
            if seen == 200:
                data[ofs + 8 + 12] ^= 0xFF  # a payload byte: the CRC fails
                break
        ofs += size
    damaged = tmp_path / "lost.tlog"
    damaged.write_bytes(bytes(data))
    out_json = tmp_path / "l.json"
    rc, out, err = _run_cli(capsys, damaged, "--json", out_json)
    assert rc == 0, err
    s = json.loads(out_json.read_text())
    assert s["skipped"].get("bad_crc") == 1
    assert s["lost_samples"] == 1
    r = s["runs"]["proposed"]
    assert r["identical_before_first_lost_sample"] is True
    assert r["steps"] == n_sensor - 1
    assert "identical up to the first sample the capture lost" in out


# --------------------------------------------------------------------------------------------
# playback into a live link


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Receiver:
    """A pymavlink udpin receiver on a thread, counting what it parses."""

    def __init__(self, monkeypatch):
        from pymavlink import mavutil

        monkeypatch.setenv("MAVLINK20", "1")  # the v2.0 dialect: msgids above 255 (ESC_TELEMETRY_1_TO_4)
        self.port = _free_udp_port()
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", dialect="ardupilotmega")
        # A whole capture sent at full speed outruns a reader thread on a loaded machine; the
        # kernel caps SO_RCVBUF at net.core.rmem_max (about 200 kB), so ask as root for more.
        so_rcvbufforce = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux's value; Python does not name it
        try:
            self.conn.port.setsockopt(socket.SOL_SOCKET, so_rcvbufforce, 16 << 20)
        except OSError:
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
        self.counts: Counter = Counter()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while True:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                if self.stop.is_set():
                    return
                continue
            if m.get_type() != "BAD_DATA":
                self.counts[m.get_type()] += 1

    def finish(self, expected: int, timeout_s: float = 5.0) -> Counter:
        deadline = time.monotonic() + timeout_s
        while sum(self.counts.values()) < expected and time.monotonic() < deadline:
            time.sleep(0.05)
        self.stop.set()
        self.thread.join(timeout=2)
        self.conn.close()
        return self.counts


def test_play_over_loopback_udp_delivers_every_packet(shared_tlogs_dir, monkeypatch, capsys, tmp_path):
    cap = read_tlog(shared_tlogs_dir / AHMAD)  # MAVLink 1 and 2 mixed
    rx = _Receiver(monkeypatch)
    out_json = tmp_path / "play.json"
    rc, out, err = _run_cli(capsys, shared_tlogs_dir / AHMAD, "--play", f"udpout:127.0.0.1:{rx.port}", "--speed", "0",
                            "--json", out_json)
    assert rc == 0, err
    got = rx.finish(len(cap.records))
    assert dict(got) == cap.counts
    s = json.loads(out_json.read_text())
    assert s["sent"] == len(cap.records) and s["counts"] == cap.counts
    assert f"sent {len(cap.records)} packets" in out


def test_play_keeps_the_recorded_timing_scaled_by_speed(shared_tlogs_dir, monkeypatch):
    full = read_tlog(shared_tlogs_dir / PUNIT)
    # the first 2 s of the capture, at 4x: about 0.5 s of wall time
    t0 = full.records[0][0]
    part = Capture(path=full.path, records=[r for r in full.records if r[0] - t0 <= 2_000_000])
    part.counts = dict(Counter(m.get_type() for _, m in part.records))
    rx = _Receiver(monkeypatch)
    out = playback.play_capture(part, f"udpout:127.0.0.1:{rx.port}", speed=4.0)
    got = rx.finish(len(part.records))
    assert dict(got) == part.counts
    span = (part.records[-1][0] - t0) * 1e-6
    assert span / 4.0 - 0.01 <= out["elapsed_s"] <= span / 4.0 + 0.5


def test_play_schedule_with_a_fake_clock():
    """Each packet goes out (t_i - t_0) / speed after the start: checked without sleeping."""

    class FakeConn:
        def __init__(self):
            self.times = []

        def write(self, buf):
            self.times.append(now[0])

    now = [100.0]

    def sleep(dt):
        now[0] += dt

    cap = Capture(path=Path("x"))
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None)
    for k, t in enumerate((0, 250_000, 1_000_000, 1_000_000, 3_000_000)):
        msg = common.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
        msg.pack(mav)
        cap.records.append((5_000_000 + t, msg))
    conn = FakeConn()
    out = playback.play_capture(cap, "unused", speed=2.0, sleep=sleep, clock=lambda: now[0], conn=conn)
    assert out["sent"] == 5
    assert np.allclose(np.array(conn.times) - 100.0, [0.0, 0.125, 0.5, 0.5, 1.5])


def test_capture_of_the_two_real_processes_replays_identically(tmp_path, capsys):
    """`mavdob controller` and `mavdob-sim` on loopback for 0.2 s, then the controller's tlog replayed."""
    import subprocess
    import sys

    port = _free_udp_port()
    ctl_tlog = tmp_path / "ctl.tlog"
    ctl = subprocess.Popen(
        [sys.executable, "-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "paper",
         "--observer", "proposed", "--rate", "1000", "--tlog", str(ctl_tlog), "--link-timeout", "1", "--max-runtime", "60",
         "--ready-file", str(tmp_path / "ctl.ready")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        from mavdob.link.readiness import wait_ready

        wait_ready(tmp_path / "ctl.ready", ctl)  # kernels loaded and socket open: the simulator may speak
        sim = subprocess.run(
            [sys.executable, "-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "paper",
             "--duration", "0.2", "--clock", "lockstep"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=60, text=True,
        )
        assert sim.returncode == 0, sim.stderr
        ctl.wait(timeout=30)
    finally:
        if ctl.poll() is None:
            ctl.terminate()
            ctl.wait(timeout=10)
    out_json = tmp_path / "r.json"
    rc, out, err = _run_cli(capsys, ctl_tlog, "--observers", "proposed,conventional", "--json", out_json)
    assert rc == 0, err
    s = json.loads(out_json.read_text())
    r = s["runs"]["proposed"]
    assert r["identical"] and r["matched"] == s["counts"]["HIL_SENSOR"] == 200
    assert s["runs"]["conventional"]["max_abs_difference"] > 0


def test_play_of_a_capture_with_a_record_moved_by_two_days_over_udp(tmp_path, monkeypatch, capsys):
    """The issue's case: 0.2 s of capture at --speed 10000 took 17 s; every packet still arrives."""
    import autopilot_synth as S

    recs = S.records(S.Synth(flights=[], duration_s=2.0))
    i = S.first_index(recs, "ATTITUDE", after_s=1.0)
    path = S.write(tmp_path / "moved.tlog", S.set_timestamp(recs, i, recs[i][0] + 2 * 86400 * 10**6))
    rx = _Receiver(monkeypatch)
    out_json = tmp_path / "p.json"
    rc, out, err = _run_cli(capsys, path, "--play", f"udpout:127.0.0.1:{rx.port}", "--speed", "10000",
                            "--json", out_json)
    assert rc == 0, err
    got = rx.finish(len(recs))
    assert sum(got.values()) == len(recs)
    s = json.loads(out_json.read_text())
    assert s["repaired_timestamps"] == 1 and s["schedule_s"] == pytest.approx(1.9, abs=1e-6)
    assert "gaps shortened to 2 s: 0" in out
