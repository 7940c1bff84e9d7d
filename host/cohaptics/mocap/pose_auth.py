"""Authenticated hand poses: the ``CHP3`` (and ``CHP2``) UDP packets, the
``CHC3`` challenge, tracker keys, a signer and the bridge's sender.

A hand pose moves the robot, so a pose from the network is accepted only
with a MAC under a key shared by the tracker bridge and this host (one key
per tracker bridge, kept in the key store's ``trackers`` namespace; see
``cohaptics keys tracker new``). Threat model: protocol/PROTOCOL.md,
Security, "Pose stream".

The formats are specified for implementers in protocol/PROTOCOL.md, "Pose
stream" (golden vectors: protocol/pose_vectors.json); this module is
their code. ``CHP3`` adds the echo: the receiver challenges the bridge with
a signed nonce (``CHC3``), the bridge copies it into its next poses, and the
round trip bounds the true age of every pose (:mod:`cohaptics.freshness`).
``CHP2`` has no echo: its age cannot be bounded against a relay that
forwards it later, so receivers take it only when told to (loopback). The
counter is wall-clock based so that a restarted bridge continues above its
old values without any state, and so that the receiver can refuse a
recording replayed after the receiver itself restarted (the counter must be
within ``max_skew`` of its own wall clock).
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np
from cryptography.hazmat.primitives import constant_time, hashes, hmac

from cohaptics.freshness import NONCE_LEN, EchoResponder

from ._errors import PoseSourceError

__all__ = [
    "CHALLENGE_MAGIC",
    "CHALLENGE_SIZE",
    "MAGIC",
    "MAGIC3",
    "NO_RECEIVER",
    "PACKET_SIZE",
    "PACKET3_SIZE",
    "Pose3",
    "PoseSender",
    "TAG_LEN",
    "PoseAuthError",
    "PoseSigner",
    "TrackerKey",
    "decode_challenge",
    "decode_signed",
    "decode_signed3",
    "encode_body",
    "encode_challenge",
    "encode_signed",
    "encode_signed3",
]

MAGIC = b"CHP2"
ID_LEN = 4
KEY_LEN = 32
TAG_LEN = 16
_LABEL = b"CHP2-pose"
_BODY = struct.Struct("<4s4sQd3f4fB")
BODY_SIZE = _BODY.size  # 53
PACKET_SIZE = BODY_SIZE + TAG_LEN  # 69
_U64 = (1 << 64) - 1

MAGIC3 = b"CHP3"
_LABEL3 = b"CHP3-pose"
_BODY3 = struct.Struct("<4s4sQd3f4fB4s%ds" % NONCE_LEN)  # CHP2's body, then receiver id and nonce echoed
BODY3_SIZE = _BODY3.size  # 65
PACKET3_SIZE = BODY3_SIZE + TAG_LEN  # 81
NO_RECEIVER = bytes(ID_LEN)  # receiver id of a CHP3 packet that echoes nothing
NO_NONCE = bytes(NONCE_LEN)

CHALLENGE_MAGIC = b"CHC3"
_LABEL_CHALLENGE = b"CHP3-challenge"
_CHALLENGE = struct.Struct("<4s4s4sQ%ds" % NONCE_LEN)  # magic, sender id, receiver id, counter, nonce
CHALLENGE_BODY_SIZE = _CHALLENGE.size  # 28
CHALLENGE_SIZE = CHALLENGE_BODY_SIZE + TAG_LEN  # 44


class PoseAuthError(PoseSourceError):
    """A pose packet failed authentication. ``code``: malformed, other_sender or bad_mac."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class TrackerKey:
    """A tracker bridge's identity: 4-byte id, 32-byte secret, a name for people."""

    id: bytes
    secret: bytes
    name: str = ""

    def __post_init__(self) -> None:
        if len(self.id) != ID_LEN or len(self.secret) != KEY_LEN:
            raise PoseSourceError("a tracker key is a %d-byte id and a %d-byte secret" % (ID_LEN, KEY_LEN))

    @classmethod
    def generate(cls, name: str = "") -> "TrackerKey":
        """A fresh key from the OS's CSPRNG."""
        return cls(secrets.token_bytes(ID_LEN), secrets.token_bytes(KEY_LEN), name)

    def to_bytes(self) -> bytes:
        return self.id + self.secret

    @classmethod
    def from_bytes(cls, data: bytes, name: str = "") -> "TrackerKey":
        return cls(bytes(data[:ID_LEN]), bytes(data[ID_LEN:]), name)

    def key_file(self) -> str:
        """The bridge's key file content: ``{"id": .., "key": .., "name": ..}`` (JSON)."""
        return json.dumps({"id": self.id.hex(), "key": self.secret.hex(), "name": self.name})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TrackerKey":
        """Read a key file written from :meth:`key_file`; PoseSourceError if unusable."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            return cls(bytes.fromhex(data["id"]), bytes.fromhex(data["key"]), str(data.get("name", "")))
        except OSError as e:
            raise PoseSourceError("cannot read tracker key file %s: %s" % (path, e.strerror or e)) from None
        except (ValueError, KeyError, TypeError, UnicodeDecodeError, PoseSourceError):
            raise PoseSourceError("%s is not a tracker key file: create one with "
                                  "'cohaptics keys tracker new NAME --out FILE'" % path) from None


def _tag(secret: bytes, body: bytes, label: bytes = _LABEL) -> bytes:
    h = hmac.HMAC(secret, hashes.SHA256())
    h.update(label)
    h.update(body)
    return h.finalize()[:TAG_LEN]


def _describe(data: bytes, expected: bytes) -> str:
    head = bytes(data[:4])
    if head == b"CHP1":
        return "a CHP1 packet (unauthenticated)"
    if head == MAGIC and expected == MAGIC3:
        return ("a CHP2 packet (no echo, so its age cannot be bounded: update the bridge; "
                "tools/udp_pose_sender.py and tools/antilatency_bridge.py speak CHP3)")
    return "%d bytes" % len(data)


def _verified_body(data: bytes, key: TrackerKey, magic: bytes, size: int, label: bytes, id_at: int = 4) -> bytes:
    """The signed bytes of ``data`` after the checks every signed format shares,
    in this order: size and magic (``malformed``), the key id at ``id_at``
    (``other_sender``), the tag (``bad_mac``). Nothing is parsed before them."""
    name = magic.decode("ascii")
    if len(data) != size or data[:4] != magic:
        raise PoseAuthError("pose packet is %s, expected a %d-byte %s packet" % (_describe(data, magic), size, name),
                            "malformed")
    body, tag = bytes(data[:size - TAG_LEN]), bytes(data[size - TAG_LEN:])
    if body[id_at:id_at + ID_LEN] != key.id:
        raise PoseAuthError("%s from sender id %s, expected %s" % (name, body[id_at:id_at + ID_LEN].hex(),
                                                                  key.id.hex()), "other_sender")
    if not constant_time.bytes_eq(_tag(key.secret, body, label), tag):
        raise PoseAuthError("%s with a bad MAC (forged, corrupted or another key)" % name, "bad_mac")
    return body


def encode_body(sender_id: bytes, counter: int, t: float, position: Sequence[float],
                orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0), tracker_id: int = 0) -> bytes:
    """The 53 signed bytes of a CHP2 packet (without the tag)."""
    if not 0 <= tracker_id <= 255:
        raise ValueError("tracker_id must be 0..255, got %r" % (tracker_id,))
    x, y, z = (float(v) for v in position)
    qw, qx, qy, qz = (float(v) for v in orientation)
    return _BODY.pack(MAGIC, bytes(sender_id), counter & _U64, float(t), x, y, z, qw, qx, qy, qz, tracker_id)


def encode_signed(key: TrackerKey, counter: int, t: float, position: Sequence[float],
                  orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0), tracker_id: int = 0) -> bytes:
    """One complete CHP2 datagram (see the module docstring)."""
    body = encode_body(key.id, counter, t, position, orientation, tracker_id)
    return body + _tag(key.secret, body)


def decode_signed(data: bytes, key: TrackerKey) -> tuple[int, float, np.ndarray, np.ndarray, int]:
    """Verify and parse one CHP2 datagram into (counter, timestamp, position, quaternion, tracker_id).

    Raises PoseAuthError: ``malformed`` (size or magic), ``other_sender``
    (another key's id) or ``bad_mac``. Nothing is parsed before the tag checks.
    """
    f = _BODY.unpack(_verified_body(data, key, MAGIC, PACKET_SIZE, _LABEL))
    return f[2], f[3], np.array(f[4:7], dtype=np.float64), np.array(f[7:11], dtype=np.float64), f[11]


class Pose3(NamedTuple):
    """One verified CHP3 pose. receiver: the id whose nonce it echoes (NO_RECEIVER: none)."""

    counter: int
    t: float
    position: np.ndarray
    orientation: np.ndarray
    tracker_id: int
    receiver: bytes
    nonce: bytes


def encode_signed3(key: TrackerKey, counter: int, t: float, position: Sequence[float],
                   orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0), tracker_id: int = 0,
                   receiver: bytes = NO_RECEIVER, nonce: bytes = NO_NONCE) -> bytes:
    """One complete CHP3 datagram: CHP2's fields, then the echo (receiver id, nonce)."""
    if len(receiver) != ID_LEN or len(nonce) != NONCE_LEN:
        raise ValueError("a CHP3 echo is a %d-byte receiver id and a %d-byte nonce" % (ID_LEN, NONCE_LEN))
    head = encode_body(key.id, counter, t, position, orientation, tracker_id)[4:]
    body = MAGIC3 + head + bytes(receiver) + bytes(nonce)
    return body + _tag(key.secret, body, _LABEL3)


def decode_signed3(data: bytes, key: TrackerKey) -> Pose3:
    """Verify and parse one CHP3 datagram (checks and errors as decode_signed)."""
    f = _BODY3.unpack(_verified_body(data, key, MAGIC3, PACKET3_SIZE, _LABEL3))
    return Pose3(f[2], f[3], np.array(f[4:7], dtype=np.float64), np.array(f[7:11], dtype=np.float64), f[11],
                 f[12], f[13])


def encode_challenge(key: TrackerKey, receiver: bytes, counter: int, nonce: bytes) -> bytes:
    """A CHC3 challenge from receiver ``receiver`` to the bridge of ``key``;
    ``counter`` strictly increases per receiver address (its wall clock in us)."""
    if len(receiver) != ID_LEN or receiver == NO_RECEIVER or len(nonce) != NONCE_LEN:
        raise ValueError("a challenge needs a non-zero %d-byte receiver id and a %d-byte nonce" % (ID_LEN, NONCE_LEN))
    body = _CHALLENGE.pack(CHALLENGE_MAGIC, key.id, bytes(receiver), counter & _U64, bytes(nonce))
    return body + _tag(key.secret, body, _LABEL_CHALLENGE)


def decode_challenge(data: bytes, key: TrackerKey) -> tuple[bytes, int, bytes]:
    """Verify a CHC3 challenge: (receiver id, counter, nonce); PoseAuthError as decode_signed."""
    _, _, receiver, counter, nonce = _CHALLENGE.unpack(
        _verified_body(data, key, CHALLENGE_MAGIC, CHALLENGE_SIZE, _LABEL_CHALLENGE))
    if receiver == NO_RECEIVER:
        raise PoseAuthError("CHC3 with the zero receiver id", "malformed")
    return receiver, counter, nonce


def wall_us(wall: Callable[[], float] = time.time) -> int:
    """Wall-clock microseconds since the Unix epoch (the CHP2 counter's unit)."""
    return int(wall() * 1e6)


class PoseSigner:
    """The bridge side: signs poses with a strictly increasing counter."""

    def __init__(self, key: TrackerKey, *, wall: Callable[[], float] = time.time) -> None:
        self.key = key
        self._wall = wall
        self.counter = 0

    def next_counter(self) -> int:
        """The counter of the next pose: the wall clock in us, strictly increasing."""
        self.counter = max(self.counter + 1, wall_us(self._wall))
        return self.counter

    def packet(self, t: float, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
               tracker_id: int = 0) -> bytes:
        """A signed CHP2 datagram for one pose, stamped ``t`` (sender's monotonic seconds)."""
        return encode_signed(self.key, self.next_counter(), t, position, orientation, tracker_id)


class PoseSender:
    """The bridge's end of CHP3: signs each pose once per receiver and echoes
    that receiver's newest challenge, on its own UDP socket.

    destinations: (host, port) pairs to send to from the start. Any receiver
    whose signed CHC3 challenge reaches this socket is sent to as well, for
    as long as it keeps challenging (several receivers per bridge: each gets
    its own packet with its own echo). A challenge that fails its checks, or
    repeats a counter, is counted and ignored. ``clock`` stamps the poses'
    timestamps when :meth:`send` is given none (``time.monotonic``);
    ``wall`` drives the counter. ``sock``: a bound UDP socket to use instead
    of a new one (``bind``: where a new one binds; default loopback when
    every destination is, else every interface, so challenges can reach it).
    Not thread-safe: one sending thread."""

    MAX_CHALLENGES_PER_SEND = 32

    def __init__(self, key: TrackerKey, destinations: Sequence[tuple] = (), *,
                 wall: Callable[[], float] = time.time, clock: Callable[[], float] = time.monotonic,
                 max_receivers: int = 8, bind: tuple | None = None, sock: socket.socket | None = None) -> None:
        self.signer = PoseSigner(key, wall=wall)
        self.key, self._clock = key, clock
        try:  # as the challenges' source addresses will read
            self.destinations = [(socket.gethostbyname(h), int(p)) for h, p in destinations]
        except (OSError, ValueError, TypeError) as e:
            raise PoseSourceError("bad pose destination in %r (%s): give HOST PORT" % (list(destinations), e)) from None
        if bind is None:  # challenges from the network need a socket on every interface
            local = all(ipaddress.ip_address(h).is_loopback for h, _ in self.destinations)
            bind = ("127.0.0.1" if local and self.destinations else "0.0.0.0", 0)
        self.responder = EchoResponder(max_peers=max_receivers)
        if sock is None:  # else the caller's bound socket (a bridge that has one already)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(bind)
        self.sock = sock
        self.sock.setblocking(False)
        self.challenges = self.refused = self.sent = 0

    def poll(self) -> None:
        """Take the challenges waiting on the socket (bounded per call)."""
        for _ in range(self.MAX_CHALLENGES_PER_SEND):
            try:
                data, addr = self.sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a receiver that went away
                continue
            try:
                receiver, counter, nonce = decode_challenge(data, self.key)
            except PoseAuthError:
                self.refused += 1
                continue
            if self.responder.heard(addr, counter, receiver + nonce, self._clock()):
                self.challenges += 1
            else:
                self.refused += 1

    def send(self, t: float | None, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
             tracker_id: int = 0) -> int:
        """Sign one pose (timestamp ``t``, sender's clock; None: now) for every
        receiver; returns how many datagrams went out."""
        self.poll()
        t = self._clock() if t is None else t
        counter = self.signer.next_counter()
        peers = self.responder.peers(self._clock())
        n = 0
        for addr in dict.fromkeys(self.destinations + peers):
            echo = self.responder.nonce(addr)
            receiver, nonce = (echo[:ID_LEN], echo[ID_LEN:]) if echo is not None else (NO_RECEIVER, NO_NONCE)
            try:
                self.sock.sendto(encode_signed3(self.key, counter, t, position, orientation, tracker_id, receiver,
                                                nonce), addr)
                n += 1
            except OSError:  # a receiver gone (ICMP) or a full buffer: the next pose tries again
                pass
        self.sent += n
        return n

    def close(self) -> None:
        self.sock.close()
