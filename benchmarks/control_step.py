"""Rows 3 and 6: the host's 100 Hz control step, and how it scales with the
number of tracked hands.

One step is what the live loop does every 10 ms once the robot state is
read: forward kinematics and Jacobian at the measured joints, the APF
controller (branch, velocities, damped least squares, joint-speed limits),
and the haptic renderer building the SETPOINT frame.

Row 3's baseline is the same step with the kinematics and the inverse from
roboticstoolbox-python (``rtb.Robot(rtb.models.DH.UR10().ets())``:
``fkine``, ``jacob0``, and ``numpy.linalg.pinv`` in place of our damped
least squares); the controller and renderer code are shared, so the ratio
is what our kinematics buy. It needs the benchmark extra
(``pip install -e '.[bench]'``); without it the row says so.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Iterator, Optional

import numpy as np

import cohaptics.control.apf as apf_module
from cohaptics.control import APFConfig, APFController, Goal, HapticRenderer
from cohaptics.robot import HOME_Q
from cohaptics.robot.base import RobotState
from cohaptics.robot.kinematics import UR10, DLSResult, Kinematics
from cohaptics.timing import PERIOD_S

from .common import Row, median, p99, per_call_us

DT = PERIOD_S
BUDGET_US = DT * 1e6


class Cell:
    """A robot at a fixed configuration, moving, with tracked hands placed
    so the collision branch does its full work (nearest hand inside d_AT,
    none close enough for free drive)."""

    def __init__(self, hands: int = 1, seed: int = 0) -> None:
        self.kin = Kinematics(UR10)
        self.cfg = APFConfig()
        self.q = HOME_Q.copy()
        self.qd = np.array([0.05, -0.04, 0.06, 0.0, 0.02, 0.0])
        x0 = self.kin.fk(self.q)[:3, 3]
        self.goal = Goal(x0 + np.array([0.0, 0.6, 0.0]))
        rng = np.random.default_rng(seed)
        pts = [x0 + np.array([0.0, 0.2, 0.02])]  # nearest: 0.2 m, ahead of the TCP
        while len(pts) < hands:
            u = rng.normal(size=3)
            r = rng.uniform(0.22, 0.6)
            pts.append(x0 + r * u / np.linalg.norm(u))
        self.hands = np.array(pts)

    def controller(self) -> APFController:
        return APFController(self.cfg, self.kin)


def our_step(cell: Cell, hands: Optional[np.ndarray] = None, per_worker: bool = False):
    """The step as the live loop runs it. per_worker: one renderer (one
    RecyGlide) per tracked hand, as with several workers in the cell."""
    ctrl = cell.controller()
    P = cell.hands if hands is None else hands
    renderers = [HapticRenderer() for _ in range(len(P) if per_worker else 1)]
    seq = [0]

    def step() -> None:
        st = RobotState.from_joints(cell.kin, cell.q, cell.qd)
        out = ctrl.step(st, P, cell.goal, DT)
        seq[0] = (seq[0] + 1) & 0xFF
        if per_worker:
            for j, r in enumerate(renderers):
                r.render(out.distances[j], out.branch if j == out.nearest else None).frame(seq[0])
        else:
            renderers[0].render_output(out).frame(seq[0])

    return step, ctrl


def _pinv_solve(J: np.ndarray, xd: np.ndarray, lambda_max: float = 0.0, eps: float = 0.0) -> DLSResult:
    return DLSResult(np.linalg.pinv(J) @ xd, math.nan, 0.0)


@contextmanager
def pinv_in_controller() -> Iterator[None]:
    """The controller's inverse swapped for numpy.linalg.pinv (baseline only)."""
    saved = apf_module.dls_solve
    apf_module.dls_solve = _pinv_solve
    try:
        yield
    finally:
        apf_module.dls_solve = saved


def rtb_robot():
    """roboticstoolbox-python's UR10, or None if the bench extra is missing."""
    try:
        import roboticstoolbox as rtb
    except ImportError:
        return None
    return rtb.Robot(rtb.models.DH.UR10().ets())


def rtb_step(cell: Cell, ur):
    ctrl = cell.controller()
    rend = HapticRenderer()
    seq = [0]

    def step() -> None:
        T = ur.fkine(cell.q).A
        J = ur.jacob0(cell.q)
        st = RobotState(cell.q, cell.qd, T, J @ cell.qd, jacobian=J, kinematics=cell.kin)
        out = ctrl.step(st, cell.hands, cell.goal, DT)
        seq[0] = (seq[0] + 1) & 0xFF
        rend.render_output(out).frame(seq[0])

    return step, ctrl


def rtb_agreement(cell: Cell, ur) -> tuple[float, float]:
    """(max |position| difference m, max |Jacobian| difference) between the
    two models at the benchmark's configuration: they must compute the same
    thing for the comparison to mean anything."""
    T, J = cell.kin.fk_jacobian(cell.q)
    return (float(np.max(np.abs(T[:3, 3] - ur.fkine(cell.q).A[:3, 3]))),
            float(np.max(np.abs(J - ur.jacob0(cell.q)))))


def step_rows(quick: bool = False) -> list[Row]:
    calls = 300 if quick else 20000
    cell = Cell(hands=1)
    step, ctrl = our_step(cell)
    ours = per_call_us(step, calls)
    branch = ctrl.state.branch.value
    ur = rtb_robot()
    note = ("hand 0.2 m ahead of the moving TCP, branch %s; FK + Jacobian + APF + damped least squares + "
            "joint-speed limits + renderer frame; %d timed calls" % (branch, calls))
    if ur is None:
        base = None
        base_what = "roboticstoolbox-python not installed: pip install -e '.[bench]'"
    else:
        dp, dj = rtb_agreement(cell, ur)
        bstep, bctrl = rtb_step(cell, ur)
        with pinv_in_controller():
            base = per_call_us(bstep, calls)
        if bctrl.state.branch.value != branch:
            raise RuntimeError("baseline step took branch %s, ours %s" % (bctrl.state.branch.value, branch))
        base_what = "same step with roboticstoolbox-python UR10 fkine + jacob0 and numpy.linalg.pinv"
        note += "; models agree to %.1g m in position and %.1g in the Jacobian" % (dp, dj)
    m, q99 = median(ours), p99(ours)
    rows = []
    for what, v, b in (("control step, median", m, None if base is None else median(base)),
                       ("control step, p99", q99, None if base is None else p99(base))):
        ratio = None if b is None else b / v
        met = None if ratio is None else (ratio >= 2.0 and v <= 0.01 * BUDGET_US)
        rows.append(Row(3, what, v, "us", b, base_what, ratio, ">= 2x faster, <= 100 us (1 % of 10 ms)", met,
                        note if what.endswith("median") else "%.2f %% of the 10 ms budget" % (v / BUDGET_US * 100)))
    return rows


def scaling_rows(quick: bool = False) -> list[Row]:
    calls = 200 if quick else 5000
    sizes = (1, 10, 100)
    step_us = {}
    render_us = {}
    cell = Cell(hands=max(sizes))
    for n in sizes:
        hands = cell.hands[:n]
        step, _ = our_step(cell, hands, per_worker=True)
        # Least of three medians: a burst of load elsewhere would otherwise
        # bend the growth curve.
        step_us[n] = min(median(per_call_us(step, calls)) for _ in range(3))
        # The renderers alone: one per worker, each fed its own distance.
        rs = [HapticRenderer() for _ in range(n)]
        d = np.linalg.norm(hands - cell.kin.fk(cell.q)[:3, 3], axis=1).tolist()

        def render(rs=rs, d=d) -> None:
            for r, dj in zip(rs, d):
                r.render(dj).frame(1)

        render_us[n] = min(median(per_call_us(render, calls)) for _ in range(3))
    rows = []
    big = max(sizes)
    for n in sizes:
        growth = step_us[n] / step_us[1]
        rows.append(Row(6, "step + renderers, %d hand%s" % (n, "" if n == 1 else "s"), step_us[n], "us",
                        step_us[1], "the same with 1 hand", growth,
                        "linear; %d hands <= 1000 us" % big if n == big else "linear",
                        step_us[n] <= 1.1 * n * step_us[1] and (n < big or step_us[n] <= 0.1 * BUDGET_US),
                        "ratio = cost / cost with 1 hand; %.2f %% of the 10 ms budget"
                        % (step_us[n] / BUDGET_US * 100)))
    for n in sizes:
        rows.append(Row(6, "renderers alone, %d hand%s" % (n, "" if n == 1 else "s"), render_us[n], "us",
                        render_us[1], "1 hand", render_us[n] / render_us[1], "linear",
                        render_us[n] <= 1.1 * n * render_us[1], "one renderer (one RecyGlide) per hand"))
    return rows
