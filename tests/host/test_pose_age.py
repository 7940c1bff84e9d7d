"""CHP3: the pose stream's challenge and echo (issue 22 §2). The codec is
checked against protocol/pose_vectors.json and, for the tags, against
PROTOCOL.md's definition with the stdlib's hmac; the source and the sender
over real loopback sockets, with the receiver's clock a number the test
moves (the whole-loop relay attacks: tests/mocap/test_pose_relay.py)."""

import hashlib
import hmac
import json
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from cohaptics.freshness import FreshnessPolicy
from cohaptics.mocap import HandTracker
from cohaptics.mocap.pose_auth import (CHALLENGE_SIZE, PACKET3_SIZE, PoseAuthError, PoseSender, PoseSigner,
                                       TrackerKey, decode_challenge, decode_signed, decode_signed3, encode_challenge,
                                       encode_signed, encode_signed3)
from cohaptics.mocap.sources import PoseSourceError, UdpPoseSource, decode_packet, encode_packet

VECTORS = json.loads((Path(__file__).resolve().parents[2] / "protocol" / "pose_vectors.json").read_text())
KEY = TrackerKey(bytes.fromhex(VECTORS["key"]["id"]), bytes.fromhex(VECTORS["key"]["secret"]), "golden")
LABELS = {"CHP2": b"CHP2-pose", "CHP3": b"CHP3-pose", "CHC3": b"CHP3-challenge"}
WALL = 1_800_000_000.0


def _decode(fmt, data):
    if fmt == "CHP1":
        seq, t, pos, q, tid = decode_packet(data)
        return {"seq": seq, "t": t, "position": list(pos), "orientation": list(q), "tracker_id": tid}
    if fmt == "CHP2":
        ctr, t, pos, q, tid = decode_signed(data, KEY)
        return {"counter": ctr, "t": t, "position": list(pos), "orientation": list(q), "tracker_id": tid}
    if fmt == "CHP3":
        p = decode_signed3(data, KEY)
        return {"counter": p.counter, "t": p.t, "position": list(p.position), "orientation": list(p.orientation),
                "tracker_id": p.tracker_id, "receiver": p.receiver.hex(), "nonce": p.nonce.hex()}
    receiver, ctr, nonce = decode_challenge(data, KEY)
    return {"receiver": receiver.hex(), "counter": ctr, "nonce": nonce.hex()}


def _encode(fmt, f):
    if fmt == "CHP1":
        return encode_packet(f["seq"], f["t"], f["position"], f["orientation"], f["tracker_id"])
    if fmt == "CHP2":
        return encode_signed(KEY, f["counter"], f["t"], f["position"], f["orientation"], f["tracker_id"])
    if fmt == "CHP3":
        return encode_signed3(KEY, f["counter"], f["t"], f["position"], f["orientation"], f["tracker_id"],
                              bytes.fromhex(f["receiver"]), bytes.fromhex(f["nonce"]))
    return encode_challenge(KEY, bytes.fromhex(f["receiver"]), f["counter"], bytes.fromhex(f["nonce"]))


@pytest.mark.parametrize("vec", VECTORS["valid"], ids=lambda v: v["name"])
def test_golden_vectors_decode_and_encode(vec):
    data = bytes.fromhex(vec["hex"])
    assert _decode(vec["format"], data) == vec["fields"]
    assert _encode(vec["format"], vec["fields"]) == data
    if vec["format"] in LABELS:  # the tag as PROTOCOL.md defines it, with the stdlib
        assert data[-16:] == hmac.new(KEY.secret, LABELS[vec["format"]] + data[:-16], hashlib.sha256).digest()[:16]


@pytest.mark.parametrize("vec", VECTORS["invalid"], ids=lambda v: v["name"])
def test_golden_vectors_refused_with_their_code(vec):
    with pytest.raises(PoseAuthError) as e:
        _decode(vec["format"], bytes.fromhex(vec["hex"]))
    assert e.value.code == vec["error"]


def test_chp3_layout_is_chp2s_fields_then_the_echo():
    pkt = encode_signed3(KEY, 5, 1.25, (0.125, 0.25, 0.5), (1, 0, 0, 0), 9, b"RCV1", b"NONCE-08")
    assert len(pkt) == PACKET3_SIZE == 81 and pkt[:4] == b"CHP3" and pkt[4:8] == KEY.id
    assert struct.unpack_from("<Qd3f4fB", pkt, 8) == (5, 1.25, 0.125, 0.25, 0.5, 1.0, 0.0, 0.0, 0.0, 9)
    assert pkt[53:57] == b"RCV1" and pkt[57:65] == b"NONCE-08"
    ch = encode_challenge(KEY, b"RCV1", 77, b"NONCE-08")
    assert len(ch) == CHALLENGE_SIZE == 44 and ch[:4] == b"CHC3" and ch[4:8] == KEY.id and ch[8:12] == b"RCV1"
    assert struct.unpack_from("<Q", ch, 12)[0] == 77 and ch[20:28] == b"NONCE-08"
    with pytest.raises(ValueError):
        encode_challenge(KEY, bytes(4), 1, bytes(8))  # the zero receiver id means "no echo"


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def link():
    """A CHP3 source and a bridge on loopback; the receiver's clock is the test's."""
    clock = Clock()
    src = UdpPoseSource(0, key=KEY, clock=clock, wall=lambda: WALL + clock.t)
    bridge = PoseSender(KEY, [src.address], clock=lambda: clock.t + 5000.0, wall=lambda: WALL + clock.t)
    yield src, bridge, clock
    bridge.close()
    src.close()


def _settle():
    time.sleep(0.002)  # loopback is synchronous; a little slack for a loaded machine


def _step(src, bridge, clock, dt=0.002, pos=(0.1, 0.2, 0.3)):
    """The bridge sends one pose, the clock moves dt, the source reads."""
    bridge.send(None, pos)
    _settle()
    clock.t += dt
    return src.read(), src.take_fault()


def test_no_sample_before_the_first_echo_then_stamped_by_the_round_trip(link):
    src, bridge, clock = link
    sample, fault = _step(src, bridge, clock)
    assert sample is None and fault is None and src.stats.unbounded == 1 and src.stats.challenges == 1
    t_c = clock.t  # the challenge went out at this read
    sample, fault = _step(src, bridge, clock)  # this pose echoes it
    assert fault is None and src.stats.echoes == 1 and sample is not None
    assert sample.t == pytest.approx(t_c)  # made no earlier than the challenge left
    lo, hi = src.echo.offset
    assert lo <= 5000.0 <= hi and src.echo.rtt == pytest.approx(0.002)


def test_the_age_bound_follows_the_senders_clock_not_the_arrival(link):
    src, bridge, clock = link
    for _ in range(3):
        _step(src, bridge, clock)
    made = clock.t  # a pose made now, held back 0.5 s by someone, then delivered
    pkt = encode_signed3(KEY, bridge.signer.next_counter(), made + 5000.0, (0.1, 0.2, 0.3))
    clock.t += 0.5
    bridge.sock.sendto(pkt, src.address)
    _settle()
    sample = src.read()
    assert clock.t - sample.t >= 0.5  # its true age, at least
    guard_age = HandTracker(src).guard.max_age
    assert guard_age == FreshnessPolicy().max_age == src.max_age


def test_a_missing_echo_is_a_fault_within_max_rtt_and_one_read(link):
    src, bridge, clock = link
    for _ in range(3):
        _step(src, bridge, clock)
    assert src.take_fault() is None
    policy = src.freshness
    clock.t += policy.interval  # the next challenge is due at the next read
    src.read()
    issued = clock.t
    faults = []
    while clock.t - issued <= policy.max_rtt + 0.01:  # the bridge sends, but never sees the challenge
        try:
            bridge.sock.recvfrom(256)  # someone on the path eats it
        except BlockingIOError:
            pass
        pkt = encode_signed3(KEY, bridge.signer.next_counter(), clock.t + 5000.0, (0.1, 0.2, 0.3))
        bridge.sock.sendto(pkt, src.address)
        _settle()
        clock.t += 0.01
        src.read()
        f = src.take_fault()
        faults.append(None if f is None else f.code)
        if f is not None:
            break
    assert faults[-1] == "no_echo" and clock.t - issued <= policy.max_rtt + 0.01
    assert src.stats.no_echo >= 1


def test_a_slow_echo_is_a_fault_and_a_good_one_clears_it(link):
    src, bridge, clock = link
    _step(src, bridge, clock)  # challenge out
    bridge.send(None, (0.1, 0.2, 0.3))  # echo sent at once ...
    _settle()
    clock.t += 0.05  # ... but read 50 ms later (max_rtt 30 ms)
    src.read()
    assert src.take_fault().code == "slow_echo"
    _, fault = _step(src, bridge, clock)  # a new challenge is due at once
    _, fault = _step(src, bridge, clock)
    assert fault is None and src.echo.fault(clock.t) is None


def test_chp2_is_refused_by_a_chp3_source_with_what_to_do(link):
    src, _, clock = link
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(PoseSigner(KEY, wall=lambda: WALL + clock.t).packet(0.0, (0.1, 0.2, 0.3)), src.address)
        _settle()
        src.read()
    finally:
        tx.close()
    f = src.take_fault()
    assert f.code == "malformed" and "CHP2" in f.reason and "udp_pose_sender" in f.reason


def test_chp2_from_the_network_is_refused_at_open():
    with pytest.raises(PoseSourceError, match="age cannot be bounded"):
        UdpPoseSource(0, "0.0.0.0", key=KEY, freshness=None)


def test_one_bridge_several_receivers_each_with_its_own_echo():
    clock = Clock()
    wall = lambda: WALL + clock.t  # noqa: E731
    a = UdpPoseSource(0, key=KEY, clock=clock, wall=wall)
    b = UdpPoseSource(0, key=KEY, clock=clock, wall=wall)
    bridge = PoseSender(KEY, [a.address, b.address], clock=lambda: clock.t, wall=wall)
    try:
        for _ in range(5):
            bridge.send(None, (0.1, 0.2, 0.3))
            _settle()
            clock.t += 0.002
            a.read(), b.read()
        assert a.stats.echoes == b.stats.echoes == 1 and a.stats.accepted > 0 and b.stats.accepted > 0
        assert bridge.challenges == 2 and len(bridge.responder.peers(clock.t)) == 2
        assert a.take_fault() is None and b.take_fault() is None
    finally:
        bridge.close()
        a.close()
        b.close()


def test_the_bridge_ignores_forged_and_replayed_challenges(link):
    src, bridge, clock = link
    _step(src, bridge, clock)  # the source's challenge is waiting at the bridge
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    try:
        forged = encode_challenge(TrackerKey(KEY.id, bytes(32)), b"EVIL", 10 ** 18, b"\x01" * 8)
        rx.sendto(forged, bridge.sock.getsockname())
        real = encode_challenge(KEY, b"EVIL", 10, b"\x02" * 8)
        rx.sendto(real, bridge.sock.getsockname())
        rx.sendto(real, bridge.sock.getsockname())  # replayed
        _settle()
        bridge.poll()
    finally:
        rx.close()
    assert bridge.refused == 2 and bridge.challenges == 2  # the source's and the first "EVIL"


def test_the_sender_clock_may_be_anywhere(link):
    """A bridge whose clock is 1.8 s (or 5000 s) off the host's: the offset is
    measured, not assumed, so its poses are neither refused nor taken as fresher."""
    src, bridge, clock = link
    for _ in range(4):
        sample, fault = _step(src, bridge, clock)
    assert fault is None and sample is not None and 0 <= clock.t - sample.t <= 0.004 + 1e-9
    assert np.allclose(sample.position, (0.1, 0.2, 0.3))


def test_stamps_never_go_back_when_a_new_echo_loosens_the_bound(link):
    """A later echo over a slower up-link widens the offset bound; the next
    pose was still made after the last one, so its stamp does not go back
    (the guard would call it out of order)."""
    src, bridge, clock = link
    for _ in range(3):
        _step(src, bridge, clock)
    clock.t += src.freshness.interval  # the next read challenges
    bridge.send(None, (0.1, 0.2, 0.3))
    _settle()
    first = src.read()  # stamped exactly (the last echo was immediate); the challenge goes out
    clock.t += 0.012  # it reaches the bridge 12 ms later (an up-link that slowed)
    bridge.send(None, (0.1, 0.2, 0.3))  # the echo: offset_hi is 12 ms looser
    _settle()
    second = src.read()
    assert src.take_fault() is None and src.stats.echoes == 2
    assert second.t > first.t and second.t == pytest.approx(first.t + 0.012, abs=1e-5)


def test_the_run_summary_shows_the_echo(link):
    src, bridge, clock = link
    for _ in range(3):
        _step(src, bridge, clock)
    line = src.summary()
    assert "faults: none" in line and "CHP3 echoes 1 of 1 challenges" in line and "1 poses before the first echo" in line


def test_the_bounds_follow_the_loops_period():
    from cohaptics.mocap import open_tracker

    slow = open_tracker("udp:127.0.0.1:0", tracker_key=KEY, period=0.02)
    try:
        assert slow.source.freshness == FreshnessPolicy.for_period(0.02)
        assert slow.guard.max_age == pytest.approx(0.06) and slow.source.freshness.max_rtt == pytest.approx(0.04)
    finally:
        slow.close()
