"""mavdob.link.proxy: faults on a real loopback UDP relay, seeded and counted."""

import socket
import threading
import time

import numpy as np
import pytest

from mavdob.link.proxy import FaultChannel, FaultProxy, FaultSpec, parse_faults


def test_parse_faults_and_its_errors():
    spec = parse_faults("loss=0.1,delay_ms=2,corrupt_bytes=3")
    assert (spec.loss, spec.delay_ms, spec.corrupt_bytes) == (0.1, 2.0, 3)
    with pytest.raises(ValueError, match="probability: must be in \\[0, 1\\]"):
        parse_faults("loss=1.5")
    with pytest.raises(ValueError, match="KEY one of loss"):
        parse_faults("lost=0.1")
    with pytest.raises(ValueError, match="not a number"):
        parse_faults("delay_ms=soon")


def test_random_loss_rate_matches_its_probability():
    ch = FaultChannel(FaultSpec(loss=0.2), np.random.default_rng(1))
    kept = sum(len(ch.process(b"x", 0.0)) for _ in range(20000))
    # Binomial(20000, 0.8): std 57; 5 std.
    assert abs(kept - 16000) < 300
    assert ch.stats.dropped_loss == 20000 - kept


def test_bursts_drop_runs_and_blackout_drops_a_window():
    ch = FaultChannel(FaultSpec(burst_enter=0.01, burst_exit=0.1), np.random.default_rng(2))
    fates = [bool(ch.process(b"x", 0.0)) for _ in range(20000)]
    runs = [len(r) for r in "".join("1" if f else "0" for f in fates).split("1") if r]
    assert np.mean(runs) == pytest.approx(10.0, rel=0.25)  # mean bad-state length 1/burst_exit
    ch = FaultChannel(FaultSpec(blackout_start_s=1.0, blackout_s=0.5), np.random.default_rng(3))
    assert ch.process(b"x", 0.9) and not ch.process(b"x", 1.2) and ch.process(b"x", 1.6)


def test_same_seed_same_fates():
    spec = FaultSpec(loss=0.3, duplicate=0.2, corrupt=0.2, jitter_ms=3)
    ch1, ch2 = FaultChannel(spec, np.random.default_rng(5)), FaultChannel(spec, np.random.default_rng(5))
    fates1 = [ch1.process(bytes(range(20)), 0.0) for _ in range(500)]
    assert fates1 == [ch2.process(bytes(range(20)), 0.0) for _ in range(500)]
    other = FaultChannel(spec, np.random.default_rng(6))
    assert fates1 != [other.process(bytes(range(20)), 0.0) for _ in range(500)]


def test_relay_over_loopback_with_duplication_corruption_and_delay():
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(("127.0.0.1", 0))
    target.settimeout(2.0)
    proxy = FaultProxy(("127.0.0.1", 0), target.getsockname(),
                       forward=FaultSpec(duplicate=1.0, delay_ms=20.0), back=FaultSpec(corrupt=1.0), seed=4)
    thread = threading.Thread(target=proxy.run, kwargs={"duration_s": 5.0}, daemon=True)
    thread.start()
    try:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.settimeout(2.0)
        t0 = time.monotonic()
        sender.sendto(b"hello", proxy.listen_address)
        first, addr = target.recvfrom(100)
        elapsed = time.monotonic() - t0
        second, _ = target.recvfrom(100)
        assert first == second == b"hello"  # duplicated
        assert elapsed >= 0.019  # delayed
        target.sendto(b"reply", addr)  # back through the proxy, corrupted
        back, _ = sender.recvfrom(100)
        assert len(back) == 5 and back != b"reply"
    finally:
        proxy.stop()
        thread.join(5)
        proxy.close()
    assert proxy.stats.forward.duplicated == 1 and proxy.stats.back.corrupted == 1
    assert proxy.stats.forward.sent == 2 and proxy.stats.back.sent == 1


def _relay_with(peer=None):
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(("127.0.0.1", 0))
    target.settimeout(2.0)
    proxy = FaultProxy(("127.0.0.1", 0), target.getsockname(), seed=1, peer=peer)
    thread = threading.Thread(target=proxy.run, kwargs={"duration_s": 10.0}, daemon=True)
    thread.start()
    return target, proxy, thread


def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def test_answers_go_only_to_the_first_speaker_not_to_whoever_writes_last():
    """Issue 12, item 8: a stranger writing to the listen port neither gets the answers nor is relayed."""
    target, proxy, thread = _relay_with()
    sim, stranger = _udp(), _udp()
    try:
        sim.sendto(b"sensor", proxy.listen_address)
        _, relay_addr = target.recvfrom(100)
        stranger.sendto(b"forged", proxy.listen_address)  # the last writer now
        target.sendto(b"answer", relay_addr)
        assert sim.recvfrom(100)[0] == b"answer"
        with pytest.raises(socket.timeout):
            stranger.recvfrom(100)
        with pytest.raises(socket.timeout):
            target.settimeout(0.3)
            target.recvfrom(100)  # the forgery was not relayed
    finally:
        proxy.stop()
        thread.join(5)
        proxy.close()
    assert proxy.stats.forward.strangers == 1 and proxy.stats.forward.sent == 1


def test_a_pinned_peer_is_the_only_one_relayed_even_if_another_speaks_first():
    sim, stranger = _udp(), _udp()
    target, proxy, thread = _relay_with(peer=sim.getsockname())
    try:
        stranger.sendto(b"first", proxy.listen_address)
        sim.sendto(b"sensor", proxy.listen_address)
        data, relay_addr = target.recvfrom(100)
        assert data == b"sensor"
        target.sendto(b"answer", relay_addr)
        assert sim.recvfrom(100)[0] == b"answer"
        with pytest.raises(socket.timeout):
            stranger.recvfrom(100)
    finally:
        proxy.stop()
        thread.join(5)
        proxy.close()
    assert proxy.stats.forward.strangers == 1
