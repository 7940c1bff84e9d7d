"""Who is in the cell (the roster), each node's settings, and the cell's bus keys.

The roster is the safety-relevant part: a robot node treats every worker it
lists as present until that worker's tracker proves otherwise, so a tracker
that never appears is a fault (position unknown -> protective stop), not an
empty workspace. A haptics node renders every robot it lists; one whose state
does not arrive is rendered as the protective alert.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

from cohaptics.cycle import SLOW_FRACTION, HapticsLostPolicy, check_slow_fraction
from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.timing import RATE_HZ

from .bus import MAX_POINTS, BusError, check_name, node_key
from .echo import DEFAULT_MAX_RTT, max_age_for

__all__ = ["Roster", "RobotNodeConfig", "HapticsNodeConfig", "CellKeys"]


@dataclass(frozen=True)
class Roster:
    """The cell's workers and robots (names), tracked points per worker, and
    which tracker node publishes which workers (``trackers``: name ->
    workers; default one tracker named ``tracker`` for all), and which
    haptics host reports for which workers (``hosts``: name -> workers;
    default one host per worker, named as the worker). A robot takes a
    worker's points only from that worker's tracker and its cue report only
    from its host, each under that node's key."""

    workers: Tuple[str, ...] = ()
    robots: Tuple[str, ...] = ()
    points: int = 1
    trackers: Union[Mapping[str, Any], Tuple[Tuple[str, Tuple[str, ...]], ...], None] = None
    hosts: Union[Mapping[str, Any], Tuple[Tuple[str, Tuple[str, ...]], ...], None] = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "workers", tuple(check_name(w, "worker name") for w in self.workers))
        object.__setattr__(self, "robots", tuple(check_name(r, "robot name") for r in self.robots))
        for what, names in (("worker", self.workers), ("robot", self.robots)):
            if len(set(names)) != len(names):
                raise BusError("the roster names a %s twice: %s" % (what, ", ".join(names)))
        if not 1 <= int(self.points) <= MAX_POINTS:
            raise BusError("points per worker must be 1..%d, got %r" % (MAX_POINTS, self.points))
        object.__setattr__(self, "trackers", self._groups("tracker", self.trackers,
                                                          {"tracker": self.workers} if self.workers else {}))
        object.__setattr__(self, "hosts", self._groups("haptics host", self.hosts, {w: (w,) for w in self.workers}))

    def _groups(self, what: str, given: Any, default: Mapping[str, Any]) -> Tuple[Tuple[str, Tuple[str, ...]], ...]:
        items = tuple((check_name(t, what + " name"), tuple(ws))
                      for t, ws in dict(default if given is None else given).items())
        served = [w for _, ws in items for w in ws]
        if sorted(served) != sorted(self.workers):
            raise BusError("the roster's %ss must serve every worker exactly once: %s, workers %s"
                           % (what, dict(items), ", ".join(self.workers)))
        return items

    @property
    def tracker_names(self) -> Tuple[str, ...]:
        return tuple(t for t, _ in self.trackers)

    def workers_of(self, tracker: str) -> Tuple[str, ...]:
        return dict(self.trackers)[tracker]

    @property
    def host_names(self) -> Tuple[str, ...]:
        return tuple(h for h, _ in self.hosts)

    def workers_on(self, host: str) -> Tuple[str, ...]:
        return dict(self.hosts)[host]

    def host_of(self, worker: str) -> str:
        return next(h for h, ws in self.hosts if worker in ws)


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise BusError("%s must be a positive number, got %r" % (name, value))
    return float(value)


@dataclass(frozen=True)
class RobotNodeConfig:
    """One robot node. max_age: the sample guard's limit on pose age (s);
    near_m: a worker within this distance of the TCP must be cued (its
    haptics node alive and reporting cues confirmed), else ``haptics_lost``
    applies; health_max_age: a haptics report older than this is no report.
    Both ages are measured (cohaptics.cell.echo); max_rtt bounds an echo's
    round trip, and an age left unset is ``max_age_for(period, max_rtt)``:
    70 ms at 100 Hz."""

    name: str
    roster: Roster
    rate_hz: float = RATE_HZ
    max_age: Optional[float] = None
    near_m: float = 1.0
    haptics_lost: str = HapticsLostPolicy.SLOW.value
    slow_fraction: float = SLOW_FRACTION
    health_max_age: Optional[float] = None
    max_rtt: float = DEFAULT_MAX_RTT

    def __post_init__(self) -> None:
        check_name(self.name, "robot name")
        _positive("rate_hz", self.rate_hz)
        _positive("max_rtt", self.max_rtt)
        for nm in ("max_age", "health_max_age"):
            if getattr(self, nm) is None:
                object.__setattr__(self, nm, max_age_for(1.0 / self.rate_hz, self.max_rtt))
        for nm in ("max_age", "near_m", "health_max_age"):
            _positive(nm, getattr(self, nm))
        HapticsLostPolicy.parse(self.haptics_lost)
        check_slow_fraction(self.slow_fraction)

    @property
    def policy(self) -> HapticsLostPolicy:
        return HapticsLostPolicy.parse(self.haptics_lost)


@dataclass(frozen=True)
class HapticsNodeConfig:
    """One haptics host: the worker (or workers, one RecyGlide each) it
    renders for, the robots it renders, and how old a robot state may be
    before that robot counts as unknown (s; measured, default
    ``max_age_for(period, max_rtt)``). host: its name in the roster's
    ``hosts`` (default: the roster's host of the first worker); ``workers``
    is the tuple, ``worker`` the first."""

    worker: Union[str, Sequence[str]]
    roster: Roster
    rate_hz: float = RATE_HZ
    state_max_age: Optional[float] = None
    max_rtt: float = DEFAULT_MAX_RTT
    host: Optional[str] = None
    workers: Tuple[str, ...] = field(init=False, default=())

    def __post_init__(self) -> None:
        ws = (self.worker,) if isinstance(self.worker, str) else tuple(self.worker)
        for w in ws:
            check_name(w, "worker name")
        if not ws or any(w not in self.roster.workers for w in ws):
            raise BusError("a haptics host renders 1 or more of the roster's workers, got %s" % (ws,))
        object.__setattr__(self, "workers", ws)
        object.__setattr__(self, "worker", ws[0])
        host = self.host if self.host is not None else self.roster.host_of(ws[0])
        if host not in self.roster.host_names or sorted(self.roster.workers_on(host)) != sorted(ws):
            raise BusError("haptics host %s: the roster's hosts give it %s, not %s"
                           % (host, dict(self.roster.hosts).get(host, ()), ws))
        object.__setattr__(self, "host", host)
        _positive("rate_hz", self.rate_hz)
        _positive("max_rtt", self.max_rtt)
        if self.state_max_age is None:
            object.__setattr__(self, "state_max_age", max_age_for(1.0 / self.rate_hz, self.max_rtt))
        _positive("state_max_age", self.state_max_age)


@dataclass
class CellKeys:
    """The bus keys of a cell: tracker[t] signs tracker node t's points, robot[r] r's state,
    haptics[h] haptics host h's cue reports (see :func:`cohaptics.cell.bus.node_key`)."""

    tracker: Dict[str, TrackerKey] = field(default_factory=dict)
    robot: Dict[str, TrackerKey] = field(default_factory=dict)
    haptics: Dict[str, TrackerKey] = field(default_factory=dict)

    @classmethod
    def from_store(cls, roster: Roster, *, store: Any = None, create: bool = False) -> "CellKeys":
        """Every key the roster needs, from the key store (``create``: make missing ones)."""
        def get(kind: str, name: str) -> TrackerKey:
            return node_key(kind, name, store=store, create=create)
        return cls({t: get("tracker", t) for t in roster.tracker_names}, {r: get("robot", r) for r in roster.robots},
                   {h: get("haptics", h) for h in roster.host_names})

    @classmethod
    def generate(cls, roster: Roster) -> "CellKeys":
        """Fresh keys in memory (tests, and a cell whose nodes share one process)."""
        return cls({t: TrackerKey.generate("tracker." + t) for t in roster.tracker_names},
                   {r: TrackerKey.generate("robot." + r) for r in roster.robots},
                   {h: TrackerKey.generate("haptics." + h) for h in roster.host_names})
