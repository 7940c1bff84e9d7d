"""The live loop: tracker -> transform -> filter -> controller -> robot, and
controller -> renderer -> device, at the control rate.

Every cycle reads the newest hand sample (the guard turns stale, missing,
NaN, out-of-order or jumping samples into a protective stop), steps the APF
controller, applies its output to the robot back-end, and posts the rendered
setpoint to the haptic device (latest value wins). Deadline misses are
counted, not hidden. Any error, and Ctrl-C, stops the robot before the loop
returns.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from cohaptics.control import APFConfig, APFController, Goal
from cohaptics.control.renderer import HapticRenderer, RenderConfig
from cohaptics.errors import CohapticsError
from cohaptics.mocap import HandTracker
from cohaptics.mocap.calibration import RigidFit
from cohaptics.mocap.sources import open_source
from cohaptics.robot.base import RobotBackend
from cohaptics.robot.sim import SimRobot

__all__ = ["LiveStats", "open_robot", "GoalCycler", "run_live", "ControllerClock"]


class LiveError(CohapticsError):
    pass


@dataclass
class LiveStats:
    """What a live run did."""

    cycles: int = 0
    deadline_misses: int = 0
    worst_late_ms: float = 0.0
    branches: Dict[str, int] = field(default_factory=dict)
    protective_stops: int = 0
    last_reason: Optional[str] = None
    min_distance_m: float = float("inf")
    stopped_cleanly: bool = False

    def summary(self) -> str:
        shares = ", ".join("%s %d" % kv for kv in sorted(self.branches.items()))
        d = "%.3f m" % self.min_distance_m if np.isfinite(self.min_distance_m) else "no valid hand sample"
        return ("%d cycles, %d deadline misses (worst %.1f ms late), branches: %s; min hand distance %s; "
                "protective stops %d%s; robot stopped %s"
                % (self.cycles, self.deadline_misses, self.worst_late_ms, shares or "none", d,
                   self.protective_stops, " (last: %s)" % self.last_reason if self.last_reason else "",
                   "cleanly" if self.stopped_cleanly else "NOT confirmed"))


class ControllerClock:
    """One clock for the loop and its in-process sources. The loop calls
    :meth:`tick` (a fresh ``time.monotonic()``); a source calls the clock
    itself and gets the loop's latest reading. So a simulated or replayed hand
    is sampled at the controller's ``now`` of the cycle, never a few ms after
    it (which the guard, rightly, calls a sample from the future)."""

    def __init__(self, source: Callable[[], float] = time.monotonic) -> None:
        self._source = source
        self.now = source()

    def tick(self) -> float:
        self.now = self._source()
        return self.now

    def __call__(self) -> float:
        return self.now


def open_robot(spec: str) -> RobotBackend:
    """``sim`` (kinematic UR10) or ``ur:HOST`` (ur_rtde, optional extra)."""
    kind, _, rest = spec.partition(":")
    if kind == "sim":
        return SimRobot()
    if kind == "ur" and rest:
        from cohaptics.robot.rtde import URRTDEBackend

        return URRTDEBackend(rest)
    raise LiveError("bad robot %r: use sim or ur:HOST (e.g. ur:192.168.1.10)" % spec)


class GoalCycler:
    """Cycles the TCP through via-points, moving on when within tol (m)."""

    def __init__(self, points: Sequence[Sequence[float]], tol: float = 0.005) -> None:
        self.points = [np.asarray(p, dtype=float) for p in points]
        if not self.points:
            raise LiveError("no goal points given")
        self.tol = tol
        self.index = 0

    def goal(self, tcp: np.ndarray) -> Goal:
        if np.linalg.norm(self.points[self.index] - tcp) < self.tol:
            self.index = (self.index + 1) % len(self.points)
        return Goal(self.points[self.index])


def default_goals(robot: RobotBackend) -> List[np.ndarray]:
    """A to-and-fro 0.4 m move in front of the robot's current TCP."""
    p = robot.read_state().tcp_position.copy()
    return [p + np.array([0.0, 0.2, 0.0]), p + np.array([0.0, -0.2, 0.0])]


async def run_live(robot: RobotBackend, tracker: HandTracker, device: Any, *, goals: GoalCycler,
                   config: APFConfig | None = None, render: RenderConfig | None = None,
                   rate_hz: float = 100.0, duration: float | None = None,
                   clock: Callable[[], float] = time.monotonic,
                   on_cycle: Callable[[Any], None] | None = None,
                   stop: asyncio.Event | None = None) -> LiveStats:
    """Run the loop until ``duration`` seconds have passed or ``stop`` is set
    (None, None: until cancelled); either way the stats are returned.
    ``device`` is a connected :class:`cohaptics.device.Device` (or None to
    drive the robot without haptics)."""
    cfg = config or APFConfig()
    ctrl = APFController(cfg, robot.kinematics)
    renderer = HapticRenderer(render or RenderConfig.from_apf(cfg))
    stats = LiveStats()
    period = 1.0 / rate_hz
    sim = isinstance(robot, SimRobot)
    t0 = clock()
    next_t = t0
    try:
        while (duration is None or clock() - t0 < duration) and not (stop is not None and stop.is_set()):
            now = clock()
            late = now - next_t
            if late > period:
                stats.deadline_misses += 1
                stats.worst_late_ms = max(stats.worst_late_ms, late * 1000.0)
                next_t = now  # resynchronise instead of bursting
            state = robot.read_state()
            hand = tracker.update(now)
            out = ctrl.step(state, hand, goals.goal(state.tcp_position), period)
            robot.apply(out.qd, period, free_drive=out.free_drive, stop=out.protective_stop)
            if sim and (out.free_drive or out.protective_stop):
                robot.advance(period)
            if device is not None:
                device.set_setpoint(renderer.render_output(out))
            stats.cycles += 1
            name = out.branch.value
            stats.branches[name] = stats.branches.get(name, 0) + 1
            if out.protective_stop:
                stats.protective_stops += 1
                stats.last_reason = out.reason
            elif out.d_ro is not None and np.isfinite(out.d_ro):
                stats.min_distance_m = min(stats.min_distance_m, float(out.d_ro))
            if on_cycle is not None:
                on_cycle(out)
            next_t += period
            await asyncio.sleep(max(0.0, next_t - clock()))
    finally:
        # Whatever ended the loop (duration, Ctrl-C, an error): stop the arm.
        try:
            robot.stop()
            if robot.in_free_drive:
                robot.free_drive(False)
            stats.stopped_cleanly = True
        finally:
            if device is not None:
                try:
                    await device.stop()
                except CohapticsError:
                    pass
    return stats


def open_tracker(spec: str, calibration: Optional[str] = None,
                 sim_center: Optional[Sequence[float]] = None,
                 clock: Callable[[], float] = time.monotonic) -> HandTracker:
    """Open a pose source behind the guard, calibration and 1€ filter. A
    simulated hand (``sim``, ``sim:MODE``) wanders around ``sim_center``.
    In-process sources (sim, replay) read ``clock``: pass the loop's
    :class:`ControllerClock` so they share the controller's time."""
    kind = spec.partition(":")[0].strip().lower()
    if kind == "sim" and sim_center is not None:
        from cohaptics.mocap.sources import SimulatedHandSource

        source = SimulatedHandSource(spec.partition(":")[2] or "walk", center=tuple(sim_center), clock=clock)
    elif kind in ("sim", "replay"):
        source = open_source(spec, clock=clock)
    else:
        source = open_source(spec)
    fit = RigidFit.load(calibration) if calibration else RigidFit.identity()
    return HandTracker(source, fit)
