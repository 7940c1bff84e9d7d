"""UR10 / UR10e kinematics and robot back-ends (kinematic simulator, ur_rtde).

The ur_rtde adapter lives in :mod:`cohaptics.robot.rtde` and needs the
optional extra ``pip install cohaptics[ur]``; importing this package does not.
"""

from .base import ProtectiveStopError, RobotBackend, RobotError, RobotState
from .kinematics import (
    MODELS,
    UR10,
    UR10E,
    DLSResult,
    Kinematics,
    Singularity,
    URModel,
    dls_gain_bound,
    dls_solve,
    fk,
    fk_frames,
    fk_jacobian,
    get_model,
    jacobian,
    matrix_to_pose,
    orientation_error,
    pose_to_matrix,
    scale_joint_speeds,
    singularity,
    tcp_offset,
)
from .open import open_robot
from .sim import HOME_Q, SimRobot

__all__ = [
    "DLSResult",
    "HOME_Q",
    "Kinematics",
    "MODELS",
    "ProtectiveStopError",
    "RobotBackend",
    "RobotError",
    "RobotState",
    "SimRobot",
    "Singularity",
    "UR10",
    "UR10E",
    "URModel",
    "dls_gain_bound",
    "dls_solve",
    "fk",
    "fk_frames",
    "fk_jacobian",
    "get_model",
    "jacobian",
    "matrix_to_pose",
    "open_robot",
    "orientation_error",
    "pose_to_matrix",
    "scale_joint_speeds",
    "singularity",
    "tcp_offset",
]
