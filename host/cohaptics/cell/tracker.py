"""Tracker node: each worker's tracked points on the bus, through the sample guard.

Per worker, one :class:`cohaptics.mocap.HandTracker` per tracked point (any
mocap source: UDP CHP2 bridge, replay, simulated hand) does the guard,
calibration and filter. Each step publishes one POINTS message for all its
workers on ``tracker/<name>/points`` (signed with this tracker node's key,
see :mod:`cohaptics.cell.bus`), echoing every robot's newest challenge
(``echo/robot/*``) so each robot measures the message's age. When any of a
worker's points is refused by its guard, that worker's points are NaN:
"position unknown", never a stale pose.

One clock for the step and the sources: the node ticks a
:class:`cohaptics.cycle.ControllerClock` once per step and the sources read
it, so a UDP source stamps every worker's sample with the step's time, not
with the (later, under load) moment it was read; else the guard refuses the
last workers' samples as "from the future". Build the sources with
:attr:`TrackerNode.source_clock` or pass the node the clock they were built with.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Union

import numpy as np

from cohaptics.cycle import ControllerClock
from cohaptics.timing import RATE_HZ
from cohaptics.mocap import HandTracker
from cohaptics.mocap.pose_auth import TrackerKey

from .bus import KIND_POINTS, BusConfig, BusError, Keys, Sealer, echo_subscriber, encode_points
from .echo import EchoBook
from .node import Node

__all__ = ["TrackerNode"]


class TrackerNode(Node):
    """Publishes ``tracker/<name>/points`` for every worker in ``trackers``.

    trackers: worker -> HandTracker (one point) or a sequence of them (the
    same count for every worker); tracker_key: this node's key, or a
    mapping tracker name -> key (:class:`CellKeys.tracker`); robots: the
    roster's robots, whose challenges it echoes (None: any, up to 64); clock: the ControllerClock
    the sources read (or a time source the node wraps in one)."""

    kind = "tracker"

    def __init__(self, bus: BusConfig, keys: Keys, trackers: Mapping[str, Union[HandTracker, Sequence[HandTracker]]],
                 tracker_key: Union[TrackerKey, Mapping[str, TrackerKey]], *, robots: Optional[Sequence[str]] = None,
                 name: str = "tracker", rate_hz: float = RATE_HZ,
                 clock: Union[ControllerClock, Callable[[], float]] = time.monotonic) -> None:
        self.source_clock = clock if isinstance(clock, ControllerClock) else ControllerClock(clock)
        super().__init__(bus, keys, name, rate_hz=rate_hz, clock=self.source_clock.tick)
        self.trackers: Dict[str, list] = {}
        for w, t in trackers.items():
            keys.health(w)  # checks the name
            self.trackers[w] = [t] if isinstance(t, HandTracker) else list(t)
        counts = {len(t) for t in self.trackers.values()}
        if len(counts) > 1:
            raise BusError("tracker %s: every worker needs the same number of points, got %s" % (name, sorted(counts)))
        self.n_points = counts.pop() if counts else 1
        if not isinstance(tracker_key, TrackerKey):
            if name not in tracker_key:
                raise BusError("no bus key for tracker %s: create it with 'cohaptics keys tracker new tracker.%s'"
                               % (name, name))
            tracker_key = tracker_key[name]
        self.robots = None if robots is None else tuple(robots)
        self._sealer = Sealer(tracker_key)  # its clock's skew does not matter: robots measure ages
        self._echoes = EchoBook(time.monotonic)  # only ages the receivers it remembers
        self._key = keys.points(name)
        self._pub: Any = None
        self.unknown: Dict[str, str] = {}  # worker -> why its position was published as unknown

    def _declare(self, session: Any) -> None:
        self._keep(echo_subscriber(session, self.keys, "robot", self._echoes, self.robots, "tracker", self.name))
        self._pub = self._keep(session.declare_publisher(self._key))

    def points(self, worker: str, now: float) -> np.ndarray:
        """The (K,3) points to publish for ``worker``: NaN rows if any guard refused."""
        ests = [t.update(now) for t in self.trackers[worker]]
        bad = [e.reason for e in ests if not e.ok]
        if bad:
            self.unknown[worker] = bad[0] or "tracking invalid"
            return np.full((len(ests), 3), np.nan)
        self.unknown.pop(worker, None)
        return np.array([e.position for e in ests], dtype=float)

    def step(self) -> None:
        self._require_started()
        now = self.clock()
        body = encode_points(now, {w: self.points(w, now) for w in self.trackers}, self.n_points)
        self._pub.put(self._sealer.seal(KIND_POINTS, self._key, body, self._echoes.take()))
        self.steps += 1

    def _close_extra(self) -> None:
        self._pub = None
