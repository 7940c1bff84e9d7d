"""Named rigid bodies from a vendor's motion-capture client, one tracked point each.

A vendor client (NatNet, QTM RT, libmotioncapture) runs in a worker thread
and hands every frame it decodes to :meth:`BodySource.deposit`; the control
loop takes the newest frame with :meth:`BodySource.read_bodies` without
blocking. A frame's bodies are stamped with the consumer's clock when
read() takes them, so the guard's age check measures how long the pose has
waited here, and, where the tracker stamps its frames itself (NatNet's and
QTM's frame timestamps), how much longer its path has become:

growing delay  these streams carry no MAC, so nothing proves when a frame
              was made; but the tracker's own timestamp ``t`` does show a
              delay that grows. Each frame's lag (arrival minus ``t``) is
              the tracker's clock offset plus its path's delay; the least
              lag of the session (:class:`DelayWatch`, raised by 100 ppm of
              the elapsed time so clock drift never reads as delay) is the
              offset plus the least delay. The frame is stamped
              ``t + least lag`` (never later than its read), so any delay
              added since shows as age and the guard's stale check stops
              the robot: a relay that starts holding frames mid-stream is
              caught within the guard's max_age, across reconnections while
              the tracker's clock runs on. A delay present from the first
              frame cannot be told from a clock offset, and whoever is on
              the path can forge frames outright (docs/mocap.md).

What is a fault, and reaches the guard of every body (protective stop):

frame_drop    the server's frame counter skipped more than ``max_frame_gap``
              frames (lost datagrams, an overloaded server or link);
restart       the counter went backwards, or the client had to reconnect
              (server restart, new session): nothing from before may be
              trusted as the continuation of the stream;
disconnected  the client has no session with the server;
malformed     the vendor client could not decode a packet.

and of one body only:

body_lost     the newest frame has no valid pose for that body: the server
              flagged it untracked or occluded, sent NaN, or the body is no
              longer in the frame (or in the server's model list). This
              holds for every read until a frame with a valid pose arrives:
              the last good pose is never returned as if it were current.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence
from urllib.parse import parse_qs

import numpy as np

from ._errors import PoseSourceError
from .sources import PoseSample, PoseSource, SourceFault

__all__ = ["BodyFrame", "BodySource", "BodyStats", "DelayWatch", "host_port", "parse_spec", "quat_xyzw_to_wxyz"]

Clock = Callable[[], float]
Pose = tuple  # (position (3,) metres, quaternion (4,) w, x, y, z or None)


@dataclass(frozen=True)
class BodyFrame:
    """One decoded frame: ``number`` is the server's frame counter (None if
    the client library exposes none); ``poses`` maps body name -> (position
    in metres, quaternion w, x, y, z or None), valid poses only; ``t`` the
    tracker's own timestamp of the frame, seconds on its clock (None if the
    protocol carries none)."""

    number: int | None
    poses: Mapping[str, Pose]
    t: float | None = None


class DelayWatch:
    """The least lag (arrival minus the tracker's timestamp) of a stream;
    see the module docstring, "growing delay". Pure: times passed in.

    A reconnection keeps the least lag while the tracker's timestamps go on
    forward (the same tracker clock: a relay that holds frames long enough
    to force a reconnect gains nothing); timestamps that go back mean the
    tracker restarted its clock, and the least lag starts afresh."""

    def __init__(self, drift: float = 1e-4) -> None:
        self.drift = float(drift)
        self.floor: float | None = None
        self._at = 0.0
        self._last_t = -math.inf
        self._new_session = False

    def new_session(self) -> None:
        """The client reconnected: the next timestamp tells whether the clock restarted."""
        self._new_session = True

    def arrived(self, t: float, received: float) -> float:
        """Note a frame stamped ``t`` that arrived at ``received``; the
        earliest consumer time it can have been made, as far as the
        stream's least delayed frame tells."""
        if self._new_session and t < self._last_t:
            self.floor = None
        self._new_session = False
        self._last_t = t
        lag = received - t
        if self.floor is None:
            self.floor = lag
        else:
            self.floor = min(self.floor + self.drift * max(0.0, received - self._at), lag)
        self._at = received
        return t + self.floor


@dataclass
class BodyStats:
    """Counters of a BodySource (frames as the worker saw them)."""

    frames: int = 0
    frame_drops: int = 0
    restarts: int = 0
    disconnects: int = 0
    malformed: int = 0
    lost: dict = field(default_factory=dict)  # body name -> frames without a valid pose
    tracked: dict = field(default_factory=dict)  # body name -> frames with a valid pose
    streamed: set = field(default_factory=set)  # names the tracker sent (at most MAX_NAMES_KEPT)
    last_error: str | None = None


MAX_NAMES_KEPT = 64  # of the names a tracker streams, for the "never appeared" line


def _finite_pose(pos, quat) -> bool:
    return all(math.isfinite(v) for v in pos) and (quat is None or all(math.isfinite(v) for v in quat))


class BodySource(PoseSource):
    """Base of the vendor sources; a subclass starts a worker that calls
    :meth:`deposit`, :meth:`report` and :meth:`session_started`.

    bodies: the rigid-body names to follow, in the order of the tracked
    points. read() and take_fault() serve the first body, so a BodySource
    also works behind the single-point HandTracker.
    """

    def __init__(self, kind: str, bodies: Sequence[str], *, clock: Clock = time.monotonic,
                 max_frame_gap: int = 1) -> None:
        if not bodies:
            raise PoseSourceError("%s: name the rigid bodies to follow with ?bodies=NAME[,NAME...]" % kind)
        if len(set(bodies)) != len(bodies):
            raise PoseSourceError("%s: a body is named twice in %s" % (kind, ",".join(bodies)))
        if int(max_frame_gap) < 1:
            raise PoseSourceError("%s: max_gap must be >= 1 frame, got %r" % (kind, max_frame_gap))
        self.kind = kind
        self.bodies = tuple(bodies)
        self.max_frame_gap = int(max_frame_gap)
        self.stats = BodyStats(lost={b: 0 for b in self.bodies}, tracked={b: 0 for b in self.bodies})
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: BodyFrame | None = None
        self._last_number: int | None = None
        self._fault: SourceFault | None = None
        self._connected = False
        self._new_session = False
        self._latest: list[PoseSample | None] = [None] * len(self.bodies)
        self.delay = DelayWatch()
        self._made: float | None = None  # the pending frame's earliest making time (consumer clock)
        self._lost: list[SourceFault | None] = [self._never(b) for b in self.bodies]
        self._stop = threading.Event()

    @staticmethod
    def _never(name: str) -> SourceFault:
        return SourceFault("body_lost", "body_lost: no pose of rigid body %r in this session yet" % name)

    # ----------------------------------------------------------- worker side

    def report(self, code: str, reason: str) -> None:
        """Record a fault for the next read (the first one wins until taken)."""
        with self._lock:
            self._report_locked(code, reason)

    def _report_locked(self, code: str, reason: str) -> None:
        counter = {"frame_drop": "frame_drops", "restart": "restarts", "disconnected": "disconnects",
                   "malformed": "malformed"}[code]
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.last_error = reason
        if code == "disconnected":
            self._connected = False
        if self._fault is None:
            self._fault = SourceFault(code, reason)

    def session_started(self) -> None:
        """The client (re)connected: a stream that ran before is a restart."""
        with self._lock:
            if self._last_number is not None or self.stats.frames:
                self._report_locked("restart", "restart: %s session re-established; poses start afresh" % self.kind)
            self._last_number = None
            self._connected = True
            self._pending = None
            self.delay.new_session()
            self._new_session = True  # the consumer forgets every pose of the old session

    def deposit(self, frame: BodyFrame) -> None:
        """Hand over one decoded frame (worker thread)."""
        with self._lock:
            self.stats.frames += 1
            n, last = frame.number, self._last_number
            if n is not None and last is not None:
                if n <= last:
                    self._report_locked("restart", "restart: %s frame counter went back from %d to %d "
                                        "(server restarted?)" % (self.kind, last, n))
                elif n - last > self.max_frame_gap:
                    self._report_locked("frame_drop", "frame_drop: %d %s frames missing after frame %d"
                                        % (n - last - 1, self.kind, last))
            if n is not None:
                self._last_number = n
            self._pending = frame
            if frame.t is not None and math.isfinite(frame.t):
                self._made = self.delay.arrived(frame.t, self._clock())
            else:
                self._made = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # --------------------------------------------------------- consumer side

    def _take(self, now: float) -> None:
        with self._lock:
            frame, self._pending = self._pending, None
            new_session, self._new_session = self._new_session, False
            made = self._made
        if new_session:
            self._latest = [None] * len(self.bodies)
            self._lost = [self._never(b) for b in self.bodies]
        if frame is None:
            return
        stamp = now if made is None else min(made, now)
        streamed = self.stats.streamed
        if len(streamed) < MAX_NAMES_KEPT:
            streamed.update(list(frame.poses)[:MAX_NAMES_KEPT - len(streamed)])
        for i, name in enumerate(self.bodies):
            pose = frame.poses.get(name)
            if pose is None or not _finite_pose(*pose):
                self.stats.lost[name] += 1
                self._latest[i] = None
                self._lost[i] = SourceFault("body_lost", "body_lost: rigid body %r is not tracked in %s frame %s "
                                            "(occluded, untracked or gone)" % (name, self.kind, frame.number))
            else:
                self.stats.tracked[name] += 1
                self._latest[i] = PoseSample(stamp, pose[0], pose[1], i, frame.t, frame.number)
                self._lost[i] = None

    def take_source_fault(self) -> SourceFault | None:
        """The stream-level fault since the last call (and clear it)."""
        with self._lock:
            f, self._fault = self._fault, None
            if f is None and not self._connected:
                f = SourceFault("disconnected", "disconnected: no %s session with the server" % self.kind)
        return f

    def read_bodies(self) -> list[tuple[PoseSample | None, SourceFault | None]]:
        """(newest sample, body fault or None) for every followed body."""
        self._take(self._clock())
        return list(zip(self._latest, self._lost))

    def read(self) -> PoseSample | None:
        self._take(self._clock())
        return self._latest[0]

    def take_fault(self) -> SourceFault | None:
        return self.take_source_fault() or self._lost[0]

    def never_seen(self) -> str | None:
        """One line naming the followed bodies that never had a pose although
        frames arrived (a typo in ?bodies=), else None."""
        s = self.stats
        missing = [b for b in self.bodies if not s.tracked[b]]
        if not missing or not s.frames:
            return None
        names = sorted(s.streamed - set(self.bodies)) or ["no other body"]
        return ("rigid body %s never appeared in %d %s frames (the tracker streams %s): the robot stood in "
                "protective stop; check ?bodies=" % (", ".join(repr(b) for b in missing), s.frames, self.kind,
                                                     ", ".join(names)))

    def summary(self) -> str:
        """One line for the run summary."""
        s = self.stats
        lost = ", ".join("%s %d" % kv for kv in s.lost.items() if kv[1])
        return ("%s: %d frames; frame drops %d, restarts %d, disconnects %d, malformed %d; frames with a body "
                "lost: %s" % (self.kind, s.frames, s.frame_drops, s.restarts, s.disconnects, s.malformed,
                              lost or "none"))

    def close(self) -> None:
        self._stop.set()


def parse_spec(spec: str, kind: str, usage: str) -> tuple[str, dict]:
    """Split ``KIND:ADDRESS?bodies=a,b&max_gap=1`` into (ADDRESS, options).

    Options: bodies (list, required), max_gap (int); any other key is an
    error, so a typo never silently changes the safety settings."""
    head, _, query = spec.partition("?")
    address = head.partition(":")[2]
    if not address:
        raise PoseSourceError("bad mocap source %r: missing address; use %s" % (spec, usage))
    opts: dict = {"bodies": [], "max_gap": 1}
    for key, values in parse_qs(query, keep_blank_values=True, strict_parsing=False).items():
        if key == "bodies":
            opts["bodies"] = [b for v in values for b in v.split(",") if b]
        elif key == "max_gap":
            try:
                opts["max_gap"] = int(values[-1])
            except ValueError:
                raise PoseSourceError("bad mocap source %r: max_gap must be an integer" % spec) from None
        else:
            raise PoseSourceError("bad mocap source %r: unknown option %r (bodies, max_gap); use %s"
                                  % (spec, key, usage))
    if not opts["bodies"]:
        raise PoseSourceError("bad mocap source %r: name the rigid bodies with ?bodies=NAME[,NAME...]; use %s"
                              % (spec, usage))
    return address, opts


def host_port(address: str, default_port: int, spec: str, usage: str) -> tuple[str, int]:
    """``HOST[:PORT]`` -> (host, port)."""
    host, sep, port = address.rpartition(":")
    if not sep:
        return address, default_port
    try:
        number = int(port)
    except ValueError:
        raise PoseSourceError("bad mocap source %r: port must be a number; use %s" % (spec, usage)) from None
    if not 1 <= number <= 65535:  # as udp: refuses it
        raise PoseSourceError("bad mocap source %r: port must be 1..65535, got %d; use %s" % (spec, number, usage))
    return host, number


def quat_xyzw_to_wxyz(q: Sequence[float]) -> np.ndarray:
    """NatNet and Eigen order (x, y, z, w) -> ours (w, x, y, z)."""
    return np.array([q[3], q[0], q[1], q[2]], dtype=np.float64)
