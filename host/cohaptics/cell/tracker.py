"""Tracker node: each worker's tracked points on the bus, through the sample guard.

Per worker, one :class:`cohaptics.mocap.HandTracker` per tracked point (any
mocap source: UDP CHP2 bridge, replay, simulated hand) does the guard,
calibration and filter. Each step publishes one POINTS message per worker
(signed with that worker's tracker key, see :mod:`cohaptics.cell.bus`). When
any of a worker's points is refused by its guard, the whole message is NaN:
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
from typing import Any, Callable, Dict, Mapping, Sequence, Union

import numpy as np

from cohaptics.cycle import ControllerClock
from cohaptics.timing import RATE_HZ
from cohaptics.mocap import HandTracker
from cohaptics.mocap.pose_auth import PoseSigner, TrackerKey

from .bus import BusConfig, BusError, Keys, encode_points
from .node import Node

__all__ = ["TrackerNode"]


class TrackerNode(Node):
    """Publishes ``worker/<w>/points`` for every worker in ``trackers``.

    trackers: worker -> HandTracker (one point) or a sequence of them;
    tracker_keys: worker -> the key that signs its points; clock: the
    ControllerClock the sources read (or a time source the node wraps in one)."""

    kind = "tracker"

    def __init__(self, bus: BusConfig, keys: Keys, trackers: Mapping[str, Union[HandTracker, Sequence[HandTracker]]],
                 tracker_keys: Mapping[str, TrackerKey], *, name: str = "tracker", rate_hz: float = RATE_HZ,
                 clock: Union[ControllerClock, Callable[[], float]] = time.monotonic) -> None:
        self.source_clock = clock if isinstance(clock, ControllerClock) else ControllerClock(clock)
        super().__init__(bus, keys, name, rate_hz=rate_hz, clock=self.source_clock.tick)
        self.trackers: Dict[str, list] = {}
        for w, t in trackers.items():
            keys.points(w)  # checks the name
            self.trackers[w] = [t] if isinstance(t, HandTracker) else list(t)
            if w not in tracker_keys:
                raise BusError("no tracker key for worker %s" % w)
        self._signers = {w: PoseSigner(tracker_keys[w]) for w in self.trackers}
        self._pubs: Dict[str, Any] = {}
        self.unknown: Dict[str, str] = {}  # worker -> why its position was published as unknown

    def _declare(self, session: Any) -> None:
        for w in self.trackers:
            self._pubs[w] = self._keep(session.declare_publisher(self.keys.points(w)))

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
        for w, pub in self._pubs.items():
            pub.put(encode_points(self._signers[w], now, self.points(w, now)))
        self.steps += 1

    def _close_extra(self) -> None:
        self._pubs.clear()
