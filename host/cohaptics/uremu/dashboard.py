"""The dashboard server's commands (port 29999): one line in, one line out.

Contract: :func:`answer` maps one command line to its reply, acting on an
:class:`~cohaptics.uremu.robot.EmulatedRobot`. The replies are worded as a
real controller's (UR's "Dashboard server e-Series" command list), since
ur_rtde compares some of them verbatim (``Stopped``, ``Protective stop
releasing``) and parses others (the PolyScope version). Commands are a
plug-in table; anything else answers ``could not understand: '...'``.
"""

from __future__ import annotations

from typing import Callable

from .robot import EmulatedRobot

__all__ = ["answer", "GREETING", "COMMANDS"]

GREETING = "Connected: Universal Robots Dashboard Server"

_ROBOT_MODES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
_SAFETY_MODES = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}


def _program_state(r: EmulatedRobot) -> str:
    return "%s %s" % ("PLAYING" if r.program is not None else "STOPPED", r.program_name)


def _stop(r: EmulatedRobot) -> str:
    return "Stopped" if r.stop_program("stopped from the dashboard") else "Failed to execute: stop"


def _power_on(r: EmulatedRobot) -> str:
    r.power(True)
    return "Powering on"


def _power_off(r: EmulatedRobot) -> str:
    r.power(False)
    return "Powering off"


def _brake_release(r: EmulatedRobot) -> str:
    r.brake_release()
    return "Brake releasing"


COMMANDS: dict[str, Callable[[EmulatedRobot], str]] = {
    "polyscopeversion": lambda r: r.config.polyscope,
    "get serial number": lambda r: r.config.serial_number,
    "get robot model": lambda r: r.config.model.name.rstrip("e").upper(),
    "is in remote control": lambda r: "true" if r.config.remote_control else "false",
    "robotmode": lambda r: "Robotmode: %s" % _ROBOT_MODES.get(r.robot_mode, str(r.robot_mode)),
    "safetymode": lambda r: "Safetymode: %s" % _SAFETY_MODES.get(r.safety_mode, str(r.safety_mode)),
    "safetystatus": lambda r: "Safetystatus: %s" % _SAFETY_MODES.get(r.safety_mode, str(r.safety_mode)),
    "programstate": _program_state,
    "running": lambda r: "Program running: %s" % ("true" if r.program is not None else "false"),
    "get loaded program": lambda r: "Loaded program: %s" % r.program_name,
    "isprogramsaved": lambda r: "true %s" % r.program_name,
    "stop": _stop,
    "unlock protective stop": lambda r: r.unlock_protective_stop(),
    "close popup": lambda r: "closing popup",
    "close safety popup": lambda r: "closing safety popup",
    "power on": _power_on,
    "power off": _power_off,
    "brake release": _brake_release,
    "quit": lambda r: "Disconnected",
}


def answer(robot: EmulatedRobot, line: str) -> str:
    """The reply to one dashboard command line (no trailing newline)."""
    cmd = " ".join(line.strip().split()).lower()
    handler = COMMANDS.get(cmd)
    if handler is None:
        return "could not understand: '%s'" % line.strip()
    return handler(robot)
