"""The cell bus on eclipse-zenoh: key expressions, the CHB2 frame, payloads, sessions.

Bus layout version 2 (docs/bus.md is the reference; this module is its code).
Every key starts with ``cohaptics/v2/<cell>/``; ``<cell>`` and every node
name are 1-64 letters, digits, ``_`` or ``-``::

    tracker/<tracker>/points   tracker -> robots   POINTS: every worker it tracks, one message per step
    robot/<robot>/state        robot -> haptics    STATE, struct-packed
    haptics/<host>/health      haptics -> robots   HEALTH: the cue report of every worker the host renders for
    echo/<kind>/<name>/<sender kind>/<sender>
                               receiver -> sender  CHALLENGE: a nonce, unsigned (kind: robot, haptics)
    device/<worker>/cmd        client -> device    queryable, COMMAND / REPLY (JSON bodies)
    alive/<kind>/<name>        liveliness token of every node

CHB2 frame (little-endian): ``b"CHB2" | kind u8 | sender id 4 | counter u64
(the sender's clock, µs, strictly rising) | n u8 | n echoed nonces (8
each) | body | tag 16``, tag = HMAC-SHA256(secret, b"CHB2-bus" | len u8 |
key expression | frame before the tag)[:16]. The key expression names the
cell and the stream, so a message signed for cell A or for another key is
refused by cell B (bad_mac). The echoes are the age measurement of
:mod:`cohaptics.cell.echo`: a receiver's age for a message comes from its own
challenge, never from the sender's clock. A CHB1 message (layout v1) is
refused with one line.

Receivers take only the newest message per key between two control steps
(the callback stores raw bytes, a count and the arrival time; the step
verifies): more than :data:`MAX_MESSAGES_PER_STEP` is a flood fault.

Keys: node keys are TrackerKeys kept in the key store's ``trackers``
namespace, named ``<kind>.<name>`` (``tracker.tracker``, ``robot.r1``,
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
import math
import re
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from cryptography.hazmat.primitives import constant_time, hashes, hmac

from cohaptics.control.apf import BRANCH_CODES, BRANCH_NAMES
from cohaptics.errors import CohapticsError
from cohaptics.extras import CELL, require
from cohaptics.mocap.pose_auth import TrackerKey, wall_us


__all__ = [
    "BUS_VERSION", "ROOT", "CELL_EXTRA", "MAX_POINTS", "MAX_MESSAGES_PER_STEP", "BusError", "BusConfig",
    "Keys", "session_config", "open_session", "encode_points", "decode_points", "Sealer", "open_frame",
    "seal_json", "open_json", "encode_state", "decode_state", "encode_health", "decode_health",
    "encode_challenge", "decode_challenge", "Frame", "CounterCheck", "Inbox", "node_key", "KIND_STATE",
    "KIND_HEALTH", "KIND_COMMAND", "KIND_REPLY", "KIND_POINTS", "KIND_CHALLENGE", "check_name", "MODES",
    "zenoh_put", "echo_subscriber", "Challenges",
]

BUS_VERSION = 2
ROOT = "cohaptics/v%d" % BUS_VERSION
CELL_EXTRA = CELL
MAX_POINTS = 16  # tracked points of one worker
MAX_WORKERS = 255  # workers in one POINTS or STATE message
MAX_MESSAGES_PER_STEP = 32  # per key and control step; a 1 kHz tracker sends 10
MAX_ECHOES = 64  # echoes in one frame (receivers of one sender)
KIND_POINTS, KIND_STATE, KIND_HEALTH, KIND_COMMAND, KIND_REPLY, KIND_CHALLENGE = 1, 2, 3, 4, 5, 6
CHB_MAGIC = b"CHB2"
V1_MAGICS = (b"CHB1", b"CHP2")
_LABEL = b"CHB2-bus"
_HEAD = struct.Struct("<4sB4sQB")
_ECHO = struct.Struct("<8s")
_CHALLENGE = struct.Struct("<4sBQ8s")
TAG_LEN = 16
MAX_BODY = 16384
MAX_TEXT = 512  # bytes of a reason string in STATE or HEALTH
MODES = ("client", "router", "peer")
_NONE = 255  # "null" for a code or an index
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

    def points(self, tracker: str) -> str:
        return "%s/tracker/%s/points" % (self.base, check_name(tracker, "tracker name"))

    def state(self, robot: str) -> str:
        return "%s/robot/%s/state" % (self.base, check_name(robot, "robot name"))

    def health(self, host: str) -> str:
        return "%s/haptics/%s/health" % (self.base, check_name(host, "haptics host name"))

    def challenge(self, kind: str, name: str, sender_kind: str, sender: str) -> str:
        """Receiver ``kind``/``name``'s challenges to sender ``sender_kind``/``sender`` (``*``: any receiver)."""
        return "%s/echo/%s/%s/%s/%s" % (self.base, kind, name if name == "*" else check_name(name), sender_kind,
                                        check_name(sender))

    def device(self, worker: str) -> str:
        return "%s/device/%s/cmd" % (self.base, check_name(worker, "worker name"))

    def alive(self, kind: str, name: str = "*") -> str:
        return "%s/alive/%s/%s" % (self.base, kind, name if name == "*" else check_name(name))

    def name_of(self, key: str) -> str:
        """The last-but-one (points/state/health/cmd) or last (alive) element
        of a key; of a challenge's key, the receiver."""
        parts = str(key).split("/")
        if len(parts) > 5 and parts[-5] == "echo":
            return parts[-3]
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




# ----------------------------------------------------------------- CHB2 frame


@functools.lru_cache(maxsize=1024)
def _keyed(secret: bytes, key_expr: str) -> hmac.HMAC:
    """HMAC-SHA256 keyed with ``secret`` and fed the label and the key
    expression, never finalized: each tag copies it, so the key schedule
    and the binding run once per (key, stream), not per message."""
    h = hmac.HMAC(secret, hashes.SHA256())
    kx = key_expr.encode("utf-8")
    h.update(_LABEL + bytes((len(kx),)) + kx)
    return h


_KEYED_LOCK = threading.Lock()  # copy() reads a context other threads copy too: one at a time


def _tag(secret: bytes, key_expr: str, frame: bytes) -> bytes:
    with _KEYED_LOCK:
        h = _keyed(secret, key_expr).copy()
    h.update(frame)
    return h.finalize()[:TAG_LEN]


def _refuse_v1(data: bytes) -> None:
    if data[:4] in V1_MAGICS:
        raise BusError("a bus layout v1 message (%s) refused: this node speaks layout v2 (docs/bus.md); "
                       "update the sending node" % data[:4].decode(), "malformed")


@dataclass(frozen=True)
class Frame:
    """A verified CHB2 frame: the sender's counter (µs), the nonces it
    echoes and the body bytes."""

    counter: int
    echoes: Tuple[bytes, ...]
    body: bytes

    @property
    def stamp(self) -> float:
        """The sender's clock at sending, s."""
        return self.counter / 1e6


class Sealer:
    """Seals CHB2 frames under one key with a strictly rising counter on
    ``wall`` (µs). :meth:`now` is that clock in s, for an EchoBook's holds."""

    def __init__(self, key: TrackerKey, *, wall: Callable[[], float] = time.time) -> None:
        self.key, self.wall, self.counter = key, wall, 0

    def now(self) -> float:
        return self.wall()

    def seal(self, kind: int, key_expr: str, body: bytes, echoes: Sequence[bytes] = ()) -> bytes:
        if len(body) > MAX_BODY or len(echoes) > MAX_ECHOES:
            raise BusError("a bus message holds at most %d body bytes and %d echoes" % (MAX_BODY, MAX_ECHOES))
        self.counter = max(self.counter + 1, wall_us(self.wall))
        parts = [_HEAD.pack(CHB_MAGIC, kind, self.key.id, self.counter, len(echoes))]
        parts += [_ECHO.pack(n) for n in echoes]
        parts.append(body)
        msg = b"".join(parts)
        return msg + _tag(self.key.secret, key_expr, msg)


def open_frame(data: bytes, key: TrackerKey, kind: int, key_expr: str) -> Frame:
    """Verify a CHB2 frame of ``kind`` on ``key_expr`` under ``key``.
    BusError (v1, malformed, other_sender, bad_mac); nothing parsed before the tag."""
    _refuse_v1(data)
    if not _HEAD.size + TAG_LEN <= len(data) <= _HEAD.size + MAX_ECHOES * _ECHO.size + MAX_BODY + TAG_LEN \
            or data[:4] != CHB_MAGIC:
        raise BusError("not a CHB2 message (%d bytes)" % len(data))
    _magic, k, sender, ctr, n = _HEAD.unpack_from(data)
    if sender != key.id:
        raise BusError("CHB2 message from sender id %s, expected %s" % (sender.hex(), key.id.hex()), "other_sender")
    if not constant_time.bytes_eq(_tag(key.secret, key_expr, data[:-TAG_LEN]), data[-TAG_LEN:]):
        raise BusError("CHB2 message with a bad MAC (forged, corrupted, another key, or signed for another "
                       "cell or key)", "bad_mac")
    if k != kind:
        raise BusError("CHB2 message of kind %d where kind %d was expected" % (k, kind))
    body_at = _HEAD.size + n * _ECHO.size
    if n > MAX_ECHOES or body_at > len(data) - TAG_LEN:
        raise BusError("CHB2 message with %d echoes does not fit its %d bytes" % (n, len(data)))
    echoes = tuple(n for (n,) in _ECHO.iter_unpack(data[_HEAD.size:body_at]))
    return Frame(ctr, echoes, data[body_at:-TAG_LEN])


def seal_json(sealer: Sealer, kind: int, key_expr: str, body: Dict[str, Any]) -> bytes:
    """A frame with a JSON object body (COMMAND, REPLY: not on the control path)."""
    try:
        raw = json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except ValueError:
        raise BusError("a bus message body must be finite JSON (use null for unknown)") from None
    return sealer.seal(kind, key_expr, raw)


def open_json(data: bytes, key: TrackerKey, kind: int, key_expr: str) -> Tuple[int, Dict[str, Any]]:
    """(counter, body) of a JSON-bodied frame (see :func:`open_frame`)."""
    f = open_frame(data, key, kind, key_expr)
    try:
        body = json.loads(f.body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise BusError("CHB2 body is not JSON") from None
    if not isinstance(body, dict):
        raise BusError("CHB2 body is not a JSON object")
    return f.counter, body


def encode_challenge(counter: int, nonce: bytes) -> bytes:
    """A CHALLENGE: ``b"CHB2" | 6 | counter u64 (rising per receiver) | nonce 8``,
    unsigned (echo.py says why)."""
    return _CHALLENGE.pack(CHB_MAGIC, KIND_CHALLENGE, counter, bytes(nonce))


def decode_challenge(data: bytes) -> Optional[Tuple[int, bytes]]:
    """(counter, nonce) of a CHALLENGE, or None for anything else."""
    if len(data) == _CHALLENGE.size and data[:4] == CHB_MAGIC and data[4] == KIND_CHALLENGE:
        _m, _k, counter, nonce = _CHALLENGE.unpack(data)
        return counter, nonce
    return None


# ----------------------------------------------------------------- bodies

_STR = struct.Struct("<B")
_TEXT = struct.Struct("<H")


def _pack_name(name: str) -> bytes:
    b = name.encode("utf-8")
    return _STR.pack(len(b)) + b


def _pack_text(text: Optional[str]) -> bytes:
    b = (text or "").encode("utf-8")[:MAX_TEXT]
    return _TEXT.pack(len(b)) + b


class _Reader:
    """Reads a body front to back; any overrun is ``malformed``."""

    def __init__(self, data: bytes, what: str) -> None:
        self.data, self.at, self.what = data, 0, what

    def take(self, st: struct.Struct) -> tuple:
        try:
            v = st.unpack_from(self.data, self.at)
        except struct.error:
            raise BusError("%s body cut short at byte %d" % (self.what, self.at)) from None
        self.at += st.size
        return v

    def raw(self, n: int) -> bytes:
        if self.at + n > len(self.data):
            raise BusError("%s body cut short at byte %d" % (self.what, self.at))
        b = self.data[self.at:self.at + n]
        self.at += n
        return b

    def name(self) -> str:
        (n,) = self.take(_STR)
        return self.text(n)

    def text(self, n: int) -> str:
        try:
            return self.raw(n).decode("utf-8")
        except UnicodeDecodeError:
            raise BusError("%s body holds a name that is not UTF-8" % self.what) from None

    def end(self) -> None:
        if self.at != len(self.data):
            raise BusError("%s body has %d bytes left over" % (self.what, len(self.data) - self.at))


_POINTS_HEAD = struct.Struct("<dBB")


def encode_points(t: float, workers: Mapping[str, Any], n_points: int) -> bytes:
    """A POINTS body: ``t f64 | W u8 | K u8 | W names (u8 len, UTF-8) | W*K*3
    f64`` (positions in the robot base frame, m; NaN = position unknown)."""
    if not 1 <= n_points <= MAX_POINTS or not 1 <= len(workers) <= MAX_WORKERS:
        raise BusError("a POINTS message holds 1..%d workers of 1..%d points" % (MAX_WORKERS, MAX_POINTS))
    pts = np.empty((len(workers), n_points, 3))
    for i, p in enumerate(workers.values()):
        pts[i] = np.asarray(p, dtype=float).reshape(n_points, 3)
    names = b"".join(_pack_name(w) for w in workers)
    return _POINTS_HEAD.pack(float(t), len(workers), n_points) + names + pts.astype("<f8").tobytes()


def decode_points(body: bytes, n_points: int) -> Tuple[float, Dict[str, np.ndarray]]:
    """(t, worker -> (K,3)) of a POINTS body; another K is malformed."""
    r = _Reader(body, "POINTS")
    t, n, k = r.take(_POINTS_HEAD)
    if k != n_points:
        raise BusError("POINTS message of %d points per worker, expected %d" % (k, n_points))
    names = [r.name() for _ in range(n)]
    pts = np.frombuffer(r.raw(n * k * 24), dtype="<f8").reshape(n, k, 3)
    r.end()
    return t, dict(zip(names, pts))


_STATE_HEAD = struct.Struct("<28dBBBB")  # t, tcp 3, links 7x3, v_tcp 3, branch, flags, nearest, W
_STATE_WORKER = struct.Struct("<dBB")  # d (NaN: null), mode (255: null), haptics lost 0/1


def _code(value: Optional[str]) -> int:
    return _NONE if value is None else BRANCH_CODES[value]


def _value(code: int) -> Optional[str]:
    if code == _NONE:
        return None
    if code not in BRANCH_NAMES:
        raise BusError("STATE holds branch code %d (known: %s)" % (code, sorted(BRANCH_NAMES)))
    return BRANCH_NAMES[code]


def encode_state(body: Mapping[str, Any]) -> bytes:
    """A STATE body from the state dict (robot.py's docstring), struct-packed:
    head ``<28dBBBB`` (t, tcp, links, v_tcp, branch, flags bit0 = stop,
    nearest worker's index | 255, W), reason (u16 len, UTF-8), then per
    worker: name (u8 len, UTF-8), ``<dBB`` (d, NaN = null; mode | 255;
    haptics lost)."""
    workers = body["workers"]
    names = list(workers)
    nearest = body.get("nearest")
    lost = set(body.get("haptics_lost") or ())
    geo = [*body["tcp"], *(x for p in body["links"] for x in p), *body["v_tcp"]]
    head = _STATE_HEAD.pack(float(body["t"]), *geo, _code(body["branch"]), 1 if body["stop"] else 0,
                            names.index(nearest) if nearest in workers else _NONE, len(names))
    parts = [head, _pack_text(body.get("reason"))]
    for w in names:
        e = workers[w]
        d = e.get("d")
        parts += [_pack_name(w), _STATE_WORKER.pack(math.nan if d is None else float(d), _code(e.get("mode")),
                                                    w in lost)]
    return b"".join(parts)


def decode_state(data: bytes, robot: str) -> Dict[str, Any]:
    """The state dict of a STATE body (the shape :func:`encode_state` takes)."""
    r = _Reader(data, "STATE")
    h = r.take(_STATE_HEAD)
    (n_reason,) = r.take(_TEXT)
    reason = r.text(n_reason) or None
    workers: Dict[str, Dict[str, Any]] = {}
    lost = []
    for _ in range(h[31]):
        w = r.name()
        d, mode, gone = r.take(_STATE_WORKER)
        workers[w] = {"d": None if math.isnan(d) else d, "mode": _value(mode)}
        if gone:
            lost.append(w)
    r.end()
    names = list(workers)
    return {"v": BUS_VERSION, "robot": robot, "t": h[0], "tcp": list(h[1:4]),
            "links": [list(h[4 + 3 * i:7 + 3 * i]) for i in range(7)], "v_tcp": list(h[25:28]),
            "branch": _value(h[28]), "stop": bool(h[29] & 1),
            "nearest": names[h[30]] if h[30] < len(names) else None, "reason": reason, "haptics_lost": lost,
            "workers": workers}


_HEALTH_ENTRY = struct.Struct("<Bd")


def encode_health(reports: Sequence[Mapping[str, Any]]) -> bytes:
    """A HEALTH body: W u8, then per worker: name (u8 len, UTF-8) ``<Bd``
    (cued, d of the rendered robot | NaN), that robot (u8 len, UTF-8; 0:
    none), reason (u16 len, UTF-8). ``reports``: dicts of worker, cued,
    reason, robot, d."""
    if not 1 <= len(reports) <= MAX_WORKERS:
        raise BusError("a HEALTH message holds 1..%d workers" % MAX_WORKERS)
    parts = [_STR.pack(len(reports))]
    for r in reports:
        d = r.get("d")
        parts += [_pack_name(r["worker"]), _HEALTH_ENTRY.pack(1 if r["cued"] else 0, math.nan if d is None else float(d)),
                  _pack_name(r.get("robot") or ""), _pack_text(r.get("reason"))]
    return b"".join(parts)


def decode_health(data: bytes) -> Dict[str, Dict[str, Any]]:
    """worker -> ``{"v", "worker", "cued", "reason", "robot", "d"}`` of a HEALTH body."""
    r = _Reader(data, "HEALTH")
    (n,) = r.take(_STR)
    out = {}
    for _ in range(n):
        w = r.name()
        cued, d = r.take(_HEALTH_ENTRY)
        robot = r.name() or None
        (k,) = r.take(_TEXT)
        out[w] = {"v": BUS_VERSION, "worker": w, "cued": cued == 1, "reason": r.text(k), "robot": robot,
                  "d": None if math.isnan(d) else d}
    r.end()
    return out


class CounterCheck:
    """Replay protection of one stream: counters rise; with ``max_skew``
    (streams without an echo: device commands) also within that many s of
    the wall clock. Age is the echo's business (cohaptics.cell.echo)."""

    def __init__(self, max_skew: Optional[float] = None, *, wall: Callable[[], float] = time.time) -> None:
        self.max_skew, self._wall, self.last = max_skew, wall, 0

    def check(self, counter: int) -> None:
        """BusError ``replay`` if ``counter`` is out of line."""
        if self.max_skew is not None:
            now_us = self._wall() * 1e6
            if abs(counter - now_us) > self.max_skew * 1e6:
                raise BusError("counter %.1f s off this host's clock (replayed, or clocks differ)"
                               % ((counter - now_us) / 1e6), "replay")
        if counter <= self.last:
            raise BusError("counter %d is not newer than %d (replayed or reordered)" % (counter, self.last), "replay")
        self.last = counter


@dataclass
class _Slot:
    raw: Optional[bytes] = None
    count: int = 0
    arrived: float = 0.0


class Inbox:
    """Newest raw payload per name, filled from Zenoh's threads, taken by the step.

    The callback only stores bytes and the arrival time on ``clock`` (the
    receiver's clock: an echo's round trip ends there); verification happens
    in the step, so a flood costs a copy, not an HMAC each. :meth:`take`
    returns (raw, count, arrived). ``observer`` (instrumentation, e.g. the
    latency benchmark): called with the name after each store, on Zenoh's
    thread, so timing a message's arrival needs no second subscriber."""

    def __init__(self, names: Optional[Sequence[str]] = None, clock: Callable[[], float] = time.monotonic) -> None:
        self._lock = threading.Lock()
        # Only rostered names get a slot: a peer publishing under ever new
        # names cannot grow this node's memory.
        self._slots: Dict[str, _Slot] = {n: _Slot() for n in (names or ())}
        self._open = names is None
        self.clock = clock
        self.observer: Optional[Callable[[str], None]] = None

    def put(self, name: str, raw: bytes) -> None:
        t = self.clock()
        with self._lock:
            s = self._slots.get(name)
            if s is None:
                if not self._open:
                    return
                s = self._slots[name] = _Slot()
            s.raw, s.count, s.arrived = raw, s.count + 1, t
        if self.observer is not None:
            self.observer(name)

    def take(self, name: str) -> Tuple[Optional[bytes], int, float]:
        with self._lock:
            s = self._slots.get(name)
            if s is None or s.raw is None:
                return None, 0, 0.0
            raw, n = s.raw, s.count
            s.raw, s.count = None, 0
            return raw, n, s.arrived

    def subscriber(self, session: Any, key_expr: str, keys: Keys) -> Any:
        """Declare a subscriber on ``key_expr`` feeding this inbox by name."""
        return session.declare_subscriber(key_expr, lambda s: self.put(keys.name_of(s.key_expr),
                                                                       s.payload.to_bytes()))


def echo_subscriber(session: Any, keys: Keys, kind: str, book: Any, names: Optional[Sequence[str]],
                    sender_kind: str, sender: str) -> Any:
    """Feed ``book`` (an :class:`cohaptics.cell.echo.EchoBook`) the challenges
    that the rostered ``names`` of ``kind`` (robot, haptics; None: any name,
    the book's limit bounds them) send to ``sender_kind``/``sender``."""
    allowed = None if names is None else frozenset(names)

    def on(sample: Any) -> None:
        name = keys.name_of(sample.key_expr)
        got = decode_challenge(sample.payload.to_bytes()) if allowed is None or name in allowed else None
        if got is not None:
            book.heard(name, *got)
    return session.declare_subscriber(keys.challenge(kind, "*", sender_kind, sender), on)


class Challenges:
    """A receiving node's challenges on the bus: one publisher per sender
    stream of its :class:`cohaptics.cell.echo.Challenger` (streams named
    ``(sender kind, sender)``); :meth:`publish` once per step."""

    def __init__(self, keys: Keys, kind: str, name: str, challenger: Any) -> None:
        self.keys, self.kind, self.name, self.challenger = keys, kind, name, challenger
        self._pubs: Dict[Any, Any] = {}

    def declare(self, session: Any, keep: Callable[[Any], Any]) -> None:
        for sender_kind, sender in self.challenger.senders:
            key = self.keys.challenge(self.kind, self.name, sender_kind, sender)
            self._pubs[(sender_kind, sender)] = keep(session.declare_publisher(key))

    def publish(self) -> None:
        for sender, counter, nonce in self.challenger.due():
            self._pubs[sender].put(encode_challenge(counter, nonce))

    def close(self) -> None:
        self._pubs.clear()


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
