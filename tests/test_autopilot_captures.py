"""Real-flight trust (issue 9): vehicle, flights, clocks, spectra, several vehicles, playback.

Each of the issue's seven problem classes has a test here on a capture made with pymavlink
(tests/autopilot_synth.py); none reads a third-party file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

import autopilot_synth as S
from mavdob.captures import playback, spectra
from mavdob.captures.reader import read_tlog
from mavdob.commands import cli

DAY_USEC = 86400 * 10**6


def _replay(capsys, path: Path, tmp_path: Path, *args) -> tuple[int, str, dict]:
    out_json = tmp_path / f"{path.stem}.json"
    rc = cli.main(["replay", str(path), "--json", str(out_json), *map(str, args)])
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    return rc, out.out, json.loads(out_json.read_text()) if out_json.exists() else {}


class _FakeConn:
    """A connection that records when each packet is written, on a fake clock."""

    def __init__(self, now):
        self.now, self.times, self.bufs = now, [], []

    def write(self, buf):
        self.times.append(self.now[0])
        self.bufs.append(bytes(buf))


def _play_fake(cap, speed: float, **kw) -> tuple[dict, _FakeConn]:
    now = [0.0]

    def sleep(dt):
        now[0] += dt

    conn = _FakeConn(now)
    return playback.play_capture(cap, "unused", speed, sleep=sleep, clock=lambda: now[0], conn=conn, **kw), conn


# --------------------------------------------------------------------------------------------
# 1. playback stalls on one bad timestamp


def test_one_record_moved_by_two_days_neither_stalls_playback_nor_lengthens_the_capture(tmp_path):
    recs = S.records(S.Synth(flights=[(5.0, 15.0)], duration_s=20.0))
    i = S.first_index(recs, "ATTITUDE", after_s=10.0)
    bad = S.write(tmp_path / "moved.tlog", S.set_timestamp(recs, i, recs[i][0] + 2 * DAY_USEC))
    cap = read_tlog(bad)
    # the packet is good (its CRC passed): kept, only its lone time stamp repaired
    assert len(cap.records) == len(recs) and cap.total_skipped == 0
    assert cap.repaired_timestamps == 1
    assert cap.duration_s == pytest.approx((recs[-1][0] - recs[0][0]) * 1e-6)
    out, conn = _play_fake(cap, speed=10000.0)
    assert out["sent"] == len(recs)
    span = (recs[-1][0] - recs[0][0]) * 1e-6
    # at 10000x a 20 s capture plays in 2 ms (the issue: 17 s)
    assert conn.times[-1] == pytest.approx(span / 10000.0, rel=1e-6)


def test_playback_caps_every_wait_and_counts_the_gaps_it_shortened(tmp_path):
    recs = S.records(S.Synth(flights=[], duration_s=6.0))
    # a real 100 s pause in the middle (every later record is later): not an outlier, a long gap
    k = S.first_index(recs, "ATTITUDE", after_s=3.0)
    recs = [(t + (100 * 10**6 if j >= k else 0), b, kind) for j, (t, b, kind) in enumerate(recs)]
    # and one record stepping back by a day, alone
    j = S.first_index(recs, "RAW_IMU", after_s=1.0)
    recs = S.set_timestamp(recs, j, recs[j][0] - DAY_USEC)
    cap = read_tlog(S.write(tmp_path / "gap.tlog", recs))
    assert cap.repaired_timestamps == 1
    out, conn = _play_fake(cap, speed=1.0, max_gap_s=2.0)
    assert out["gaps_shortened"] == 1 and out["late_records"] == 0
    assert conn.times[-1] == pytest.approx(cap.duration_s - 100.0 + 2.0, abs=1e-6)
    # without the repair the step back would be sent at once and counted, never slept on
    raw = read_tlog(S.write(tmp_path / "gap2.tlog", recs))
    raw.records[j] = (recs[j][0], raw.records[j][1])
    out, conn = _play_fake(raw, speed=1.0, max_gap_s=2.0)
    assert out["late_records"] == 1 and out["gaps_shortened"] == 2  # back down, and the day up again, capped
    assert max(np.diff(conn.times)) <= 2.0 + 1e-9


def test_five_percent_of_the_bytes_flipped_plays_in_about_the_capture_s_own_time(tmp_path):
    recs = S.records(S.Synth(flights=[(5.0, 15.0)], duration_s=20.0))
    data = bytearray(S.write(tmp_path / "clean.tlog", recs).read_bytes())
    rng = np.random.default_rng(9)
    for i in rng.choice(len(data), size=len(data) // 20, replace=False):
        data[i] ^= 1 << int(rng.integers(8))
    damaged = tmp_path / "flipped.tlog"
    damaged.write_bytes(bytes(data))
    cap = read_tlog(damaged)
    assert cap.total_skipped > 0 and len(cap.records) > 0
    out, conn = _play_fake(cap, speed=100.0)
    # the issue: hours at --speed 100.  Every wait is capped, so the schedule is the capture's span plus at
    # most one cap per shortened gap
    span = (recs[-1][0] - recs[0][0]) * 1e-6
    assert out["schedule_s"] <= span + out["max_gap_s"] * out["gaps_shortened"] + 1e-6
    assert conn.times[-1] <= (span + 2.0 * out["gaps_shortened"]) / 100.0 + 1e-6


# --------------------------------------------------------------------------------------------
# 2. one bad timestamp silently drops most of a stream


@pytest.mark.parametrize("where", ["tlog", "vehicle"])
def test_one_bad_timestamp_drops_one_sample_and_leaves_the_estimates_alone(tmp_path, capsys, where):
    synth = S.Synth(flights=[(5.0, 35.0)], duration_s=40.0)
    recs = S.records(synth)
    rc, _, clean = _replay(capsys, S.write(tmp_path / "clean.tlog", recs), tmp_path)
    assert rc == 0
    i = S.first_index(recs, "ATTITUDE", after_s=8.0)
    if where == "tlog":
        bad = S.set_timestamp(recs, i, recs[i][0] + 2 * DAY_USEC)
    else:
        msg = apm.MAVLink(None).decode(bytearray(recs[i][1]))
        bad = S.repack(recs, i, time_boot_ms=msg.time_boot_ms + 2 * 86400 * 1000)
    rc, out, s = _replay(capsys, S.write(tmp_path / "bad.tlog", bad), tmp_path)
    assert rc == 0
    att = s["streams"]["attitude"]
    n = clean["streams"]["attitude"]["samples"]
    assert att["samples"] == n
    if where == "vehicle":
        assert att["used"] == n - 1 and att["dropped"] == {"outlier": 1}
        assert "ATTITUDE: %d of %d samples used (1 outlier dropped)" % (n - 1, n) in out
    else:
        assert att["used"] == n and s["repaired_timestamps"] == 1
    assert att["time_base"] == "time_boot_ms"
    for axis in ("z", "phi", "psi"):
        a, b = clean["estimates"]["proposed"][axis], s["estimates"]["proposed"][axis]
        assert b["rms"] == pytest.approx(a["rms"], rel=0.02, abs=1e-9), axis


# --------------------------------------------------------------------------------------------
# 3. the vehicle type is never looked at


@pytest.mark.parametrize("mav_type,autopilot,params,expect", [
    (1, 12, {}, "fixed wing"),  # a PX4 plane: HEARTBEAT type 1
    (12, 3, {}, "submarine"),  # ArduSub
    (1, 3, {"Q_ENABLE": 1.0, "Q_FRAME_CLASS": 7.0}, "quadplane (tri lift"),  # an ArduPlane tri quadplane
    (2, 3, {"FRAME_CLASS": 2.0, "FRAME_TYPE": 1.0}, "hexa"),  # a multirotor, but not four motors
])
def test_a_vehicle_that_is_not_a_quadrotor_gets_a_summary_a_reason_and_exit_3(tmp_path, capsys, mav_type, autopilot, params, expect):
    synth = S.Synth(flights=[(5.0, 25.0)], duration_s=30.0, mav_type=mav_type, autopilot=autopilot,
                    params={**params, "MOT_THST_HOVER": 0.25} if "FRAME_CLASS" in params else params)
    rc, out, s = _replay(capsys, S.capture(tmp_path / "v.tlog", synth), tmp_path)
    assert rc == 3
    v = s["vehicle"]
    assert v["mav_type"] == mav_type and expect in v["frame"]
    assert v["multirotor"] is (mav_type == 2)
    assert s["estimates"] == {} and s["thrust_model"] is None
    assert s["counts"]["SERVO_OUTPUT_RAW"] == 300 and "ATTITUDE 300" in out  # the summary is still there
    reason = [line for line in out.splitlines() if line.startswith("no estimate: ")]
    assert len(reason) == 1 and reason[0] == "no estimate: " + s["no_estimate"]


def test_the_frame_comes_from_the_parameters_and_the_old_frame_parameter(tmp_path, capsys):
    plus = S.Synth(flights=[(5.0, 25.0)], duration_s=30.0, params={**S.ARDUCOPTER_PARAMS, "FRAME_TYPE": 0.0})
    rc, _, s = _replay(capsys, S.capture(tmp_path / "plus.tlog", plus), tmp_path)
    assert rc == 0 and s["vehicle"]["layout"] == "plus" and s["thrust_model"]["frame"] == "plus"
    old = {k: v for k, v in S.ARDUCOPTER_PARAMS.items() if not k.startswith("FRAME")}
    rc, _, s = _replay(capsys, S.capture(tmp_path / "old.tlog", S.Synth(flights=[(5.0, 25.0)], duration_s=30.0,
                                                                        params={**old, "FRAME": 0.0})), tmp_path)
    assert rc == 0 and s["vehicle"]["layout"] == "plus" and "FRAME = 0" in s["vehicle"]["source"]
    rc, _, s = _replay(capsys, S.capture(tmp_path / "v.tlog", S.Synth(flights=[(5.0, 25.0)], duration_s=30.0,
                                                                      params={**old, "FRAME": 2.0})), tmp_path)
    assert rc == 3 and "quadrotor v" in s["vehicle"]["frame"]  # a V frame: no allocation for it here


# --------------------------------------------------------------------------------------------
# 4. the motors-running window spans several flights and the ground between them


def test_six_flights_are_six_flights_and_the_ground_between_them_is_left_out(tmp_path, capsys):
    synth = S.six_flights()
    rc, out, s = _replay(capsys, S.capture(tmp_path / "six.tlog", synth), tmp_path)
    assert rc == 0
    assert len(s["flights"]) == 6
    for got, (a, b) in zip(s["flights"], synth.flights):
        # trimmed to where the vehicle is 0.5 m up: inside the true flight, within its climb
        assert a <= got["start_s"] <= a + S.CLIMB_S and b - S.CLIMB_S <= got["end_s"] <= b
    z = s["estimates"]["proposed"]["z"]
    # the disturbance is a zero-mean 1 m/s^2 sine: on the ground F_Z would read +g
    assert abs(z["mean"]) < 0.1
    assert all(abs(f["z"]["mean"]) < 0.1 for f in s["per_flight"]["proposed"])
    assert s["thrust_model"]["calibration"].startswith("MOT_THST_HOVER = 0.25")
    assert "mean F_Z per flight" in out


def test_without_a_hover_parameter_the_thrust_is_calibrated_in_the_air_only(tmp_path, capsys):
    params = {k: v for k, v in S.ARDUCOPTER_PARAMS.items() if k != "MOT_THST_HOVER"}
    synth = S.six_flights()
    synth.params = params
    rc, _, s = _replay(capsys, S.capture(tmp_path / "nohover.tlog", synth), tmp_path)
    assert rc == 0
    tm = s["thrust_model"]
    assert tm["calibration"].startswith("in the air") and tm["calibration_samples"] > 0
    # the true k is m g / (4 t_hover) with the generator's t_hover 0.25; the idling ground would give 0 thrust
    # samples, an infinite k if they were averaged in, and the climbs' h'' averages out over a flight
    from mavdob.config import load_scenario

    v = load_scenario("px4x").vehicle
    assert tm["k_n"] == pytest.approx(v.mass_kg * v.gravity_m_s2 / (4 * 0.25), rel=0.02)
    # what stays is the assumption itself: the flights, trimmed to 0.5 m up, keep most of each climb's
    # deceleration and descent's acceleration (mean h'' < 0), which a calibration to m g takes as thrust
    assert abs(s["estimates"]["proposed"]["z"]["mean"]) < 0.25


def test_the_landed_state_when_the_capture_has_it(tmp_path, capsys):
    synth = S.Synth(flights=[(5.0, 25.0), (40.0, 60.0)], duration_s=65.0, landed_state=True)
    rc, _, s = _replay(capsys, S.capture(tmp_path / "landed.tlog", synth), tmp_path)
    assert rc == 0 and "EXTENDED_SYS_STATE" in s["flights_source"]
    assert [(round(f["start_s"]), round(f["end_s"])) for f in s["flights"]] == [(5, 25), (40, 60)]


# --------------------------------------------------------------------------------------------
# 5. a vehicle that never left the ground was calibrated as hovering


def test_a_vehicle_that_never_leaves_the_ground_is_not_calibrated_and_exits_3(tmp_path, capsys):
    # armed, motors well above idle (half the hover thrust) for 20 s, height 0: it has MOT_THST_HOVER
    synth = S.Synth(flights=[(5.0, 25.0)], duration_s=30.0, grounded_thrust=0.5)
    rc, out, s = _replay(capsys, S.capture(tmp_path / "ground.tlog", synth), tmp_path)
    assert rc == 3
    assert s["flights"] == [] and s["thrust_model"] is None and s["estimates"] == {}
    assert s["no_estimate"].startswith("nothing flew")
    assert s["vehicle"]["multirotor"] is True
    assert "no estimate: nothing flew" in out


# --------------------------------------------------------------------------------------------
# 6. one backward step of the vehicle clock


def test_one_step_back_of_the_vehicle_clock_keeps_the_vehicle_clock_and_the_real_rate(tmp_path, capsys):
    recs = S.records(S.Synth(flights=[(5.0, 35.0)], duration_s=40.0))
    # the ground station logs in bursts: every packet of a second within 10 ms (a bursty radio)
    recs = [(S.T0_USEC + ((t - S.T0_USEC) // 10**6) * 10**6 + (j % 1000) * 10, b, k) for j, (t, b, k) in enumerate(recs)]
    i = S.first_index(recs, "ATTITUDE", after_s=12.0)
    msg = apm.MAVLink(None).decode(bytearray(recs[i][1]))
    recs = S.repack(recs, i, time_boot_ms=msg.time_boot_ms - 1000)
    rc, out, s = _replay(capsys, S.write(tmp_path / "back.tlog", recs), tmp_path)
    assert rc == 0
    att = s["streams"]["attitude"]
    assert att["time_base"] == "time_boot_ms" and att["dropped"] == {"outlier": 1}
    assert att["rate_hz"] == pytest.approx(10.0, rel=1e-3)
    for e in s["estimates"]["proposed"].values():
        assert e["nyquist_hz"] == pytest.approx(5.0, rel=1e-3)
        assert all(f < e["nyquist_hz"] for f in e["dominant_hz"])


def test_a_clock_reset_that_lasts_is_re_anchored_not_dropped(tmp_path, capsys):
    # the vehicle reboots at t = 20 s: every later time_boot_ms / time_usec restarts near 0
    recs = S.records(S.Synth(flights=[(25.0, 45.0)], duration_s=50.0))
    out = []
    for t, b, k in recs:
        if k in ("ATTITUDE", "LOCAL_POSITION_NED", "RAW_IMU", "SERVO_OUTPUT_RAW") and t - S.T0_USEC >= 20e6:
            msg = apm.MAVLink(None).decode(bytearray(b))
            if hasattr(msg, "time_boot_ms"):
                msg.time_boot_ms -= 19_000
            else:
                msg.time_usec -= 19_000_000
            m = apm.MAVLink(None, srcSystem=1, srcComponent=1)
            m.seq = msg.get_seq()
            b = msg.pack(m)
        out.append((t, b, k))
    rc, text, s = _replay(capsys, S.write(tmp_path / "reset.tlog", out), tmp_path)
    assert rc == 0
    att = s["streams"]["attitude"]
    # the longer segment (after the reboot) sets the axis; the 200 samples before it are placed by their own offset
    assert att["used"] == att["samples"] == 500 and att["re_anchored"] == 200
    assert [(round(f["start_s"]), round(f["end_s"])) for f in s["flights"]] == [(25, 45)]
    assert abs(s["estimates"]["proposed"]["z"]["mean"]) < 0.1


# --------------------------------------------------------------------------------------------
# 7. dominant frequencies at the first bin


def test_a_spectrum_whose_only_maximum_is_the_first_bin_has_no_dominant_frequency():
    rng = np.random.default_rng(7)
    fs = 10.0
    # a random walk: all its power at the lowest frequencies, the PSD's maximum in bin 1
    walk = np.cumsum(rng.normal(size=4096))
    f, p = spectra.spectrum(walk, fs)
    assert np.argmax(p[1:]) == 0  # the largest bin after DC is the first one
    assert spectra.dominant_peaks(f, p, 0.5 * fs) == []
    # white noise: local maxima everywhere, none 10 dB above the floor
    f, p = spectra.spectrum(rng.normal(size=4096), fs)
    assert spectra.dominant_peaks(f, p, 0.5 * fs) == []
    # a tone on top of the walk is found, at its frequency, and nothing at the first bins
    t = np.arange(4096) / fs
    f, p = spectra.spectrum(walk + 20 * np.sin(2 * np.pi * 1.5 * t), fs)
    peaks = spectra.dominant_peaks(f, p, 0.5 * fs)
    assert peaks and abs(peaks[0]["hz"] - 1.5) <= fs / spectra.NPERSEG
    assert all(pk["hz"] >= spectra.SKIP_BINS * fs / spectra.NPERSEG and pk["snr_db"] >= spectra.MIN_SNR_DB for pk in peaks)
    # nothing is claimed above the Nyquist frequency given (a slower stream's), even a real tone
    assert spectra.dominant_peaks(f, p, 1.0) == []


def test_the_analysis_reports_resolution_and_nyquist_beside_the_dominant_frequency(tmp_path, capsys):
    rc, _, s = _replay(capsys, S.capture(tmp_path / "six.tlog", S.six_flights()), tmp_path)
    z = s["estimates"]["proposed"]["z"]
    assert z["resolution_hz"] == pytest.approx(10.0 / z["nperseg"]) and z["nyquist_hz"] == pytest.approx(5.0)
    assert abs(z["dominant_hz"][0] - 1.5) <= z["resolution_hz"]
    # axes with no disturbance (level, equal motors: F_X and tau_* are zero up to rounding) claim no peak
    assert s["estimates"]["proposed"]["x"]["dominant_hz"] == []
    assert s["estimates"]["proposed"]["phi"]["dominant_hz"] == []


# --------------------------------------------------------------------------------------------
# several vehicles in one capture; playback of unknown message ids


def test_two_vehicles_the_one_analysed_is_reported_and_sysid_chooses(tmp_path, capsys):
    quad = S.records(S.Synth(flights=[(5.0, 25.0)], duration_s=30.0, system_id=1))
    plane = S.records(S.Synth(flights=[(5.0, 25.0)], duration_s=20.0, system_id=7, mav_type=1, autopilot=12,
                              params={"MOT_THST_HOVER": 0.6}))
    path = S.write(tmp_path / "two.tlog", sorted(quad + plane, key=lambda r: r[0]))
    rc, out, s = _replay(capsys, path, tmp_path)
    assert rc == 0 and s["system_id"] == 1 and s["other_system_ids"] == [7]
    assert "other system ids in the capture: 7" in out
    # parameters are the vehicle's own: the quad's MOT_THST_HOVER, not the plane's
    assert s["thrust_model"]["calibration"].startswith("MOT_THST_HOVER = 0.25")
    rc, _, s = _replay(capsys, path, tmp_path, "--sysid", "7")
    assert rc == 3 and s["system_id"] == 7 and s["vehicle"]["mav_type"] == 1
    rc = cli.main(["replay", str(path), "--sysid", "9"])
    err = capsys.readouterr().err
    assert rc == 2 and "system id 9 sent no autopilot telemetry" in err and "1 (" in err and "7 (" in err


def test_play_forwards_message_ids_the_dialect_does_not_know(tmp_path):
    recs = S.records(S.Synth(flights=[], duration_s=3.0))
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    # AHRS (163) exists in ardupilotmega, not in common: read with --dialect common it is unknown
    ahrs = mav.ahrs_encode(0.1, 0.2, 0.3, 0.0, 0.0, 0.5, 0.6).pack(mav)
    recs.insert(50, (recs[50][0], ahrs, "AHRS"))
    path = S.write(tmp_path / "unknown.tlog", recs)
    cap = read_tlog(path, dialect="common")
    assert cap.unknown_ids == {163: 1}
    out, conn = _play_fake(cap, speed=0.0)
    assert out["sent"] == len(recs) and out["unknown_forwarded"] == 1
    assert conn.bufs == [b for _, b, _ in recs]  # every packet, in file order, byte for byte


# --------------------------------------------------------------------------------------------
# the real shared logs (skipped when ../shared is absent)


def test_shared_px4_fixed_wing_capture_is_not_analysed_as_a_quad(shared_tlogs_dir, tmp_path, capsys):
    rc, out, s = _replay(capsys, shared_tlogs_dir / "Jordinaa_supervisor_px4-sitl-plane.tlog", tmp_path)
    assert rc == 3 and s["vehicle"]["mav_type"] == 1 and s["vehicle"]["multirotor"] is False
    assert s["vehicle"]["autopilot_name"] == "px4" and s["estimates"] == {}


def test_shared_six_flight_capture(shared_tlogs_dir, tmp_path, capsys):
    rc, out, s = _replay(capsys, shared_tlogs_dir / "mbiuki_Phoenix_mission1.tlog", tmp_path)
    assert rc == 0
    assert s["vehicle"]["frame"] == "quad x" and len(s["flights"]) == 6
    assert s["thrust_model"]["calibration"].startswith("MOT_THST_HOVER")
    assert abs(s["estimates"]["proposed"]["z"]["mean"]) <= 1.0
    # the autopilot rebooted before the first flight: the streams were re-anchored, none dropped
    assert s["streams"]["attitude"]["re_anchored"] > 0 and s["streams"]["attitude"]["dropped"] == {}


def test_shared_ulog_is_a_px4_quad_that_never_armed(shared_ulogs_dir, tmp_path, capsys):
    rc, out, s = _replay(capsys, shared_ulogs_dir / "PX4_pyulog_sample.ulg", tmp_path)
    assert rc == 3
    assert s["file_format"] == "ulog" and s["vehicle"]["mav_type"] == 2 and s["vehicle"]["autopilot_name"] == "px4"
    assert s["counts"]["sensor_combined"] == 17070
    assert s["streams"]["imu"]["rate_hz"] == pytest.approx(250, rel=0.05)
    assert s["no_estimate"].startswith("nothing flew") and s["flights"] == []


def test_autopilot_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")  # figures are the 'plot' extra, not a test dependency
    rc, out, _ = _replay(capsys, S.capture(tmp_path / "six.tlog", S.six_flights()), tmp_path, "--plots", tmp_path / "figs")
    assert rc == 0 and "figures: 2 PNG files" in out
    assert sorted(p.name for p in (tmp_path / "figs").glob("*.png")) == ["estimate_proposed.png", "spectrum_proposed.png"]


def test_math_is_finite_in_the_json(tmp_path, capsys):
    rc, _, s = _replay(capsys, S.capture(tmp_path / "six.tlog", S.six_flights()), tmp_path)
    for e in s["estimates"]["proposed"].values():
        assert math.isfinite(e["rms"]) and math.isfinite(e["mean"])
