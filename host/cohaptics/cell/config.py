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
from typing import Any, Dict, Tuple

from cohaptics.cycle import SLOW_FRACTION, HapticsLostPolicy, check_slow_fraction
from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.timing import RATE_HZ

from .bus import MAX_POINTS, BusError, check_name, node_key

__all__ = ["Roster", "RobotNodeConfig", "HapticsNodeConfig", "CellKeys"]


@dataclass(frozen=True)
class Roster:
    """The cell's workers and robots (names), and tracked points per worker."""

    workers: Tuple[str, ...] = ()
    robots: Tuple[str, ...] = ()
    points: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "workers", tuple(check_name(w, "worker name") for w in self.workers))
        object.__setattr__(self, "robots", tuple(check_name(r, "robot name") for r in self.robots))
        for what, names in (("worker", self.workers), ("robot", self.robots)):
            if len(set(names)) != len(names):
                raise BusError("the roster names a %s twice: %s" % (what, ", ".join(names)))
        if not 1 <= int(self.points) <= MAX_POINTS:
            raise BusError("points per worker must be 1..%d, got %r" % (MAX_POINTS, self.points))


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise BusError("%s must be a positive number, got %r" % (name, value))
    return float(value)


@dataclass(frozen=True)
class RobotNodeConfig:
    """One robot node. max_age: the sample guard's limit on pose age (s);
    near_m: a worker within this distance of the TCP must be cued (its
    haptics node alive and reporting cues confirmed), else ``haptics_lost``
    applies; health_max_age: a haptics report older than this is no report."""

    name: str
    roster: Roster
    rate_hz: float = RATE_HZ
    max_age: float = 0.05
    near_m: float = 1.0
    haptics_lost: str = HapticsLostPolicy.SLOW.value
    slow_fraction: float = SLOW_FRACTION
    health_max_age: float = 0.1

    def __post_init__(self) -> None:
        check_name(self.name, "robot name")
        for nm in ("rate_hz", "max_age", "near_m", "health_max_age"):
            _positive(nm, getattr(self, nm))
        HapticsLostPolicy.parse(self.haptics_lost)
        check_slow_fraction(self.slow_fraction)

    @property
    def policy(self) -> HapticsLostPolicy:
        return HapticsLostPolicy.parse(self.haptics_lost)


@dataclass(frozen=True)
class HapticsNodeConfig:
    """One haptics node: its worker, the robots it renders, and how old a
    robot state may be before that robot counts as unknown (s)."""

    worker: str
    roster: Roster
    rate_hz: float = RATE_HZ
    state_max_age: float = 0.1

    def __post_init__(self) -> None:
        check_name(self.worker, "worker name")
        _positive("rate_hz", self.rate_hz)
        _positive("state_max_age", self.state_max_age)


@dataclass
class CellKeys:
    """The bus keys of a cell: tracker[w] signs w's points, robot[r] r's state,
    haptics[w] w's cue reports (see :func:`cohaptics.cell.bus.node_key`)."""

    tracker: Dict[str, TrackerKey] = field(default_factory=dict)
    robot: Dict[str, TrackerKey] = field(default_factory=dict)
    haptics: Dict[str, TrackerKey] = field(default_factory=dict)

    @classmethod
    def from_store(cls, roster: Roster, *, store: Any = None, create: bool = False) -> "CellKeys":
        """Every key the roster needs, from the key store (``create``: make missing ones)."""
        def get(kind: str, name: str) -> TrackerKey:
            return node_key(kind, name, store=store, create=create)
        return cls({w: get("tracker", w) for w in roster.workers}, {r: get("robot", r) for r in roster.robots},
                   {w: get("haptics", w) for w in roster.workers})

    @classmethod
    def generate(cls, roster: Roster) -> "CellKeys":
        """Fresh keys in memory (tests, and a cell whose nodes share one process)."""
        return cls({w: TrackerKey.generate("tracker." + w) for w in roster.workers},
                   {r: TrackerKey.generate("robot." + r) for r in roster.robots},
                   {w: TrackerKey.generate("haptics." + w) for w in roster.workers})
