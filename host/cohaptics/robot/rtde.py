"""Real UR robot over ``ur_rtde`` (optional extra: ``pip install 'cohaptics[ur]'``).

* motion: ``speedJ(qd, acceleration, dt)`` once per control cycle;
* watchdog: ``setWatchdog(min_hz)`` at the first kick (the loop's first
  cycle, not at connect: a CLI still opening its device and sinks would
  starve it before the loop runs, and no speedJ moves the arm before then),
  ``kickWatchdog()`` every cycle (in :meth:`RobotBackend.apply`, whatever the
  branch, and on every speedj), so the robot stops by itself if the host
  loop dies;
* FDCM: ``speedStop`` then ``teachMode()``; leaving: ``endTeachMode()``;
* protective / emergency stop: detected from RTDE receive, reported in
  :class:`RobotState` and raised as :class:`ProtectiveStopError` by
  :meth:`apply` in every branch (so in the cycle it is first seen) and by
  speedj;
* exit: ``speedStop``, ``endTeachMode`` if needed, ``stopScript`` and both
  interfaces disconnected, every step attempted even if one fails.

The link (:class:`LinkPolicy`), checked on every :meth:`read_state`:

* a robot state older than ``max_state_age_periods`` control periods is a
  protective stop (:class:`ProtectiveStopError`). The age is measured on
  ur_rtde's ``getTimestamp()`` (the controller's clock): host time minus
  controller time, less the smallest such difference seen (the link's
  latency at its best), so an RTDE stream that stalls is seen within that
  many periods and a clock offset does not matter;
* either interface disconnected (the controller died, the cable went) is a
  :class:`RobotError` at once. Reconnecting is not supported: the run ends
  with one line and the operator starts it again once the robot answers.
* after a stale or lost link nothing more is sent (a blocking speedStop to a
  controller that does not answer would hang the exit): the controller's
  own watchdog stops the arm once the kicks stop;
* every command that waits for the controller's answer (speedStop, teach
  mode, stopScript) is bounded by ``command_timeout_s``: ur_rtde itself
  would wait 300 s for a controller that died mid-command;
* a speedJ or kick refused after the host loop stalled longer than half the
  watchdog period is reported as the watchdog having stopped the script.

The TCP pose and velocity in :meth:`read_state` come from our kinematics
(DH model + ``tcp`` offset) applied to the measured joints, so that they
agree with the controller's Jacobian; set ``tcp`` to the robot's TCP setting.
``ur_rtde`` is imported only when a connection is made.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from cohaptics.extras import install_hint
from cohaptics.timing import PERIOD_S

from .base import ProtectiveStopError, RobotBackend, RobotError, RobotState
from .kinematics import UR10, Kinematics, URModel, scale_joint_speeds

__all__ = ["URRTDEBackend", "LinkPolicy", "load_ur_rtde"]

_PLAYING = 2  # RTDE runtime_state of a running program (UR's RTDE guide)


def load_ur_rtde() -> tuple[Callable[..., Any], Callable[..., Any]]:
    """(RTDEControlInterface, RTDEReceiveInterface) classes of ur_rtde, or a
    one-line :class:`RobotError` naming the extra to install."""
    try:
        from rtde_control import RTDEControlInterface
        from rtde_receive import RTDEReceiveInterface
    except ImportError as e:
        raise RobotError("the real-robot back-end needs ur_rtde, which is not installed (%s): %s"
                         % (e.name or e, install_hint("ur"))) from None
    return RTDEControlInterface, RTDEReceiveInterface


@dataclass(frozen=True)
class LinkPolicy:
    """How old a robot state may be, and the clock that measures it.

    period_s: the control period the age is counted in (the loop's);
    max_state_age_periods: states older than this many periods are a
    protective stop (20 x 10 ms = 200 ms: what the controller's 5 Hz
    watchdog allows the host, the host allows the controller; both are the
    backstop behind the 10 ms loop, wide enough that a Python host on a
    loaded machine does not trip them in normal running); clock: host
    seconds, monotonic.
    """

    period_s: float = PERIOD_S
    max_state_age_periods: float = 20.0
    clock: Callable[[], float] = time.monotonic
    # ur_rtde waits up to 300 s for a 'done' from a controller that died
    # mid-command (speedStop, teachMode, stopScript): we wait this long, then
    # the link is down. A stopj from full speed takes < 1 s on a real arm.
    command_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        for nm in ("period_s", "max_state_age_periods", "command_timeout_s"):
            v = getattr(self, nm)
            if not (math.isfinite(v) and v > 0):
                raise RobotError("LinkPolicy %s must be > 0, got %r" % (nm, v))

    @property
    def max_age_s(self) -> float:
        return self.period_s * self.max_state_age_periods


class URRTDEBackend(RobotBackend):
    """A UR10/UR10e driven through ur_rtde.

    host: robot IP. speedj_accel: joint acceleration of the leading axis for
    speedJ (rad/s^2). stop_decel: deceleration for speedStop (rad/s^2).
    watchdog_hz: minimum kick rate before the robot stops on its own (0
    disables). rtde_frequency: ur_rtde's frequency (-1: robot default).
    control_factory / receive_factory: callables ``f(host)`` building the two
    interfaces (tests pass fakes); default: ur_rtde's classes. link: the
    state-age and clock policy (:class:`LinkPolicy`).
    """

    def __init__(
        self,
        host: str,
        model: URModel = UR10,
        tcp: np.ndarray | None = None,
        *,
        speedj_accel: float = 1.5,
        stop_decel: float = 4.0,
        watchdog_hz: float = 5.0,
        rtde_frequency: float = -1.0,
        control_factory: Callable[[str], Any] | None = None,
        receive_factory: Callable[[str], Any] | None = None,
        link: LinkPolicy | None = None,
    ) -> None:
        for nm, v in (("speedj_accel", speedj_accel), ("stop_decel", stop_decel)):
            if not (math.isfinite(v) and v > 0):
                raise RobotError("URRTDEBackend %s must be > 0 rad/s^2, got %r" % (nm, v))
        if not (math.isfinite(watchdog_hz) and watchdog_hz >= 0):
            raise RobotError("URRTDEBackend watchdog_hz must be >= 0, got %r" % (watchdog_hz,))
        self.kinematics = Kinematics(model, tcp)
        self.model = model
        self.host = host
        self.speedj_accel = float(speedj_accel)
        self.stop_decel = float(stop_decel)
        self.watchdog_hz = float(watchdog_hz)
        self._free_drive = False
        self._closed = False
        self.link = link or LinkPolicy()
        self._offset = math.inf  # smallest host-minus-controller time seen
        self._last_kick = self.link.clock()
        self.link_fault: str | None = None  # why the link is down (stale or lost); nothing more is sent
        self.close_errors: list[str] = []
        if control_factory is None or receive_factory is None:
            ctrl_cls, recv_cls = load_ur_rtde()
            if control_factory is None:
                control_factory = (lambda h: ctrl_cls(h, rtde_frequency)) if rtde_frequency > 0 else ctrl_cls
            if receive_factory is None:
                receive_factory = (lambda h: recv_cls(h, rtde_frequency)) if rtde_frequency > 0 else recv_cls
        try:
            self.receive = receive_factory(host)
        except Exception as e:  # ur_rtde raises RuntimeError with a long text
            raise RobotError("cannot open RTDE receive on %s (%s): check the IP and that the robot is on"
                             % (host, _one_line(e))) from None
        try:
            self.control = control_factory(host)
        except Exception as e:
            self._safe(self.receive.disconnect, direct=True)
            raise RobotError("cannot open RTDE control on %s (%s): put the robot in remote control and "
                             "release any protective stop" % (host, _one_line(e))) from None
        self._watchdog_armed = False

    # --- state -------------------------------------------------------------------

    def read_state(self) -> RobotState:
        self._check_open()
        self._check_link()
        q = np.array(self.receive.getActualQ(), dtype=float)
        qd = np.array(self.receive.getActualQd(), dtype=float)
        if q.shape != (6,) or qd.shape != (6,):
            raise RobotError("RTDE returned %d joint values, expected 6" % q.size)
        T, J = self.kinematics.fk_jacobian(q)
        return RobotState(
            q, qd, T, J @ qd, float(self.receive.getTimestamp()),
            free_drive=self._free_drive,
            protective_stop=bool(self.receive.isProtectiveStopped()),
            emergency_stop=bool(self.receive.isEmergencyStopped()),
            info={"safety_mode": self.receive.getSafetyMode(), "robot_mode": self.receive.getRobotMode()},
            jacobian=J, kinematics=self.kinematics,
        )

    def apply(self, qd: np.ndarray, dt: float, *, free_drive: bool = False, stop: bool = False) -> None:
        """As :meth:`RobotBackend.apply`, after a safety check whatever the
        branch: a protective or emergency stop is raised in the cycle it is
        seen, also while the controller asks for a stop or free drive."""
        self._check_open()
        self._check_safety()
        super().apply(qd, dt, free_drive=free_drive, stop=stop)

    # --- commands ------------------------------------------------------------------

    def speedj(self, qd, dt: float) -> None:
        self._check_open()
        self._check_safety()
        if self._free_drive:
            raise RobotError("speedj refused: robot is in free drive (teach mode); call free_drive(False) first")
        qd = np.asarray(qd, dtype=float)
        if qd.shape != (6,) or not np.all(np.isfinite(qd)):
            raise RobotError("speedj needs 6 finite joint speeds (rad/s), got %r" % (qd,))
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise RobotError("dt must be a finite time step > 0 s, got %r" % (dt,))
        qd, _ = scale_joint_speeds(qd, self.model.qd_max)  # never ask for more than the limits
        self.kick_watchdog()
        if not self._realtime(self.control.speedJ, [float(x) for x in qd], self.speedj_accel, float(dt)):
            self._check_safety_after_refusal()
            raise RobotError(self._refused("speedJ"))

    def kick_watchdog(self) -> None:
        if self._closed or self.watchdog_hz <= 0:
            return
        now = self.link.clock()
        if not self._watchdog_armed:
            if not self._command(self.control.setWatchdog, self.watchdog_hz):
                raise RobotError("the robot refused setWatchdog(%g Hz): check the pendant, then start again"
                                 % self.watchdog_hz)
            self._watchdog_armed = True
            self._last_kick = now
        if not self._realtime(self.control.kickWatchdog):
            self._check_safety_after_refusal()
            raise RobotError(self._refused("the watchdog kick", now))
        self._last_kick = self.link.clock()  # sent by now (ur_rtde may first wait for 'ready')

    def _refused(self, what: str, now: float | None = None) -> str:
        """Why the control script refused a command, in one line: the link
        first (a dead controller refuses everything), then the watchdog."""
        try:
            self._check_link()
        except RobotError as e:
            return str(e)
        gap = (self.link.clock() if now is None else now) - self._last_kick
        # Half the period: the robot times the gap between arrivals, the
        # host between calls; a loaded host's scheduling sits in between.
        if self.watchdog_hz > 0 and gap > 0.5 / self.watchdog_hz:
            return ("the robot's RTDE watchdog stopped the control script: the host loop stalled %.0f ms "
                    "(the watchdog allows %.0f ms at %g Hz); the arm was stopped, start the run again"
                    % (gap * 1000.0, 1000.0 / self.watchdog_hz, self.watchdog_hz))
        return "the robot rejected %s (control script not running?): check the pendant, then start again" % what

    def free_drive(self, on: bool) -> None:
        self._check_open()
        on = bool(on)
        if on == self._free_drive:
            return
        if not on and self.link_fault is not None:
            self._free_drive = False  # nothing reaches the robot; its watchdog ends teach mode with the script
            return
        if on:
            self._check_safety()
            self._command(self.control.speedStop, self.stop_decel)
            if not self._command(self.control.teachMode):
                raise RobotError("the robot refused teachMode (free drive): check the pendant")
        elif not self._command(self.control.endTeachMode) and self.receive.getRuntimeState() == _PLAYING:
            # (a control script that stopped, by a safety stop or the watchdog, took teach mode with it)
            raise RobotError("the robot refused endTeachMode: check the pendant")
        self._free_drive = on

    def stop(self) -> None:
        if self._closed or self.link_fault is not None:
            return  # no answer would come: the controller's watchdog stops the arm
        self._command(self.control.speedStop, self.stop_decel)

    def close(self) -> None:
        """Stop, leave teach mode, stop the control script, disconnect. Every
        step is tried; failures are kept in :attr:`close_errors`."""
        if self._closed:
            return
        self._closed = True
        ctrl = getattr(self, "control", None)
        if ctrl is not None:
            self._safe(ctrl.speedStop, self.stop_decel)
            if self._free_drive:
                self._safe(ctrl.endTeachMode)
            self._safe(ctrl.stopScript)
            self._safe(ctrl.disconnect, direct=True)
        self._free_drive = False
        recv = getattr(self, "receive", None)
        if recv is not None:
            self._safe(recv.disconnect, direct=True)

    @property
    def in_free_drive(self) -> bool:
        return self._free_drive

    # --- internals ------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RobotError("robot back-end is closed")

    def _check_link(self) -> None:
        """Connected, and the newest state young enough (module docstring)."""
        if self.link_fault is not None:
            raise RobotError(self.link_fault)
        for name, iface in (("receive", self.receive), ("control", self.control)):
            if not iface.isConnected():
                self.link_fault = ("lost the connection to the robot at %s (RTDE %s closed); reconnecting is not "
                                   "supported: check the robot and the network, then start the run again"
                                   % (self.host, name))
                raise RobotError(self.link_fault)
        lag = self.link.clock() - float(self.receive.getTimestamp())
        self._offset = min(self._offset, lag)
        age = lag - self._offset
        if age > self.link.max_age_s:
            self.link_fault = ("protective stop: the robot state is %.0f ms old (limit %.0f ms, %g control periods): "
                               "the RTDE stream from %s stalled; check the network, then start the run again"
                               % (age * 1000.0, self.link.max_age_s * 1000.0, self.link.max_state_age_periods,
                                  self.host))
            raise ProtectiveStopError(self.link_fault)

    def _check_safety(self) -> None:
        if self.receive.isEmergencyStopped():
            raise ProtectiveStopError("UR emergency stop is active: release it on the robot, then restart")
        if self.receive.isProtectiveStopped():
            raise ProtectiveStopError("UR protective stop: clear it on the teach pendant before moving again")

    def _check_safety_after_refusal(self) -> None:
        """A command refused because of a stop: the control interface's own
        RTDE stream saw it first (ur_rtde does not expose its safety bits to
        Python). Wait for the receive stream's next package (at most
        ``link.command_timeout_s``), then check there."""
        t0 = self.receive.getTimestamp()
        deadline = self.link.clock() + self.link.command_timeout_s
        for _ in range(int(self.link.command_timeout_s / 0.0005)):  # bounded even on a clock that stands still
            if self.receive.getTimestamp() > t0 + 1e-4 or not self.receive.isConnected() or self.link.clock() > deadline:
                break
            time.sleep(0.0005)
        self._check_safety()

    def _bounded(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Call a ur_rtde command that waits for the controller's answer,
        for at most ``link.command_timeout_s`` (it releases the GIL, so it
        runs on a daemon thread that may be left behind). A timeout marks the
        link down. ur_rtde's exceptions are raised as they are."""
        box: dict = {}

        def call() -> None:
            try:
                box["result"] = fn(*args)
            except Exception as e:  # handed to the caller
                box["error"] = e

        name = getattr(fn, "__name__", "command")
        t = threading.Thread(target=call, daemon=True, name="ur_rtde " + name)
        t.start()
        t.join(self.link.command_timeout_s)
        if t.is_alive():
            self.link_fault = ("lost the connection to the robot at %s (no answer to %s within %g s); reconnecting "
                               "is not supported: check the robot and the network, then start the run again"
                               % (self.host, name, self.link.command_timeout_s))
            raise RobotError(self.link_fault)
        if "error" in box:
            raise box["error"]
        return box.get("result")

    def _command(self, fn: Callable[..., Any], *args: Any) -> Any:
        """A waiting command (:meth:`_bounded`), failures as one-line RobotError."""
        if self.link_fault is not None:
            raise RobotError(self.link_fault)
        try:
            return self._bounded(fn, *args)
        except RobotError:
            raise
        except Exception as e:  # ur_rtde's RuntimeError after a failed reconnect
            raise RobotError("ur_rtde %s failed (%s): check the robot, then start the run again"
                             % (getattr(fn, "__name__", "command"), _one_line(e))) from None

    def _realtime(self, fn: Callable[..., Any], *args: Any) -> Any:
        """speedJ, kickWatchdog: sent without waiting for 'done' (ur_rtde
        waits at most 3 s for 'ready'), so called directly, every cycle."""
        try:
            return fn(*args)
        except Exception as e:
            self.link_fault = ("lost the connection to the robot at %s (%s failed: %s); reconnecting is not "
                               "supported: check the robot and the network, then start the run again"
                               % (self.host, getattr(fn, "__name__", "command"), _one_line(e)))
            raise RobotError(self.link_fault) from None

    def _safe(self, fn: Callable[..., Any], *args: Any, direct: bool = False) -> None:
        """Cleanup: every step is tried, bounded; nothing is sent on a dead link."""
        if self.link_fault is not None and not direct:
            return
        try:
            fn(*args) if direct else self._bounded(fn, *args)
        except Exception as e:  # cleanup must go on
            self.close_errors.append("%s: %s" % (getattr(fn, "__name__", fn), _one_line(e)))


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__
