"""Recorder node: keeps every robot's state messages of a cell run.

It subscribes to ``robot/*/state``, verifies each message with that robot's
key (a message it cannot verify is counted and not kept: the record is
evidence), and keeps what the metrics need (:class:`CellLog`: time, TCP,
branch, d_RO per worker). Unlike the control nodes it keeps *every*
message, not only the newest per step.

The full record: each verified message also goes to every :class:`Sink`
(``write(key, t, body)``); ``cohaptics node recorder`` and ``cohaptics cell``
attach :class:`cohaptics.cell.mcap_sink.McapCellSink`, which writes the whole
cell to one MCAP file. A sink that raises is dropped with a warning, so a full
disk never stops the recorder's own log.
"""

from __future__ import annotations

import threading
import time
import warnings
from typing import Any, Callable, Dict, List, Mapping, Optional, Protocol, Sequence

from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.timing import RATE_HZ

from .bus import BusConfig, BusError, Keys
from .cell_log import CellLog, RobotTrackBuilder
from .feeds import StateFeed
from .node import Node

__all__ = ["Sink", "RecorderNode"]


class Sink(Protocol):
    def write(self, key: str, t: float, body: Dict[str, Any]) -> None: ...


class RecorderNode(Node):
    """Records the states of ``robot_keys``' robots, d_RO in ``workers`` order.

    t0: the cell clock's zero on CLOCK_MONOTONIC (the robots' ``t``)."""

    kind = "recorder"

    def __init__(self, bus: BusConfig, keys: Keys, robot_keys: Mapping[str, TrackerKey], workers: Sequence[str], *,
                 name: str = "recorder", t0: float = 0.0, sinks: Sequence[Sink] = (),
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, keys, name, rate_hz=RATE_HZ, clock=clock)
        self.robot_keys = dict(robot_keys)
        self.workers = list(workers)
        self.t0 = t0
        self.sinks: List[Sink] = list(sinks)
        self.builders = {r: RobotTrackBuilder(self.workers) for r in self.robot_keys}
        # Not judged for age (no challenge): the record keeps every verified state.
        self._feeds = {r: StateFeed(r, k, keys.state(r), None) for r, k in self.robot_keys.items()}
        self._lock = threading.Lock()
        self._queue: List[tuple] = []
        self.refused: Dict[str, int] = {}

    def _declare(self, session: Any) -> None:
        self._keep(session.declare_subscriber("%s/robot/*/state" % self.keys.base, self._on_state))

    def _on_state(self, sample: Any) -> None:
        with self._lock:
            self._queue.append((self.keys.name_of(sample.key_expr), sample.payload.to_bytes()))

    def step(self) -> None:
        with self._lock:
            batch, self._queue = self._queue, []
        for robot, raw in batch:
            self.take(robot, raw)
        self.steps += 1

    def take(self, robot: str, raw: bytes) -> Optional[Dict[str, Any]]:
        """Verify one state message and keep it; None if refused (counted)."""
        feed = self._feeds.get(robot)
        try:
            if feed is None:
                raise BusError("state of robot %s, which is not in the roster" % robot, "unknown_robot")
            frame, _age = feed.stream.open(raw, 1, 0.0, 0.0)
            body = feed.decode(frame.body)
        except BusError as e:
            self.refused[e.code] = self.refused.get(e.code, 0) + 1
            return None
        t = float(body.get("t", 0.0)) - self.t0
        workers = {w: (v or {}).get("d") for w, v in (body.get("workers") or {}).items()}
        self.builders[robot].add(t, body.get("tcp", (float("nan"),) * 3), str(body.get("branch")), workers)
        for s in list(self.sinks):
            try:
                s.write(self.keys.state(robot), t, body)
            except Exception as e:  # a sink must not stop the record
                warnings.warn("recorder sink %r dropped: %s" % (s, e))
                self.sinks.remove(s)
        return body

    def log(self, info: Optional[Dict[str, Any]] = None) -> CellLog:
        """What was recorded, as a CellLog (worker info is the launcher's to add)."""
        self.step()
        run = dict(info or {})
        run["refused"] = dict(self.refused)
        run["dropped_out_of_order"] = {r: b.dropped for r, b in self.builders.items()}
        return CellLog({r: b.track() for r, b in self.builders.items()}, list(self.workers), {}, run)
