import math
import socket
import struct
import time

import numpy as np
import pytest

from cohaptics.mocap import SampleGuard
from cohaptics.mocap.sources import (
    PACKET_SIZE,
    PACKET_SIZE_WITH_ID,
    PoseSample,
    PoseSourceError,
    ReplaySource,
    SimulatedHandSource,
    UdpPoseSource,
    decode_packet,
    encode_packet,
)
from cohaptics.mocap.factory import open_source


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


# ------------------------------------------------------------------ packets


def test_packet_layout_is_exact_and_little_endian():
    p = encode_packet(7, 1.5, (0.25, -0.5, 1.0), (1.0, 0.0, 0.0, 0.0))
    assert len(p) == PACKET_SIZE == 44
    assert p[:4] == b"CHP1"
    assert p[4:8] == (7).to_bytes(4, "little")
    assert struct.unpack("<d", p[8:16]) == (1.5,)
    assert struct.unpack("<3f", p[16:28]) == (0.25, -0.5, 1.0)
    assert struct.unpack("<4f", p[28:44]) == (1.0, 0.0, 0.0, 0.0)
    p_id = encode_packet(7, 1.5, (0.25, -0.5, 1.0), tracker_id=9)
    assert len(p_id) == PACKET_SIZE_WITH_ID == 45 and p_id[44] == 9 and p_id[:44] == p


def test_packet_decode_round_trip_and_rejects():
    seq, t, pos, q, tid = decode_packet(encode_packet(2**32 + 5, 3.25, (1, 2, 3), (0, 1, 0, 0), 200))
    assert (seq, t, tid) == (5, 3.25, 200)
    np.testing.assert_array_equal(pos, [1, 2, 3])
    np.testing.assert_array_equal(q, [0, 1, 0, 0])
    good = encode_packet(1, 0.0, (0, 0, 0))
    for bad in (b"", good[:-1], good + b"\x00\x00", b"XXXX" + good[4:]):
        with pytest.raises(PoseSourceError):
            decode_packet(bad)
    with pytest.raises(ValueError):
        encode_packet(1, 0.0, (0, 0, 0), tracker_id=256)


# ---------------------------------------------------------------------- UDP


def pump(src, want_received, max_tries=400):
    """Read until the source has seen want_received datagrams (bounded)."""
    sample = None
    for _ in range(max_tries):
        sample = src.read()
        if src.stats.received >= want_received:
            return sample
        time.sleep(0.005)
    raise AssertionError("only %d of %d datagrams arrived" % (src.stats.received, want_received))


@pytest.fixture
def udp():
    clock = FakeClock()
    src = UdpPoseSource(0, clock=clock)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield src, tx, clock
    tx.close()
    src.close()


def test_udp_round_trip_over_loopback(udp):
    src, tx, clock = udp
    assert src.address[0] == "127.0.0.1"
    assert src.read() is None  # nothing yet: no invented sample
    tx.sendto(encode_packet(1, 12.5, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0), tracker_id=3), src.address)
    sample = pump(src, 1)
    assert isinstance(sample, PoseSample)
    assert sample.t == clock.t  # receive time on the consumer clock
    assert (sample.source_t, sample.seq, sample.id) == (12.5, 1, 3)
    np.testing.assert_allclose(sample.position, [0.1, 0.2, 0.3], rtol=1e-6)  # f32 on the wire
    np.testing.assert_array_equal(sample.orientation, [0, 0, 0, 1])
    # nothing new: the same sample comes back, it is not re-stamped
    clock.t += 1.0
    assert src.read() is sample
    assert SampleGuard(max_age=0.05).check(sample, clock.t).code == "stale"


def test_udp_newest_of_a_burst_wins(udp):
    src, tx, _ = udp
    for k in range(10):
        tx.sendto(encode_packet(k, k * 0.002, (k, 0, 0)), src.address)
    sample = pump(src, 10)
    assert sample.seq == 9 and sample.position[0] == 9
    assert src.stats.accepted == 10


def test_udp_malformed_packets_dropped_and_counted(udp):
    src, tx, _ = udp
    tx.sendto(encode_packet(1, 0.0, (0.5, 0, 0)), src.address)
    good = encode_packet(2, 0.0, (0.7, 0, 0))
    for bad in (b"hello", good[:-3], good + b"\x00\x00", b"CHP2" + good[4:], b""):
        tx.sendto(bad, src.address)
    sample = pump(src, 6)
    assert src.stats.malformed == 5
    assert src.stats.accepted == 1
    assert sample.seq == 1 and sample.position[0] == 0.5
    assert "bytes" in src.stats.last_error or "magic" in src.stats.last_error
    tx.sendto(good, src.address)  # still alive afterwards
    assert pump(src, 7).seq == 2


def test_udp_duplicates_reorders_and_restart(udp):
    src, tx, _ = udp
    for seq in (10, 10, 9, 11):
        tx.sendto(encode_packet(seq, 0.0, (seq, 0, 0)), src.address)
    sample = pump(src, 4)
    assert sample.seq == 11 and src.stats.dropped_old == 2
    tx.sendto(encode_packet(0, 0.0, (0, 0, 0)), src.address)  # 11 back: inside window -> old
    pump(src, 5)
    assert src.stats.dropped_old == 3
    src2 = UdpPoseSource(0)
    try:
        for seq in (5000, 1, 2):  # far back: the sender restarted, or a second sender
            tx.sendto(encode_packet(seq, 0.0, (0, 0, 0)), src2.address)
        assert pump(src2, 3).seq == 5000 and src2.take_fault().code == "replay"
        # Only RESYNC_AFTER packets that continue each other, and none of the
        # old line in between, re-synchronise: a restarted bridge.
        tx.sendto(encode_packet(3, 0.0, (0, 0, 0)), src2.address)
        assert pump(src2, 4).seq == 3 and src2.stats.restarts == 1 and src2.take_fault() is None
    finally:
        src2.close()


def test_udp_sequence_wraps(udp):
    src, tx, _ = udp
    for seq in (2**32 - 2, 2**32 - 1, 0, 1):
        tx.sendto(encode_packet(seq, 0.0, (0, 0, 0)), src.address)
    assert pump(src, 4).seq == 1
    assert src.stats.accepted == 4 and src.stats.restarts == 0


def test_udp_tracker_id_filter_and_source_timestamps():
    src = UdpPoseSource(0, tracker_id=2, timestamps="source")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(encode_packet(1, 5.0, (1, 0, 0), tracker_id=2), src.address)
        tx.sendto(encode_packet(2, 5.1, (2, 0, 0), tracker_id=1), src.address)
        tx.sendto(encode_packet(3, 5.2, (3, 0, 0)), src.address)
        sample = pump(src, 3)
        assert sample.position[0] == 1 and sample.t == 5.0
        assert src.stats.other_id == 2
    finally:
        tx.close()
        src.close()


def test_udp_nan_passes_through_to_the_guard(udp):
    src, tx, clock = udp
    tx.sendto(encode_packet(1, 0.0, (math.nan, 0, 0)), src.address)
    sample = pump(src, 1)
    assert SampleGuard().check(sample, clock.t).code == "nonfinite"


def test_udp_port_in_use_is_a_clear_error(udp):
    src, _, _ = udp
    with pytest.raises(PoseSourceError, match="cannot listen on UDP"):
        UdpPoseSource(src.address[1])
    src.close()
    with pytest.raises(PoseSourceError, match="closed"):
        src.read()


# ------------------------------------------------------------------- replay


def write(tmp_path, text, name="rec.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_replay_plays_by_the_supplied_clock(tmp_path):
    p = write(tmp_path, "# recorded\nt,x,y,z,qw,qx,qy,qz,id\n"
                        "10.0,0.1,0,0,1,0,0,0,4\n10.1,0.2,0,0,1,0,0,0,4\n\n10.3,0.3,0,0,0,1,0,0,4\n")
    clock = FakeClock(50.0)
    src = ReplaySource(p, clock=clock)
    assert src.duration == pytest.approx(0.3)
    first = src.read()  # playback starts now
    assert first.t == 50.0 and first.position[0] == 0.1 and first.id == 4
    clock.t = 50.099
    assert src.read() is first
    clock.t = 50.1
    second = src.read()
    assert second.position[0] == 0.2 and second.t == pytest.approx(50.1)
    clock.t = 50.25
    assert src.read() is second
    assert SampleGuard(max_age=0.05).check(second, clock.t).code == "stale"  # gap in recording -> stale
    clock.t = 50.3
    last = src.read()
    np.testing.assert_array_equal(last.orientation, [0, 1, 0, 0])
    assert src.finished
    clock.t = 60.0
    assert src.read() is last  # the end is not "hand far away": it goes stale
    assert SampleGuard().check(last, clock.t).code == "stale"


def test_replay_without_quaternion_and_loop(tmp_path):
    p = write(tmp_path, "T, X, Y, Z, extra\n0,1,2,3,a\n0.5,4,5,6,b\n")
    clock = FakeClock(0.0)
    src = ReplaySource(p, clock=clock, loop=True)
    a = src.read()
    assert a.orientation is None and tuple(a.position) == (1, 2, 3)
    clock.t = 0.6
    assert src.read().position[0] == 4
    clock.t = 1.0  # loop period = 0.5 s + one mean sample period (0.5 s)
    again = src.read()
    assert again.position[0] == 1 and again.t == pytest.approx(1.0)
    assert not src.finished


def test_replay_nan_rows_are_replayed_for_the_guard(tmp_path):
    p = write(tmp_path, "t,x,y,z\n0,nan,0,0\n")
    clock = FakeClock(0.0)
    sample = ReplaySource(p, clock=clock).read()
    assert SampleGuard().check(sample, 0.0).code == "nonfinite"


@pytest.mark.parametrize("text, words", [
    ("", "empty file"),
    ("t,x,y\n0,1,2\n", "line 1: header lacks column(s) z"),
    ("t,x,y,z,qw,qx\n0,1,2,3,1,0\n", "line 1: quaternion needs all of qw,qx,qy,qz"),
    ("t,x,y,z\n0,1,2,3\n0.1,1,two,3\n", "line 3: column y is not a number: 'two'"),
    ("t,x,y,z\n0,1,2,3\n\n0.1,1,2\n", "line 4: 3 fields, header has 4"),
    ("t,x,y,z\n0,1,2,3\n0.2,1,2,3\n0.1,1,2,3\n", "line 4: timestamps must strictly increase"),
    ("t,x,y,z\n0,1,2,3\n0,1,2,3\n", "line 3: timestamps must strictly increase"),
    ("t,x,y,z\nnan,1,2,3\n", "line 2: timestamp t must be finite"),
    ("t,x,y,z,id\n0,1,2,3,x\n", "line 2: id is not an integer"),
    ("t,x,y,z\n", "no data rows"),
])
def test_replay_bad_csv_names_the_line(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(PoseSourceError) as e:
        ReplaySource(p)
    assert words in str(e.value) and str(p) in str(e.value)


def test_replay_missing_file(tmp_path):
    with pytest.raises(PoseSourceError, match="cannot open"):
        ReplaySource(tmp_path / "none.csv")


# ---------------------------------------------------------------------- sim


def test_sim_walk_is_deterministic_bounded_and_plausible():
    def run(seed):
        clock = FakeClock(0.0)
        src = SimulatedHandSource("walk", clock=clock, seed=seed, center=(0.6, 0, 0.2), extent=0.25)
        out = []
        for k in range(3000):  # 6 s of tracker samples
            clock.t = k * 0.002
            out.append(src.read())
        return out

    a, b, c = run(1), run(1), run(2)
    pa = np.array([x.position for x in a])
    np.testing.assert_array_equal(pa, np.array([x.position for x in b]))
    assert not np.array_equal(pa, np.array([x.position for x in c]))
    assert np.all(np.abs(pa - [0.6, 0, 0.2]) <= 0.25 + 1e-12)
    assert np.ptp(pa, axis=0).min() > 0.01  # it does move
    # every sample passes the guard: the sim never looks like a glitch
    g = SampleGuard()
    verdicts = [g.check(x, x.t) for x in a]
    assert all(v.ok for v in verdicts[3:])


def test_sim_samples_on_tracker_grid_and_repeats_within_a_period():
    clock = FakeClock(1.0)
    src = SimulatedHandSource("circle", clock=clock, center=(0, 0, 0), radius=0.1, circle_period=4.0)
    a = src.read()
    assert a.t == pytest.approx(1.0) and a.t <= clock.t
    clock.t = 1.0015
    assert src.read() is a
    clock.t = 2.0
    b = src.read()
    np.testing.assert_allclose(b.position, [0.1 * math.cos(math.pi), 0.1 * math.sin(math.pi), 0], atol=1e-9)
    np.testing.assert_array_equal(b.orientation, [1, 0, 0, 0])


def test_sim_static_and_bad_mode():
    src = SimulatedHandSource("static", clock=FakeClock(3.0), center=(1, 2, 3))
    np.testing.assert_array_equal(src.read().position, [1, 2, 3])
    with pytest.raises(PoseSourceError, match="unknown sim mode"):
        SimulatedHandSource("dance")


def test_pose_sample_validation_and_readonly():
    smp = PoseSample(1, [1, 2, 3], [1, 0, 0, 0])
    with pytest.raises(ValueError):
        smp.position[0] = 5
    with pytest.raises(ValueError):
        PoseSample(0, [1, 2])
    with pytest.raises(ValueError):
        PoseSample(0, [1, 2, 3], [1, 0, 0])


# ------------------------------------------------------------- open_source


def test_open_source_specs(tmp_path):
    p = write(tmp_path, "t,x,y,z\n0,1,2,3\n")
    with open_source("replay:%s" % p) as src:
        assert isinstance(src, ReplaySource)
    with open_source("sim") as src:
        assert isinstance(src, SimulatedHandSource) and src.mode == "walk"
    with open_source("sim:circle") as src:
        assert src.mode == "circle"
    with open_source("udp:0") as src:
        assert isinstance(src, UdpPoseSource) and src.address[0] == "127.0.0.1"
    with open_source("udp:127.0.0.1:0") as src:
        assert src.address[0] == "127.0.0.1"
    for bad, words in (("udp:abc", "port must be a number"), ("tcp:1", "unknown mocap source"),
                       ("replay:", "missing file name"), ("sim:fly", "unknown sim mode"),
                       ("udp:70000", "0..65535")):
        with pytest.raises(PoseSourceError, match=words):
            open_source(bad)
