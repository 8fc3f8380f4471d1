"""The PM QoS CPU latency request that mavdob fly holds during lockstep flights (mavdob.link.wakeup)."""

import os
import struct

import pytest

from mavdob.link import wakeup
from mavdob.link.wakeup import CpuLatencyRequest, current_limit_us

NO_REQUEST = 2_000_000_000  # what the device reads with no request held (PM_QOS_CPU_LATENCY_DEFAULT_VALUE, us)


def test_the_request_is_one_native_int32_of_microseconds_held_until_exit(tmp_path):
    # A regular file stands in for the device: what the kernel reads is what was written.
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    with CpuLatencyRequest(25, device=device) as request:
        assert request.granted and request.reason == ""
        assert device.read_bytes() == struct.pack("i", 25)
        assert "held at 25 us" in request.describe()
        fd = request._fd
        os.fstat(fd)  # still open while the flights run: closing it would drop the request
    with pytest.raises(OSError):
        os.fstat(fd)


def test_a_missing_or_forbidden_device_is_not_granted_and_says_why(tmp_path):
    with CpuLatencyRequest(0, device=tmp_path / "absent") as request:
        assert not request.granted
        assert "does not exist" in request.reason and "not requested" in request.describe()
    locked = tmp_path / "locked"
    locked.write_bytes(b"")
    locked.chmod(0o400)
    if os.geteuid() != 0:  # root writes a read-only file anyway
        with CpuLatencyRequest(0, device=locked) as request:
            assert not request.granted and "not writable" in request.reason


@pytest.mark.parametrize("bad", [-1, 1.5, "0"])
def test_a_limit_must_be_whole_non_negative_microseconds(bad):
    with pytest.raises(ValueError, match="limit_us"):
        CpuLatencyRequest(bad)


@pytest.mark.skipif(not os.access(wakeup.DEVICE, os.W_OK), reason="/dev/cpu_dma_latency absent or not writable")
def test_the_kernel_applies_the_request_while_held_and_drops_it_after():
    before = current_limit_us()
    assert before is not None
    with CpuLatencyRequest(0) as request:
        assert request.granted
        assert current_limit_us() == 0  # the smallest request held wins, whoever else holds one
    if before == NO_REQUEST:  # nobody else held one: ours gone, none left (another holder could start meanwhile)
        assert current_limit_us() == NO_REQUEST
    else:
        assert current_limit_us() is not None
