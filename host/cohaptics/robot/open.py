"""Open a robot back-end from a command-line spec (``sim``, ``ur:HOST``)."""

from __future__ import annotations

from .base import RobotBackend, RobotError
from .sim import SimRobot

__all__ = ["open_robot"]


def open_robot(spec: str) -> RobotBackend:
    """``sim`` (kinematic UR10) or ``ur:HOST`` (ur_rtde, optional extra)."""
    kind, _, rest = spec.partition(":")
    if kind == "sim":
        return SimRobot()
    if kind == "ur" and rest:
        from .rtde import URRTDEBackend  # the optional extra, only when asked for

        return URRTDEBackend(rest)
    raise RobotError("bad robot %r: use sim or ur:HOST (e.g. ur:192.168.1.10)" % spec)
