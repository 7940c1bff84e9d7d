"""ur_rtde's control script, carried out as its register protocol.

ur_rtde uploads a URScript program (``def rtde_control(): ...``) to the
script port. The emulator does not interpret URScript: it recognises that
program and runs its main loop's contract once per controller period:

* the command is ``input_int_register_<offset>`` (0: idle), its arguments
  ``input_double_register_<offset + i>``;
* ``output_int_register_<offset>`` is 1 (ready for a command) or 2 (done);
* realtime commands (speedJ and the like) are carried out and answered
  "ready" at once; every other command once per change, answered "done";
* 255 (stopScript) ends the program.

Commands are a plug-in table (:data:`COMMANDS`); one the emulator does not
carry out stops the program with a message naming it, as a runtime error
would on a real controller, so ur_rtde's call returns False.
"""

from __future__ import annotations

import re
from typing import Callable

__all__ = ["RegisterProgram", "COMMANDS", "is_control_script", "register_offset"]

READY, DONE = 1, 2
STOP_SCRIPT = 255
# The script's main loop answers these "ready" at once (no "done").
REALTIME = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
_SIGNATURE = "RTDE Control Script"
_OFFSET_RE = re.compile(r"global\s+reg_offset_int\s*=\s*(\d+)")


def is_control_script(text: str) -> bool:
    """Whether an uploaded program is ur_rtde's control script."""
    return text.lstrip().startswith("def ") and _SIGNATURE in text


def register_offset(text: str) -> int:
    """The register offset ur_rtde injected (0, or 24 for the upper range)."""
    m = _OFFSET_RE.search(text)
    return int(m.group(1)) if m else 0


def _speedj(robot, args) -> None:
    robot.arm.speed(args[:6], args[6])


def _speed_stop(robot, args) -> None:
    robot.arm.stop(args[0])


def _teach_mode(robot, args) -> None:
    robot.arm.teach(True)


def _end_teach_mode(robot, args) -> None:
    robot.arm.teach(False)


def _set_watchdog(robot, args) -> None:
    robot.set_watchdog(args[0])


def _protective_stop(robot, args) -> None:
    robot.protective_stop("triggered by the control script (triggerProtectiveStop)")


def _stop_script(robot, args) -> None:
    pass  # the loop ends the program


# command number -> (name, handler(robot, float args))
COMMANDS: dict[int, tuple[str, Callable]] = {
    9: ("speedJ", _speedj),
    15: ("speedStop", _speed_stop),
    18: ("teachMode", _teach_mode),
    19: ("endTeachMode", _end_teach_mode),
    31: ("triggerProtectiveStop", _protective_stop),
    35: ("setWatchdog", _set_watchdog),
    STOP_SCRIPT: ("stopScript", _stop_script),
}


class RegisterProgram:
    """The running control script: one :meth:`step` per controller period."""

    def __init__(self, offset: int) -> None:
        self.offset = offset
        self.cmd_reg = "input_int_register_%d" % offset
        self.ready_reg = "output_int_register_%d" % offset
        self._float_regs = ["input_double_register_%d" % (offset + i) for i in range(8)]
        self._executing = False
        self.commands = 0

    def start(self, registers: dict) -> None:
        registers[self.ready_reg] = READY

    def step(self, robot, registers: dict) -> str | None:
        """One pass of the script's main loop. Returns None while it runs, or
        why it ended (stopScript, or a command that is not emulated)."""
        cmd = int(registers.get(self.cmd_reg, 0))
        if cmd in REALTIME:
            ended = self._process(robot, cmd, registers)
            registers[self.ready_reg] = READY
            return ended
        if cmd == 0:
            self._executing = False
            registers[self.ready_reg] = READY
            return None
        if self._executing:
            return None
        self._executing = True
        ended = self._process(robot, cmd, registers)
        if ended is None:
            registers[self.ready_reg] = DONE
        return ended

    def _process(self, robot, cmd: int, registers: dict) -> str | None:
        entry = COMMANDS.get(cmd)
        if entry is None:
            return "control script command %d is not emulated (the emulator carries out %s)" % (
                cmd, ", ".join(name for name, _ in COMMANDS.values()))
        self.commands += 1
        name, handler = entry
        handler(robot, [float(registers.get(r, 0.0)) for r in self._float_regs])
        return "stopScript" if cmd == STOP_SCRIPT else None
