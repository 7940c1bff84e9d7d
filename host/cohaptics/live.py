"""The live loop: tracker -> transform -> filter -> controller -> robot, and
controller -> renderer -> device, at the control rate: one
:class:`cohaptics.cycle.ControlCycle` per period, paced by a
:class:`cohaptics.cycle.Pacer`.

Every cycle reads the newest hand sample (the guard turns stale, missing,
NaN, out-of-order or jumping samples into a protective stop), steps the APF
controller, applies its output to the robot back-end, and posts the rendered
setpoint to the haptic device (latest value wins). Deadline misses are
counted, not hidden. Any error, and Ctrl-C, stops the robot before the loop
returns.

The worker must feel the robot coming, so every cycle also asks the device
whether its cues are confirmed (:meth:`cohaptics.device.Device.cue_health`:
link and authenticated session up, fresh status, not in the safe state, no
rejected setpoints). While they are not, the declared ``haptics_lost``
policy holds the robot: ``slow`` (default) scales the controller's joint
speeds to ``slow_fraction``, ``stop`` is a protective stop, and
``ignore-unsafe`` drives on as if nothing happened (for bench tests only).
It lasts until the device confirms cues again, and is counted in
:class:`LiveStats`.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Mapping, Optional

import numpy as np

from cohaptics.control import APFConfig, APFController
from cohaptics.control.renderer import HapticRenderer, RenderConfig
from cohaptics.cycle import (SLOW_FRACTION, ControlCycle, ControllerClock, CycleError, GoalCycler, HapticsBooks,
                             HapticsGuard, HapticsLostPolicy, Pacer, check_rate, check_slow_fraction, default_goals)
from cohaptics.errors import CohapticsError
from cohaptics.mocap import HandTracker, MultiHandTracker, open_tracker
from cohaptics.robot import RobotBackend, open_robot
from cohaptics.telemetry import Cycle, Event

# The cycle's pieces and open_robot / open_tracker (which live beside their
# back-ends) are re-exported here because the live loop is where callers look.
__all__ = ["LiveStats", "LiveSpec", "LiveHooks", "HapticsLostPolicy", "open_robot", "open_tracker", "GoalCycler",
           "run_live", "ControllerClock", "default_goals", "check_slow_fraction", "SLOW_FRACTION"]

LiveError = CycleError  # the loop's errors are the cycle's (bad policy, fraction, rate)


@dataclass(frozen=True)
class LiveSpec:
    """What a live run is: controller and renderer settings, its rate
    (None: the config's ``rate_hz``), how long (None: until stopped or
    cancelled), the haptics-lost policy and slow fraction (module
    docstring) and the fields of its run_start event. Checked when made."""

    config: Optional[APFConfig] = None
    render: Optional[RenderConfig] = None
    rate_hz: Optional[float] = None
    duration: Optional[float] = None
    haptics_lost: "str | HapticsLostPolicy" = HapticsLostPolicy.SLOW
    slow_fraction: float = SLOW_FRACTION
    run_fields: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.rate_hz is not None:
            check_rate(self.rate_hz)
        object.__setattr__(self, "haptics_lost", HapticsLostPolicy.parse(self.haptics_lost))
        check_slow_fraction(self.slow_fraction)

    @property
    def apf(self) -> APFConfig:
        return self.config if self.config is not None else APFConfig()

    @property
    def period(self) -> float:
        return self.apf.dt if self.rate_hz is None else 1.0 / self.rate_hz


@dataclass(frozen=True)
class LiveHooks:
    """Who hears about a live run: ``on_cycle(out)`` every cycle,
    ``on_haptics(lost, reason)`` when cues are lost or confirmed again,
    ``telemetry`` (a cohaptics.telemetry.Telemetry or one Sink: a Cycle per
    period and the run's Events; the caller closes it)."""

    on_cycle: Optional[Callable[[Any], None]] = None
    on_haptics: Optional[Callable[[bool, str], None]] = None
    telemetry: Any = None


class _DeviceCues:
    """The cue source of the live loop: the device's cue health
    (:meth:`cohaptics.device.Device.cue_health`); a device object that cannot
    tell is not assumed to cue, no device means nothing to cue."""

    def __init__(self, device: Any) -> None:
        self.device = device
        self.health: Any = None

    def lost(self, now: float, state: Any, out: Any) -> Optional[str]:
        device = self.device
        if device is None:
            self.health = None
            return None
        fn = getattr(device, "cue_health", None)
        self.health = health = "device cannot report its cue health" if fn is None else fn()
        return None if getattr(health, "cued", False) is True else str(health)

    def describe(self) -> str:
        return str(self.health)


class _DeviceDisplay:
    """The live loop's render stage: the renderer's setpoint, posted to the
    device (latest value wins); nothing without a device."""

    def __init__(self, device: Any, renderer: HapticRenderer) -> None:
        self.device, self.renderer = device, renderer

    def show(self, out: Any) -> Any:
        if self.device is None:
            return None
        sp = self.renderer.render_output(out)
        self.device.set_frame_setpoint(sp)
        return sp


class _Tracked:
    """The live loop's estimate stage: the guarded tracker's newest sample."""

    def __init__(self, tracker: Any) -> None:
        self.update = tracker.update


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
    haptics: HapticsBooks = field(default_factory=HapticsBooks)  # the haptics-lost policy's books
    haptic_device: bool = True  # False: run without a device (--device none), nothing was cued

    @property
    def haptics_policy(self) -> str:
        return self.haptics.policy

    @property
    def haptics_lost_events(self) -> int:
        """Times cues went from confirmed to lost."""
        return self.haptics.events

    @property
    def haptics_lost_cycles(self) -> int:
        """Cycles run under the policy (also before the first confirmation)."""
        return self.haptics.cycles

    @property
    def haptics_lost_s(self) -> float:
        return self.haptics.seconds

    @property
    def haptics_lost_reason(self) -> Optional[str]:
        return self.haptics.reason

    def count(self, out: Any) -> None:
        """Book one cycle's controller output."""
        self.cycles += 1
        name = out.branch.value
        self.branches[name] = self.branches.get(name, 0) + 1
        if out.protective_stop:
            self.protective_stops += 1
            self.last_reason = out.reason
        elif out.d_ro is not None and np.isfinite(out.d_ro):
            self.min_distance_m = min(self.min_distance_m, float(out.d_ro))

    def summary(self) -> str:
        shares = ", ".join("%s %d" % kv for kv in sorted(self.branches.items()))
        d = "%.3f m" % self.min_distance_m if np.isfinite(self.min_distance_m) else "no valid hand sample"
        return ("%d cycles, %d deadline misses (worst %.1f ms late), branches: %s; min hand distance %s; "
                "protective stops %d%s; %s; robot stopped %s"
                % (self.cycles, self.deadline_misses, self.worst_late_ms, shares or "none", d,
                   self.protective_stops, " (last: %s)" % self.last_reason if self.last_reason else "",
                   self.haptics_summary(), "cleanly" if self.stopped_cleanly else "NOT confirmed"))

    def haptics_summary(self) -> str:
        if not self.haptic_device:
            return "no haptic device (--device none): the worker was never cued"
        if not self.haptics_lost_events:
            if not self.haptics_lost_cycles:
                return "haptics confirmed throughout"
            return ("haptics not lost (%d cycles under policy %s before the device first confirmed cues)"
                    % (self.haptics_lost_cycles, self.haptics_policy))
        return ("haptics LOST %d time(s), %.2f s under policy %s in all (%d cycles; last: %s)"
                % (self.haptics_lost_events, self.haptics_lost_s, self.haptics_policy,
                   self.haptics_lost_cycles, self.haptics_lost_reason))


class _Reporter:
    """Builds the telemetry of the loop (cohaptics.telemetry): one Cycle per
    period; deadline misses, protective stops, haptics-lost changes and the
    device's STATUS events as Events; run_start and run_end around the run."""

    def __init__(self, telemetry: Any, device: Any, clock: Callable[[], float], fields: dict) -> None:
        self.tel, self.device, self.clock, self._Cycle, self._Event = telemetry, device, clock, Cycle, Event
        self.stopped = False
        self._off = device.on_status(self._status) if device is not None and hasattr(device, "on_status") else None
        self.n_points = int(fields.get("n_points", 1))
        self.event("run_start", dict(fields, n_points=self.n_points))

    @classmethod
    def start(cls, telemetry: Any, device: Any, clock: Callable[[], float], fields: dict,
              on_haptics: Callable[[bool, str], None] | None) -> tuple:
        """(reporter or None, the haptics callback that also reports the change)."""
        if telemetry is None:
            return None, on_haptics
        report = cls(telemetry, device, clock, fields)

        def changed(lost: bool, reason: str) -> None:
            report.event("haptics_lost", {"on": lost, "reason": reason})
            if on_haptics is not None:
                on_haptics(lost, reason)
        return report, changed

    def event(self, kind: str, fields: dict, t: Optional[float] = None) -> None:
        self.tel.event(self._Event(self.clock() if t is None else t, time.time(), kind, fields))

    def _status(self, st: Any) -> None:
        fields = {k: getattr(st, k) for k in ("seq", "state", "flags", "position_mm", "depth_mm", "m1", "m2", "slot",
                                               "frame_errors", "envelope_errors", "battery", "uptime_ms")
                  if hasattr(st, k)}
        self.event("status", fields)

    def cycle(self, step: Any, health: Any, late_ms: float) -> None:
        """One Cycle record of a :class:`cohaptics.cycle.CycleStep` (and the
        protective_stop event when the halt changes)."""
        now, state, hand, out, halt = step.now, step.state, step.hand, step.out, step.halt
        if halt != self.stopped:
            self.stopped = halt
            self.event("protective_stop", {"on": halt, "reason": out.reason or "haptics lost policy",
                                           "code": getattr(hand, "code", None)}, now)
        pts = getattr(hand, "points", None)
        if pts is None and hand.ok:
            pts = np.reshape(hand.position, (1, 3))
        raw = None if hand.sample is None else hand.sample.position
        status = getattr(self.device, "status", None)
        self.tel.cycle(self._Cycle(
            now, time.time(), state.q, state.tcp_position, np.full((self.n_points, 3), np.nan) if pts is None else pts,
            None if raw is None else np.reshape(raw, (1, 3)), bool(hand.ok), hand.reason, out.branch.value, step.qd,
            np.asarray(out.distances, dtype=float), setpoint=step.setpoint, halt=halt,
            haptics_ok=None if health is None else getattr(health, "cued", False) is True, late_ms=late_ms,
            extra={"d": out.d_ro if out.d_ro is not None else float("nan"), "rendered": status,
                   "tcp_pose": state.tcp_pose, "cue_health": None if health is None else str(health)}))

    def close(self, stats: "LiveStats") -> None:
        if self._off is not None:
            self._off()
        self.event("run_end", {"steps": stats.cycles, "completed": True, "deadline_misses": stats.deadline_misses,
                               "protective_stops": stats.protective_stops, "haptics_lost_s": stats.haptics_lost_s,
                               "summary": stats.summary()})


async def run_live(robot: RobotBackend, tracker: "HandTracker | MultiHandTracker", device: Any, *, goals: GoalCycler,
                   spec: LiveSpec | None = None, clock: Callable[[], float] = time.monotonic,
                   stop: asyncio.Event | None = None, hooks: LiveHooks | None = None) -> LiveStats:
    """Run the loop (one :class:`cohaptics.cycle.ControlCycle` per period,
    paced by a :class:`cohaptics.cycle.Pacer` on ``clock``) until
    ``spec.duration`` seconds have passed or ``stop`` is set (neither: until
    cancelled). ``device`` is a connected :class:`cohaptics.device.Device`
    (or None to drive the robot without haptics). ``spec``: the run
    (:class:`LiveSpec`); ``hooks``: its listeners (:class:`LiveHooks`)."""
    spec = spec if spec is not None else LiveSpec()
    hooks = hooks if hooks is not None else LiveHooks()
    cfg, period = spec.apf, spec.period
    renderer = HapticRenderer(spec.render or RenderConfig.from_apf(cfg))
    report, on_haptics = _Reporter.start(hooks.telemetry, device, clock, dict(
        spec.run_fields, n_points=len(getattr(tracker, "guards", ())) or 1,  # MultiHandTracker: one per body
        period_s=period, log_hz=10.0, d_at=cfg.d_at, d_act=cfg.d_act,
        window_far=renderer.config.window_far), hooks.on_haptics)
    cues = _DeviceCues(device)
    guard = HapticsGuard(cues, spec.haptics_lost, spec.slow_fraction, on_haptics)
    stats = LiveStats(haptics=guard.books, haptic_device=device is not None)
    cycle = ControlCycle(robot, _Tracked(tracker), APFController(cfg, robot.kinematics), goals, guard,
                         display=_DeviceDisplay(device, renderer), period=period)
    pacer = Pacer(period, clock=clock, duration=spec.duration, stop=stop)
    try:
        while pacer.running():
            now, late, missed = pacer.begin()
            if missed and report is not None:
                report.event("deadline_miss", {"late_ms": late * 1000.0}, now)
            step = cycle.step(now)
            stats.count(step.out)
            if report is not None:
                report.cycle(step, cues.health, max(0.0, late) * 1000.0)
            if hooks.on_cycle is not None:
                hooks.on_cycle(step.out)
            await asyncio.sleep(pacer.wait_s())
    finally:
        stats.deadline_misses, stats.worst_late_ms = pacer.misses, pacer.worst_late_s * 1000.0
        if report is not None:
            report.close(stats)  # the run_end event: a recording says the run ended, not that it was cut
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
