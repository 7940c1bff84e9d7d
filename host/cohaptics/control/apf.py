"""APF controller of the CoHaptics paper (design section 3), as an explicit
state machine whose current branch is an output.

Branch selection (a behaviour-tree selector, first match wins)::

    tracking invalid / robot state invalid  -> protective_stop   (q_dot = 0)
    FDCM latched and d <= d_DCT, or d <= d_ACT -> fdcm            (q_dot = 0, free drive)
    d <= d_AT and theta_C <  theta_OBS         -> collision_I     (eq. 2)
    d <= d_AT and theta_C >= theta_OBS         -> collision_II    (eq. 3)
    otherwise                                  -> position        (eq. 1)

``d`` is the distance from the TCP to the *nearest* tracked point; the
nearest point sets the branch, the obstacle type and the haptic mode, and
every point inside d_AT adds its own normal repulsion.

Velocities (base frame, m/s), with ``n = (x_R - x_O)/d`` (unit, away from
the hand) and ``w = exp(-tau d)``:

* position controller ``v_PC = xdot_G + k_PC1 tanh(k_PC2 e)``, ``e = x_G - x_R``
  (tanh per axis as in the paper, or along e with ``pc_saturation="radial"``),
  capped at v_max;
* collision controllers ``v = v_PC (1 - w) + v_rep w``.

**Our reading of v_rep1** (the paper only says "three repulsive forces that
change the direction of the TCP", defined in an earlier paper we could not
read): ``v_rep1 = normal + tangential + braking`` with

* normal ``k_normal * g(d) * n``, ``g`` rising linearly from 0 at d_AT to 1 at
  d_ACT (pushes straight away from the hand);
* tangential ``k_tangential * t``: ``t`` is the goal direction with its
  component along ``n`` removed, normalised, so the TCP turns *around* the
  hand towards the goal. This is not a repulsion in the strict sense; it
  removes the classic APF local minimum when the goal lies behind the hand.
  When the goal is (almost) straight behind the hand, the previous turning
  direction is kept, or, at first, the horizontal direction ``z x n``;
* braking ``-k_brake * v_R`` against the current TCP velocity.

``v_rep2`` is the normal term only, as the paper says.

Additions of ours, not in the paper:

* TCP speed cap v_max on every branch, applied so that **the commanded
  velocity's component towards the nearest point never exceeds that of the
  position controller alone** (if capping would break that, the normal part is
  restored and the rest shrunk to fit the cap);
* extra tracked points inside d_AT add ``w_j * k_normal * g(d_j) * n_j``;
* when the TCP is (almost) at rest, theta_C uses the commanded heading v_PC;
  with no heading at all the obstacle is type 2 (theta_C = 180 deg);
* an acceleration ramp ``a_max`` in the position branch only;
* a small orientation-hold angular velocity, the goal orientation or the
  orientation at the first step;
* an invalid or missing hand sample is a protective stop in the same step,
  never "hand far away".

The Cartesian command ``[v; omega]`` becomes joint speeds through the damped
least-squares inverse of the TCP Jacobian, then the whole vector is shrunk so
no joint passes its speed limit. The guarantee above is on the Cartesian
command ``v_tcp``; the uniform joint-speed shrink keeps its direction.

The step is a pure function of (config, kinematics, controller state, robot
state, hand, goal, dt) -> (output, new state): :func:`apf_step`. It is made
of named steps, each a pure function tested alone: :func:`position_control`
(eq. 1), :func:`acceleration_ramp`, :func:`classify` (theta_C, type),
:func:`tangent_direction`, :func:`approach_cap` and :func:`protective_stop`.
The class :class:`APFController` just keeps the state between calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, NamedTuple, Sequence

import numpy as np

from cohaptics.numeric import all_finite
from cohaptics.robot.kinematics import (
    UR10,
    Kinematics,
    dls_solve,
    orientation_error3,
    scale_joint_speeds,
    singular_near,
)

from .config import APFConfig

__all__ = [
    "Branch",
    "HandSample",
    "Goal",
    "ControlOutput",
    "ControllerState",
    "apf_step",
    "APFController",
    "position_control",
    "acceleration_ramp",
    "classify",
    "tangent_direction",
    "approach_cap",
    "protective_stop",
]

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)
# Up to this many tracked points, plain floats beat numpy's ~1 us per call
# (crossovers measured with benchmarks' scaling cell, issue 15).
_FEW_POINTS = 16  # distances, nearest point, finiteness check
_FEW_OTHERS = 48  # the other points' repulsion (more numpy calls per pass)


class Branch(str, Enum):
    """Current branch of the behaviour tree (also the haptic display's mode)."""

    POSITION = "position"
    COLLISION_I = "collision_I"
    COLLISION_II = "collision_II"
    FDCM = "fdcm"
    PROTECTIVE_STOP = "protective_stop"

    def __str__(self) -> str:
        return self.value

    @property
    def code(self) -> int:
        """This branch's number in recordings, logs and streams (BRANCH_CODES)."""
        return BRANCH_CODES[self.value]


# Each branch's number where a number is recorded (the MCAP "branch" column,
# the 10 Hz CSV logs, LSL, the live view's branch_code): fixed, never
# renumbered, so old recordings keep their meaning. The one list of them.
BRANCH_CODES = {Branch.POSITION.value: 0, Branch.COLLISION_I.value: 1, Branch.COLLISION_II.value: 2,
                Branch.FDCM.value: 3, Branch.PROTECTIVE_STOP.value: 4}
BRANCH_NAMES = {v: k for k, v in BRANCH_CODES.items()}


@dataclass(frozen=True, eq=False)
class HandSample:
    """Tracked points in the base frame (m), e.g. both hands or skeleton
    points of several workers, plus the tracking validity.

    ``valid=False`` (with a reason) means "tracking invalid": the controller
    goes to a protective stop. The controller also accepts a bare array of
    shape (3,) or (N, 3), ``None`` (= invalid), and any object with ``ok`` or
    ``valid``, ``position`` or ``points`` and ``reason`` attributes, such as
    :class:`cohaptics.mocap.HandEstimate`.
    """

    points: Any
    valid: bool = True
    reason: str = ""

    @classmethod
    def invalid(cls, reason: str) -> "HandSample":
        return cls(np.zeros((0, 3)), False, reason)


@dataclass(frozen=True, eq=False)
class Goal:
    """Goal of the TCP: position (m), its velocity for feed-forward (m/s) and
    an optional orientation (3x3, base frame) to hold. With None the
    controller keeps holding the last held orientation, at first the TCP's
    orientation at the first step."""

    position: Any
    velocity: Any = None
    orientation: Any = None


@dataclass(frozen=True, eq=False, kw_only=True)
class ControlOutput:
    """Result of one control step.

    qd: (6,) joint speeds to command (rad/s); zero in fdcm and protective_stop.
    v_tcp: (3,) commanded TCP translational velocity (m/s); omega: (3,) rad/s.
    branch: the behaviour-tree branch; free_drive: True in fdcm.
    d_ro: distance to the nearest tracked point (nan when tracking invalid);
    nearest: its index (-1 if none); distances: (N,) all of them.
    theta_c: angle between heading and the nearest point, rad (nan outside
    the avoidance zone); obstacle_type: 1, 2 or 0 (not classified).
    weight: exp(-tau d) used by the blend (0 outside collision branches).
    v_pc: (3,) the pure position controller's velocity at this state.
    reason: human-readable explanation of the branch.
    """

    qd: np.ndarray
    v_tcp: np.ndarray
    omega: np.ndarray
    branch: Branch
    free_drive: bool
    d_ro: float
    nearest: int
    theta_c: float
    obstacle_type: int
    weight: float
    reason: str
    distances: np.ndarray
    v_pc: np.ndarray
    tcp_position: np.ndarray
    joint_scale: float = 1.0
    sigma_min: float = float("nan")
    damping: float = 0.0
    singular: tuple[str, ...] = ()

    @property
    def protective_stop(self) -> bool:
        return self.branch is Branch.PROTECTIVE_STOP

    @property
    def theta_c_deg(self) -> float:
        return math.degrees(self.theta_c)


@dataclass(frozen=True, eq=False, kw_only=True)
class ControllerState:
    """Everything the controller remembers between steps (explicit, immutable).

    fdcm: the FDCM latch (hysteresis d_ACT / d_DCT), kept through a
    protective stop. protective: in a protective stop; valid_time: how long
    tracking has been valid since. hold_R: orientation held when the goal
    gives none. v_prev: previous commanded TCP velocity (for the ramp).
    tangent: last turning direction around the nearest point.
    """

    fdcm: bool = False
    protective: bool = False
    valid_time: float = 0.0
    hold_R: np.ndarray | None = None
    v_prev: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tangent: np.ndarray | None = None
    branch: Branch = Branch.POSITION
    steps: int = 0


_new = object.__new__


def _build(cls: type, values: dict) -> Any:
    """An instance of a frozen dataclass from a dict naming every field,
    without the generated __init__ (one object.__setattr__ per field): the
    step builds an output and a state every 10 ms and this costs a third.
    The classes have no __post_init__; test_apf checks that the result
    equals the constructor's and that every field is named."""
    obj: Any = _new(cls)
    obj.__dict__.update(values)
    return obj


# --- input normalisation -------------------------------------------------------


def _hand_points(hand: Any, allow_empty: bool) -> tuple[np.ndarray | None, str]:
    """(points (N, 3), "") if usable, else (None, reason)."""
    if hand is None:
        return None, "no hand sample (tracking invalid)"
    if isinstance(hand, HandSample):
        if not hand.valid:
            return None, hand.reason or "tracking invalid"
        pts = hand.points
    elif hasattr(hand, "valid") or hasattr(hand, "ok"):
        ok = getattr(hand, "valid", None)
        if ok is None:
            ok = getattr(hand, "ok")
        if not ok:
            return None, str(getattr(hand, "reason", None) or "tracking invalid")
        pts = getattr(hand, "points", None)
        if pts is None:
            pts = getattr(hand, "position", None)
        if pts is None:
            return None, "hand sample marked valid but carries no position"
    else:
        pts = hand
    try:
        P = np.asarray(pts, dtype=float)
    except (TypeError, ValueError):
        return None, "hand points are not numeric"
    if P.ndim == 1 and P.shape[0] == 3:
        P = P.reshape(1, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        return None, "hand points must have shape (3,) or (N, 3), got %s" % (P.shape,)
    if P.shape[0] == 0:
        if allow_empty:
            return P, ""
        return None, "no tracked points in a valid sample (set allow_empty to treat that as an empty cell)"
    if not (all_finite(P) if P.shape[0] <= _FEW_POINTS else bool(np.isfinite(P).all())):
        return None, "non-finite hand point (NaN/inf): tracking invalid"
    return P, ""


def _goal(goal: Any) -> tuple[list[float], list[float], np.ndarray | None] | str:
    """(position, velocity as float lists, orientation or None), or the
    reason it is unusable."""
    try:
        if isinstance(goal, Goal):
            p = np.asarray(goal.position, dtype=float)
            v = _ZERO3 if goal.velocity is None else np.asarray(goal.velocity, dtype=float)
            R = None if goal.orientation is None else np.asarray(goal.orientation, dtype=float)
        else:
            p, v, R = np.asarray(goal, dtype=float), _ZERO3, None
    except (TypeError, ValueError):
        return "goal is not numeric"
    if p.shape != (3,) or v.shape != (3,) or (R is not None and R.shape != (3, 3)):
        return "goal needs position (3,), velocity (3,) and orientation (3, 3) or None"
    pl, vl = p.tolist(), v.tolist()
    if not (all(map(math.isfinite, pl)) and all(map(math.isfinite, vl)) and (R is None or all_finite(R))):
        return "goal contains NaN or inf"
    return pl, vl, R


def _cap3(x: float, y: float, z: float, vmax: float) -> tuple[float, float, float]:
    s = math.sqrt(x * x + y * y + z * z)
    if s > vmax:
        r = vmax / s
        return x * r, y * r, z * r
    return x, y, z


# --- the named steps ------------------------------------------------------------
# 3-vectors are tuples of Python floats here: numpy costs ~1 us per operation
# on 3 elements, which made up most of the step.

Vec3 = tuple[float, float, float]
Vec3In = Sequence[float]  # a tuple or list of 3 floats (ndarray.tolist(): no tuple() copy on the hot path)


def position_control(cfg: APFConfig, e: Vec3In, xg_dot: Vec3In) -> Vec3:
    """Eq. (1): ``v_PC = xdot_G + k_PC1 tanh(k_PC2 e)`` with ``e = x_G - x_R``
    (per axis, or along e with ``pc_saturation="radial"``), capped at v_max."""
    e0, e1, e2 = e
    f0, f1, f2 = xg_dot
    k1, k2 = cfg.k_pc1, cfg.k_pc2
    if cfg.pc_saturation == "componentwise":
        p0, p1, p2 = f0 + k1 * math.tanh(k2 * e0), f1 + k1 * math.tanh(k2 * e1), f2 + k1 * math.tanh(k2 * e2)
    else:
        ne = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        s = k1 * math.tanh(k2 * ne) / ne if ne > 1e-12 else 0.0
        p0, p1, p2 = f0 + s * e0, f1 + s * e1, f2 + s * e2
    return _cap3(p0, p1, p2, cfg.v_max)


def acceleration_ramp(cfg: APFConfig, v: Vec3, v_prev: Vec3In, dt: float) -> Vec3:
    """The position branch's ramp: the commanded velocity changes by at most
    ``a_max * dt`` per step (a_max 0: no ramp)."""
    if cfg.a_max <= 0.0:
        return v
    u0, u1, u2 = v_prev
    dv0, dv1, dv2 = v[0] - u0, v[1] - u1, v[2] - u2
    ndv = math.sqrt(dv0 * dv0 + dv1 * dv1 + dv2 * dv2)
    lim = cfg.a_max * dt
    if ndv > lim:
        r = lim / ndv
        return u0 + dv0 * r, u1 + dv1 * r, u2 + dv2 * r
    return v


def classify(cfg: APFConfig, v_r: Vec3In, v_pc: Vec3In, n: Vec3In) -> tuple[float, int]:
    """(theta_C, obstacle type 1 or 2). theta_C is the angle between the
    heading and the nearest point (``n`` points away from it); the heading
    is the measured TCP velocity, or v_PC when the TCP is (almost) at rest;
    no heading at all is type 2 (theta_C = pi). With ``classify_with_goal``
    a v_PC within theta_OBS of the point is type 1 too."""
    n0, n1, n2 = n
    h0, h1, h2 = v_r
    nh = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    if nh < cfg.heading_min_speed:
        h0, h1, h2 = v_pc
        nh = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    if nh < cfg.heading_min_speed:
        theta_c = math.pi
    else:
        c = -(h0 * n0 + h1 * n1 + h2 * n2) / nh  # cos of angle to (x_O - x_R)
        theta_c = math.acos(min(1.0, max(-1.0, c)))
    otype = 1 if theta_c < cfg.theta_obs_rad else 2
    if otype == 2 and cfg.classify_with_goal:
        p0, p1, p2 = v_pc
        npc = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        if npc >= cfg.heading_min_speed and -(p0 * n0 + p1 * n1 + p2 * n2) / npc > math.cos(cfg.theta_obs_rad):
            otype = 1  # the goal lies behind the hand: still heading at it
    return theta_c, otype


def tangent_direction(cfg: APFConfig, e: Vec3In, n: Vec3In, previous: Any = None) -> Vec3:
    """Unit turning direction around the nearest point: the goal direction
    ``e`` without its part along ``n``. When that is shorter than
    ``tangent_min`` (goal almost straight behind the point) the previous
    direction (3 floats or an array, converted only then) is kept, else the
    short one, else the horizontal ``z x n`` (``x x n`` when n is vertical)."""
    e0, e1, e2 = e
    n0, n1, n2 = n
    ne = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if ne > 1e-9:
        en = (e0 * n0 + e1 * n1 + e2 * n2) / ne
        t0, t1, t2 = e0 / ne - en * n0, e1 / ne - en * n1, e2 / ne - en * n2
    else:
        t0 = t1 = t2 = 0.0
    nt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if nt >= cfg.tangent_min:
        return t0 / nt, t1 / nt, t2 / nt
    if previous is not None:
        c0, c1, c2 = np.asarray(previous, dtype=float).tolist()
        cn = c0 * n0 + c1 * n1 + c2 * n2
        c0, c1, c2 = c0 - cn * n0, c1 - cn * n1, c2 - cn * n2
        nc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if nc > 1e-6:
            return c0 / nc, c1 / nc, c2 / nc
    if nt > 1e-9:
        return t0 / nt, t1 / nt, t2 / nt
    c0, c1, c2 = -n1, n0, 0.0
    nc = math.sqrt(c0 * c0 + c1 * c1)
    if nc < 1e-6:
        c0, c1, c2 = 0.0, -n2, n1
        nc = math.sqrt(c1 * c1 + c2 * c2)
    return c0 / nc, c1 / nc, c2 / nc


def approach_cap(v: Vec3In, v_pc: Vec3In, n: Vec3In, v_max: float) -> Vec3:
    """Cap |v| at v_max so that the approach speed towards the nearest point
    never exceeds the position controller's: if capping would break that,
    the normal part is restored and the rest shrunk to fit the cap."""
    v0, v1, v2 = _cap3(v[0], v[1], v[2], v_max)
    n0, n1, n2 = n
    a_pc = v_pc[0] * n0 + v_pc[1] * n1 + v_pc[2] * n2
    a = v0 * n0 + v1 * n1 + v2 * n2
    if a >= a_pc:
        return v0, v1, v2
    q0, q1, q2 = v0 - a * n0, v1 - a * n1, v2 - a * n2
    budget = math.sqrt(max(v_max * v_max - a_pc * a_pc, 0.0))
    nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    if nq > budget:
        r = budget / nq
        q0, q1, q2 = q0 * r, q1 * r, q2 * r
    return a_pc * n0 + q0, a_pc * n1 + q1, a_pc * n2 + q2


def protective_stop(cstate: ControllerState, reason: str, x_r: np.ndarray | None = None,
                    dists: np.ndarray | None = None, i: int | None = None) -> tuple[ControlOutput, ControllerState]:
    """Zero joint speeds and the new state of a protective stop. ``dists`` /
    ``i``: the distances and nearest index when the hand sample was valid
    (the recovery time then keeps counting); the FDCM latch and held
    orientation survive."""
    out = _build(ControlOutput, {
        "qd": _ZERO6.copy(), "v_tcp": _ZERO3.copy(), "omega": _ZERO3.copy(), "branch": Branch.PROTECTIVE_STOP,
        "free_drive": False, "d_ro": math.nan if dists is None or i is None or i < 0 else float(dists[i]),
        "nearest": -1 if i is None else i, "theta_c": math.nan, "obstacle_type": 0, "weight": 0.0,
        "reason": "protective stop: " + reason, "distances": np.zeros(0) if dists is None else dists,
        "v_pc": _ZERO3.copy(), "tcp_position": np.full(3, math.nan) if x_r is None else x_r.copy(),
        "joint_scale": 0.0, "sigma_min": math.nan, "damping": 0.0, "singular": (),
    })
    valid_time = cstate.valid_time if cstate.protective and dists is not None else 0.0
    st = replace(cstate, protective=True, valid_time=valid_time, v_prev=np.zeros(3), tangent=None,
                 branch=Branch.PROTECTIVE_STOP, steps=cstate.steps + 1)
    return out, st


# --- input checks and geometry ----------------------------------------------------


def _check_robot_dt(robot: Any, dt: Any) -> tuple[np.ndarray, np.ndarray, float] | str:
    """(q, qd, dt) if the robot state and dt are sane, else the reason."""
    try:
        q = np.asarray(getattr(robot, "q", None), dtype=float)
        qd_meas = np.asarray(getattr(robot, "qd", None), dtype=float)
        bad_robot = (q.shape != (6,) or qd_meas.shape != (6,)
                     or not (all(map(math.isfinite, q.tolist())) and all(map(math.isfinite, qd_meas.tolist()))))
    except (TypeError, ValueError):
        bad_robot = True
    try:
        dt = float(dt)
        bad_dt = not (math.isfinite(dt) and dt > 0.0)
    except (TypeError, ValueError):
        bad_dt = True
    if bad_robot:
        return "invalid robot state (q, qd must be 6 finite values)"
    if bad_dt:
        return "invalid dt %r" % (dt,)
    return q, qd_meas, dt


def _nearest(P: np.ndarray, x_r: np.ndarray) -> tuple[np.ndarray, int, float, Vec3]:
    """(all distances, nearest index or -1, its distance, unit n away from it)."""
    xr0, xr1, xr2 = x_r.tolist()
    if 0 < P.shape[0] <= _FEW_POINTS:
        # A few points: plain floats beat numpy's per-call overhead.
        # x * x, not x ** 2: float ** raises OverflowError on huge (finite) input.
        pl = P.tolist()
        dl = [math.sqrt((xr0 - a) * (xr0 - a) + (xr1 - b) * (xr1 - b) + (xr2 - c) * (xr2 - c)) for a, b, c in pl]
        d = min(dl)
        i = dl.index(d)
        if d > 1e-9:
            a, b, c = pl[i]
            return np.array(dl), i, d, ((xr0 - a) / d, (xr1 - b) / d, (xr2 - c) / d)
        return np.array(dl), i, d, (0.0, 0.0, 1.0)  # on the point: push up
    elif P.shape[0]:
        diff = x_r - P
        with np.errstate(over="ignore"):  # absurd points are just far away (inf)
            dists = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        i = int(dists.argmin())
        d = float(dists[i])
    else:  # allow_empty: nobody in the cell
        return np.zeros(0), -1, math.inf, (0.0, 0.0, 1.0)
    if d > 1e-9:
        a, b, c = P[i].tolist()
        return dists, i, d, ((xr0 - a) / d, (xr1 - b) / d, (xr2 - c) / d)
    return dists, i, d, (0.0, 0.0, 1.0)  # on the point: push up


def _others_repulsion(cfg: APFConfig, dists: np.ndarray, i: int, x_r: np.ndarray, P: np.ndarray) -> Vec3:
    """Sum of the normal repulsions of every other point inside d_AT: plain
    floats for a few points, one vectorised pass for many (a cell may track
    many skeleton points); the two agree to rounding (test_apf_points)."""
    if dists.shape[0] <= _FEW_OTHERS:
        return _others_few(cfg, dists.tolist(), i, x_r.tolist(), P.tolist())
    others = (dists <= cfg.d_at) & (dists > 1e-9)
    others[i] = False
    idx = np.flatnonzero(others)
    if not idx.shape[0]:
        return 0.0, 0.0, 0.0
    dj = dists[idx]
    gj = np.minimum(np.maximum((cfg.d_at - dj) / (cfg.d_at - cfg.d_act), 0.0), 1.0)  # np.clip costs twice this
    a0, a1, a2 = ((np.exp(-cfg.tau * dj) * (cfg.k_normal * gj / dj)) @ (x_r - P[idx])).tolist()
    return a0, a1, a2


def _others_few(cfg: APFConfig, dl: list, i: int, xr: list, pl: list) -> Vec3:
    d_at, span, kn, tau = cfg.d_at, cfg.d_at - cfg.d_act, cfg.k_normal, cfg.tau
    x0, x1, x2 = xr
    a0 = a1 = a2 = 0.0
    for j, dj in enumerate(dl):
        if j == i or not 1e-9 < dj <= d_at:
            continue
        s = math.exp(-tau * dj) * (kn * min(1.0, max(0.0, (d_at - dj) / span)) / dj)
        p0, p1, p2 = pl[j]
        a0, a1, a2 = a0 + s * (x0 - p0), a1 + s * (x1 - p1), a2 + s * (x2 - p2)
    return a0, a1, a2


# --- the step -------------------------------------------------------------------


def apf_step(
    cfg: APFConfig,
    kin: Kinematics,
    cstate: ControllerState,
    robot: Any,
    hand: Any,
    goal: Any,
    dt: float,
) -> tuple[ControlOutput, ControllerState]:
    """One control step. ``robot`` has ``q`` and ``qd`` (joint values and
    speeds, e.g. :class:`cohaptics.robot.base.RobotState`); the TCP pose and
    Jacobian come from ``kin`` so that x_R, v_R and J agree (a state computed
    by that same model is reused rather than computed twice).
    Returns the output and the new controller state; ``cstate`` is not
    modified. Bad input (robot state, hand, goal, dt) never raises: it is a
    protective stop whose reason names the fault."""
    # Robot state and dt must be sane before anything else is trusted.
    checked = _check_robot_dt(robot, dt)
    if isinstance(checked, str):
        return protective_stop(cstate, checked)
    q, qd_meas, dt = checked
    g = _goal(goal)
    if isinstance(g, str):
        return protective_stop(cstate, "invalid goal: " + g)
    xg, xg_dot, R_goal = g

    if getattr(robot, "kinematics", None) is kin and getattr(robot, "jacobian", None) is not None:
        T, J = robot.tcp_pose, robot.jacobian
    else:
        T, J = kin.fk_jacobian(q)
    x_r = T[:3, 3]
    R = T[:3, :3]
    hold_R = R_goal if R_goal is not None else (cstate.hold_R if cstate.hold_R is not None else R.copy())

    P, why = _hand_points(hand, cfg.allow_empty)
    if P is None:
        return protective_stop(replace(cstate, hold_R=hold_R), why, x_r)
    dists, i, d, n = _nearest(P, x_r)

    # Recovery from a protective stop.
    valid_time = cstate.valid_time
    if cstate.protective:
        valid_time += dt
        if valid_time + 1e-12 < cfg.protective_release_s:
            st = replace(cstate, hold_R=hold_R, valid_time=valid_time)
            return protective_stop(st, "tracking valid again for %.3f s of %.3f s: still stopped"
                                   % (valid_time, cfg.protective_release_s), x_r, dists, i)
    # FDCM latch with hysteresis.
    if d <= (cfg.d_dct if cstate.fdcm else cfg.d_act):
        return _free_drive(cfg, cstate, d, i, dists, x_r, valid_time, hold_R)

    xr0, xr1, xr2 = x_r.tolist()
    g0, g1, g2 = xg
    e = (g0 - xr0, g1 - xr1, g2 - xr2)
    v_pc = position_control(cfg, e, xg_dot)
    frame = _named(_Frame, (q, J, R, hold_R, x_r, d, i, dists, n, P))
    if d > cfg.d_at:
        v = acceleration_ramp(cfg, v_pc, cstate.v_prev.tolist(), dt)
        reason = "d_RO=%.3f m > d_AT=%.2f m" % (d, cfg.d_at) if i >= 0 else "no tracked points (empty cell)"
        avoid = _named(_Avoid, (Branch.POSITION, v, None, math.nan, 0, 0.0, reason))
    else:
        v_r = (J[:3] @ qd_meas).tolist()
        avoid = _avoid(cfg, cstate, frame, e, v_pc, v_r)
    return _command(cfg, kin, cstate, frame, v_pc, valid_time, avoid)


# Builds a named tuple from its fields in order without the Python-level
# __new__ the class generates: one interpreter call less per use on the 100 Hz path.
_named = tuple.__new__


class _Frame(NamedTuple):
    """A moving step's geometry: the robot side (joints q, Jacobian J, TCP
    rotation R, the orientation to hold) and where the tracked points are
    (the TCP x_r, the nearest point's distance d, index i and unit normal n
    away from it, every point's distance, the points P)."""

    q: np.ndarray
    J: np.ndarray
    R: np.ndarray
    hold_R: np.ndarray
    x_r: np.ndarray
    d: float
    i: int
    dists: np.ndarray
    n: Vec3
    P: np.ndarray


class _Avoid(NamedTuple):
    """A moving branch's decision: the branch, the TCP velocity v (3 floats),
    the tangent kept for the next step, theta_C, the obstacle type, the
    weight w and the reason."""

    branch: Branch
    v: Vec3
    tangent: np.ndarray | None
    theta_c: float
    otype: int
    weight: float
    reason: str


def _free_drive(cfg: APFConfig, cstate: ControllerState, d: float, i: int, dists: np.ndarray,
                x_r: np.ndarray, valid_time: float, hold_R: np.ndarray) -> tuple[ControlOutput, ControllerState]:
    reason = ("d_RO=%.3f m <= d_ACT=%.2f m: free drive" % (d, cfg.d_act) if d <= cfg.d_act
              else "d_RO=%.3f m <= d_DCT=%.2f m: staying in free drive" % (d, cfg.d_dct))
    out = _build(ControlOutput, {
        "qd": _ZERO6.copy(), "v_tcp": _ZERO3.copy(), "omega": _ZERO3.copy(), "branch": Branch.FDCM,
        "free_drive": True, "d_ro": d, "nearest": i, "theta_c": math.nan, "obstacle_type": 0, "weight": 0.0,
        "reason": reason, "distances": dists, "v_pc": _ZERO3.copy(), "tcp_position": x_r.copy(),
        "joint_scale": 1.0, "sigma_min": math.nan, "damping": 0.0, "singular": (),
    })
    st = _build(ControllerState, {
        "fdcm": True, "protective": False, "valid_time": valid_time, "hold_R": hold_R, "v_prev": np.zeros(3),
        "tangent": None, "branch": Branch.FDCM, "steps": cstate.steps + 1,
    })
    return out, st


def _avoid(cfg: APFConfig, cstate: ControllerState, near: _Frame, e: Vec3, v_pc: Vec3, v_r: Vec3In) -> _Avoid:
    """The collision branches (eqs. 2 and 3)."""
    d, n, dists, i = near.d, near.n, near.dists, near.i
    theta_c, otype = classify(cfg, v_r, v_pc, n)
    w = math.exp(-cfg.tau * d)
    kn = cfg.k_normal * min(1.0, max(0.0, (cfg.d_at - d) / (cfg.d_at - cfg.d_act)))
    n0, n1, n2 = n
    r0, r1, r2 = kn * n0, kn * n1, kn * n2
    if otype == 1:
        branch = Branch.COLLISION_I
        tang = tangent_direction(cfg, e, n, cstate.tangent)
        tangent: np.ndarray | None = np.array(tang)
        kt, kb = cfg.k_tangential, cfg.k_brake
        r0 += kt * tang[0] - kb * v_r[0]
        r1 += kt * tang[1] - kb * v_r[1]
        r2 += kt * tang[2] - kb * v_r[2]
        reason = ("d_RO=%.3f m, theta_C=%.1f deg < %.0f: type 1" % (d, math.degrees(theta_c), cfg.theta_obs_deg)
                  if theta_c < cfg.theta_obs_rad else
                  "d_RO=%.3f m, theta_C=%.1f deg but v_PC heads at the hand: type 1" % (d, math.degrees(theta_c)))
    else:
        branch = Branch.COLLISION_II
        tangent = cstate.tangent  # keep the turning sense through type changes
        reason = "d_RO=%.3f m, theta_C=%.1f deg >= %.0f: type 2" % (d, math.degrees(theta_c), cfg.theta_obs_deg)
    wc = 1.0 - w
    p0, p1, p2 = v_pc
    v0, v1, v2 = wc * p0 + w * r0, wc * p1 + w * r1, wc * p2 + w * r2
    if dists.shape[0] > 1:
        a0, a1, a2 = _others_repulsion(cfg, dists, i, near.x_r, near.P)
        v0, v1, v2 = v0 + a0, v1 + a1, v2 + a2
    v = approach_cap((v0, v1, v2), v_pc, n, cfg.v_max)
    return _named(_Avoid, (branch, v, tangent, theta_c, otype, w, reason))


def _command(cfg: APFConfig, kin: Kinematics, cstate: ControllerState, frame: _Frame, v_pc: Vec3,
             valid_time: float, avoid: _Avoid) -> tuple[ControlOutput, ControllerState]:
    """Orientation hold, inverse kinematics and joint-speed limits for the
    TCP velocity ``avoid.v`` of a moving branch; the output and new state."""
    branch, (v0, v1, v2), tangent, theta_c, otype, w, reason = avoid
    q, J, R, hold_R, x_r, d, i, dists, _, _ = frame
    o0, o1, o2 = orientation_error3(hold_R, R)
    ko = cfg.k_orient
    o0, o1, o2 = _cap3(ko * o0, ko * o1, ko * o2, cfg.omega_max)
    res = dls_solve(J, np.array((v0, v1, v2, o0, o1, o2)), cfg.dls_lambda_max, cfg.dls_eps)
    qd, scale = scale_joint_speeds(res.qd, kin.model.qd_max)
    v = np.array((v0, v1, v2))
    out = _build(ControlOutput, {
        "qd": qd, "v_tcp": v, "omega": np.array((o0, o1, o2)), "branch": branch, "free_drive": False,
        "d_ro": d if i >= 0 else math.inf, "nearest": i, "theta_c": theta_c, "obstacle_type": otype, "weight": w,
        "reason": reason, "distances": dists, "v_pc": np.array(v_pc), "tcp_position": x_r.copy(),
        "joint_scale": scale, "sigma_min": res.sigma_min, "damping": res.damping,
        "singular": singular_near(kin.model, q.tolist()),
    })
    st = _build(ControllerState, {
        "fdcm": False, "protective": False, "valid_time": valid_time, "hold_R": hold_R, "v_prev": v.copy(),
        "tangent": tangent, "branch": branch, "steps": cstate.steps + 1,
    })
    return out, st


class APFController:
    """Holds the controller state between steps; see :func:`apf_step`.

    ``step(robot_state, hand, goal, dt)`` may run at 100 Hz against a real
    robot or as fast as possible in simulation: nothing depends on a clock
    or on globals, only on its arguments and :attr:`state`.
    """

    def __init__(self, config: APFConfig | None = None, kinematics: Kinematics | None = None) -> None:
        self.config = config if config is not None else APFConfig()
        self.kinematics = kinematics if kinematics is not None else Kinematics(UR10)
        self.state = ControllerState()

    def step(self, robot: Any, hand: Any, goal: Any, dt: float) -> ControlOutput:
        out, self.state = apf_step(self.config, self.kinematics, self.state, robot, hand, goal, dt)
        return out

    def reset(self) -> None:
        """Forget the FDCM latch, held orientation and ramp (new task)."""
        self.state = ControllerState()

    @property
    def branch(self) -> Branch:
        return self.state.branch
