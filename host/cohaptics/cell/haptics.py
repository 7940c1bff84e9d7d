"""Haptics node (a haptics host): each of its workers' RecyGlide renders the most critical robot.

Each step reads every roster robot's newest state once for all the host's
workers (sealed with that robot's key; a refused, replayed, flooded, delayed
or unmeasured message counts as no message; its age is measured with this
host's challenge on ``echo/haptics/<h>``, :mod:`cohaptics.cell.echo`) and
picks the robot to render for each worker by one rule:

1. A robot whose state is missing or older than ``state_max_age``, or that
   reports this worker's position unknown, counts as distance 0: the worker
   is warned that the cell cannot see them (or that robot), and the device
   plays the protective alert.
2. Otherwise the robot with the smallest d_RO to this worker.
3. Ties by branch severity: protective_stop > fdcm > collision_II >
   collision_I > position > none.

The chosen (d, mode) goes through the worker's :class:`HapticRenderer` to
its device (latest setpoint wins). The node declares its liveliness token
``alive/haptics/<h>`` and publishes one sealed HEALTH message per step on
``haptics/<h>/health`` with every worker's cue report (struct-packed,
:func:`cohaptics.cell.bus.encode_health`; the frame echoes the robots' challenges):
``{"worker": w, "cued": bool, "reason": str, "robot": r|null, "d": m|null}``
(``cued``: the device's :meth:`cue_health` confirms cues, read without
blocking the step by :class:`cohaptics.cell.cue_probe.CueProbe`; a health
older than :data:`HEALTH_MAX_AGE_PERIODS` control periods is "not cued"). Robot nodes apply
their haptics-lost policy when the token goes or the report says not cued.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, Mapping, Optional, Tuple

from cohaptics.control import Branch, HapticRenderer, RenderConfig, Setpoint
from cohaptics.mocap.pose_auth import TrackerKey

from .bus import KIND_HEALTH, BusConfig, BusError, Challenges, Inbox, Keys, Sealer, echo_subscriber, encode_health
from .config import HapticsNodeConfig
from .cue_probe import CueProbe
from .echo import Challenger, EchoBook
from .feeds import StateFeed
from .node import Node

__all__ = ["HapticsNode", "Choice", "choose", "SEVERITY"]

HEALTH_MAX_AGE_PERIODS = 3  # the probe answers within a period; 3 leave room for jitter

SEVERITY = {Branch.PROTECTIVE_STOP.value: 5, Branch.FDCM.value: 4, Branch.COLLISION_II.value: 3,
            Branch.COLLISION_I.value: 2, Branch.POSITION.value: 1, None: 0}


@dataclass(frozen=True)
class Choice:
    """The robot rendered this step: name, distance (None: unknown), mode."""

    robot: Optional[str]
    d: Optional[float]
    mode: Optional[str]
    reason: str = ""


def choose(views: Mapping[str, Choice]) -> Choice:
    """The most critical robot of ``views`` (module docstring, rule 1-3)."""
    if not views:
        return Choice(None, float("inf"), None, "no robots in the roster")

    def rank(c: Choice) -> Tuple[float, int]:
        return (0.0 if c.d is None else c.d, -SEVERITY.get(c.mode, 0))
    return min(views.values(), key=rank)


class _RobotView(StateFeed):
    """A robot's measured states as this worker's choice (rule 1-3)."""

    def view(self, worker: str, now: float, max_age: float) -> Choice:
        if self.t is None or now - self.t > max_age:
            why = self.refused or ("no state from robot %s" % self.robot if self.t is None else
                                   "state of robot %s is %.3f s old" % (self.robot, now - self.t))
            return Choice(self.robot, None, Branch.PROTECTIVE_STOP.value, why)
        entry = self.body.get("workers", {}).get(worker)
        if not isinstance(entry, dict) or entry.get("d") is None:
            return Choice(self.robot, None, Branch.PROTECTIVE_STOP.value, "robot %s cannot see %s" % (self.robot, worker))
        mode = entry.get("mode")
        return Choice(self.robot, float(entry["d"]), mode if mode in SEVERITY else None)


class _Seat:
    """One worker's RecyGlide on a haptics host: its device, renderer, cue probe, last choice."""

    def __init__(self, worker: str, device: Any, render: Optional[RenderConfig], options: Dict[str, Any]) -> None:
        self.worker = worker
        self.target = device if isinstance(device, str) else None
        self.options = options
        self.device: Any = None if isinstance(device, str) else device
        self.probe: Optional[CueProbe] = None
        self.renderer = HapticRenderer(render)
        self.last: Optional[Tuple[Choice, Setpoint]] = None

    def open(self) -> None:
        if self.device is None and self.target is not None:
            from cohaptics.device import BlockingDevice

            self.device = BlockingDevice(self.target, **self.options)

    def render(self, c: Choice) -> Tuple[Choice, Setpoint]:
        sp = self.renderer.render(c.d, c.mode)
        if self.device is not None:
            self.device.set_frame_setpoint(sp)
        self.last = (c, sp)
        return self.last

    def report(self, choice: Choice, clock: Callable[[], float], max_age: float) -> Dict[str, Any]:
        if self.device is not None and (self.probe is None or self.probe.device is not self.device):
            self.probe = CueProbe(self.device, clock, max_age)
        cued, why = self.probe.poll(clock()) if self.probe is not None else (False, "no device")
        return {"worker": self.worker, "cued": cued, "reason": why, "robot": choice.robot, "d": choice.d}

    def close(self) -> None:
        if self.target is not None and self.device is not None:
            dev, self.device, self.probe = self.device, None, None
            dev.close()


class HapticsNode(Node):
    """Renders for ``config.workers`` (one haptics host: its name is
    ``config.host``), each on its ``device``: a connected device object
    (:class:`cohaptics.device.BlockingDevice`) or a connection string that
    :meth:`start` opens with :func:`cohaptics.device.connect` (``emu:``...);
    for several workers, a mapping worker -> device. Every robot's state is
    verified once per step for all of them, and one HEALTH message carries
    all their cue reports.

    robot_keys: robot -> its state key; haptics_key: seals this host's reports."""

    kind = "haptics"

    def __init__(self, bus: BusConfig, keys: Keys, config: HapticsNodeConfig, device: Any,
                 robot_keys: Mapping[str, TrackerKey], haptics_key: TrackerKey, *,
                 render: Optional[RenderConfig] = None, clock: Callable[[], float] = time.monotonic,
                 device_options: Optional[Dict[str, Any]] = None) -> None:
        super().__init__(bus, keys, config.host, rate_hz=config.rate_hz, clock=clock)
        missing = [r for r in config.roster.robots if r not in robot_keys]
        if missing:
            raise BusError("haptics node %s has no state key for robot %s" % (config.host, ", ".join(missing)))
        self.config = config
        devices = device if isinstance(device, Mapping) else {w: device for w in config.workers}
        self.seats = {w: _Seat(w, devices.get(w), render, dict(device_options or {})) for w in config.workers}
        self.challenger = Challenger(clock, max_rtt=config.max_rtt)
        self.views = {r: _RobotView(r, robot_keys[r], keys.state(r), self.challenger.stream(("robot", r)))
                      for r in config.roster.robots}
        self._inbox = Inbox(config.roster.robots, clock)
        self._sealer = Sealer(haptics_key)  # its clock's skew does not matter: robots measure ages
        self._echoes = EchoBook(clock)
        self._challenges = Challenges(keys, "haptics", config.host, self.challenger)
        self._health_key = keys.health(config.host)
        self._pub: Any = None

    @property
    def _seat(self) -> _Seat:
        return self.seats[self.config.worker]

    @property
    def device(self) -> Any:
        """The first worker's device (the only one of a one-worker host)."""
        return self._seat.device

    @property
    def renderer(self) -> HapticRenderer:
        return self._seat.renderer

    @property
    def last(self) -> Optional[Tuple[Choice, Setpoint]]:
        """The first worker's (choice, setpoint) of the last step; ``seats[w].last`` for the others."""
        return self._seat.last

    @property
    def inbox(self) -> Inbox:
        """The newest STATE message per robot (set ``inbox.observer`` to time arrivals)."""
        return self._inbox

    def _declare(self, session: Any) -> None:
        for seat in self.seats.values():
            seat.open()
        self._keep(self._inbox.subscriber(session, "%s/robot/*/state" % self.keys.base, self.keys))
        self._keep(echo_subscriber(session, self.keys, "robot", self._echoes, self.config.roster.robots, "haptics",
                                   self.name))
        self._pub = self._keep(session.declare_publisher(self._health_key))
        self._challenges.declare(session, self._keep)

    def decide(self, now: float) -> Tuple[Choice, Setpoint]:
        """Verify every robot's newest state, then pick, render and post each
        worker's setpoint; returns the first worker's."""
        for r, v in self.views.items():
            v.take(*self._inbox.take(r), now)
        for w, seat in self.seats.items():
            seat.render(choose({r: v.view(w, now, self.config.state_max_age) for r, v in self.views.items()}))
        return self._seat.last

    def report(self, choice: Choice, worker: Optional[str] = None) -> Dict[str, Any]:
        """One worker's cue report (module docstring); default the first worker."""
        seat = self.seats[worker or self.config.worker]
        return seat.report(choice, self.clock, HEALTH_MAX_AGE_PERIODS / self.rate_hz)

    def step(self) -> None:
        self._require_started()
        self.decide(self.clock())
        body = encode_health([self.report(seat.last[0], w) for w, seat in self.seats.items()])
        self._pub.put(self._sealer.seal(KIND_HEALTH, self._health_key, body, self._echoes.take()))
        self._challenges.publish()
        self.steps += 1

    def _close_extra(self) -> None:
        self._pub = None
        self._challenges.close()
        for seat in self.seats.values():
            seat.close()
