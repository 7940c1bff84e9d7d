"""Kinematic UR10 simulator: integrates commanded joint speeds, nothing else.

Deterministic (no clock, no randomness): time advances only by the ``dt``
passed to :meth:`SimRobot.speedj` (or :meth:`SimRobot.advance`), so runs
reproduce exactly and can go faster than real time. Joint speeds are held to
the model's limits by shrinking the whole vector (direction kept), an
optional joint acceleration limit models speedj's ramp, and joint position
limits stop the joint that reaches them.
"""

from __future__ import annotations

import math
from operator import gt, lt, truediv

import numpy as np

from cohaptics.numeric import all_finite

from .base import ProtectiveStopError, RobotBackend, RobotError, RobotState
from .kinematics import UR10, Kinematics, URModel, scale_joint_speeds

__all__ = ["SimRobot", "HOME_Q"]


# A comfortable start pose: elbow up, tool pointing down, well away from all
# three singularities (sigma_min ~ 0.3 with a zero TCP offset).
HOME_Q = np.array([0.0, -2.0, 2.0, -math.pi / 2, -math.pi / 2, 0.0])


class SimRobot(RobotBackend):
    """Kinematic simulator of a UR arm (UR10 by default).

    joint_accel: rad/s^2 limit of the change of joint speed (leading joint,
    whole vector scaled like speedJ's acceleration); None = instantaneous.
    """

    def __init__(
        self,
        model: URModel = UR10,
        q0=None,
        tcp: np.ndarray | None = None,
        *,
        t0: float = 0.0,
        joint_accel: float | None = None,
        kinematics: Kinematics | None = None,
    ) -> None:
        self.kinematics = kinematics if kinematics is not None else Kinematics(model, tcp)
        self.model = self.kinematics.model
        q = HOME_Q.copy() if q0 is None else np.array(q0, dtype=float)
        if q.shape != (6,) or not all_finite(q):
            raise RobotError("SimRobot q0 must be 6 finite joint angles (rad), got %r" % (q0,))
        if joint_accel is not None and not joint_accel > 0:
            raise RobotError("SimRobot joint_accel must be > 0 rad/s^2 or None, got %r" % (joint_accel,))
        self._q = q
        self._qd = np.zeros(6)
        self._t = float(t0)
        self._accel = joint_accel
        self._free_drive = False
        self._pstop: str | None = None
        self._closed = False
        self._qmin = np.array(self.model.q_min)
        self._qmax = np.array(self.model.q_max)
        self._qdmax = self.model.qd_max_array
        # The same limits as float lists: the per-step checks run in plain
        # Python, cheaper than numpy on 6 elements.
        self._qmin_l = self._qmin.tolist()
        self._qmax_l = self._qmax.tolist()
        self._qdmax_l = self._qdmax.tolist()
        self._qdmax_pos = all(v > 0.0 for v in self._qdmax_l)  # else always scale_joint_speeds
        self.limit_hits = 0  # times a joint position limit stopped a joint
        self.commands = 0  # speedj calls accepted
        self._commands_seen = 0  # commands at the last after_apply

    # --- RobotBackend -----------------------------------------------------------

    def read_state(self) -> RobotState:
        T, J = self.kinematics.fk_jacobian(self._q)
        qd = self._qd
        pstop = self._pstop
        return RobotState.from_fields({
            "q": self._q.copy(), "qd": qd.copy(), "tcp_pose": T,
            "tcp_velocity": J.dot(qd),  # = J @ qd, at half the call cost
            "t": self._t, "free_drive": self._free_drive, "protective_stop": pstop is not None,
            "emergency_stop": False, "info": {"protective_stop_reason": pstop} if pstop else {},
            "jacobian": J, "kinematics": self.kinematics,
        })

    def speedj(self, qd, dt: float) -> None:
        self._check_open()
        if self._pstop is not None:
            raise ProtectiveStopError("robot in protective stop (%s): clear it before moving" % self._pstop)
        if self._free_drive:
            raise RobotError("speedj refused: robot is in free drive; call free_drive(False) first")
        qd = np.array(qd, dtype=float)  # a copy: the caller may reuse its buffer
        if qd.shape != (6,) or not all_finite(qd):
            raise RobotError("speedj needs 6 finite joint speeds (rad/s), got %r" % (qd,))
        self._check_dt(dt)
        self.commands += 1
        self._integrate(qd, dt)

    def after_apply(self, dt: float) -> None:
        """A cycle that sent no speeds (stop, free drive) still lets ``dt``
        pass, so the simulated clock keeps the loop's pace."""
        if self.commands == self._commands_seen:
            self.advance(dt)
        self._commands_seen = self.commands

    def free_drive(self, on: bool) -> None:
        self._check_open()
        on = bool(on)
        if on and self._pstop is not None:
            raise ProtectiveStopError("free drive refused: robot in protective stop (%s)" % self._pstop)
        if on != self._free_drive:
            self._qd = np.zeros(6)
            self._free_drive = on

    def stop(self) -> None:
        """Zero joint speed, at once: the simulator has no dynamics."""
        if not self._closed:
            self._qd = np.zeros(6)

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._free_drive = False
        self._closed = True

    @property
    def in_free_drive(self) -> bool:
        return self._free_drive

    # --- simulator-only ------------------------------------------------------------

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def t(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        """Let time pass without a new command (stopped/free drive: holds)."""
        self._check_dt(dt)
        if self._free_drive or self._pstop is not None:
            self._qd = np.zeros(6)
            self._t += dt
        else:
            self._integrate(self._qd, dt)

    def guide(self, qd, dt: float) -> None:
        """Move the arm by hand in free drive (a simulated worker pushing it)."""
        self._check_open()
        if not self._free_drive:
            raise RobotError("guide() needs free drive: the arm resists being pushed otherwise")
        self._check_dt(dt)
        qd = np.asarray(qd, dtype=float)
        if qd.shape != (6,) or not np.all(np.isfinite(qd)):
            raise RobotError("guide needs 6 finite joint speeds (rad/s), got %r" % (qd,))
        qd, _ = scale_joint_speeds(qd, self._qdmax)
        self._step_positions(qd, dt)
        self._qd = np.zeros(6)  # report zero commanded speed in free drive

    def set_joints(self, q) -> None:
        """Teleport to joint values (test set-up), speeds zeroed."""
        q = np.array(q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise RobotError("set_joints needs 6 finite joint angles (rad), got %r" % (q,))
        self._q = np.clip(q, self._qmin, self._qmax)
        self._qd = np.zeros(6)

    def trigger_protective_stop(self, reason: str = "simulated protective stop") -> None:
        self._pstop = reason
        self._qd = np.zeros(6)
        self._free_drive = False

    def clear_protective_stop(self) -> None:
        self._pstop = None

    # --- internals -----------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RobotError("robot back-end is closed")

    @staticmethod
    def _check_dt(dt: float) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise RobotError("dt must be a finite time step > 0 s, got %r" % (dt,))

    def _integrate(self, qd_cmd: np.ndarray, dt: float) -> None:
        # Usually every joint is within its limit already (the controller
        # scales too): then scale_joint_speeds would return qd_cmd itself, so
        # skip it. Its own test, ``max(|qd| / qd_max) <= 1``, on floats;
        # qd_cmd is finite here (speedj rejects anything else, and the held
        # speed came through it), so Python's max cannot skip a NaN.
        if self._qdmax_pos and max(map(truediv, map(abs, qd_cmd.tolist()), self._qdmax_l)) <= 1.0:
            qd = qd_cmd
        else:
            qd, _ = scale_joint_speeds(qd_cmd, self._qdmax)
        if self._accel is not None:
            dq = qd - self._qd
            lead = float(np.max(np.abs(dq)))
            lim = self._accel * dt
            if lead > lim:
                qd = self._qd + dq * (lim / lead)
        self._step_positions(qd, dt)

    def _step_positions(self, qd: np.ndarray, dt: float) -> None:
        q = self._q + qd * dt
        # Limit check on floats (no joint at its limit is the usual case);
        # the numpy clip only when one is.
        ql = q.tolist()
        if any(map(lt, ql, self._qmin_l)) or any(map(gt, ql, self._qmax_l)):
            hit = (q < self._qmin) | (q > self._qmax)
            self.limit_hits += 1
            q = np.clip(q, self._qmin, self._qmax)
            qd = np.where(hit, 0.0, qd)
        self._q = q
        self._qd = qd
        self._t += dt
