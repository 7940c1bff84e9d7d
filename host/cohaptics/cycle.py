"""One control cycle and one pacer: the loop the live cell (:mod:`cohaptics.live`),
the cell's robot node (:mod:`cohaptics.cell.robot`) and the simulator
(:mod:`cohaptics.sim.runner`) share.

Contract. :meth:`ControlCycle.step` runs, in this order and nowhere else:

1. **state**: ``robot.read_state()``;
2. **estimate**: ``hands.update(now)``: the hand sample the controller may
   trust (a guarded tracker, the cell's worker feeds, the simulated tracker);
3. **controller**: ``controller.step(state, hand, goals.goal(tcp, now), period)``;
4. **stages**: each ``stage(state, hand, out) -> out`` in turn (the
   simulator's whole-body distance and SSM layer plug in here);
5. **haptics-lost policy**: :class:`HapticsGuard` asks its cue source whether
   the worker is being cued and applies the declared
   :class:`HapticsLostPolicy` (``slow``, ``stop``, ``ignore-unsafe``). A
   policy that acts is judged before the robot moves; ``ignore-unsafe``
   (the experiments' "count, do not act") is judged after the display got
   its setpoint, on the freshest health there is;
6. **robot apply**: ``robot.apply`` (the one safe order of mode changes) and
   ``robot.after_apply``;
7. **render**: ``display.show(out)``: the setpoint for the haptic device.

:class:`Pacer` runs a loop at a fixed period on a clock passed in: late
cycles are counted (and the schedule resynchronised), never bursted. The
live loop awaits its waits, a cell node sleeps them.

This module sits below ``live`` and ``cell``: both import it, it imports
neither.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import Any, Callable, List, NamedTuple, Optional, Sequence

import numpy as np

from cohaptics.control import Goal
from cohaptics.errors import CohapticsError
from cohaptics.timing import PERIOD_S

__all__ = ["CycleError", "HapticsLostPolicy", "SLOW_FRACTION", "check_slow_fraction", "HapticsBooks",
           "HapticsGuard", "CycleStep", "ControlCycle", "Pacer", "ControllerClock", "GoalCycler",
           "default_goals", "check_rate"]

SLOW_FRACTION = 0.25  # default share of the controller's speed while haptics are lost
_new_tuple = tuple.__new__


class CycleError(CohapticsError):
    pass


class HapticsLostPolicy(str, enum.Enum):
    """What the robot does while the worker is not being cued."""

    SLOW = "slow"  # joint speeds scaled to the slow fraction
    STOP = "stop"  # protective stop
    IGNORE = "ignore-unsafe"  # drive on, only count (bench tests; the experiments model the cell as published)

    @classmethod
    def parse(cls, value: "str | HapticsLostPolicy") -> "HapticsLostPolicy":
        try:
            return cls(value)
        except ValueError:
            raise CycleError("bad haptics-lost policy %r: use %s" % (value, ", ".join(p.value for p in cls))) from None

    @property
    def acts(self) -> bool:
        """Whether the policy changes what the robot does (then it must be
        judged before the robot moves)."""
        return self is not HapticsLostPolicy.IGNORE


def check_slow_fraction(fraction: float) -> float:
    """The share of speed kept under the slow policy: 0..1 (CycleError otherwise)."""
    if not 0.0 <= fraction <= 1.0:
        raise CycleError("slow fraction must be 0..1, got %r" % (fraction,))
    return float(fraction)


def check_rate(rate_hz: float) -> float:
    """A loop rate, Hz: > 0 (CycleError otherwise)."""
    if not rate_hz > 0:
        raise CycleError("rate must be > 0 Hz, got %r" % (rate_hz,))
    return float(rate_hz)


@dataclass
class HapticsBooks:
    """What the haptics-lost policy did over a run."""

    policy: str = HapticsLostPolicy.SLOW.value
    events: int = 0  # times cues went from confirmed to lost
    cycles: int = 0  # cycles run under the policy (also before the first confirmation)
    seconds: float = 0.0  # total time under the policy
    reason: Optional[str] = None  # the last reason


class HapticsGuard:
    """The haptics-lost policy, written once. ``cues.lost(now, state, out)``
    gives None while the worker is cued (or there is nothing to cue) and the
    reason otherwise; ``cues.describe()`` names the current health (for the
    change back to cued). Until cues are first confirmed the policy holds but no
    loss is counted as an event; ``on_change(lost, reason)`` is called on
    every change after that."""

    def __init__(self, cues: Any, policy: "str | HapticsLostPolicy" = HapticsLostPolicy.SLOW,
                 fraction: float = SLOW_FRACTION, on_change: Callable[[bool, str], None] | None = None) -> None:
        self.cues, self.policy = cues, HapticsLostPolicy.parse(policy)
        self.fraction, self.on_change = check_slow_fraction(fraction), on_change
        self.books = HapticsBooks(self.policy.value)
        self.acts = self.policy.acts
        self.lost = False
        self.confirmed = False

    def judge(self, now: float, state: Any, out: Any, period: float) -> Optional[str]:
        """This cycle's reason the worker is not cued (None: cued), booked."""
        reason = self.cues.lost(now, state, out)
        lost = reason is not None
        books = self.books
        if lost != self.lost:
            self.lost = lost
            if lost and self.confirmed:
                books.events += 1
                books.reason = reason
            if self.on_change is not None and self.confirmed:
                self.on_change(lost, reason if lost else self.cues.describe())
        self.confirmed = self.confirmed or not lost
        if lost:
            books.cycles += 1
            books.seconds += period
        return reason

    def hold(self, lost: bool, qd: np.ndarray, stop: bool) -> tuple:
        """(qd, stop) for the robot under the policy."""
        if not lost:
            return qd, stop
        if self.policy is HapticsLostPolicy.STOP:
            return qd, True
        if self.policy is HapticsLostPolicy.SLOW:
            return qd * self.fraction, stop
        return qd, stop


class CycleStep(NamedTuple):
    """What one cycle decided."""

    now: float
    state: Any  # the RobotState the cycle decided on
    hand: Any  # what the controller was given
    out: Any  # the controller output (after the stages)
    qd: np.ndarray  # what went to the robot (policy applied)
    halt: bool  # a protective stop was commanded (controller or policy)
    setpoint: Any  # what the display was given (None: no display)
    lost: Optional[str]  # why the worker was not cued (None: cued)


class _NoDisplay:
    def show(self, out: Any) -> None:
        return None


class ControlCycle:
    """One control cycle (module docstring), reusable every period.

    robot: a RobotBackend (read_state, apply, after_apply); hands: ``update(now)``
    -> hand sample; controller: ``step(state, hand, goal, dt)`` (the APF);
    goals: ``goal(tcp, now)`` -> Goal; guard: the HapticsGuard; display:
    ``show(out)`` -> setpoint (None: nothing to render); stages: output
    filters run after the controller; period: s."""

    def __init__(self, robot: Any, hands: Any, controller: Any, goals: Any, guard: HapticsGuard, *,
                 display: Any = None, stages: Sequence[Callable[[Any, Any, Any], Any]] = (),
                 period: float = PERIOD_S) -> None:
        self.robot, self.hands, self.controller, self.goals, self.guard = robot, hands, controller, goals, guard
        self.display = display if display is not None else _NoDisplay()
        self.stages: List[Callable[[Any, Any, Any], Any]] = list(stages)
        if not period > 0:
            raise CycleError("a control period must be > 0 s, got %r" % (period,))
        self.period = float(period)

    def step(self, now: float) -> CycleStep:
        period, guard = self.period, self.guard
        state = self.robot.read_state()
        hand = self.hands.update(now)
        out = self.controller.step(state, hand, self.goals.goal(state.tcp_position, now), period)
        for stage in self.stages:
            out = stage(state, hand, out)
        acts = guard.acts
        lost = guard.judge(now, state, out, period) if acts else None
        qd, halt = (out.qd, out.protective_stop) if lost is None else guard.hold(True, out.qd, out.protective_stop)
        self.robot.apply(qd, period, free_drive=out.free_drive and not halt, stop=halt)
        self.robot.after_apply(period)
        sp = self.display.show(out)
        if not acts:
            lost = guard.judge(now, state, out, period)
        # tuple.__new__: the named tuple without its generated __new__ (one call less per cycle)
        return _new_tuple(CycleStep, (now, state, hand, out, qd, halt, sp, lost))


class Pacer:
    """Runs a loop at ``period`` s on ``clock``: :meth:`begin` at the top of
    a cycle (counts a late start as a deadline miss and resynchronises
    instead of bursting), :meth:`wait_s` at the bottom (how long to sleep
    until the next cycle is due). :meth:`running`: until ``duration`` s have
    passed or ``stop`` (anything with ``is_set()``) is set."""

    def __init__(self, period: float, *, clock: Callable[[], float] = time.monotonic,
                 duration: float | None = None, stop: Any = None) -> None:
        if not period > 0:
            raise CycleError("a loop period must be > 0 s, got %r" % (period,))
        self.period, self.clock, self.duration, self.stop = float(period), clock, duration, stop
        self.misses = 0
        self.worst_late_s = 0.0
        self.t0 = self._next = clock()

    def running(self) -> bool:
        if self.stop is not None and self.stop.is_set():
            return False
        return self.duration is None or self.clock() - self.t0 < self.duration

    def begin(self) -> tuple:
        """(now, late s, missed) at the top of a cycle."""
        now = self.clock()
        late = now - self._next
        missed = late > self.period
        if missed:
            self.misses += 1
            self.worst_late_s = max(self.worst_late_s, late)
            self._next = now  # resynchronise instead of bursting
        return now, late, missed

    def wait_s(self) -> float:
        """Seconds to sleep at the bottom of a cycle."""
        self._next += self.period
        return max(0.0, self._next - self.clock())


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


class GoalCycler:
    """Cycles the TCP through via-points, moving on when within tol (m)."""

    def __init__(self, points: Sequence[Sequence[float]], tol: float = 0.005) -> None:
        self.points = [np.asarray(p, dtype=float) for p in points]
        if not self.points:
            raise CycleError("no goal points given")
        self.tol = tol
        self.index = 0

    def goal(self, tcp: np.ndarray, now: float | None = None) -> Goal:
        if np.linalg.norm(self.points[self.index] - tcp) < self.tol:
            self.index = (self.index + 1) % len(self.points)
        return Goal(self.points[self.index])


def default_goals(robot: Any) -> List[np.ndarray]:
    """A to-and-fro 0.4 m move in front of the robot's current TCP."""
    p = robot.read_state().tcp_position.copy()
    return [p + np.array([0.0, 0.2, 0.0]), p + np.array([0.0, -0.2, 0.0])]
