"""Hand pose sources: a UDP tracker bridge, a CSV replay and a simulated hand.

Every source answers ``read()`` without blocking with the newest
:class:`PoseSample` it has, or ``None`` if it has never had one. When no new
data has arrived, ``read()`` returns the same sample again; its timestamp then
ages, and :class:`~cohaptics.mocap.guard.SampleGuard` declares it stale. A
source never invents a fresh sample and never reports "no hand" as "hand far
away".

Timestamps (``PoseSample.t``) are seconds on the consumer's clock (by default
``time.monotonic``), so the guard can compare them with "now".

UDP packet formats
------------------
protocol/PROTOCOL.md, "Pose stream", specifies them all for implementers
(byte order, floats, quaternion order, units, the timestamp, the order of
checks, the echo); protocol/pose_vectors.json has golden vectors.

``CHP3`` (authenticated, 81 bytes; code in :mod:`cohaptics.mocap.pose_auth`)
is what a source with a tracker key takes, and a key is required whenever
the source binds anything but loopback. It is ``CHP2``'s fields (magic,
sender id, counter, timestamp, pose, tracker id) plus the echo of the
receiver's newest signed ``CHC3`` challenge, under an HMAC-SHA256 tag; the
echo bounds every pose's true age (:mod:`cohaptics.freshness`). ``CHP2``
(69 bytes, no echo) is taken only with ``freshness=None``, on loopback.
The key is the tracker bridge's 32-byte secret from the key store
(``cohaptics keys tracker new NAME``).

``CHP1`` (unauthenticated, loopback only unless the user opts out loudly):
one pose per datagram, little-endian, no padding::

    offset size type      field
    0      4    bytes     magic b"CHP1"
    4      4    u32       sequence number (wraps at 2**32)
    8      8    f64       timestamp, seconds, sender's monotonic clock
    16     12   3 x f32   position x, y, z in metres, tracker frame
    28     16   4 x f32   orientation quaternion w, x, y, z (tracker frame)
    44     1    u8        tracker id (optional)

A datagram is exactly 44 bytes (no tracker id) or 45 bytes (with tracker id).
Any other size or a wrong magic is malformed: it is counted and is a fault.
A bridge that has lost tracking sends NaN in the position (or stops sending);
it never repeats the last good pose as if it were new. How the receiver
checks counters, senders and floods: see UdpPoseSource.
"""

from __future__ import annotations

import abc
import ipaddress
import math
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from cohaptics.mocap.csvtable import number, read_table

from cohaptics.freshness import EchoClock, FreshnessPolicy
from cohaptics.timing import RATE_HZ

from ._errors import PoseSourceError
from .pose_auth import PoseAuthError, TrackerKey, decode_signed, decode_signed3, encode_challenge, wall_us

__all__ = [
    "PACKET_MAGIC",
    "PACKET_SIZE",
    "PACKET_SIZE_WITH_ID",
    "PoseSample",
    "PoseSource",
    "PoseSourceError",
    "ReplaySource",
    "SOURCE_FAULT_CODES",
    "SourceFault",
    "SimulatedHandSource",
    "UdpPoseSource",
    "UdpStats",
    "decode_packet",
    "encode_packet",
]

Clock = Callable[[], float]

PACKET_MAGIC = b"CHP1"
_PACKET = struct.Struct("<4sId3f4f")
_PACKET_ID = struct.Struct("<4sId3f4fB")
PACKET_SIZE = _PACKET.size  # 44
PACKET_SIZE_WITH_ID = _PACKET_ID.size  # 45

# What UdpPoseSource.take_fault() may report; the guard stops the robot on each.
SOURCE_FAULT_CODES = ("malformed", "bad_mac", "other_sender", "second_sender", "seq_jump", "replay", "flood",
                      "no_echo", "slow_echo",  # CHP3: the age bound is lost (cohaptics.freshness)
                      # vendor sources (cohaptics.mocap.bodies):
                      "frame_drop", "restart", "disconnected", "body_lost")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PoseSample:
    """One tracker sample.

    t: seconds on the consumer's clock. position: (3,) metres.
    orientation: (4,) quaternion w, x, y, z, or None if the source has none.
    id: tracker id if known. source_t: the sender's own timestamp (UDP).
    seq: the sender's sequence number (UDP).
    Arrays are stored as read-only float64 copies.
    """

    t: float
    position: np.ndarray
    orientation: np.ndarray | None = None
    id: int | None = None
    source_t: float | None = None
    seq: int | None = None

    def __post_init__(self) -> None:
        p = np.array(self.position, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            raise ValueError("PoseSample.position must have 3 elements, got %d" % p.size)
        object.__setattr__(self, "position", _readonly(p))
        object.__setattr__(self, "t", float(self.t))
        if self.orientation is not None:
            q = np.array(self.orientation, dtype=np.float64).reshape(-1)
            if q.shape != (4,):
                raise ValueError("PoseSample.orientation must have 4 elements (w, x, y, z), got %d" % q.size)
            object.__setattr__(self, "orientation", _readonly(q))


class PoseSource(abc.ABC):
    """Interface of every pose source (also a context manager)."""

    @abc.abstractmethod
    def read(self) -> PoseSample | None:
        """Newest sample, without blocking; None if none has arrived yet."""

    def take_fault(self) -> "SourceFault | None":
        """The first fault seen on the input since the last call (and clear it), or None.

        A fault means the input was attacked or broken; HandTracker hands it
        to the guard, which stops the robot. Sources that cannot fault keep
        this default.
        """
        return None

    def close(self) -> None:
        """Release resources; read() must not be called afterwards."""

    def __enter__(self) -> "PoseSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- UDP


def encode_packet(seq: int, t: float, position, orientation=(1.0, 0.0, 0.0, 0.0),
                  tracker_id: int | None = None) -> bytes:
    """Build one ``CHP1`` datagram (see the module docstring)."""
    x, y, z = (float(v) for v in position)
    qw, qx, qy, qz = (float(v) for v in orientation)
    seq &= 0xFFFFFFFF
    if tracker_id is None:
        return _PACKET.pack(PACKET_MAGIC, seq, float(t), x, y, z, qw, qx, qy, qz)
    if not 0 <= tracker_id <= 255:
        raise ValueError("tracker_id must be 0..255, got %r" % (tracker_id,))
    return _PACKET_ID.pack(PACKET_MAGIC, seq, float(t), x, y, z, qw, qx, qy, qz, tracker_id)


def decode_packet(data: bytes) -> tuple[int, float, np.ndarray, np.ndarray, int | None]:
    """Parse one datagram into (seq, timestamp, position, quaternion, tracker_id).

    Raises PoseSourceError for a wrong size or magic.
    """
    n = len(data)
    if n == PACKET_SIZE:
        fields = _PACKET.unpack(data)
        tid = None
    elif n == PACKET_SIZE_WITH_ID:
        fields = _PACKET_ID.unpack(data)
        tid = fields[10]
    else:
        raise PoseSourceError("packet is %d bytes, expected %d or %d" % (n, PACKET_SIZE, PACKET_SIZE_WITH_ID))
    if fields[0] != PACKET_MAGIC:
        raise PoseSourceError("bad magic %r, expected %r" % (fields[0], PACKET_MAGIC))
    pos = np.array(fields[3:6], dtype=np.float64)
    quat = np.array(fields[6:10], dtype=np.float64)
    return fields[1], fields[2], pos, quat, tid


@dataclass(frozen=True)
class SourceFault:
    """A fault the source saw on its input; the guard turns it into a protective stop.

    code: one of SOURCE_FAULT_CODES. reason: one line for people.
    """

    code: str
    reason: str


@dataclass
class UdpStats:
    """Counters of a UdpPoseSource (all datagrams, including dropped ones)."""

    received: int = 0
    accepted: int = 0
    malformed: int = 0  # wrong size or magic (a CHP1 packet where CHP2 is required, too)
    dropped_old: int = 0  # counter not newer than the last accepted one (duplicate, reorder, replay)
    other_id: int = 0  # valid packet from a tracker id we do not follow
    restarts: int = 0  # the stream re-synchronised on a new sequence after RESYNC_AFTER packets
    bad_mac: int = 0  # CHP2 tag did not verify
    other_sender: int = 0  # CHP2 packet signed with another tracker key's id
    second_sender: int = 0  # packet from another address than the locked sender
    jumps: int = 0  # counter ahead of the stream by more than the window
    stale_counter: int = 0  # CHP2 counter too far from this host's wall clock
    floods: int = 0  # reads that hit MAX_PACKETS_PER_READ
    challenges: int = 0  # CHP3: CHC3 challenges sent
    echoes: int = 0  # CHP3: challenges answered in time
    no_echo: int = 0  # CHP3: reads while a challenge went unanswered (latched until a good echo)
    slow_echo: int = 0  # CHP3: reads while the last echo came back too late (latched likewise)
    unbounded: int = 0  # CHP3: valid packets before the first echo: age unknown, not used
    last_error: str | None = field(default=None)


DEFAULT_FRESHNESS = FreshnessPolicy.for_period(1.0 / RATE_HZ)  # the bounds at the paper's 100 Hz


def _nonzero_id() -> bytes:
    import secrets

    while True:
        rid = secrets.token_bytes(4)
        if any(rid):
            return rid


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class UdpPoseSource(PoseSource):
    """Receives ``CHP3`` (with ``key``) or ``CHP1`` datagrams on a UDP port.

    host: address to bind, loopback by default. Any other address accepts
    poses from the network and needs ``key`` (a TrackerKey): it is refused
    unless ``insecure_unauthenticated=True`` (the CLI's loudly named
    ``--insecure-unauthenticated-poses``). With a key only valid CHP3 packets
    of that key count; without one, only CHP1. port 0 picks a free port.

    freshness (with ``key``): the age bound (cohaptics.freshness). The
    source challenges its sender every ``interval`` with a signed CHC3 nonce
    and stamps every sample with the earliest time it can have been made
    (``EchoClock.earliest`` of the sender's timestamp, at most ``clock()``),
    so the guard's age check (``max_age``, the policy's) bounds the true
    age. A missing or slow echo is a fault (``no_echo``, ``slow_echo``);
    packets before the first echo are not used (age unknown). Only CHP3 is
    taken. ``freshness=None`` takes the older CHP2 instead, receive-stamped:
    a relay can then delay every pose unseen, so it is refused unless the
    source binds loopback.

    timestamps (without freshness): "receive" (default) stamps each sample
    with ``clock()`` when read() takes it off the socket; "source" uses the
    sender's timestamp as is (only valid when the sender stamps with this
    host's monotonic clock).

    tracker_id: if set, packets of other ids are ignored (not a fault).

    Every datagram is checked, in order: format and MAC, sender address,
    counter. Anything but the next packet of the one sender is a fault
    reported by :meth:`take_fault` (see SOURCE_FAULT_CODES), which the guard
    turns into a protective stop; a faulty packet never becomes the newest
    sample nor the reference of the counter check. The counter check: CHP1
    sequence numbers must advance by 1..SEQ_WINDOW; a CHP2 counter must
    increase, lie within ``max_skew`` seconds of ``wall()``, and may not run
    ahead of the host clock by more than COUNTER_SLACK_S beyond the least
    delayed packet so far (so a sender pause, or packets queued while the
    host was busy, are fine, and a jump ahead is not). After
    RESYNC_AFTER consecutive faulty packets that continue each other and no
    good packet in between (a restarted bridge), the stream re-synchronises;
    a CHP2 stream only forwards, so a replay never re-synchronises it. The
    first sender address is locked; another is accepted only after the locked
    one has been silent for PEER_RELEASE_S (the guard has stopped the robot
    for stale samples long before). read() takes at most MAX_PACKETS_PER_READ
    datagrams; hitting the bound is a "flood" fault.
    """

    MAX_PACKETS_PER_READ = 64  # 12x the 5 packets a 500 Hz bridge sends per 10 ms cycle
    SEQ_WINDOW = 4  # CHP1: up to 3 lost packets in a row
    COUNTER_SLACK_S = 0.05  # CHP2: jitter of the sender's stamping and of loopback/LAN delivery
    RESYNC_AFTER = 3
    PEER_RELEASE_S = 0.5

    def __init__(self, port: int, host: str = "127.0.0.1", *, timestamps: str = "receive",
                 tracker_id: int | None = None, clock: Clock = time.monotonic, key: TrackerKey | None = None,
                 insecure_unauthenticated: bool = False, max_skew: float = 2.0,
                 wall: Clock = time.time, freshness: FreshnessPolicy | None = DEFAULT_FRESHNESS) -> None:
        if timestamps not in ("receive", "source"):
            raise PoseSourceError("timestamps must be 'receive' or 'source', got %r" % (timestamps,))
        if not 0 <= int(port) <= 65535:
            raise PoseSourceError("UDP port must be 0..65535, got %r" % (port,))
        if not max_skew > 0:
            raise PoseSourceError("max_skew must be > 0 s, got %r" % (max_skew,))
        if key is None and not insecure_unauthenticated and not _is_loopback(host):
            raise PoseSourceError(
                "refusing unauthenticated hand poses from the network on %s:%s: create a tracker key with "
                "'cohaptics keys tracker new NAME' and pass --tracker NAME, or bind 127.0.0.1 "
                "(--insecure-unauthenticated-poses accepts spoofable poses)" % (host, port))
        if key is not None and freshness is None and not _is_loopback(host):
            raise PoseSourceError(
                "refusing CHP2 hand poses from the network on %s:%s: their age cannot be bounded (a relay could "
                "delay every pose unseen); keep the default freshness and run a CHP3 bridge" % (host, port))
        self._clock, self._wall = clock, wall
        self.freshness = freshness if key is not None else None
        self._receiver_id = _nonzero_id()
        self._challenge_ctr = 0
        self._echo = EchoClock(self.freshness) if self.freshness is not None else None
        self._stamp_ref: tuple[float, float] | None = None  # (sender ts, stamp) of the last stamped pose
        self._timestamps = timestamps
        self._tracker_id = tracker_id
        self._key = key
        self._max_skew_us = float(max_skew) * 1e6
        self._last_seq: int | None = None
        # CHP2: the largest "counter time - host read time" seen, i.e. the sender's
        # clock offset as shown by its least delayed packet. Queued packets only
        # lower that difference; a counter that jumps ahead raises it.
        self._lead = 0.0
        self._cand: tuple[int, int, float] | None = None  # (counter, count, lead) of a possible re-sync
        self._peer: tuple | None = None
        self._peer_t = -math.inf
        self._fault: SourceFault | None = None
        self._latest: PoseSample | None = None
        self.stats = UdpStats()
        self._sock: socket.socket | None = self._bind(host, int(port))

    @staticmethod
    def _bind(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as e:
            sock.close()
            raise PoseSourceError("cannot listen on UDP %s:%s (%s); pick another port or stop the other listener"
                                  % (host, port, e.strerror or e)) from None
        sock.setblocking(False)
        return sock

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        if self._sock is None:
            raise PoseSourceError("UDP source is closed")
        return self._sock.getsockname()[:2]

    @property
    def max_age(self) -> float | None:
        """The oldest a sample may be (the freshness policy's), None without one."""
        return None if self.freshness is None else self.freshness.max_age

    @property
    def echo(self) -> EchoClock | None:
        """The round-trip state of the CHP3 sender (None without freshness)."""
        return self._echo

    @property
    def authenticated(self) -> bool:
        """Whether only packets signed with a tracker key are accepted (CHP3; CHP2 without freshness)."""
        return self._key is not None

    def take_fault(self) -> SourceFault | None:
        f, self._fault = self._fault, None
        return f

    def _report(self, counter: str, code: str, reason: str) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.last_error = reason
        if self._fault is None:  # the first fault of a read names it
            self._fault = SourceFault(code, reason)

    def _decode(self, data: bytes):
        """(counter, ts, pos, quat, tid, echo) or None after reporting the fault;
        echo is the CHP3 (receiver id, nonce), else None."""
        try:
            if self._echo is not None:
                p = decode_signed3(data, self._key)
                return p.counter, p.t, p.position, p.orientation, p.tracker_id, (p.receiver, p.nonce)
            if self._key is not None:
                return decode_signed(data, self._key) + (None,)
            return decode_packet(data) + (None,)
        except PoseAuthError as e:
            counter = {"bad_mac": "bad_mac", "other_sender": "other_sender"}.get(e.code, "malformed")
            self._report(counter, e.code, "%s: %s" % (e.code, e))
        except PoseSourceError as e:
            self._report("malformed", "malformed", "malformed: %s" % e)
        return None

    def _peer_ok(self, addr: tuple, now: float) -> bool:
        if self._peer is None or addr == self._peer or now - self._peer_t > self.PEER_RELEASE_S:
            if addr != self._peer and self._echo is not None:  # a new path: nothing known of its delay
                self._echo, self._stamp_ref = EchoClock(self.freshness), None
            self._peer, self._peer_t = addr, now
            return True
        self._report("second_sender", "second_sender", "second_sender: pose packet from %s:%s while %s:%s is "
                     "the tracker" % (addr[0], addr[1], self._peer[0], self._peer[1]))
        return False

    def _follows(self, prev: int, lead: float, ctr: int, now: float) -> bool:
        """Whether ``ctr``, read at host time ``now``, continues a line whose last
        counter is ``prev`` (and, CHP2, whose lead is ``lead``)."""
        if self._key is None:
            return 0 < (ctr - prev) & 0xFFFFFFFF <= self.SEQ_WINDOW
        return prev < ctr and ctr / 1e6 - now <= lead + self.COUNTER_SLACK_S

    def _in_line(self, ctr: int, now: float) -> bool:
        """The counter check (see the class docstring); reports the fault if not."""
        if self._key is not None and abs(ctr - self._wall() * 1e6) > self._max_skew_us:
            self._report("stale_counter", "replay", "replay: pose counter is %.1f s off this host's clock "
                         "(old recording, or the clocks differ by more than %.1f s)"
                         % ((ctr - self._wall() * 1e6) / 1e6, self._max_skew_us / 1e6))
            return False
        lead = ctr / 1e6 - now
        if self._last_seq is None or self._follows(self._last_seq, self._lead, ctr, now):
            self._cand = None
            self._lead = lead if self._last_seq is None else max(self._lead, lead)
            return True
        if self._key is None:
            d = (ctr - self._last_seq) & 0xFFFFFFFF
            behind = d == 0 or d >= 0x80000000
        else:
            behind = ctr <= self._last_seq
        # A restarted bridge re-synchronises; a CHP2 stream never goes back (replay).
        can_resync = not (behind and self._key is not None)
        c = self._cand
        if can_resync and c is not None and self._follows(c[0], c[2], ctr, now):
            self._cand = (ctr, c[1] + 1, max(c[2], lead))
        else:
            self._cand = (ctr, 1, lead) if can_resync else None
        if self._cand is not None and self._cand[1] >= self.RESYNC_AFTER:
            self.stats.restarts += 1
            self._lead = self._cand[2]
            self._cand = None
            return True
        if behind:
            self._report("dropped_old", "replay", "replay: pose counter %d is not newer than %d (duplicate, "
                         "reordered or replayed packet)" % (ctr, self._last_seq))
        else:
            self._report("jumps", "seq_jump", "seq_jump: pose counter jumped from %d to %d (a second sender?)"
                         % (self._last_seq, ctr))
        return False

    def _handle(self, data: bytes, addr: tuple, now: float) -> None:
        self.stats.received += 1
        fields = self._decode(data)
        if fields is None or not self._peer_ok(addr, now):
            return
        ctr, ts, pos, quat, tid, echo = fields
        if not self._in_line(ctr, now):
            return
        self._last_seq = ctr
        t = ts if self._timestamps == "source" else now
        if self._echo is not None:
            if echo[0] == self._receiver_id and self._echo.echo(echo[1], ts, now):
                self.stats.echoes += 1
            t = self._stamp(ts, now)
            if t is None:
                self.stats.unbounded += 1
                return
        if self._tracker_id is not None and tid != self._tracker_id:
            self.stats.other_id += 1
            return
        self.stats.accepted += 1
        self._latest = PoseSample(t, pos, quat, tid, ts, ctr)

    def _stamp(self, ts: float, now: float) -> float | None:
        """CHP3: the earliest time a pose stamped ``ts`` can have been made, or None.

        The echo's bound, raised to the last stamp plus the sender time since
        (less drift): this pose came later (the counter says so), so that is
        a lower bound too, and the stamps never go back when a new echo
        loosens the offset bound (the guard would call it out of order)."""
        made = self._echo.earliest(ts)
        if made is None:
            return None
        ref = self._stamp_ref
        if ref is not None and ts > ref[0]:
            made = max(made, ref[1] + (ts - ref[0]) * (1.0 - self.freshness.drift))
        t = min(made, now)
        self._stamp_ref = (ts, t)
        return t

    def _challenge(self, now: float) -> None:
        """CHP3: challenge the sender when due, and report a lost age bound."""
        if self._peer is not None:
            nonce = self._echo.challenge(now)  # issued before it is sent: the round trip can only be longer
            if nonce is not None:
                self._challenge_ctr = max(self._challenge_ctr + 1, wall_us(self._wall))
                try:
                    self._sock.sendto(encode_challenge(self._key, self._receiver_id, self._challenge_ctr, nonce),
                                      self._peer)
                    self.stats.challenges += 1
                except OSError as e:  # no route, full buffer: the echo will be missing, which is a fault
                    self.stats.last_error = str(e)
        fault = self._echo.fault(now)
        if fault is not None:
            self._report(fault.code, fault.code, fault.reason)

    def read(self) -> PoseSample | None:
        if self._sock is None:
            raise PoseSourceError("UDP source is closed")
        now = self._clock()
        for _ in range(self.MAX_PACKETS_PER_READ):
            try:
                data, addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP errors on some platforms: not data
                self.stats.last_error = str(e)
                break
            self._handle(data, addr, now)
        else:  # more may be waiting: the newest sample is not known
            self._report("floods", "flood", "flood: more than %d datagrams waited on the pose port in one cycle"
                         % self.MAX_PACKETS_PER_READ)
        if self._echo is not None:
            self._challenge(now)
        return self._latest

    _FAULT_STATS = ("bad_mac", "other_sender", "second_sender", "jumps", "dropped_old", "stale_counter", "malformed",
                    "floods", "no_echo", "slow_echo")

    def summary(self) -> str:
        """One line for the run summary: what the source saw; faults stopped the robot."""
        st = self.stats
        faults = ", ".join("%s %d" % (k, getattr(st, k)) for k in self._FAULT_STATS if getattr(st, k))
        line = "pose stream: %d datagrams, %d accepted; faults: %s" % (st.received, st.accepted, faults or "none")
        if self._echo is None:
            return line
        rtt = "-" if self._echo.rtt is None else "%.1f ms" % (self._echo.rtt * 1e3)
        return "%s; CHP3 echoes %d of %d challenges (last round trip %s), %d poses before the first echo" % (
            line, st.echoes, st.challenges, rtt, st.unbounded)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


# ------------------------------------------------------------------------ replay

_POS_COLS = ("t", "x", "y", "z")
_QUAT_COLS = ("qw", "qx", "qy", "qz")


class ReplaySource(PoseSource):
    """Plays back a CSV recording against a clock.

    The file has a header naming at least ``t,x,y,z`` (seconds, metres) and
    optionally all of ``qw,qx,qy,qz`` and ``id``; names are case-insensitive,
    other columns are ignored, blank lines and lines starting with ``#`` are
    skipped. ``t`` must strictly increase. ``nan`` is accepted as a value and
    replayed as is (a recorded tracking loss), so the guard sees it.

    Playback starts at the first read() (or at start()): the first row is due
    at once and row i at ``t_i - t_0`` later on ``clock``. Sample timestamps are
    mapped into the clock's domain, so a gap in the recording shows up as stale
    data. After the last row, read() keeps returning it (it goes stale) unless
    ``loop`` is set.
    """

    def __init__(self, path: str | Path, *, clock: Clock = time.monotonic, loop: bool = False) -> None:
        self._path = Path(path)
        self._clock = clock
        self._loop = loop
        self._t, self._pos, self._quat, self._ids = self._load(self._path)
        self._start: float | None = None
        self._index = -1
        self._cycle = 0
        self._latest: PoseSample | None = None

    @staticmethod
    def _load(path: Path):
        name = str(path)
        hline, cols, rows = read_table(path, _POS_COLS, "t,x,y,z[,qw,qx,qy,qz]", PoseSourceError, "rows")
        have_q = [c for c in _QUAT_COLS if c in cols]
        if have_q and len(have_q) != 4:
            raise PoseSourceError("%s line %d: quaternion needs all of qw,qx,qy,qz, found only %s"
                                  % (name, hline, ",".join(have_q)))
        want = list(_POS_COLS) + (list(_QUAT_COLS) if have_q else [])
        idx = [cols.index(c) for c in want]
        id_idx = cols.index("id") if "id" in cols else None
        data = []
        ids = []
        prev_t = -math.inf
        for lineno, row in rows:
            vals = [number(row, j, c, name, lineno, PoseSourceError) for c, j in zip(want, idx)]
            t = vals[0]
            if not math.isfinite(t):
                raise PoseSourceError("%s line %d: timestamp t must be finite, got %r" % (name, lineno, row[idx[0]]))
            if t <= prev_t:
                raise PoseSourceError("%s line %d: timestamps must strictly increase (t=%g after %g)"
                                      % (name, lineno, t, prev_t))
            prev_t = t
            if id_idx is not None:
                s = row[id_idx].strip()
                try:
                    ids.append(int(s) if s else None)
                except ValueError:
                    raise PoseSourceError("%s line %d: id is not an integer: %r" % (name, lineno, s)) from None
            else:
                ids.append(None)
            data.append(vals)
        if not data:
            raise PoseSourceError("%s: header but no data rows" % name)
        arr = np.asarray(data, dtype=np.float64)
        quat = arr[:, 4:8] if have_q else None
        return arr[:, 0], arr[:, 1:4], quat, ids

    @property
    def duration(self) -> float:
        """Seconds from the first to the last row."""
        return float(self._t[-1] - self._t[0])

    @property
    def finished(self) -> bool:
        """True once the last row has been played (never when looping)."""
        return not self._loop and self._index == len(self._t) - 1

    def start(self) -> None:
        """Start (or restart) playback now."""
        self._start = self._clock()
        self._index = -1
        self._cycle = 0
        self._latest = None

    def read(self) -> PoseSample | None:
        if self._start is None:
            self.start()
        now = self._clock()
        t0 = self._t[0]
        # A loop lasts one recording plus one mean sample period, so the last
        # and first rows do not share a time.
        n = len(self._t)
        period = self.duration + (self.duration / (n - 1) if n > 1 else 1.0)
        elapsed = now - self._start
        cycle = 0
        if self._loop and elapsed >= period:
            cycle = int(elapsed // period)
            elapsed -= cycle * period
        # 1 ns slack so float rounding of "clock - start" never delays a row.
        i = int(np.searchsorted(self._t - t0, elapsed + 1e-9, side="right")) - 1
        if i < 0:
            return self._latest
        if i != self._index or cycle != self._cycle:
            self._index, self._cycle = i, cycle
            q = None if self._quat is None else self._quat[i]
            t = self._start + cycle * period + (self._t[i] - t0)
            self._latest = PoseSample(t, self._pos[i], q, self._ids[i])
        return self._latest


# ---------------------------------------------------------------------- sim hand


class SimulatedHandSource(PoseSource):
    """A simple simulated hand in the robot base frame, sampled like a tracker.

    mode "circle": a horizontal circle of ``radius`` around ``center`` taking
    ``circle_period`` seconds. "walk": a seeded, bounded random walk (an
    Ornstein-Uhlenbeck velocity, ``speed`` m/s typical, kept inside a cube of
    half-size ``extent`` around ``center``). "static": the hand rests at
    ``center``. Samples are produced on the tracker grid (``period``, 2 ms by
    default) at the clock's current time, so reading twice within one period
    returns the same sample. The walk is deterministic for a seed and a
    sequence of read times. Orientation is identity. This is a test and demo
    source; the worker model of the experiments lives elsewhere.
    """

    MODES = ("circle", "walk", "static")
    _MAX_STEPS_PER_READ = 10000  # after a longer pause the walk restarts its velocity

    def __init__(self, mode: str = "walk", *, clock: Clock = time.monotonic, seed: int = 0,
                 center=(0.6, 0.0, 0.2), radius: float = 0.15, circle_period: float = 4.0,
                 speed: float = 0.3, extent: float = 0.25, period: float = 0.002) -> None:
        if mode not in self.MODES:
            raise PoseSourceError("unknown sim mode %r; use one of %s" % (mode, ", ".join(self.MODES)))
        if period <= 0 or circle_period <= 0 or extent <= 0 or speed < 0 or radius < 0:
            raise PoseSourceError("sim hand: period, circle_period and extent must be > 0, speed and radius >= 0")
        self.mode = mode
        self._clock = clock
        self._center = np.asarray(center, dtype=np.float64).reshape(3)
        self._radius = float(radius)
        self._circle_period = float(circle_period)
        self._speed = float(speed)
        self._extent = float(extent)
        self._period = float(period)
        self._rng = np.random.default_rng(seed)
        self._k: int | None = None  # index of the last produced tracker tick
        self._pos = self._center.copy()
        self._vel = np.zeros(3)
        self._latest: PoseSample | None = None
        self._identity = np.array([1.0, 0.0, 0.0, 0.0])

    def _circle(self, t: float) -> np.ndarray:
        a = 2.0 * math.pi * t / self._circle_period
        return self._center + self._radius * np.array([math.cos(a), math.sin(a), 0.0])

    def _walk_step(self) -> None:
        dt = self._period
        theta = 2.0  # 1/s: velocity correlation time 0.5 s
        sigma = self._speed * math.sqrt(2.0 * theta)
        self._vel += -theta * self._vel * dt + sigma * math.sqrt(dt) * self._rng.standard_normal(3)
        self._pos += self._vel * dt
        # Reflect at the walls of the box so the hand stays in the workspace.
        lo, hi = self._center - self._extent, self._center + self._extent
        below, above = self._pos < lo, self._pos > hi
        self._pos = np.where(below, 2 * lo - self._pos, np.where(above, 2 * hi - self._pos, self._pos))
        self._vel = np.where(below | above, -self._vel, self._vel)

    def read(self) -> PoseSample | None:
        k = math.floor(self._clock() / self._period)
        if k == self._k:
            return self._latest
        if self.mode == "walk":
            if self._k is None or k < self._k or k - self._k > self._MAX_STEPS_PER_READ:
                self._vel[:] = 0.0
                self._walk_step()
            else:
                for _ in range(k - self._k):
                    self._walk_step()
            pos = self._pos
        elif self.mode == "circle":
            pos = self._circle(k * self._period)
        else:
            pos = self._center
        self._k = k
        self._latest = PoseSample(k * self._period, pos, self._identity)
        return self._latest
