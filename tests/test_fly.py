"""mavdob fly: the two-process Table II equals the in-process one within float32 precision."""

import dataclasses
import json
import subprocess
import sys

import pytest

from mavdob.config import load_scenario
from mavdob.studies.experiment import METRIC_KEYS, table2

pytestmark = pytest.mark.slow

# MAVLink carries float32: every sensor value is rounded by at most 6e-8 of itself on the way to
# the controller, and the actuator command on the way back.  The stable closed loop passes this
# on with a gain of order one; over 1 s we measured at most 1.4e-6 relative on any Table II
# entry.  1e-4 leaves a margin of 70 while still catching any real difference (a frame sign,
# a one-sample shift or a wrong rate moves the entries by percents).
RTOL = 1e-4


# paper; drift (the moving fundamental) and delay (the random link, which the simulator process
# models too) must fly alike in the MAVLink simulator process
@pytest.mark.parametrize(("name", "observers"), [("paper", "conventional,proposed"), ("drift", "internal-model"),
                                                 ("delay", "conventional,internal-model")])
def test_two_process_table_matches_in_process(tmp_path, name, observers):
    out = tmp_path / "fly.json"
    cmd = [sys.executable, "-m", "mavdob", "fly", "--scenario", name, "--duration", "1", "--observers", observers,
           "--out", str(tmp_path / "fly"), "--json", str(out), "--no-plots"]
    subprocess.run(cmd, check=True, timeout=300, capture_output=True)
    two = json.loads(out.read_text())
    scenario = dataclasses.replace(load_scenario(name), duration_s=1.0)
    one, _ = table2(scenario, observers.split(","))
    assert two["scenario"] == one["scenario"] == name
    for observer in observers.split(","):
        a, b = two["observers"][observer], one["observers"][observer]
        assert a["status"] == b["status"] == "ok"
        for key in METRIC_KEYS:
            assert a[key] == pytest.approx(b[key], rel=RTOL), (observer, key)
    last = observers.split(",")[-1]
    assert (tmp_path / "fly" / f"{last}-sim.tlog").stat().st_size > 0
    assert (tmp_path / "fly" / f"{last}-ctl.tlog").stat().st_size > 0


def _frames(tlog):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    while (msg := conn.recv_match()) is not None:
        yield msg.get_msgbuf()


def test_fly_with_a_signing_key_signs_every_message_both_ways(tmp_path):
    """--signing-key reaches both processes: every frame either of them sent (their tlogs) is MAVLink 2
    with the signed flag, and pymavlink, given the key and no unsigned allowance, accepts each one."""
    from pymavlink.dialects.v20 import common as mavlink2

    key = bytes(range(32))
    key_file = tmp_path / "link.key"
    key_file.write_bytes(key)
    key_file.chmod(0o600)
    cmd = [sys.executable, "-m", "mavdob", "fly", "--duration", "0.3", "--observers", "proposed", "--signing-key",
           str(key_file), "--out", str(tmp_path / "fly"), "--json", str(tmp_path / "fly.json"), "--no-plots"]
    done = subprocess.run(cmd, check=True, timeout=300, capture_output=True, text=True)
    assert "(lockstep, signed, the simulator's count)" in done.stderr
    assert "CPU wake-up latency: " in done.stderr  # --cpu-wakeup fast, the default: held or said why not
    assert json.loads((tmp_path / "fly.json").read_text())["observers"]["proposed"]["status"] == "ok"
    for side, sent in (("sim", {"HIL_SENSOR", "ATTITUDE", "LOCAL_POSITION_NED"}), ("ctl", {"HIL_ACTUATOR_CONTROLS"})):
        checker = mavlink2.MAVLink(None)
        checker.signing.secret_key = key
        checker.signing.sign_outgoing = False
        seen = set()
        for buf in _frames(tmp_path / "fly" / f"proposed-{side}.tlog"):
            assert buf[0] == 0xFD and buf[2] & 0x01, (side, buf[:10].hex())  # MAVLink 2, signed
            msg = checker.parse_char(bytes(buf))  # raises on a bad signature (no allow_unsigned_callback)
            assert msg is not None and msg.get_type() != "BAD_DATA"
            seen.add(msg.get_type())
        assert sent <= seen, (side, seen)


def test_fly_refuses_an_unreadable_key_file_before_starting_anything(tmp_path):
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"")
    done = subprocess.run([sys.executable, "-m", "mavdob", "fly", "--signing-key", str(empty), "--out",
                           str(tmp_path / "fly")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "--signing-key" in done.stderr and "empty" in done.stderr
    assert not (tmp_path / "fly").exists() or not any((tmp_path / "fly").iterdir())
