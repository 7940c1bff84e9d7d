"""The paper's three experiments as simulation scenarios: cell geometry, the
robot's task as via-points, the worker's task, and the settings of each run.

Frame: the controller's ``base`` frame (UR frame 0, z up, table top at
z = 0, the arm's natural front is -x). Layout of the collaborative cell
(experiment 3, ours: the paper does not publish one), seen from above::

                      +y (robot's left)
                rack: cube 1, cube 2, cylinder 1, cylinder 2   (x -0.05..-0.20, y +0.84)

    worker      shared table:          cube box (-0.72, +0.14)      UR10 base (0, 0)
    (x ~ -1.4)  bin, assembly spot,    cylinder box (-0.72, -0.20)
                caliper (x -0.93..-1.1)
                                                        home (-0.40, -0.55, 0.55)
                      -y (robot's right)

As in the paper's set-up the two boxes stand in the shared area: the robot
puts its cubes and cylinders there, and the worker drops their own. Each
pick-and-place (one "trajectory" of the paper's figure) is home -> above
the object (transfer height 0.5 m) -> object (grip 0.5 s) -> up -> above
the box -> box (release 0.5 s) -> up -> home, all straight segments at a
cruise speed of 0.2 m/s. Four of them make a no-worker path of about 18 m,
the same order as the paper's 19.37 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import numpy as np

from cohaptics.control import APFConfig, Goal, RenderConfig
from cohaptics.robot import HOME_Q, Kinematics
from cohaptics.robot.kinematics import dls_solve, orientation_error, tcp_offset

from .perception import VisionParams
from .worker import TaskAction, WorkerParams, WorkerTask

__all__ = [
    "Waypoint",
    "ViaPointTracker",
    "ik_pose",
    "TOOL_DOWN",
    "TOOL_LENGTH",
    "CollabCell",
    "collab_waypoints",
    "collab_worker_task",
    "Exp3Scenario",
    "Exp2Scenario",
    "Exp1Scenario",
    "path_of_waypoints",
    "sim_apf_config",
]

# The configured tool of the simulated cell (ours; the paper does not name its
# gripper): a parallel gripper, flange to fingertip 0.15 m (the class of a
# Robotiq 2F-85 on its coupling). The TCP is its tip, so the task's via-points
# are fingertip positions and the tool capsule (robot/capsules.py) is this long.
TOOL_LENGTH = 0.15

# Tool pointing down (z of the TCP along -z of the base), as at HOME_Q.
TOOL_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Waypoint:
    """A via-point of the robot's task. ``stop``: come to rest here (grip,
    release, home), then wait ``dwell`` s; otherwise pass through (switch to
    the next segment ``blend`` m before it). ``label``: which trajectory
    (object 1..4) the segment *to* this point belongs to."""

    position: tuple
    dwell: float = 0.0
    stop: bool = False
    label: int = 0
    name: str = ""


def _norm(v: np.ndarray) -> float:
    """Length of a 3-vector: the same float as np.linalg.norm (sqrt of the
    dot product), for a third of its cost (called every control step)."""
    return math.sqrt(float(v.dot(v)))


def _speed(x: np.ndarray, t: float, last: tuple[float, np.ndarray] | None) -> float:
    """Speed (m/s) from the previous sample ``last`` = (t_last, x_last) to x at t; inf without one."""
    if last is None or not t > last[0]:
        return math.inf
    return _norm(x - last[1]) / (t - last[0])


class ViaPointTracker:
    """Turns a list of via-points into the APF controller's goal, step by step.

    Segments are straight lines. The goal position is the segment's end (the
    via-point itself, as in the paper's eq. 1, so the collision controller's
    turning term steers around a hand *towards the via-point*); its velocity
    (the controller's feed-forward x_dot_G) runs along the segment at
    ``v_ref`` with a trapezoidal profile (``a_ref``) that brakes into stop
    points, which keeps the TCP on the straight line at the cruise speed. The
    profile follows the TCP's progress (its projection on the segment), not a
    clock, so an avoidance detour or a free-drive stop never leaves the goal
    running away. ``lookahead`` (m) instead puts the goal that far ahead of
    the projection on the segment (a carrot; not the default: it can park the
    goal next to a hand).

    A stop point is reached within ``tol``, or within ``settle_tol`` once the
    TCP has stayed there, slower than ``settle_speed``, for ``settle_time``:
    the collision controllers' blend can hold the TCP a few mm short of its
    goal while a hand is inside d_AT, and a gripper tolerates that.
    """

    def __init__(self, start: Sequence[float], waypoints: Sequence[Waypoint], *, v_ref: float = 0.2,
                 a_ref: float = 0.5, lookahead: float | None = None, tol: float = 0.003, blend: float = 0.03,
                 settle_tol: float = 0.01, settle_speed: float = 0.005, settle_time: float = 0.5,
                 orientation: np.ndarray | None = None,
                 on_waypoint: Callable[[float, str], None] | None = None) -> None:
        if not waypoints:
            raise ValueError("ViaPointTracker needs at least one waypoint")
        self.wps = list(waypoints)
        self.v_ref, self.a_ref, self.look, self.tol, self.blend = v_ref, a_ref, lookahead, tol, blend
        self.settle_tol, self.settle_speed, self.settle_time = settle_tol, settle_speed, settle_time
        self._still_since: float | None = None
        self._last: tuple[float, np.ndarray] | None = None
        self.R = orientation
        self.on_waypoint = on_waypoint  # told (t, name) when the move to a via-point starts (the cell's signal)
        self.i = 0
        self._start(np.asarray(start, dtype=float))
        self._dwell_until: float | None = None
        self.done = False
        self.done_time = math.nan

    def _start(self, S: np.ndarray) -> None:
        self.S = S
        self.E = np.asarray(self.wps[self.i].position, dtype=float)
        seg = self.E - self.S
        self.L = float(np.linalg.norm(seg))
        self.u = seg / self.L if self.L > 1e-9 else np.zeros(3)
        self.s = 0.0

    @property
    def label(self) -> int:
        return self.wps[min(self.i, len(self.wps) - 1)].label

    @property
    def waypoint(self) -> Waypoint:
        return self.wps[min(self.i, len(self.wps) - 1)]

    def goal(self, x: np.ndarray, t: float) -> Goal:
        """The goal for this control step, given the TCP position x."""
        if self.done or self._dwell_until is not None or self.L <= 1e-9:
            return Goal(self.E, None, self.R)
        s = min(self.L, max(self.s, float((x - self.S).dot(self.u))))
        self.s = s
        wp = self.wps[self.i]
        r = self.L - s
        v = self.v_ref
        if wp.stop:
            v = min(v, math.sqrt(2.0 * self.a_ref * max(r - self.tol, 0.0)))
        if self.look is None:
            return Goal(self.E, self.u * v, self.R)
        pos = self.S + self.u * min(self.L, s + self.look)
        return Goal(pos, self.u * v, self.R)

    def update(self, x: np.ndarray, t: float) -> None:
        """Advance segments/dwells after the robot moved to x at time t."""
        if self.done:
            return
        x = np.asarray(x, dtype=float)
        last = self._last
        self._last = (t, x.copy())
        wp = self.wps[self.i]
        if self._dwell_until is not None:
            if t >= self._dwell_until:
                self._dwell_until = None
                self._next(t)
            return
        if wp.stop:
            err = _norm(x - self.E)
            # The speed matters only this close: computed here only.
            if err <= self.settle_tol and _speed(x, t, last) < self.settle_speed:
                if self._still_since is None:
                    self._still_since = t
            else:
                self._still_since = None
            if err <= self.tol or (self._still_since is not None and t - self._still_since >= self.settle_time):
                self._still_since = None
                self._dwell_until = t + wp.dwell
                if wp.dwell <= 0.0:
                    self._dwell_until = None
                    self._next(t)
        else:
            s = float((x - self.S).dot(self.u)) if self.L > 1e-9 else 0.0
            if self.L - s <= self.blend or _norm(x - self.E) <= self.blend:
                self._next(t)

    def _next(self, t: float) -> None:
        if self.i + 1 >= len(self.wps):
            self.done = True
            self.done_time = t
            return
        prev = self.E
        self.i += 1
        self._start(prev)
        if self.on_waypoint is not None:
            self.on_waypoint(t, self.wps[self.i].name)


def path_of_waypoints(start: Sequence[float], wps: Sequence[Waypoint]) -> float:
    """Length of the straight-line polyline start -> waypoints (m)."""
    pts = [np.asarray(start, float)] + [np.asarray(w.position, float) for w in wps]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])))


def ik_pose(kin: Kinematics, x: Sequence[float], R: np.ndarray = TOOL_DOWN, q0=HOME_Q,
            iters: int = 200, tol: float = 1e-7) -> np.ndarray:
    """Joint values putting the TCP at x with orientation R (numerical IK:
    damped least squares from q0, the elbow-up branch of HOME_Q)."""
    q = np.array(q0, dtype=float)
    x = np.asarray(x, dtype=float)
    for _ in range(iters):
        T, J = kin.fk_jacobian(q)
        err = np.concatenate([x - T[:3, 3], orientation_error(R, T[:3, :3])])
        if float(np.linalg.norm(err)) < tol:
            return q
        step = dls_solve(J, err, 0.05, 0.08).qd
        n = float(np.linalg.norm(step))
        if n > 0.2:
            step *= 0.2 / n
        q = q + step
    raise ValueError("ik_pose: no solution for x=%s" % (np.round(x, 3).tolist(),))


# --- experiment 3: the collaborative task ------------------------------------------------


@dataclass(frozen=True)
class CollabCell:
    """Geometry of the collaborative cell (m, base frame). Ours: the paper
    does not publish its layout. Objects on the rack: cube 1, cube 2,
    cylinder 1, cylinder 2; the cube box and the cylinder box stand in the
    shared area at the front, where the worker drops their own cubes and
    cylinders too (as in the paper's set-up)."""

    home: tuple = (-0.40, -0.55, 0.55)
    rack: tuple = ((-0.05, 0.85, 0.10), (-0.20, 0.83, 0.10), (-0.05, 0.85, 0.25), (-0.20, 0.83, 0.25))
    boxes: tuple = ((-0.72, 0.14, 0.10), (-0.72, 0.14, 0.10), (-0.72, -0.20, 0.10), (-0.72, -0.20, 0.10))
    transfer_z: float = 0.50  # clearance height of every transfer (above the rack's top)
    grip_time: float = 0.5  # s to close / open the gripper
    object_names: tuple = ("cube 1", "cube 2", "cylinder 1", "cylinder 2")


def collab_waypoints(cell: CollabCell = CollabCell(), objects: int = 4) -> list[Waypoint]:
    """The robot's task: ``objects`` pick-and-place trajectories (1..4)."""
    if not 1 <= objects <= len(cell.rack):
        raise ValueError("objects must be 1..%d, got %r" % (len(cell.rack), objects))
    zt = cell.transfer_z
    wps: list[Waypoint] = []
    for k in range(objects):
        lab = k + 1
        pick = tuple(float(v) for v in cell.rack[k])
        box = tuple(float(v) for v in cell.boxes[k])
        above_pick = (pick[0], pick[1], zt)
        above_box = (box[0], box[1], zt)
        nm = cell.object_names[k]
        wps += [
            Waypoint(above_pick, label=lab, name="above " + nm),
            Waypoint(pick, cell.grip_time, True, lab, "grip " + nm),
            Waypoint(above_pick, label=lab, name="lift " + nm),
            Waypoint(above_box, label=lab, name="above box"),
            Waypoint(box, cell.grip_time, True, lab, "release " + nm),
            Waypoint(above_box, label=lab, name="leave box"),
            Waypoint(tuple(cell.home), 0.0, True, lab, "home"),
        ]
    return wps


def collab_worker_task() -> WorkerTask:
    """The worker's own job at the shared table (our layout, after the
    paper's description): assemble two Lego cubes (bricks from a bin,
    pressed together at the assembly spot, held up to check the colour
    pattern, dropped into the shared cube box) and measure two cylinders
    (pick one, measure it with a caliper in front of the body, drop it into
    the shared cylinder box). Points are where the right wrist (the tracker)
    is; one cycle of the list takes about 35 s.

    The encounter is designed, not left to the seed: the cell signals each
    part the robot brings to a shared box (a stack light as the TCP starts
    down into the box) and the worker reaches into that box to take it out
    (``takt``, after ``takt_delay_min..max``): four crossings of the robot's
    path per run, at the box, while the TCP comes down, releases and leaves."""
    points = {
        "bin": (-1.00, 0.24, 0.08),
        "assemble": (-0.93, 0.05, 0.13),
        "inspect": (-0.91, 0.02, 0.28),
        "cube box": (-0.78, 0.14, 0.16),
        "cylinders": (-1.00, -0.34, 0.08),
        "measure": (-0.95, -0.13, 0.18),
        "cylinder box": (-0.78, -0.20, 0.16),
        "rest": (-1.08, -0.05, 0.10),
    }
    actions = (
        TaskAction("bin", 1.5), TaskAction("assemble", 4.0), TaskAction("bin", 1.5),
        TaskAction("assemble", 4.0), TaskAction("inspect", 2.5), TaskAction("cube box", 1.0),
        TaskAction("rest", 2.0), TaskAction("cylinders", 1.5), TaskAction("measure", 5.0),
        TaskAction("cylinder box", 1.0), TaskAction("rest", 2.0),
    )
    takt = (("release cube 1", "cube box"), ("release cube 2", "cube box"),
            ("release cylinder 1", "cylinder box"), ("release cylinder 2", "cylinder box"))
    return WorkerTask(points, actions, "rest", shoulder=(-1.35, -0.15, 0.45), takt=takt)


def sim_apf_config(**changes: Any) -> APFConfig:
    """The controller settings of the simulated experiments: the paper's
    defaults (APFConfig) with a 0.2 m/s TCP speed cap and the position
    controller's tanh taken along the error (``pc_saturation="radial"``).
    With the paper's per-axis tanh a long diagonal move (e.g. home -> rack,
    1.4 m) bows out by some 20 cm, close to the base axis; along the error it
    stays on the straight segment the task was planned as."""
    return APFConfig(v_max=0.2, pc_saturation="radial").replace(**changes)


@dataclass(frozen=True)
class Exp3Scenario:
    """Experiment 3, the collaborative task. Conditions: ``none`` (no worker:
    the reference path), ``without`` (worker, no haptic feedback) and
    ``with`` (worker wearing RecyGlide)."""

    cell: CollabCell = CollabCell()
    objects: int = 4
    apf: APFConfig = field(default_factory=lambda: sim_apf_config())
    render: RenderConfig = field(default_factory=RenderConfig)  # 0.40 -> 0.20 m window
    worker: WorkerParams = field(default_factory=WorkerParams)
    vision: VisionParams = field(default_factory=VisionParams)  # what the worker sees of the robot
    v_ref: float = 0.2  # m/s cruise speed of the task (paper: max TCP speed 0.2 m/s)
    log_hz: float = 10.0  # paper: data collected at 10 Hz
    tracker_noise: float = 0.001  # m, sd of the simulated tracker (per axis)
    max_time: float = 400.0  # s, a run that has not finished by then is reported as such
    link: Any = None  # a cohaptics.sim.link.LinkParams: radio link between renderer and device (None: ideal)
    whole_body: bool = False  # renderer uses the link-capsule to forearm distance (always logged at 10 Hz)
    tool_length: float = TOOL_LENGTH  # m, flange -> TCP of the configured gripper (the tool capsule's length)

    def replace(self, **kw: Any) -> "Exp3Scenario":
        return replace(self, **kw)

    def tool(self) -> np.ndarray | None:
        """The TCP offset of the configured tool: along the flange's z."""
        return tcp_offset((0.0, 0.0, self.tool_length)) if self.tool_length > 0 else None


@dataclass(frozen=True)
class Exp2Scenario:
    """Experiment 2: a hand in the middle of the straight path A -> B; first
    held static without feedback, then with feedback and free to react."""

    A: tuple = (-0.55, 0.45, 0.30)
    B: tuple = (-0.55, -0.45, 0.30)
    hand_offset: tuple = (0.0, 0.0, -0.02)  # from the midpoint (wrist tracker a bit low)
    apf: APFConfig = field(default_factory=lambda: sim_apf_config())
    render: RenderConfig = field(default_factory=RenderConfig)
    # The worker has nothing else to do and was told to avoid the TCP by the
    # feel of the display: every felt cue is acted on (react_cue = 0).
    worker: WorkerParams = field(default_factory=lambda: WorkerParams(react_cue=0.0))
    vision: VisionParams = field(default_factory=VisionParams)
    v_ref: float = 0.2
    settle: float = 1.0  # s before the robot starts
    log_hz: float = 10.0
    tracker_noise: float = 0.001
    max_time: float = 30.0
    shoulder: tuple = (-0.95, -0.05, 0.45)

    @property
    def hand(self) -> np.ndarray:
        return (np.asarray(self.A) + np.asarray(self.B)) / 2.0 + np.asarray(self.hand_offset)

    def worker_task(self) -> WorkerTask:
        return WorkerTask({"hold": tuple(self.hand)}, (TaskAction("hold", 1e9),), "hold", shoulder=self.shoulder)

    def replace(self, **kw: Any) -> "Exp2Scenario":
        return replace(self, **kw)


@dataclass(frozen=True)
class Exp1Scenario:
    """Experiment 1: a blindfolded worker circles a static point (the
    'robot TCP') for ``duration`` s per rendering range d_SR."""

    point: tuple = (-0.80, 0.0, 0.20)
    ranges: tuple = (0.05, 0.10, 0.15, 0.20)
    duration: float = 120.0
    worker: WorkerParams = field(default_factory=WorkerParams)
    log_hz: float = 10.0
    tracker_noise: float = 0.001
    start_fraction: float = 0.9  # the worker starts at this fraction of d_SR

    def replace(self, **kw: Any) -> "Exp1Scenario":
        return replace(self, **kw)
