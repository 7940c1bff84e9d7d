"""The emulated controller's state: arm, safety system, program, registers.

Contract: no sockets; time is the controller's own, ``ticks * period``,
advanced only by :meth:`EmulatedRobot.tick` (the network layer calls it
once per period of real time). Every public method takes the one lock, so
the network thread and a test's hooks (:meth:`protective_stop`,
:meth:`emergency_stop`, :meth:`push`, ...) can call it concurrently.

Status values and bits are those of UR's RTDE guide: ``robot_mode``
(RUNNING 7, IDLE 5, POWER_OFF 3), ``safety_mode`` (NORMAL 1,
PROTECTIVE_STOP 3, ROBOT_EMERGENCY_STOP 7), ``runtime_state`` (STOPPED 1,
PLAYING 2), ``safety_status_bits`` (bit 0 normal, 2 protective stopped,
6 robot emergency stopped, 7 emergency stopped, 10 stopped due to safety)
and ``robot_status_bits`` (bit 0 power on, 1 program running).
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass

import numpy as np

from cohaptics.robot.kinematics import UR10, Kinematics, URModel, matrix_to_pose
from cohaptics.robot.sim import HOME_Q

from .arm import SPEED, TEACH, JointArm
from .program import RegisterProgram, is_control_script, register_offset

__all__ = ["ControllerConfig", "EmulatedRobot", "SERIES", "ControllerEvent"]

ROBOT_POWER_OFF, ROBOT_IDLE, ROBOT_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
JOINT_RUNNING = 253
_BIT_NORMAL, _BIT_PROTECTIVE, _BIT_ROBOT_ESTOP, _BIT_ESTOP, _BIT_SAFETY_STOPPED = 0, 2, 6, 7, 10
_BIT_POWER_ON, _BIT_PROGRAM_RUNNING = 0, 1

# series -> (controller version for RTDE, PolyScope version for the dashboard, default RTDE Hz)
SERIES = {
    "e-series": ((5, 11, 0, 108249), "URSoftware 5.11.0.108249 (Jan 20 2021)", 500.0),
    "cb3": ((3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Sep 22 2021)", 125.0),
}


@dataclass(frozen=True)
class ControllerConfig:
    """What the emulated controller is. Validated on construction.

    frequency: controller period and RTDE's top rate, Hz (None: the series'
    own, 500 e-Series / 125 CB3). remote_control: what the dashboard's
    ``is in remote control`` answers. unlock_delay_s: how long after a
    protective stop the dashboard refuses ``unlock protective stop`` (5 s on
    a real controller). safety_stop_decel / program_stop_decel: joint
    deceleration (rad/s^2) of a protective or emergency stop and of a
    program that stops (stopScript, watchdog).
    """

    series: str = "e-series"
    frequency: float | None = None
    model: URModel = UR10
    q0: tuple = tuple(HOME_Q)
    joint_accel_max: float = 15.0
    safety_stop_decel: float = 15.0
    program_stop_decel: float = 10.0
    remote_control: bool = True
    unlock_delay_s: float = 5.0
    serial_number: str = "20205500001"
    events_kept: int = 1000

    def __post_init__(self) -> None:
        if self.series not in SERIES:
            raise ValueError("series must be one of %s, got %r" % (", ".join(SERIES), self.series))
        f = self.rate_hz
        if not (math.isfinite(f) and 1.0 <= f <= 1000.0):
            raise ValueError("frequency must be 1..1000 Hz, got %r" % (self.frequency,))
        for nm in ("joint_accel_max", "safety_stop_decel", "program_stop_decel"):
            v = getattr(self, nm)
            if not (math.isfinite(v) and v > 0):
                raise ValueError("%s must be > 0 rad/s^2, got %r" % (nm, v))
        if not (math.isfinite(self.unlock_delay_s) and self.unlock_delay_s >= 0):
            raise ValueError("unlock_delay_s must be >= 0 s, got %r" % (self.unlock_delay_s,))
        if len(self.q0) != 6 or not all(math.isfinite(x) for x in self.q0):
            raise ValueError("q0 must be 6 finite joint angles, got %r" % (self.q0,))

    @property
    def rate_hz(self) -> float:
        return float(self.frequency if self.frequency is not None else SERIES[self.series][2])

    @property
    def version(self) -> tuple:
        return SERIES[self.series][0]

    @property
    def polyscope(self) -> str:
        return SERIES[self.series][1]


@dataclass(frozen=True)
class ControllerEvent:
    t: float  # controller time, s
    kind: str
    text: str


class EmulatedRobot:
    """The controller behind the protocols (see the module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.period = 1.0 / config.rate_hz
        self.kinematics = Kinematics(config.model)
        self.arm = JointArm(config.model, np.array(config.q0), config.joint_accel_max)
        self.ticks = 0
        self.robot_mode = ROBOT_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.registers: dict = {}
        self.program: RegisterProgram | None = None
        self.program_name = "<unnamed>"
        self._stop_time = -math.inf
        self._watchdog_hz = 0.0
        self._watchdog_reg = ""
        self._watchdog_seen = 0.0
        self._fresh = False
        self.events: collections.deque = collections.deque(maxlen=config.events_kept)
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._outputs: dict | None = None

    # --- time ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return self.ticks * self.period

    def tick(self, late: bool = False) -> None:
        """One controller period: the program's pass, the watchdog, the arm.

        late: a period the emulator runs after its time (its process was not
        scheduled): inputs that waited in the socket meanwhile arrived at an
        unknown moment, so they count from the first period run on time, and
        the watchdog is judged there too (a real controller is never late)."""
        with self._lock:
            self._outputs = None
            if not late and self._fresh:
                self._watchdog_seen = self.time
                self._fresh = False
            if self.program is not None:
                ended = self.program.step(self, self.registers)
                if ended is not None:
                    self._end_program(ended)
            if not late:
                self._check_watchdog()
            fault = self.arm.step(self.period)
            if fault is not None:
                self.protective_stop(fault)
            self.ticks += 1

    # --- inputs (RTDE, script port) ----------------------------------------------------

    def write_inputs(self, values: dict) -> None:
        """An RTDE input package: registers and the speed slider."""
        with self._lock:
            if self._watchdog_reg in values:
                self._fresh = True  # stamped by the next period run on time
            mask = int(values.get("speed_slider_mask", 0))
            if mask & 1 and "speed_slider_fraction" in values:
                self.set_speed_slider(values["speed_slider_fraction"])
            self.registers.update(values)

    def upload(self, text: str) -> None:
        """A program sent to the script port."""
        with self._lock:
            if not is_control_script(text):
                first = text.strip().splitlines()[0] if text.strip() else "(empty)"
                self._event("script_rejected", "not ur_rtde's control script, not run (the emulator runs no "
                                                "other URScript): %s" % first[:80])
                return
            why = self._cannot_run()
            if why:
                self._event("script_rejected", "program not started: %s" % why)
                return
            if self.program is not None:
                self._end_program("replaced by a new program")
            self.program = RegisterProgram(register_offset(text))
            self.program.start(self.registers)
            self.program_name = "rtde_control"
            self._event("program_started", "ur_rtde control script running (register offset %d)"
                        % self.program.offset)

    # --- behaviour the program and the hooks drive -----------------------------------------

    def set_watchdog(self, min_hz: float) -> None:
        with self._lock:
            self._watchdog_hz = float(min_hz)
            self._watchdog_reg = self.program.cmd_reg if self.program else "input_int_register_0"
            self._watchdog_seen = self.time
            self._event("watchdog_set", "RTDE watchdog on %s at %g Hz (action: stop program)"
                        % (self._watchdog_reg, min_hz))

    def set_speed_slider(self, fraction: float) -> None:
        with self._lock:
            f = float(fraction)
            if not (math.isfinite(f) and 0.0 <= f <= 1.0):
                self._event("input_rejected", "speed slider fraction %r outside 0..1, ignored" % (fraction,))
                return
            self.arm.speed_fraction = f

    def protective_stop(self, reason: str) -> None:
        """Test hook and joint-limit fault: a protective stop (category 2)."""
        with self._lock:
            if self.safety_mode == SAFETY_PROTECTIVE_STOP:
                return
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self._stop_time = self.time
            self._safety_halt("protective_stop", reason)

    def emergency_stop(self, reason: str = "emergency stop button pressed") -> None:
        """Test hook: the pendant's emergency stop (category 1; brakes on)."""
        with self._lock:
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self._safety_halt("emergency_stop", reason)
            self.robot_mode = ROBOT_IDLE

    def release_emergency_stop(self) -> None:
        with self._lock:
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                self.safety_mode = SAFETY_NORMAL
                self._event("emergency_stop_released", "emergency stop released: release the brakes to run")

    def unlock_protective_stop(self) -> str:
        """The dashboard's ``unlock protective stop``; returns its answer."""
        with self._lock:
            if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                return "Protective stop releasing"  # a real controller answers the same when not stopped
            if self.time - self._stop_time < self.config.unlock_delay_s:
                return ("Cannot unlock protective stop until %gs after occurrence. Always inspect cause of "
                        "protective stop before unlocking" % self.config.unlock_delay_s)
            self.safety_mode = SAFETY_NORMAL
            self._event("protective_stop_released", "protective stop unlocked")
            return "Protective stop releasing"

    def push(self, qd) -> None:
        """Test hook: a hand guiding the arm asks for these joint speeds
        (rad/s). Moves the arm only in teach mode, as on a real arm."""
        with self._lock:
            self.arm.push = np.array(qd, dtype=float)

    def power(self, on: bool) -> None:
        with self._lock:
            if on:
                if self.robot_mode == ROBOT_POWER_OFF:
                    self.robot_mode = ROBOT_IDLE
            else:
                self._end_program("robot powered off")
                self.arm.qd = np.zeros(6)
                self.robot_mode = ROBOT_POWER_OFF

    def brake_release(self) -> None:
        with self._lock:
            if self.robot_mode == ROBOT_IDLE and self.safety_mode != SAFETY_ROBOT_EMERGENCY_STOP:
                self.robot_mode = ROBOT_RUNNING

    def stop_program(self, why: str) -> bool:
        with self._lock:
            running = self.program is not None
            self._end_program(why)
            return running

    # --- outputs ------------------------------------------------------------------------------

    def outputs(self) -> dict:
        """Every modelled RTDE output of this period (cached until the next tick)."""
        with self._lock:
            if self._outputs is None:
                self._outputs = self._compute_outputs()
            return self._outputs

    def wait_for(self, kind: str, timeout: float, after: int = 0) -> ControllerEvent | None:
        """Block until an event of ``kind`` numbered ``after`` or later exists."""
        with self._changed:
            self._changed.wait_for(lambda: self._find(kind, after) is not None, timeout)
            return self._find(kind, after)

    def event_count(self) -> int:
        with self._lock:
            return self._event_total

    def events_since(self, n: int) -> list:
        """The events numbered ``n`` and later that are still kept."""
        with self._lock:
            skipped = self._event_total - len(self.events)
            return list(self.events)[max(0, n - skipped):]

    # --- internals ------------------------------------------------------------------------------

    _event_total = 0

    def _find(self, kind: str, after: int) -> ControllerEvent | None:
        skipped = self._event_total - len(self.events)
        for i, ev in enumerate(self.events):
            if ev.kind == kind and i + skipped >= after:
                return ev
        return None

    def _event(self, kind: str, text: str) -> None:
        self.events.append(ControllerEvent(self.time, kind, text))
        self._event_total += 1
        self._changed.notify_all()

    def _cannot_run(self) -> str:
        if self.robot_mode != ROBOT_RUNNING:
            return "the robot is not running (robot mode %d): power on and release the brakes" % self.robot_mode
        if self.safety_mode != SAFETY_NORMAL:
            return "the robot is in a safety stop (safety mode %d): unlock it first" % self.safety_mode
        return ""

    def _safety_halt(self, kind: str, reason: str) -> None:
        self.arm.teach(False)
        self.arm.stop(self.config.safety_stop_decel)
        self._end_program(kind.replace("_", " "))
        self._event(kind, reason)

    def _end_program(self, why: str) -> None:
        if self.program is None:
            return
        self.registers[self.program.ready_reg] = 0
        self.program = None
        self._watchdog_hz = 0.0
        self._watchdog_reg = ""
        if self.arm.mode in (SPEED, TEACH):  # a safety stop already brakes harder
            self.arm.push = np.zeros(6)
            self.arm.stop(self.config.program_stop_decel)
        self._event("program_stopped", why)

    def _check_watchdog(self) -> None:
        if self._watchdog_hz <= 0 or self.program is None:
            return
        gap = self.time - self._watchdog_seen
        if gap > 1.0 / self._watchdog_hz + 1e-9:  # strictly later than its period (times are period multiples)
            self._event("watchdog", "RTDE watchdog: %s not updated for %.0f ms (minimum %g Hz): program stopped"
                        % (self._watchdog_reg, gap * 1000.0, self._watchdog_hz))
            self._end_program("watchdog")

    def _status_bits(self) -> tuple[int, int]:
        safety = 0
        if self.safety_mode == SAFETY_NORMAL:
            safety |= 1 << _BIT_NORMAL
        elif self.safety_mode == SAFETY_PROTECTIVE_STOP:
            safety |= 1 << _BIT_PROTECTIVE | 1 << _BIT_SAFETY_STOPPED
        elif self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
            safety |= 1 << _BIT_ROBOT_ESTOP | 1 << _BIT_ESTOP | 1 << _BIT_SAFETY_STOPPED
        robot = 0
        if self.robot_mode != ROBOT_POWER_OFF:
            robot |= 1 << _BIT_POWER_ON
        if self.program is not None:
            robot |= 1 << _BIT_PROGRAM_RUNNING
        return safety, robot

    def _compute_outputs(self) -> dict:
        arm = self.arm
        T, J = self.kinematics.fk_jacobian(arm.q)
        pose = tuple(matrix_to_pose(T).tolist())
        tcp_speed = tuple((J @ arm.qd).tolist())
        q, qd = tuple(arm.q.tolist()), tuple(arm.qd.tolist())
        safety, robot = self._status_bits()
        out = dict(self.registers)
        out.update({
            "timestamp": self.time, "actual_q": q, "actual_qd": qd, "target_q": q, "target_qd": qd,
            "target_qdd": tuple(arm.qdd.tolist()), "actual_qdd": tuple(arm.qdd.tolist()),
            "actual_TCP_pose": pose, "actual_TCP_speed": tcp_speed, "target_TCP_pose": pose,
            "target_TCP_speed": tcp_speed, "robot_mode": self.robot_mode, "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode, "joint_mode": (JOINT_RUNNING,) * 6,
            "runtime_state": RUNTIME_PLAYING if self.program is not None else RUNTIME_STOPPED,
            "safety_status_bits": safety, "robot_status_bits": robot, "speed_scaling": arm.speed_fraction,
            "target_speed_fraction": arm.speed_fraction, "actual_execution_time": 0.1,
            "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0, "joint_temperatures": (30.0,) * 6,
        })
        return out
