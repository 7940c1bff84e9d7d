"""Authenticated hand poses: the ``CHP2`` UDP packet, tracker keys, a signer.

A hand pose moves the robot, so a pose from the network is accepted only
with a MAC under a key shared by the tracker bridge and this host (one key
per tracker bridge, kept in the key store's ``trackers`` namespace; see
``cohaptics keys tracker new``). Threat model: protocol/PROTOCOL.md,
Security, "Pose stream".

The packet format (``CHP2``, 69 bytes) is documented beside ``CHP1`` in the
docstring of :mod:`cohaptics.mocap.sources`; this module is its code. The
counter is wall-clock based so that a restarted bridge continues above its
old values without any state, and so that the receiver can refuse a
recording replayed after the receiver itself restarted (the counter must be
within ``max_skew`` of its own wall clock).
"""

from __future__ import annotations

import json
import os
import secrets
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from cryptography.hazmat.primitives import constant_time, hashes, hmac

from ._errors import PoseSourceError

__all__ = [
    "MAGIC",
    "PACKET_SIZE",
    "TAG_LEN",
    "PoseAuthError",
    "PoseSigner",
    "TrackerKey",
    "decode_signed",
    "encode_body",
    "encode_signed",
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


def _tag(secret: bytes, body: bytes) -> bytes:
    h = hmac.HMAC(secret, hashes.SHA256())
    h.update(_LABEL)
    h.update(body)
    return h.finalize()[:TAG_LEN]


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
    """Verify and parse one datagram into (counter, timestamp, position, quaternion, tracker_id).

    Raises PoseAuthError: ``malformed`` (size or magic), ``other_sender``
    (another key's id) or ``bad_mac``. Nothing is parsed before the tag checks.
    """
    if len(data) != PACKET_SIZE or data[:4] != MAGIC:
        what = "a CHP1 packet (unauthenticated)" if data[:4] == b"CHP1" else "%d bytes" % len(data)
        raise PoseAuthError("pose packet is %s, expected a %d-byte CHP2 packet" % (what, PACKET_SIZE), "malformed")
    body, tag = data[:BODY_SIZE], data[BODY_SIZE:]
    if body[4:8] != key.id:
        raise PoseAuthError("pose packet from sender id %s, expected %s" % (body[4:8].hex(), key.id.hex()),
                            "other_sender")
    if not constant_time.bytes_eq(_tag(key.secret, body), tag):
        raise PoseAuthError("pose packet with a bad MAC (forged, corrupted or another key)", "bad_mac")
    f = _BODY.unpack(body)
    return f[2], f[3], np.array(f[4:7], dtype=np.float64), np.array(f[7:11], dtype=np.float64), f[11]


def wall_us(wall: Callable[[], float] = time.time) -> int:
    """Wall-clock microseconds since the Unix epoch (the CHP2 counter's unit)."""
    return int(wall() * 1e6)


class PoseSigner:
    """The bridge side: signs poses with a strictly increasing counter."""

    def __init__(self, key: TrackerKey, *, wall: Callable[[], float] = time.time) -> None:
        self.key = key
        self._wall = wall
        self.counter = 0

    def packet(self, t: float, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
               tracker_id: int = 0) -> bytes:
        """A signed CHP2 datagram for one pose, stamped ``t`` (sender's monotonic seconds)."""
        self.counter = max(self.counter + 1, wall_us(self._wall))
        return encode_signed(self.key, self.counter, t, position, orientation, tracker_id)
