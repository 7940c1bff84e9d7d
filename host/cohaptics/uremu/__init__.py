"""An emulated UR controller on loopback, for the real ur_rtde library.

It speaks the real protocols so that pip's unmodified ``RTDEControlInterface``
and ``RTDEReceiveInterface`` connect to it: RTDE (30004), the script ports
(30001-30003) where ur_rtde uploads its control script, whose register
protocol it carries out, and the dashboard server (29999). Behind them a
UR10 in joint space (the host's own kinematics), a safety system with
protective and emergency stops, the RTDE watchdog and the speed slider.
``cohaptics emulate --ur`` runs it; tests use :class:`URController`.
What it does not reproduce of a real controller: docs/ur-emulator.md.

Layers: ``wire`` (RTDE framing, the guide's variable types), ``arm`` (joint
space motion), ``program`` (the control script's register protocol),
``robot`` (the controller's state and hooks), ``dashboard`` (its commands),
``server`` (sockets and the controller's clock).
"""

from .robot import ControllerConfig, ControllerEvent, EmulatedRobot
from .server import PORTS, URController, URControllerError

__all__ = ["ControllerConfig", "ControllerEvent", "EmulatedRobot", "PORTS", "URController", "URControllerError"]
