"""The emulated controller in a process of its own, with its test hooks.

Why a process: ur_rtde's Python constructors hold the GIL while they wait
for the controller's first answers, so a controller thread in the same
interpreter could never answer them. :class:`ControllerProcess` spawns a
fresh interpreter running :class:`~cohaptics.uremu.server.URController`
and reaches its hooks over a private pipe (nothing on the network):
protective and emergency stops, a hand pushing the arm, the speed slider,
the controller's state and events. :meth:`ControllerProcess.kill` is
SIGKILL: the controller dies as a real one would, sockets and all.
"""

from __future__ import annotations

import multiprocessing
import os
from typing import Any

from .robot import ControllerConfig, EmulatedRobot
from .server import URController, URControllerError

__all__ = ["ControllerProcess", "HOOKS"]


def _state(robot: EmulatedRobot) -> dict:
    arm = robot.arm
    return {"q": arm.q.tolist(), "qd": arm.qd.tolist(), "mode": arm.mode, "time": robot.time,
            "ticks": robot.ticks, "safety_mode": robot.safety_mode, "robot_mode": robot.robot_mode,
            "program_running": robot.program is not None,
            "commands": robot.program.commands if robot.program else 0}


def _events(robot: EmulatedRobot, after: int = 0) -> list:
    return [(e.t, e.kind, e.text) for e in robot.events_since(after)]


def _wait_for(robot: EmulatedRobot, kind: str, timeout: float, after: int = 0):
    ev = robot.wait_for(kind, timeout, after)
    return None if ev is None else (ev.t, ev.kind, ev.text)


def _stats(ctl: URController) -> dict:
    return {"late_ticks": ctl.late_ticks, "packages_sent": ctl.packages_sent, "ticks": ctl.robot.ticks,
            "rejected_packages": ctl.rejected_packages}


# hook name -> f(controller, *args)
HOOKS = {
    "protective_stop": lambda c, reason="injected by a test": c.robot.protective_stop(reason),
    "emergency_stop": lambda c, reason="injected by a test": c.robot.emergency_stop(reason),
    "release_emergency_stop": lambda c: c.robot.release_emergency_stop(),
    "push": lambda c, qd: c.robot.push(qd),
    "set_speed_slider": lambda c, f: c.robot.set_speed_slider(f),
    "state": lambda c: _state(c.robot),
    "events": lambda c, after=0: _events(c.robot, after),
    "event_count": lambda c: c.robot.event_count(),
    "wait_for": lambda c, kind, timeout, after=0: _wait_for(c.robot, kind, timeout, after),
    "stats": _stats,
}


def raise_priority(niceness: int = -10) -> bool:
    """Run ahead of ordinary processes, as a controller's real-time loop
    does (a real one has a real-time kernel); False where not permitted."""
    try:
        os.nice(niceness)
        return True
    except (OSError, AttributeError):
        return False


def _serve(conn, host: str, config: ControllerConfig) -> None:
    raise_priority()
    try:
        ctl = URController(host, config).start()
    except URControllerError as e:
        conn.send(("error", str(e)))
        return
    conn.send(("ready", None))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "close":
                break
            hook = HOOKS.get(msg[0])
            if hook is None:
                conn.send(("error", "no hook %r (hooks: %s)" % (msg[0], ", ".join(HOOKS))))
                continue
            try:
                conn.send(("ok", hook(ctl, *msg[1])))
            except (TypeError, ValueError) as e:
                conn.send(("error", "%s%r: %s" % (msg[0], msg[1], e)))
    finally:
        ctl.close()


class ControllerProcess:
    """:class:`URController` on ``host`` in a spawned process."""

    def __init__(self, host: str = "127.0.0.1", config: ControllerConfig | None = None,
                 start_timeout: float = 60.0) -> None:
        self.host = host
        self.config = config or ControllerConfig()
        self._timeout = start_timeout
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, host, self.config), daemon=True,
                                 name="ur-emulator %s" % host)
        self._child = child

    def start(self) -> "ControllerProcess":
        self._proc.start()
        self._child.close()
        if not self._conn.poll(self._timeout):
            self.kill()
            raise URControllerError("the emulated UR controller on %s did not start within %g s"
                                    % (self.host, self._timeout))
        status, text = self._conn.recv()
        if status != "ready":
            self._proc.join(5.0)
            raise URControllerError(text)
        return self

    def call(self, hook: str, *args: Any) -> Any:
        """Run one of :data:`HOOKS` in the controller; its result."""
        self._conn.send((hook, args))
        status, value = self._conn.recv()
        if status != "ok":
            raise URControllerError(value)
        return value

    def __getattr__(self, hook: str):
        if hook in HOOKS:
            return lambda *args: self.call(hook, *args)
        raise AttributeError(hook)

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def kill(self) -> None:
        """SIGKILL: the controller dies, its sockets close, nothing is said."""
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(10.0)

    def close(self) -> None:
        if self._proc.is_alive():
            try:
                self._conn.send(("close", ()))
            except (OSError, EOFError):
                pass
            self._proc.join(10.0)
        self.kill()
        self._conn.close()

    def __enter__(self) -> "ControllerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
