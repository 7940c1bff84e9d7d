"""What a control loop reports, once per cycle, to whoever records or shows it.

The live loop (:func:`cohaptics.live.run_live`) and the simulator both build
one :class:`Cycle` per control period and hand it, with the occasional
:class:`Event`, to a :class:`Telemetry` fan-out. The sinks behind it are the
MCAP recorder, the live view and the LSL outlets; each is optional.

Concurrency contract: ``cycle()`` and ``event()`` are called from the control
loop and must return quickly. A sink that needs I/O queues the record and
writes it on its own thread. A sink that raises is dropped with a warning
(and counted in ``Telemetry.dropped``); it never stops the loop, because a
broken recorder must not halt a robot that is otherwise safe.

Times: ``t`` is the loop's monotonic clock (seconds; simulated seconds in
the simulator) and ``wall`` the wall clock (``time.time()``) of the same
instant, so a recording can be lined up with other logs.

Rows: a Cycle flattened into one tuple of floats laid out as :data:`ROW`
says (:func:`cohaptics.liveview.channels.cycle_row`, which needs the
controller's branch codes). It is what the sinks keep of a cycle: the
simulator appends rows directly (a tuple costs a microsecond, a Cycle
tens), and the recorder and the live view build their messages from rows,
so both show the same numbers.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Protocol, Tuple, runtime_checkable

import numpy as np

__all__ = ["Cycle", "Event", "EVENT_KINDS", "Sink", "Telemetry", "ROW", "ROW_INDEX", "width", "offsets"]

# Event kinds a loop may report (a sink must accept unknown ones, too).
EVENT_KINDS = (
    "status",           # a device STATUS event: fields are the decoded event
    "protective_stop",  # fields: reason, code (the guard's), on (True at start, False at end)
    "deadline_miss",    # fields: late_ms
    "haptics_lost",     # fields: reason, on (True at start, False when confirmed again)
    "run_start",        # fields: what the run is (robot, mocap, device, experiment, condition, seed ...)
    "run_end",          # fields: the run's summary
)


# (field, width, unit / meaning). A row is one flat tuple of floats: these
# fields' values in order, each field its width of columns (offsets()).
# ``P`` is the number of tracked points of the run (``n_points`` in its
# run_start event), so ``3P`` columns hold P points as x, y, z.
ROW: Tuple[Tuple[str, str, str], ...] = (
    ("t", "1", "s, the loop's monotonic clock (simulated s in the simulator)"),
    ("wall", "1", "s since the epoch, time.time() at the same instant"),
    ("q", "6", "joint positions, rad"),
    ("qd", "6", "commanded joint velocities, rad/s"),
    ("tcp", "3", "TCP position in the base frame, m"),
    ("tcp_pose", "12", "TCP pose: the top three rows of its 4x4 transform in the base frame, row by row"),
    ("raw", "3P", "raw tracker samples in the base frame, m (NaN: no sample)"),
    ("points", "3P", "calibrated, filtered tracked points in the base frame, m"),
    ("tracker_ok", "1", "1: the sample guard accepted the tracker, 0: fault"),
    ("d_ro", "P", "robot to each tracked point, m"),
    ("d", "1", "the distance the controller used, m (inf: no point)"),
    ("branch", "1", "controller branch code (control.apf.BRANCH_CODES: position 0, collision_I 1, collision_II 2, fdcm 3, "
                    "protective_stop 4)"),
    ("halt", "1", "1: a protective stop was applied"),
    ("late_ms", "1", "how late the cycle started, ms"),
    ("sp_pos_mm", "1", "setpoint sent: contact position, mm (NaN: no device)"),
    ("sp_depth_mm", "1", "setpoint sent: contact depth, mm"),
    ("sp_slot", "1", "setpoint sent: vibration slot"),
    ("haptics_ok", "1", "1: the device confirmed its cues, 0: not, NaN: no device"),
    ("r_pos_mm", "1", "what the device rendered: contact position, mm (NaN: unknown)"),
    ("r_depth_mm", "1", "rendered contact depth, mm"),
    ("r_m1", "1", "rendered motor 1 duty"),
    ("r_m2", "1", "rendered motor 2 duty"),
    ("hand", "3", "simulator only: the modelled worker's true hand, m (NaN otherwise)"),
    ("label", "1", "simulator only: the robot's trajectory number (0 idle)"),
)
ROW_INDEX: Dict[str, int] = {name: i for i, (name, _, _) in enumerate(ROW)}


def width(spec: str, n_points: int) -> int:
    """Columns of a field: "3P" with 2 points is 6."""
    if spec.endswith("P"):
        return int(spec[:-1] or 1) * n_points
    return int(spec)


def offsets(n_points: int) -> Dict[str, Tuple[int, int]]:
    """field -> (first column, width) in a flat row with P = n_points."""
    out, at = {}, 0
    for name, spec, _ in ROW:
        w = width(spec, n_points)
        out[name] = (at, w)
        at += w
    return out


@dataclass(eq=False)
class Cycle:
    """One control cycle. Arrays may be reused by the loop after the call:
    a sink that keeps one copies it.

    points: (N, 3) filtered tracked points in the base frame, metres (N may
    be 0; all NaN while the tracker is not ok). raw: (N, 3) raw samples in
    the base frame, or None when none arrived. d_ro: (N,) distance from the
    robot to each point (empty without points). branch: the controller's
    branch (``Branch.value``). setpoint: the renderer's Setpoint sent this
    cycle (None: no device). halt: a protective stop was applied.
    haptics_ok: the device confirmed its cues (None: no device)."""

    t: float
    wall: float
    q: np.ndarray
    tcp: np.ndarray
    points: np.ndarray
    raw: Optional[np.ndarray]
    tracker_ok: bool
    tracker_reason: Optional[str]
    branch: str
    qd: np.ndarray
    d_ro: np.ndarray
    setpoint: Any = None
    halt: bool = False
    haptics_ok: Optional[bool] = None
    late_ms: float = 0.0
    extra: dict = field(default_factory=dict)  # source-specific fields (sim: worker, label ...)


@dataclass(frozen=True)
class Event:
    """Something that happened at loop time ``t``: ``kind`` is one of EVENT_KINDS."""

    t: float
    wall: float
    kind: str
    fields: dict


@runtime_checkable
class Sink(Protocol):
    def cycle(self, c: Cycle) -> None: ...

    def event(self, e: Event) -> None: ...

    def close(self) -> None: ...


class Telemetry:
    """Fan-out to the sinks; a failing sink is dropped (module docstring)."""

    def __init__(self, sinks: Iterable[Sink] = ()) -> None:
        self.sinks: List[Sink] = list(sinks)
        self.dropped: List[str] = []

    def __bool__(self) -> bool:
        return bool(self.sinks)

    def add(self, sink: Sink) -> None:
        self.sinks.append(sink)

    def cycle(self, c: Cycle) -> None:
        for s in tuple(self.sinks):
            try:
                s.cycle(c)
            except Exception as exc:  # noqa: BLE001 - a sink must not stop the loop
                self._drop(s, exc)

    def event(self, e: Event) -> None:
        for s in tuple(self.sinks):
            try:
                s.event(e)
            except Exception as exc:  # noqa: BLE001
                self._drop(s, exc)

    def close(self) -> None:
        for s in tuple(self.sinks):
            try:
                s.close()
            except Exception as exc:  # noqa: BLE001
                self._drop(s, exc)
        self.sinks.clear()

    def _drop(self, sink: Sink, exc: BaseException) -> None:
        if sink in self.sinks:
            self.sinks.remove(sink)
        name = type(sink).__name__
        self.dropped.append("%s: %s" % (name, exc))
        print("WARNING: telemetry sink %s failed and was dropped (%s); the loop goes on" % (name, exc),
              file=sys.stderr)
