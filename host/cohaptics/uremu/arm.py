"""A UR arm in joint space, as the emulated controller moves it.

Contract: no clock and no I/O; :meth:`JointArm.step` advances by the ``dt``
it is given (one controller period). Kinematic only: joint speeds ramp to
their target at the commanded acceleration of the leading joint (the whole
change vector scaled, as URScript's ``speedj`` does), capped by the joint
speed limits of the model and the emulator's joint acceleration limit. No
masses, torques, tracking error or brakes: see docs/ur-emulator.md.
"""

from __future__ import annotations

import numpy as np

from cohaptics.robot.kinematics import URModel, scale_joint_speeds

__all__ = ["JointArm", "HOLD", "SPEED", "STOPPING", "TEACH"]

HOLD, SPEED, STOPPING, TEACH = "hold", "speed", "stopping", "teach"


class JointArm:
    """q, qd (rad, rad/s) of six joints and the motion mode that drives them.

    accel_max: the emulator's joint acceleration limit (rad/s^2); a speedj
    or stop asking for more is held to it.
    """

    def __init__(self, model: URModel, q0: np.ndarray, accel_max: float) -> None:
        self.model = model
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.mode = HOLD
        self.accel_max = float(accel_max)
        self._accel = self.accel_max
        self._target = np.zeros(6)
        self.push = np.zeros(6)  # joint speeds a hand guiding the arm asks for (teach mode only)
        self.speed_fraction = 1.0  # the speed slider
        self._qmin = np.array(model.q_min)
        self._qmax = np.array(model.q_max)

    def speed(self, qd, accel: float) -> None:
        """speedj: ramp to ``qd`` (held to the speed limits) at ``accel``."""
        self._target, _ = scale_joint_speeds(np.asarray(qd, dtype=float), self.model.qd_max)
        self._accel = min(max(float(accel), 1e-6), self.accel_max)
        self.mode = SPEED

    def stop(self, decel: float) -> None:
        """stopj / speed_stop: decelerate to rest at ``decel``."""
        self._accel = min(max(float(decel), 1e-6), self.accel_max)
        self.mode = STOPPING

    def teach(self, on: bool) -> None:
        """teach_mode / end_teach_mode; leaving teach mode holds the pose."""
        if on:
            self.mode = TEACH
            self._accel = self.accel_max
        else:
            self.push = np.zeros(6)
            self.stop(self.accel_max)

    @property
    def moving(self) -> bool:
        return bool(np.any(self.qd != 0.0))

    def goal(self) -> np.ndarray:
        if self.mode == SPEED:
            return self._target * self.speed_fraction
        if self.mode == TEACH:
            return scale_joint_speeds(self.push, self.model.qd_max)[0]
        return np.zeros(6)

    def step(self, dt: float) -> str | None:
        """Advance ``dt`` s. Returns a fault text when a joint reached its
        position limit (the caller turns it into a protective stop)."""
        dv = self.goal() - self.qd
        largest = float(np.max(np.abs(dv)))
        room = self._accel * dt
        if largest > room:
            dv *= room / largest
        self.qd = self.qd + dv
        self.qdd = dv / dt
        self.q = self.q + self.qd * dt
        if self.mode == STOPPING and not self.moving:
            self.mode = HOLD
        out = (self.q < self._qmin) | (self.q > self._qmax)
        if np.any(out):
            self.q = np.clip(self.q, self._qmin, self._qmax)
            self.qd = np.zeros(6)
            self.mode = HOLD
            return "joint %d reached its position limit" % int(np.argmax(out))
        return None
