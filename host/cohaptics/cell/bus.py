"""The cell bus on eclipse-zenoh: key expressions, payload encodings, sessions.

Bus layout version 1 (docs/bus.md is the reference; this module is its code).
Every key starts with ``cohaptics/v1/<cell>/``; ``<cell>``, ``<worker>`` and
``<robot>`` are names of 1-64 letters, digits, ``_`` or ``-``::

    worker/<worker>/points     tracker -> robots   CHP2 packets (POINTS)
    robot/<robot>/state        robot -> haptics    CHB1 sealed JSON (STATE)
    worker/<worker>/haptics    haptics -> robots   CHB1 sealed JSON (HEALTH)
    device/<worker>/cmd        client -> device    queryable, CHB1 COMMAND / REPLY
    alive/<kind>/<name>        liveliness token of every node (kind: tracker,
                               robot, haptics, device)

POINTS: one message is K concatenated CHP2 packets (69 bytes each, the
format of :mod:`cohaptics.mocap.pose_auth`), point i with tracker id i,
signed with the worker's tracker key. "Position unknown" (the tracker's guard
refused its sample) is published as NaN positions, signed like any other.
Counters (wall-clock microseconds) rise strictly over the whole stream.

CHB1 (every other message): ``b"CHB1" | kind u8 | sender id 4 | counter u64
| JSON body (UTF-8) | tag 16``, tag = HMAC-SHA256(secret, b"CHB1-bus" |
everything before the tag)[:16]; the label keeps it apart from CHP2 tags.

Receivers take only the newest message per key between two control steps
(the callback stores raw bytes and a count; the step verifies): more than
:data:`MAX_MESSAGES_PER_STEP` is a flood fault. :class:`CounterCheck` refuses
a counter that does not rise or lies more than ``max_skew`` off the wall
clock (replay). A sample's age on the receiver's monotonic clock is its
receive time less the wall-clock transit ``wall() - counter``, so a message
delayed anywhere counts as old (nodes on different hosts need clocks synced
well within the guard's max_age, e.g. PTP; a worse sync errs towards stops).

Keys: node keys are TrackerKeys kept in the key store's ``trackers``
namespace, named ``<kind>.<name>`` (``tracker.w1``, ``robot.r1``,
``haptics.w1``); see :func:`node_key`. Device commands are sealed with the
device's own secret (the ``devices`` namespace), the key its link accepts.

Sessions (:func:`session_config`): explicit listen/connect endpoints,
multicast scouting and gossip off; non-loopback endpoints are refused unless
``allow_remote`` is set. The cell's layout is one router (``mode="router"``,
listening) and every node a client connected to it (``client``, the default);
a client keeps retrying a router that went away and re-declares everything
when it is back.
"""

from __future__ import annotations

import functools
import ipaddress
import json
import re
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from cryptography.hazmat.primitives import constant_time, hashes, hmac

from cohaptics.errors import CohapticsError
from cohaptics.extras import CELL, require
from cohaptics.mocap.pose_auth import PACKET_SIZE, PoseAuthError, PoseSigner, TrackerKey, decode_signed, wall_us

__all__ = [
    "BUS_VERSION", "ROOT", "CELL_EXTRA", "MAX_POINTS", "MAX_MESSAGES_PER_STEP", "BusError", "BusConfig",
    "Keys", "session_config", "open_session", "encode_points", "decode_points", "Sealer", "open_sealed",
    "CounterCheck", "Inbox", "node_key", "KIND_STATE", "KIND_HEALTH", "KIND_COMMAND", "KIND_REPLY",
    "check_name", "MODES", "zenoh_put",
]

BUS_VERSION = 1
ROOT = "cohaptics/v%d" % BUS_VERSION
CELL_EXTRA = CELL
MAX_POINTS = 16  # tracked points of one worker in one POINTS message
MAX_MESSAGES_PER_STEP = 32  # per key and control step; a 1 kHz tracker sends 10
KIND_STATE, KIND_HEALTH, KIND_COMMAND, KIND_REPLY = 1, 2, 3, 4
CHB_MAGIC = b"CHB1"
_LABEL = b"CHB1-bus"
_HEAD = struct.Struct("<4sB4sQ")
TAG_LEN = 16
MAX_BODY = 16384
MODES = ("client", "router", "peer")
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}\Z")
_ENDPOINT = re.compile(r"tcp/(\[[0-9a-fA-F:]+\]|[^:/\[\]]+):(\d{1,5})\Z")


class BusError(CohapticsError):
    """A bad bus configuration or message. ``code`` names the fault for the guard."""

    def __init__(self, message: str, code: str = "malformed") -> None:
        super().__init__(message)
        self.code = code


def check_name(name: str, what: str = "name") -> str:
    """A cell, worker or robot name usable in a key expression (BusError if not)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise BusError("%s %r: use 1-64 letters, digits, '_' or '-'" % (what, name))
    return name


@dataclass(frozen=True)
class Keys:
    """The key expressions of one cell (module docstring)."""

    cell: str = "cell"

    def __post_init__(self) -> None:
        check_name(self.cell, "cell name")

    @property
    def base(self) -> str:
        return "%s/%s" % (ROOT, self.cell)

    def points(self, worker: str) -> str:
        return "%s/worker/%s/points" % (self.base, check_name(worker, "worker name"))

    def state(self, robot: str) -> str:
        return "%s/robot/%s/state" % (self.base, check_name(robot, "robot name"))

    def health(self, worker: str) -> str:
        return "%s/worker/%s/haptics" % (self.base, check_name(worker, "worker name"))

    def device(self, worker: str) -> str:
        return "%s/device/%s/cmd" % (self.base, check_name(worker, "worker name"))

    def alive(self, kind: str, name: str = "*") -> str:
        return "%s/alive/%s/%s" % (self.base, kind, name if name == "*" else check_name(name))

    def name_of(self, key: str) -> str:
        """The last-but-one (points/state/haptics) or last (alive) element of a key."""
        parts = str(key).split("/")
        return parts[-1] if len(parts) > 3 and parts[-3] == "alive" else parts[-2]


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host == "localhost"


@dataclass(frozen=True)
class BusConfig:
    """How a node joins the bus. listen/connect: Zenoh endpoints
    (``tcp/127.0.0.1:7447``). mode: ``client`` (the cell's layout: every node
    a client of one router, which routes between them), ``router`` (the
    router itself: :class:`cohaptics.cell.node.Router`) or ``peer`` (two
    nodes linked directly; peers do not route for others with gossip off)."""

    listen: Tuple[str, ...] = ()
    connect: Tuple[str, ...] = ()
    mode: str = "client"
    allow_remote: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        if self.mode not in MODES:
            raise BusError("bus mode must be %s, got %r" % (", ".join(MODES), self.mode))
        for ep in self.listen + self.connect:
            m = _ENDPOINT.match(ep)
            if m is None:
                raise BusError("bus endpoint %r: use tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447" % (ep,))
            if not self.allow_remote and not _loopback(m.group(1)):
                raise BusError("bus endpoint %r is not loopback: pass --allow-remote (bus config 'allow_remote': true) to join a real cell" % (ep,))
        if not self.listen and not self.connect:
            raise BusError("a bus node needs a listen or connect endpoint (scouting is off)")


def session_config(bus: BusConfig) -> Any:
    """A zenoh.Config: the endpoints, multicast scouting and gossip off."""
    require("zenoh", CELL_EXTRA, "the cell bus")
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(bus.mode))
    c.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    # Keep retrying a peer that went away (a restarted router or node).
    c.insert_json5("connect/timeout_ms", "-1")
    c.insert_json5("connect/exit_on_failure", "false")
    # Retry fast (50 ms, backing off to 0.5 s): recovery after a restart is
    # bounded by this, not by Zenoh's default 1-4 s.
    c.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}')
    c.insert_json5("listen/exit_on_failure", "true")
    return c


def open_session(bus: BusConfig) -> Any:
    """An open zenoh.Session for ``bus``."""
    import zenoh

    cfg = session_config(bus)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        raise BusError("cannot join the bus on %s: %s" % (", ".join(bus.listen + bus.connect), e)) from None


# ----------------------------------------------------------------- POINTS


def encode_points(signer: PoseSigner, t: float, points: Any) -> bytes:
    """One POINTS message: (K,3) base-frame points (m), NaN = position unknown."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if not 1 <= len(pts) <= MAX_POINTS:
        raise BusError("a POINTS message holds 1..%d points, got %d" % (MAX_POINTS, len(pts)))
    return b"".join(signer.packet(t, p, tracker_id=i) for i, p in enumerate(pts))


def decode_points(data: bytes, key: TrackerKey, n_points: int) -> Tuple[List[int], float, np.ndarray]:
    """Verify a POINTS message of ``n_points`` points: (counters, t, (K,3)).
    BusError with the guard's code (malformed, other_sender, bad_mac)."""
    if len(data) != n_points * PACKET_SIZE:
        raise BusError("POINTS message of %d bytes, expected %d points of %d" % (len(data), n_points, PACKET_SIZE))
    counters, pts, t = [], np.empty((n_points, 3)), 0.0
    for i in range(n_points):
        try:
            ctr, t, pos, _q, tid = decode_signed(data[i * PACKET_SIZE:(i + 1) * PACKET_SIZE], key)
        except PoseAuthError as e:
            raise BusError(str(e), e.code) from None
        if tid != i:
            raise BusError("POINTS packet %d carries point index %d" % (i, tid))
        counters.append(ctr)
        pts[i] = pos
    return counters, t, pts


# ----------------------------------------------------------------- CHB1


@functools.lru_cache(maxsize=256)
def _keyed(secret: bytes) -> hmac.HMAC:
    """HMAC-SHA256 keyed with ``secret`` and fed the label, never finalized:
    each tag copies it, so the key schedule runs once per key, not per message."""
    h = hmac.HMAC(secret, hashes.SHA256())
    h.update(_LABEL)
    return h


_KEYED_LOCK = threading.Lock()  # copy() reads a context other threads copy too: one at a time


def _tag(secret: bytes, head_body: bytes) -> bytes:
    with _KEYED_LOCK:
        h = _keyed(secret).copy()
    h.update(head_body)
    return h.finalize()[:TAG_LEN]


class Sealer:
    """Seals CHB1 messages under one key with a strictly rising wall-clock counter."""

    def __init__(self, key: TrackerKey, *, wall: Callable[[], float] = time.time) -> None:
        self.key, self._wall, self.counter = key, wall, 0

    def seal(self, kind: int, body: Dict[str, Any]) -> bytes:
        self.counter = max(self.counter + 1, wall_us(self._wall))
        try:
            raw = json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")
        except ValueError:
            raise BusError("a bus message body must be finite JSON (use null for unknown)") from None
        msg = _HEAD.pack(CHB_MAGIC, kind, self.key.id, self.counter) + raw
        return msg + _tag(self.key.secret, msg)


def open_sealed(data: bytes, key: TrackerKey, kind: int) -> Tuple[int, Dict[str, Any]]:
    """Verify a CHB1 message of ``kind`` under ``key``: (counter, body).
    BusError (malformed, other_sender, bad_mac); nothing parsed before the tag."""
    if not _HEAD.size + TAG_LEN <= len(data) <= _HEAD.size + MAX_BODY + TAG_LEN or data[:4] != CHB_MAGIC:
        raise BusError("not a CHB1 message (%d bytes)" % len(data))
    magic, k, sender, ctr = _HEAD.unpack_from(data)
    if sender != key.id:
        raise BusError("CHB1 message from sender id %s, expected %s" % (sender.hex(), key.id.hex()), "other_sender")
    if not constant_time.bytes_eq(_tag(key.secret, data[:-TAG_LEN]), data[-TAG_LEN:]):
        raise BusError("CHB1 message with a bad MAC (forged, corrupted or another key)", "bad_mac")
    if k != kind:
        raise BusError("CHB1 message of kind %d where kind %d was expected" % (k, kind))
    try:
        body = json.loads(data[_HEAD.size:-TAG_LEN].decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise BusError("CHB1 body is not JSON") from None
    if not isinstance(body, dict):
        raise BusError("CHB1 body is not a JSON object")
    return ctr, body


class CounterCheck:
    """Replay protection of one stream: counters rise, within ``max_skew`` s of the wall clock.

    :meth:`transit` is the wall-clock delay of the message (s, >= 0)."""

    def __init__(self, max_skew: float = 2.0, *, wall: Callable[[], float] = time.time) -> None:
        self.max_skew, self._wall, self.last = float(max_skew), wall, 0

    def check(self, counter: int) -> float:
        """The transit time of ``counter``; BusError ``replay`` if it is out of line."""
        now_us = self._wall() * 1e6
        if abs(counter - now_us) > self.max_skew * 1e6:
            raise BusError("counter %.1f s off this host's clock (replayed, or clocks differ)"
                           % ((counter - now_us) / 1e6), "replay")
        if counter <= self.last:
            raise BusError("counter %d is not newer than %d (replayed or reordered)" % (counter, self.last), "replay")
        self.last = counter
        return max(0.0, (now_us - counter) / 1e6)


@dataclass
class _Slot:
    raw: Optional[bytes] = None
    count: int = 0


class Inbox:
    """Newest raw payload per name, filled from Zenoh's threads, taken by the step.

    The callback only stores bytes (verification happens in the step, so a
    flood costs a copy, not an HMAC each); :meth:`take` returns (raw, count).
    ``observer`` (instrumentation, e.g. the latency benchmark): called with
    the name after each store, on Zenoh's thread, so timing a message's
    arrival needs no second subscriber (a second GIL hand-off per message)."""

    def __init__(self, names: Optional[Sequence[str]] = None) -> None:
        self._lock = threading.Lock()
        # Only rostered names get a slot: a peer publishing under ever new
        # names cannot grow this node's memory.
        self._slots: Dict[str, _Slot] = {n: _Slot() for n in (names or ())}
        self._open = names is None
        self.observer: Optional[Callable[[str], None]] = None

    def put(self, name: str, raw: bytes) -> None:
        with self._lock:
            s = self._slots.get(name)
            if s is None:
                if not self._open:
                    return
                s = self._slots[name] = _Slot()
            s.raw, s.count = raw, s.count + 1
        if self.observer is not None:
            self.observer(name)

    def take(self, name: str) -> Tuple[Optional[bytes], int]:
        with self._lock:
            s = self._slots.get(name)
            if s is None or s.raw is None:
                return None, 0
            raw, n = s.raw, s.count
            s.raw, s.count = None, 0
            return raw, n

    def subscriber(self, session: Any, key_expr: str, keys: Keys) -> Any:
        """Declare a subscriber on ``key_expr`` feeding this inbox by name."""
        return session.declare_subscriber(key_expr, lambda s: self.put(keys.name_of(s.key_expr),
                                                                       s.payload.to_bytes()))


def node_key(kind: str, name: str, *, store: Any = None, create: bool = False) -> TrackerKey:
    """The bus key of node ``<kind>.<name>`` from the key store (``trackers``
    namespace); ``create``: make it if missing (a simulated cell)."""
    from cohaptics.device.keystore import KeyStore
    from cohaptics.errors import ConfigError

    ks = store if store is not None else KeyStore()
    label = "%s.%s" % (kind, check_name(name))
    try:
        ident, secret, nm = ks.tracker(label)
    except ConfigError:
        if not create:
            raise BusError("no bus key %r in the key store: create it with 'cohaptics keys tracker new %s'"
                           % (label, label)) from None
        try:
            ident, secret, nm = ks.new_tracker(label)
        except ConfigError:  # another node made it at the same moment
            ident, secret, nm = ks.tracker(label)
    return TrackerKey(ident, secret, nm)


def zenoh_put() -> Any:
    """zenoh.SampleKind.PUT (a liveliness token appeared; DELETE: it went)."""
    import zenoh

    return zenoh.SampleKind.PUT
