"""Authenticated hand poses (CHP2; CHP3's echo: test_pose_age.py) and the UDP source's fault checks (issue 12 §1).

Real sockets on 127.0.0.1 throughout. The on-path spoofer sends from the real
bridge's own address (SO_REUSEPORT), so only the counter and MAC checks can
catch it, as on a real network where source addresses can be forged.
"""

import asyncio
import hashlib
import hmac
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from cohaptics.live import GoalCycler, LiveHooks, default_goals, open_tracker, run_live
from cohaptics.mocap import HandTracker
from cohaptics.freshness import FreshnessPolicy
from cohaptics.mocap.pose_auth import (PACKET_SIZE, PoseAuthError, PoseSender, PoseSigner, TrackerKey,
                                       decode_signed, encode_body, encode_signed, encode_signed3)
from cohaptics.mocap.sources import PoseSourceError, UdpPoseSource, encode_packet
from cohaptics.robot.sim import SimRobot

KEY = TrackerKey(bytes.fromhex("0a1b2c3d"), bytes(range(32)), "hand")
WALL = 1_800_000_000.0  # a fixed wall clock, seconds since the epoch


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def sender(bind_port=0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", bind_port))
    return s


def drain(src, want, tries=400):
    """read() until the source has received ``want`` datagrams; faults seen meanwhile."""
    faults = []
    for _ in range(tries):
        src.read()
        f = src.take_fault()
        if f is not None:
            faults.append(f.code)
        if src.stats.received >= want:
            return faults
        time.sleep(0.002)
    raise AssertionError("only %d of %d datagrams arrived" % (src.stats.received, want))


@pytest.fixture
def chp2():
    """A loopback source that takes CHP2 (freshness=None): the format, sender
    and counter checks are the ones CHP3 goes through too (test_pose_age.py
    has the echo)."""
    clock = Clock()
    src = UdpPoseSource(0, clock=clock, key=KEY, wall=lambda: WALL + clock.t - 100.0, freshness=None)
    tx = sender()
    yield src, tx, clock
    tx.close()
    src.close()


def ctr_at(clock, extra_s=0.0):
    return int((WALL + clock.t - 100.0 + extra_s) * 1e6)


def test_chp2_layout_and_tag_follow_the_documented_definition():
    pkt = encode_signed(KEY, 0x0102030405060708, 1.5, (0.1, 0.2, 0.3), (1, 0, 0, 0), tracker_id=7)
    assert len(pkt) == PACKET_SIZE == 69
    assert pkt[:4] == b"CHP2" and pkt[4:8] == KEY.id
    assert struct.unpack("<Q", pkt[8:16])[0] == 0x0102030405060708 and pkt[52] == 7
    # The tag as the module docstring and PROTOCOL.md define it (stdlib hmac, not the module's code).
    assert pkt[53:] == hmac.new(KEY.secret, b"CHP2-pose" + pkt[:53], hashlib.sha256).digest()[:16]
    ctr, ts, pos, quat, tid = decode_signed(pkt, KEY)
    assert (ctr, ts, tid) == (0x0102030405060708, 1.5, 7)
    np.testing.assert_allclose(pos, [0.1, 0.2, 0.3], rtol=1e-6)
    for i in range(len(pkt)):  # every byte is covered: magic, id, counter, pose, tag
        bad = bytearray(pkt)
        bad[i] ^= 0x01
        with pytest.raises(PoseAuthError) as e:
            decode_signed(bytes(bad), KEY)
        assert e.value.code == ("malformed" if i < 4 else "other_sender" if i < 8 else "bad_mac")


# A fixed CHP2 vector: any change to the wire format or the tag must be deliberate.
GOLDEN = ("434850320a1b2c3d008098281765060000000000000029400000003f000080be0000803f0000803f"
          "0000000000000000000000000310f13cb8be34ea818e0eb7afb050aaf6")


def test_chp2_golden_vector():
    pkt = encode_signed(KEY, 1_800_000_000_000_000, 12.5, (0.5, -0.25, 1.0), (1, 0, 0, 0), tracker_id=3)
    assert pkt.hex() == GOLDEN
    ctr, ts, pos, quat, tid = decode_signed(bytes.fromhex(GOLDEN), KEY)
    assert (ctr, ts, tid, list(pos), list(quat)) == (1_800_000_000_000_000, 12.5, 3, [0.5, -0.25, 1.0], [1, 0, 0, 0])


def test_signer_counter_is_strictly_increasing_and_wall_clock_based():
    signer = PoseSigner(KEY, wall=lambda: WALL)
    a = decode_signed(signer.packet(0.0, (0, 0, 0)), KEY)[0]
    b = decode_signed(signer.packet(0.0, (0, 0, 0)), KEY)[0]
    assert a == int(WALL * 1e6) and b == a + 1  # same microsecond: bumped, never repeated


def test_key_file_round_trip_and_clear_errors(tmp_path):
    p = tmp_path / "hand.key"
    p.write_text(KEY.key_file())
    assert TrackerKey.load(p) == KEY
    p.write_bytes(b"\xff\xfe")
    with pytest.raises(PoseSourceError, match="not a tracker key file"):
        TrackerKey.load(p)
    with pytest.raises(PoseSourceError, match="cannot read tracker key file"):
        TrackerKey.load(tmp_path / "missing.key")


def test_spoof_with_seq_plus_8_is_a_fault_and_never_the_reference():
    """CHP1 on loopback: the on-path spoofer from the real sender's address."""
    src = UdpPoseSource(0, clock=Clock())
    real = sender()
    spoof = sender(real.getsockname()[1])
    try:
        real.sendto(encode_packet(100, 0.0, (0.05, 0, 0)), src.address)
        assert drain(src, 1) == []
        spoof.sendto(encode_packet(108, 0.0, (3.0, 0, 0)), src.address)
        assert drain(src, 2) == ["seq_jump"]
        real.sendto(encode_packet(101, 0.0, (0.05, 0, 0)), src.address)  # the real stream goes on
        assert drain(src, 3) == []
        assert src.read().seq == 101 and src.read().position[0] == pytest.approx(0.05)
        assert src.stats.jumps == 1 and src.stats.dropped_old == 0
    finally:
        real.close()
        spoof.close()
        src.close()


def test_blind_spoof_and_bad_mac_are_counted_faults(chp2):
    src, tx, clock = chp2
    tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
    assert drain(src, 1) == []
    good = src.read()
    rng = np.random.default_rng(0)
    forged = encode_body(KEY.id, int(rng.integers(2**62)), 0.0, (3, 0, 0)) + bytes(16)
    tampered = bytearray(encode_signed(KEY, ctr_at(clock, 0.001), 0.0, (0.05, 0, 0)))
    tampered[30] ^= 0x40  # position bits
    chp1 = encode_packet(5, 0.0, (3, 0, 0))
    for n, pkt in enumerate((forged, bytes(tampered), chp1), start=2):
        tx.sendto(pkt, src.address)
        assert drain(src, n) == ["bad_mac" if n < 4 else "malformed"]
    assert src.read() is good and src.stats.bad_mac == 2 and src.stats.malformed == 1


def test_replay_is_refused_and_never_resynchronises(chp2):
    src, tx, clock = chp2
    recording = [encode_signed(KEY, ctr_at(clock, k * 0.002), 0.0, (k, 0, 0)) for k in range(5)]
    for pkt in recording:
        tx.sendto(pkt, src.address)
    assert drain(src, 5) == [] and src.read().position[0] == 4
    for pkt in recording:  # the same packets again: more than RESYNC_AFTER of them
        tx.sendto(pkt, src.address)
    assert set(drain(src, 10)) == {"replay"}
    assert src.read().position[0] == 4 and src.stats.dropped_old == 5 and src.stats.restarts == 0


def test_old_recording_is_refused_by_a_freshly_started_host(chp2):
    src, tx, clock = chp2
    tx.sendto(encode_signed(KEY, ctr_at(clock, -60.0), 0.0, (3, 0, 0)), src.address)  # a minute old
    assert drain(src, 1) == ["replay"] and src.read() is None and src.stats.stale_counter == 1


def test_counter_jump_ahead_is_a_fault_until_the_sender_resynchronises(chp2):
    src, tx, clock = chp2
    tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
    drain(src, 1)
    ahead = ctr_at(clock, 1.0)  # 1 s ahead with no host time elapsed: within the clock skew
    tx.sendto(encode_signed(KEY, ahead, 0.0, (3, 0, 0)), src.address)
    assert drain(src, 2) == ["seq_jump"] and src.read().position[0] == pytest.approx(0.05)
    tx.sendto(encode_signed(KEY, ctr_at(clock, 0.002), 0.0, (0.05, 0, 0)), src.address)
    assert drain(src, 3) == []  # the real stream is still the reference
    # A bridge whose clock stepped: RESYNC_AFTER consecutive packets and nothing else.
    for k in range(3):
        tx.sendto(encode_signed(KEY, ahead + 2000 * (k + 1), 0.0, (0.06, 0, 0)), src.address)
    assert set(drain(src, 6)) == {"seq_jump"} and src.stats.restarts == 1
    assert src.read().seq == ahead + 6000


def test_queued_packets_and_sender_pauses_are_not_jumps(chp2):
    src, tx, clock = chp2
    tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
    drain(src, 1)
    clock.t += 0.3  # the bridge paused 0.3 s; its next packet is prompt
    tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
    assert drain(src, 2) == []
    # The host was busy for 0.2 s: 100 packets queued, all read at once, then a prompt one.
    for k in range(100):
        tx.sendto(encode_signed(KEY, ctr_at(clock, 0.002 * (k + 1)), 0.0, (0.05, 0, 0)), src.address)
    clock.t += 0.2
    assert drain(src, 102, tries=3) == ["flood"]  # 64 in the first read, 36 in the next
    tx.sendto(encode_signed(KEY, ctr_at(clock, 0.002), 0.0, (0.05, 0, 0)), src.address)
    assert drain(src, 103) == []
    # One packet queued 0.19 s behind a busy host, then the bridge pauses and is prompt again.
    tx.sendto(encode_signed(KEY, ctr_at(clock, 0.01), 0.0, (0.05, 0, 0)), src.address)
    clock.t += 0.2
    assert drain(src, 104) == []
    clock.t += 0.05
    tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
    assert drain(src, 105) == [] and src.stats.jumps == 0 and src.stats.accepted == 105


def test_second_sender_is_a_fault_until_the_first_goes_silent(chp2):
    src, tx, clock = chp2
    other = sender()
    try:
        tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
        drain(src, 1)
        other.sendto(encode_signed(KEY, ctr_at(clock, 0.001), 0.0, (3, 0, 0)), src.address)
        assert drain(src, 2) == ["second_sender"] and src.read().position[0] == pytest.approx(0.05)
        clock.t += UdpPoseSource.PEER_RELEASE_S + 0.1  # first sender silent: a restarted bridge may take over
        other.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.07, 0, 0)), src.address)
        assert drain(src, 3) == [] and src.read().position[0] == pytest.approx(0.07)
    finally:
        other.close()


def test_flood_is_bounded_per_read_and_a_fault(chp2):
    src, tx, clock = chp2
    n = 3 * UdpPoseSource.MAX_PACKETS_PER_READ
    for _ in range(n):
        tx.sendto(b"x" * PACKET_SIZE, src.address)
    time.sleep(0.05)  # let loopback deliver them all (not an assertion on time)
    src.read()
    assert src.stats.received == UdpPoseSource.MAX_PACKETS_PER_READ
    assert src.take_fault().code == "malformed" and src.stats.floods == 1


def test_guard_stops_on_a_source_fault_and_keeps_the_reference(chp2):
    src, tx, clock = chp2
    tracker = HandTracker(src)

    def update_until(n):
        for _ in range(400):
            est = tracker.update(clock.t)
            if src.stats.received >= n:
                return est
            time.sleep(0.002)
        raise AssertionError("datagram %d did not arrive" % n)

    for k in range(4):
        clock.t += 0.01
        tx.sendto(encode_signed(KEY, ctr_at(clock), 0.0, (0.05, 0, 0)), src.address)
        est = update_until(k + 1)
    assert est.ok
    tx.sendto(b"junk", src.address)
    est = update_until(5)
    assert not est.ok and est.code == "malformed" and tracker.guard.faults["malformed"] == 1
    assert tracker.update(clock.t).code == "recovering"  # needs fresh samples, not just no fault


def test_binding_beyond_loopback_needs_a_key():
    with pytest.raises(PoseSourceError, match="cohaptics keys tracker new NAME"):
        UdpPoseSource(0, "0.0.0.0")
    with pytest.raises(PoseSourceError, match="refusing unauthenticated"):
        open_tracker("udp:192.0.2.1:9870")
    with UdpPoseSource(0, "127.0.0.1") as src:  # loopback stays open for a local bridge
        assert not src.authenticated


def test_insecure_opt_out_is_explicit(monkeypatch):
    # Mock: binding 0.0.0.0 would open a port beyond this machine, so the bind is recorded, not done.
    bound = []
    monkeypatch.setattr(UdpPoseSource, "_bind", staticmethod(lambda host, port: bound.append(host) or
                                                             socket.socket(socket.AF_INET, socket.SOCK_DGRAM)))
    UdpPoseSource(0, "0.0.0.0", insecure_unauthenticated=True).close()
    UdpPoseSource(0, "0.0.0.0", key=KEY).close()
    assert bound == ["0.0.0.0", "0.0.0.0"]


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cohaptics", *args], capture_output=True, text=True,
                          timeout=60, env=env)


def test_cli_refuses_unauthenticated_network_poses_with_one_line(tmp_path):
    import os

    env = dict(os.environ, COHAPTICS_KEYS=str(tmp_path / "keys.json"))
    proc = _cli("run", "--robot", "sim", "--mocap", "udp:0.0.0.0:9870", "--device", "emu:", "--duration", "2",
                env=env)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert "--tracker NAME" in proc.stderr and "--insecure-unauthenticated-poses" in proc.stderr
    proc = _cli("run", "--robot", "sim", "--mocap", "udp:0.0.0.0:9870", "--tracker", "nope", "--device", "none",
                "--duration", "2", env=env)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "no tracker key 'nope'" in proc.stderr


# --------------------------------------------------------------- run_live


def _run_spoofed(tracker, real, spoof, make_real, make_spoof, spoof_from=40, cycles=100):
    """run_live with SimRobot; the on-cycle hook plays the bridge (and the spoofer)."""
    robot = SimRobot()
    points = default_goals(robot)
    tcp0 = robot.read_state().tcp_position.copy()
    hand, far = tcp0 + [0.05, 0, 0], tcp0 + [2.0, 0, 0]
    addr = tracker.source.address
    seen = []

    def on_cycle(out):
        k = len(seen)
        seen.append((out.branch.value, robot.read_state().tcp_position.copy()))
        real.sendto(make_real(k, hand), addr)
        if k >= spoof_from:
            spoof.sendto(make_spoof(k, far), addr)
        if k + 1 >= cycles:
            raise asyncio.CancelledError  # ends run_live; the robot is stopped in its finally

    with pytest.raises(asyncio.CancelledError):
        asyncio.run(run_live(robot, tracker, None, goals=GoalCycler(points), hooks=LiveHooks(on_cycle=on_cycle)))
    attacked = seen[spoof_from + 2:]  # sent in cycle k, read in cycle k + 1
    moved = sum(float(np.linalg.norm(b[1] - a[1])) for a, b in zip(attacked, attacked[1:]))
    return [b for b, _ in seen], [b for b, _ in attacked], moved


def test_run_live_protective_stops_under_chp1_spoofing_mid_run():
    tracker = open_tracker("udp:127.0.0.1:0")
    real = sender()
    spoof = sender(real.getsockname()[1])
    try:
        branches, attacked, moved = _run_spoofed(
            tracker, real, spoof, lambda k, p: encode_packet(k, 0.0, p), lambda k, p: encode_packet(k + 8, 0.0, p))
    finally:
        real.close()
        spoof.close()
        tracker.close()
    assert "protective_stop" not in branches[5:40]  # the honest stream drove the robot
    assert set(attacked) == {"protective_stop"} and moved == 0.0


class _LateSocket:
    """A spoofer's socket on the real bridge's port, bound at its first datagram:
    SO_REUSEPORT spreads the receiver's challenges over the sockets on that
    port, and the honest bridge must get them until the attack starts."""

    def __init__(self, port):
        self.port, self.sock = port, None

    def sendto(self, data, addr):
        if self.sock is None:
            self.sock = sender(self.port)
        return self.sock.sendto(data, addr)

    def close(self):
        if self.sock is not None:
            self.sock.close()


def test_run_live_protective_stops_under_chp3_spoofing_mid_run():
    # Loose freshness bounds: this is about the MAC and the counter, on a
    # shared machine whose late cycles would otherwise be slow echoes.
    tracker = HandTracker(UdpPoseSource(0, key=KEY, freshness=FreshnessPolicy(max_age=1.0, max_rtt=0.5)))
    real = sender()
    bridge = PoseSender(KEY, [tracker.source.address], sock=real)
    spoof = _LateSocket(real.getsockname()[1])

    def honest(k, p):
        bridge.send(None, p)
        return None

    try:
        branches, attacked, moved = _run_spoofed(
            tracker, _Quiet(), spoof, honest,
            lambda k, p: encode_signed3(KEY, bridge.signer.counter + 8, 0.0, p)[:-16] + bytes(16))
    finally:
        bridge.close()
        spoof.close()
        tracker.close()
    assert "protective_stop" not in branches[5:40]
    assert set(attacked) == {"protective_stop"} and moved == 0.0


class _Quiet:
    """The honest bridge sends by itself (PoseSender): nothing to send here."""

    def sendto(self, data, addr):
        assert data is None


def test_udp_pose_sender_tool_signs_and_answers_challenges(tmp_path):
    from pathlib import Path

    keyfile = tmp_path / "hand.key"
    keyfile.write_text(KEY.key_file())
    tool = Path(__file__).resolve().parents[2] / "tools" / "udp_pose_sender.py"
    with UdpPoseSource(0, key=KEY, freshness=FreshnessPolicy(max_age=5.0, max_rtt=2.0)) as src:
        proc = subprocess.Popen([sys.executable, str(tool), "--port", str(src.address[1]), "--key-file",
                                 str(keyfile), "--rate", "200", "--duration", "1.0"], stderr=subprocess.PIPE,
                                text=True)
        while proc.poll() is None:  # read while it sends, as the loop would: the challenges go out
            src.read()
            time.sleep(0.005)
        err = proc.stderr.read()
        proc.stderr.close()
        assert proc.returncode == 0 and "CHP3" in err, err
        # Every packet authenticates; the echoes came back and the poses were used.
        assert src.stats.echoes > 0 and src.stats.accepted > 0, src.stats
        assert src.stats.bad_mac == src.stats.malformed == src.stats.other_sender == 0


def test_udp_pose_sender_ctrl_c_exits_130_with_its_summary():
    import signal
    from pathlib import Path

    tool = Path(__file__).resolve().parents[2] / "tools" / "udp_pose_sender.py"
    with UdpPoseSource(0) as src:
        proc = subprocess.Popen([sys.executable, str(tool), "--port", str(src.address[1]), "--duration", "60"],
                                stderr=subprocess.PIPE, text=True)
        drain(src, 5, tries=5000)  # it is sending
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130 and "sent" in err and "Traceback" not in err, err
