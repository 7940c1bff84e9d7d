"""The simulated cell's world: N simulated UR10s, each on its own task, and M
MODELLED workers (cohaptics.sim.worker, not human data) sharing one
workspace, each wearing an emulated RecyGlide.

Frames. The *cell frame* is robot 0's base frame (UR ``base``, m). Robot i
stands at ``(i * ROBOT_SPACING, 0, 0)`` with the same orientation, so a
point goes from the cell frame into robot i's base frame by subtracting its
base (:meth:`RobotSpec.to_base`). Every payload on the bus that carries a
position is in the cell frame.

Layout (ours; a shop floor has no published one). Each robot runs the
collaborative task of experiment 3 (:func:`collab_waypoints`) in its own
base frame, looped, each robot starting at a different object so the robots
are out of phase. Worker j works at the table of robot ``j % N`` (the
experiment-3 worker task, :func:`collab_worker_task`); a second or third
worker at the same table stands shifted along y by ``WORKER_SHIFT``, so
they reach into the robot's rack side. With ``ROBOT_SPACING`` = 2.4 m a
worker's hand is 1.3-1.6 m from the neighbouring robot's base: inside its
reach, so every robot node really sees several workers, but the neighbours'
tasks keep to their own fronts.

Everything random comes from ``numpy.random.SeedSequence(seed)``, spawned
per worker: a layout and the workers' schedules are pure functions of the
seed (the cell's processes run in real time, so a run as a whole is not).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from cohaptics.control import Goal
from cohaptics.errors import CohapticsError
from cohaptics.sim.scenarios import TOOL_DOWN, CollabCell, ViaPointTracker, Waypoint, collab_waypoints, collab_worker_task
from cohaptics.sim.perception import Vision, VisionParams, eyes_of
from cohaptics.sim.worker import MODEL_NOTICE, Percept, TaskWorker, WorkerParams, WorkerTask

__all__ = [
    "ROBOT_SPACING",
    "WORKER_SHIFT",
    "MAX_ROBOTS",
    "MAX_WORKERS",
    "MODEL_NOTICE",
    "RobotSpec",
    "WorkerSpec",
    "CellLayout",
    "make_layout",
    "RobotTask",
    "SimWorker",
]

ROBOT_SPACING = 2.4  # m between neighbouring robot bases, along x
WORKER_SHIFT = (0.0, 0.55, -0.55)  # m along y of the 1st, 2nd, 3rd worker at one table
MAX_ROBOTS = 8  # the benchmarks' largest cell; more would need a 2-D floor plan
MAX_WORKERS = 30
OBJECTS = 4  # pick-and-place trajectories per task cycle (experiment 3's)


@dataclass(frozen=True)
class RobotSpec:
    """One robot: its name on the bus, its base in the cell frame and which
    object its task starts with."""

    name: str
    index: int
    base: tuple
    first_object: int

    def to_base(self, p: np.ndarray) -> np.ndarray:
        """Cell frame -> this robot's base frame (points (..., 3))."""
        return np.asarray(p, dtype=float) - np.asarray(self.base, dtype=float)

    def to_cell(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=float) + np.asarray(self.base, dtype=float)

    def waypoints(self) -> list[Waypoint]:
        """One task cycle in the robot's base frame, from its first object."""
        wps = collab_waypoints(CollabCell(), OBJECTS)
        k = len(wps) // OBJECTS * (self.first_object % OBJECTS)
        return wps[k:] + wps[:k]

    def start(self) -> np.ndarray:
        """Where the TCP starts (base frame): the task's home."""
        return np.asarray(CollabCell().home, dtype=float)


@dataclass(frozen=True)
class WorkerSpec:
    """One modelled worker: name on the bus, which robot's table, where it
    stands (cell-frame offset of the experiment-3 task) and its seed."""

    name: str
    index: int
    table: int
    offset: tuple
    seed: int

    def task(self, robots: Sequence[RobotSpec]) -> WorkerTask:
        """The experiment-3 worker task moved to this worker's place (cell frame)."""
        base = collab_worker_task()
        shift = np.asarray(robots[self.table].base, float) + np.asarray(self.offset, float)
        pts = {k: tuple(float(v) for v in np.asarray(p, float) + shift) for k, p in base.points.items()}
        shoulder = tuple(float(v) for v in np.asarray(base.shoulder, float) + shift)
        return WorkerTask(pts, base.actions, base.start, shoulder=shoulder)


@dataclass(frozen=True)
class CellLayout:
    """The whole cell: robots, workers, seed. Serialised to JSON so every
    node process builds its part from the same file."""

    robots: tuple
    workers: tuple
    seed: int
    feedback: bool = True
    extra: dict = field(default_factory=dict)

    def robot(self, name: str) -> RobotSpec:
        return self._find(self.robots, name, "robot")

    def worker(self, name: str) -> WorkerSpec:
        return self._find(self.workers, name, "worker")

    @staticmethod
    def _find(items: tuple, name: str, what: str):
        for it in items:
            if it.name == name:
                return it
        raise CohapticsError("no %s %r in the cell layout (it has %s)" % (what, name, ", ".join(i.name for i in items)))

    def to_json(self) -> str:
        return json.dumps({"robots": [r.__dict__ for r in self.robots], "workers": [w.__dict__ for w in self.workers],
                           "seed": self.seed, "feedback": self.feedback, "extra": self.extra}, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "CellLayout":
        try:
            d = json.loads(text)
            robots = tuple(RobotSpec(r["name"], int(r["index"]), tuple(r["base"]), int(r["first_object"]))
                           for r in d["robots"])
            workers = tuple(WorkerSpec(w["name"], int(w["index"]), int(w["table"]), tuple(w["offset"]), int(w["seed"]))
                            for w in d["workers"])
            return cls(robots, workers, int(d["seed"]), bool(d.get("feedback", True)), dict(d.get("extra", {})))
        except (ValueError, KeyError, TypeError) as e:
            raise CohapticsError("not a cell layout (%s: %s): write one with 'cohaptics cell'"
                                 % (type(e).__name__, e)) from None

    @classmethod
    def load(cls, path: str) -> "CellLayout":
        try:
            with open(path, encoding="utf-8") as f:
                return cls.from_json(f.read())
        except OSError as e:
            raise CohapticsError("cannot read the cell layout %s: %s" % (path, e.strerror)) from None


def make_layout(robots: int, workers: int, seed: int = 0, feedback: bool = True) -> CellLayout:
    """The cell of ``robots`` robots and ``workers`` workers (see the module
    docstring for the layout)."""
    if not 1 <= robots <= MAX_ROBOTS:
        raise CohapticsError("--robots must be 1..%d, got %d" % (MAX_ROBOTS, robots))
    if not 1 <= workers <= MAX_WORKERS:
        raise CohapticsError("--workers must be 1..%d, got %d" % (MAX_WORKERS, workers))
    rs = tuple(RobotSpec("r%d" % i, i, (i * ROBOT_SPACING, 0.0, 0.0), i) for i in range(robots))
    seeds = np.random.SeedSequence(int(seed)).generate_state(workers)
    ws = []
    for j in range(workers):
        slot = j // robots
        y = WORKER_SHIFT[slot % len(WORKER_SHIFT)]
        x = -0.25 * (slot // len(WORKER_SHIFT))  # a 4th+ worker at one table stands further back
        ws.append(WorkerSpec("w%d" % j, j, j % robots, (x, y, 0.0), int(seeds[j])))
    return CellLayout(rs, tuple(ws), int(seed), bool(feedback))


class RobotTask:
    """A robot's own task as the APF controller's goal, looped: a
    :class:`ViaPointTracker` over one cycle, restarted from where the TCP is
    when the cycle ends. ``cycles`` counts completed cycles, ``placed`` the
    objects placed (one per release waypoint passed)."""

    def __init__(self, spec: RobotSpec, v_ref: float = 0.2) -> None:
        self.spec = spec
        self.v_ref = v_ref
        self.wps = spec.waypoints()
        self.cycles = 0
        self._via = ViaPointTracker(spec.start(), self.wps, v_ref=v_ref, orientation=TOOL_DOWN)
        self._last_i = 0
        self.placed = 0

    def goal(self, x_base: np.ndarray, t: float) -> Goal:
        """Update on the TCP (base frame) at time t and give this step's goal."""
        via = self._via
        via.update(x_base, t)
        if via.i != self._last_i:
            if self.wps[self._last_i].name.startswith("release"):
                self.placed += 1
            self._last_i = via.i
        if via.done:
            self.cycles += 1
            if self.wps[self._last_i].name.startswith("release"):
                self.placed += 1
            self._via = via = ViaPointTracker(np.asarray(x_base, float), self.wps, v_ref=self.v_ref,
                                              orientation=TOOL_DOWN)
            self._last_i = 0
        return via.goal(np.asarray(x_base, float), t)

    @property
    def label(self) -> int:
        return self._via.label


class SimWorker:
    """One MODELLED worker (:class:`TaskWorker`) at its place in the cell.

    Each step it gets what its RecyGlide rendered (a :class:`Percept`, from
    the device's status: what the firmware commands, never the host's
    intent) and the TCP (cell frame) of the robot its haptics node renders,
    which it sees only through its perception model (sim/perception.py),
    and returns its true hand position (cell frame). The tracker adds its
    own noise; this is ground truth."""

    def __init__(self, spec: WorkerSpec, layout: CellLayout, params: WorkerParams | None = None) -> None:
        self.spec = spec
        ss = np.random.SeedSequence(spec.seed)
        rng_task, rng_react, rng_vision = (np.random.default_rng(s) for s in ss.spawn(3))
        self.model = TaskWorker(params or WorkerParams(), spec.task(layout.robots), feedback=layout.feedback,
                                rng_task=rng_task, rng_react=rng_react)
        self._see = eyes_of(Vision(VisionParams(), rng_vision), self.model)  # the worker sees only through it
        self.hand = self.model.position.copy()

    def step(self, t: float, dt: float, percept: Percept | None, tcp: np.ndarray | None) -> np.ndarray:
        sighting = None if tcp is None else self._see(t, np.asarray(tcp, float))
        self.hand = self.model.step(t, dt, percept, sighting)
        return self.hand

    @property
    def shoulder(self) -> np.ndarray:
        return np.asarray(self.model.shoulder, float)

    def info(self) -> dict:
        """The model's counts for the per-worker table."""
        m = self.model
        return {"reactions": int(m.reactions), "visual_reactions": int(m.visual_reactions),
                "felt_time_s": float(m.felt_time), "suspended_time_s": float(m.suspended_time),
                "missed_cues": int(getattr(m, "missed_cues", 0))}
