"""Receiver side of the bus: a tracker's points, a worker's cue reports, a robot's states.

:class:`PointsFeed` turns the newest POINTS message of one tracker node into
each of its workers' samples, and :class:`WorkerFeed` judges one worker's
with one :class:`cohaptics.mocap.SampleGuard` per point: a message that fails
authentication (or was signed for another cell or key), replays a counter,
floods the key, or whose age cannot be measured, is a source fault; a
measured age over ``max_age`` is stale; NaN is "position unknown"; a jump is
a jump. So every fault the pose stream knows applies to the bus too, by the
same code. :class:`HealthFeed` does the same for a haptics node's reports,
and :class:`StateFeed` for a robot's states (the haptics node, the recorder).

Ages are measured, never read off the sender's clock: each feed holds a
:class:`cohaptics.cell.echo.Freshness` of its node's challenger, and a
sample's time on this node's clock is ``now - age``.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from cohaptics.mocap.guard import SampleGuard
from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.mocap.sources import PoseSample, SourceFault

from .bus import (KIND_HEALTH, KIND_POINTS, KIND_STATE, MAX_MESSAGES_PER_STEP, BusError, CounterCheck, Frame,
                  decode_health, decode_points, decode_state, open_frame)
from .echo import Freshness, FreshnessError

__all__ = ["WorkerFeed", "PointsFeed", "HostFeed", "HealthFeed", "StateFeed", "MeasuredStream", "flood_fault"]


def flood_fault(count: int) -> SourceFault:
    return SourceFault("flood", "flood: %d messages on one key in one control step (limit %d)"
                       % (count, MAX_MESSAGES_PER_STEP))


class MeasuredStream:
    """One sender's stream on one key: verify, refuse replays, measure the age.

    :meth:`open` returns (frame, age s) of the newest message, or raises
    BusError / FreshnessError with the guard's code."""

    def __init__(self, key: TrackerKey, key_expr: str, kind: int, fresh: Optional[Freshness]) -> None:
        self.key, self.key_expr, self.kind, self.fresh = key, key_expr, kind, fresh
        self.counters = CounterCheck()

    def open(self, raw: bytes, count: int, arrived: float, now: float) -> Tuple[Frame, float]:
        if count > MAX_MESSAGES_PER_STEP:
            raise BusError(flood_fault(count).reason, "flood")
        f = open_frame(raw, self.key, self.kind, self.key_expr)
        self.counters.check(f.counter)
        age = self.fresh.age(f.stamp, f.echoes, arrived, now) if self.fresh is not None else 0.0
        return f, age


class WorkerFeed:
    """One worker's points as the robot node sees them: one guard per point."""

    def __init__(self, worker: str, n_points: int = 1, *, max_age: float = 0.05) -> None:
        self.worker, self.n = worker, int(n_points)
        self.guards = [SampleGuard(max_age=max_age) for _ in range(self.n)]
        self.latest: list = [None] * self.n
        self.fault: Optional[SourceFault] = None
        self.faults = 0

    def judge(self, now: float) -> Tuple[Optional[np.ndarray], Optional[str]]:
        """(points (K,3), None) when every point is accepted, else (None, reason)."""
        fault, self.fault = self.fault, None
        reason = None
        for g, s in zip(self.guards, self.latest):
            v = g.check(s, now, fault)
            if not v.ok and reason is None:
                reason = v.reason
        if reason is not None:
            self.faults += 1
            return None, reason
        return np.array([s.position for s in self.latest]), None


class PointsFeed:
    """One tracker node's POINTS as a robot node sees them, split into its workers' feeds."""

    def __init__(self, tracker: str, key: TrackerKey, key_expr: str, workers: Sequence[str], n_points: int,
                 fresh: Freshness, *, max_age: float = 0.05) -> None:
        self.tracker, self.n = tracker, int(n_points)
        self.stream = MeasuredStream(key, key_expr, KIND_POINTS, fresh)
        self.workers = {w: WorkerFeed(w, n_points, max_age=max_age) for w in workers}

    def take(self, raw: Optional[bytes], count: int, arrived: float, now: float) -> None:
        """Hand the newest message (if any) to the workers' feeds as samples or a fault."""
        if raw is None and count <= MAX_MESSAGES_PER_STEP:
            return
        try:
            frame, age = self.stream.open(raw or b"", count, arrived, now)
            _t, pts = decode_points(frame.body, self.n)
        except (BusError, FreshnessError) as e:
            for feed in self.workers.values():
                feed.fault = SourceFault(e.code, "%s: %s" % (e.code, e))
            return
        for w, feed in self.workers.items():
            p = pts.get(w)
            if p is None:
                feed.fault = SourceFault("malformed", "malformed: tracker %s's points omit worker %s"
                                         % (self.tracker, w))
            else:
                feed.latest = [PoseSample(now - age, row.copy()) for row in p]


class _Judged:
    """The newest accepted message of one measured stream: time on this
    node's clock (None: none, or the last one refused) and why not."""

    def __init__(self, stream: MeasuredStream, decode: Callable[[bytes], Dict[str, Any]], what: str) -> None:
        self.stream, self.decode, self.what = stream, decode, what
        self.t: Optional[float] = None
        self.body: Dict[str, Any] = {}
        self.refused = ""

    def take(self, raw: Optional[bytes], count: int, arrived: float, now: float) -> None:
        if raw is None and count <= MAX_MESSAGES_PER_STEP:
            return
        try:
            frame, age = self.stream.open(raw or b"", count, arrived, now)
            self.body = self.decode(frame.body)
        except (BusError, FreshnessError) as e:
            self.t, self.refused = None, "%s refused: %s: %s" % (self.what, e.code, e)
            return
        self.t, self.refused = now - age, ""


class HostFeed(_Judged):
    """One haptics host's HEALTH messages as a robot node sees them: alive
    (its liveliness token), and its last authenticated reports (``body``:
    worker -> report) with their time on this node's clock."""

    def __init__(self, host: str, key: TrackerKey, key_expr: str, fresh: Freshness) -> None:
        super().__init__(MeasuredStream(key, key_expr, KIND_HEALTH, fresh), decode_health, "haptics report")
        self.host = host
        self.alive = False
        self.refused = "no report from the haptics node yet"


class HealthFeed:
    """A worker's cue report as a robot node sees it, through its host's feed:
    the host alive, its report no older than ``max_age`` and confirming cues."""

    def __init__(self, worker: str, host: HostFeed, *, max_age: float = 0.05) -> None:
        self.worker, self.host, self.max_age = worker, host, float(max_age)

    @property
    def alive(self) -> bool:
        return self.host.alive

    @property
    def t(self) -> Optional[float]:
        return self.host.t

    @property
    def refused(self) -> str:
        return self.host.refused

    @property
    def body(self) -> Dict[str, Any]:
        return self.host.body.get(self.worker) or {"reason": "host %s reports nothing for %s"
                                                   % (self.host.host, self.worker)}

    def lost(self, now: float) -> Optional[str]:
        """Why the worker is not known to be cued, or None if cues are confirmed."""
        if not self.alive:
            return "haptics node of %s is not alive" % self.worker
        if self.t is None:
            return self.refused
        if now - self.t > self.max_age:
            return "haptics report of %s is %.3f s old (limit %.3f s)" % (self.worker, now - self.t, self.max_age)
        if self.body.get("cued") is not True:
            return "device of %s does not confirm cues: %s" % (self.worker, self.body.get("reason", ""))
        return None


class StateFeed(_Judged):
    """A robot's states as a haptics node (``fresh``: measured) or a recorder
    (``fresh`` None: every message kept, age not judged) sees them."""

    def __init__(self, robot: str, key: TrackerKey, key_expr: str, fresh: Optional[Freshness]) -> None:
        super().__init__(MeasuredStream(key, key_expr, KIND_STATE, fresh), lambda b: decode_state(b, robot),
                         "state")
        self.robot = robot
