"""Runs the simulated experiments end to end, with the firmware in the loop.

One control step (timing.RATE_HZ, 100 Hz: dt = 10 ms) of experiments 2, 3,
4 and free drive is one :class:`cohaptics.cycle.ControlCycle` (the live
loop's and the robot node's), then the worker:

1. the tracker reports the worker's hand (plus tracker noise);
2. the APF controller steps on the kinematic UR10's state and the goal of
   the via-point tracker, and gives joint speeds and its branch; the
   whole-body distance and the SSM layer are stages after it;
3. the haptics-lost policy is ``ignore-unsafe``: lost cues are counted,
   not acted on (the experiments model the cell as published);
4. the robot integrates the joint speeds (a worker holding the arm in free
   drive pushes it through guide());
5. the haptic renderer turns (d_RO, branch) into a setpoint, whose SETPOINT
   frame **bytes** (the protocol codec's encoding) go to the emulated
   RecyGlide: the firmware's own ``Device.handle``; the device's clock
   advances one period and the firmware ticks (slew, patterns, PWM);
6. the worker model feels what the device actually rendered (contact
   position/depth from the servo pulses, motor duties) and moves its hand.

Device links: ``in-process`` (default) runs the firmware in this process on a
virtual clock (:class:`cohaptics.emu.EmulatedRecyGlide`), so a run
is deterministic and much faster than real time. ``micropython`` runs the
firmware under the MicroPython unix port in a subprocess on a
pseudo-terminal, reached through the SDK's serial transport; that firmware
keeps a real-time clock, so the simulation is paced at real time (a run of
experiment 3 takes about two minutes per condition) and the worker feels
the contact the device reports in its status events (10 ms status period).

Everything random comes from ``numpy.random.SeedSequence(seed)``: same seed,
same metrics (with the in-process device).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterator, Sequence

import numpy as np

import cohaptics_protocol as P
from cohaptics.control import APFController, Branch, Goal, HapticRenderer, RenderConfig
from cohaptics.cycle import ControlCycle, HapticsGuard, HapticsLostPolicy
from cohaptics.device.cue_health import CueHealth, judge_cues
from cohaptics.control.ssm import SSMLayer
from cohaptics.robot.capsules import ARM_LINKS, elbow_point, whole_body_distance
from cohaptics.emu import EmulatedRecyGlide
from cohaptics.errors import CohapticsError
from cohaptics.timing import PERIOD_S
from cohaptics.robot import SimRobot
from cohaptics.robot.kinematics import dls_solve

from .metrics import experiment_metrics
from .scenarios import (
    TOOL_DOWN,
    Exp1Scenario,
    Exp2Scenario,
    Exp3Scenario,
    ViaPointTracker,
    Waypoint,
    collab_waypoints,
    collab_worker_task,
    ik_pose,
)
from .worker import CirclingWorker, Percept, TaskWorker
from cohaptics.telemetry import Cycle, Event

__all__ = [
    "DT",
    "EMULATORS",
    "RunTrace",
    "Progress",
    "DeviceLink",
    "InProcessDevice",
    "MicroPythonDevice",
    "open_device",
    "seed_streams",
    "run_exp3",
    "run_exp2",
    "run_exp1",
    "ExperimentResult",
    "run_experiment",
    "run_jobs",
    "default_scenario",
]

DT = PERIOD_S  # s, controller and device period (100 Hz)
TICK_MS = int(round(DT * 1000.0))  # the device's clock advances one control period per step
NOISE_BLOCK = 1024  # control steps of tracker noise drawn at once
EMULATORS = ("in-process", "micropython")
_BRANCH_CODE = {b: b.code for b in Branch}


# --- device links -------------------------------------------------------------------------


class DeviceLink:
    """What the simulation needs from an emulated RecyGlide."""

    name = "device"
    realtime = False

    def send(self, frame: bytes) -> None:
        raise NotImplementedError

    def advance(self, ms: int) -> None:
        raise NotImplementedError

    def rendered(self) -> Percept:
        raise NotImplementedError

    def cue_health(self) -> CueHealth | None:
        """Whether the worker is being cued (the SDK's rule, cue_health.py);
        None: this link cannot tell (its steps are not counted)."""
        return None

    def close(self) -> None:
        pass


class InProcessDevice(DeviceLink):
    """The firmware's Device in this process on a virtual clock (the SDK's
    EmulatedRecyGlide). ``frames`` counts frames handed over, ``errors``
    the error replies (a healthy run has none). ``trace``: keep the
    emulator's actuator-write trace (off by default: the simulation reads
    what is rendered now, and a kept trace grows by ~130 B per step up to
    the emulator's 2M-record limit, against flat memory over a long run)."""

    name = "in-process"

    def __init__(self, trace: bool = False) -> None:
        self.emu = EmulatedRecyGlide(trace=trace)
        self.frames = 0
        self.errors: list[dict] = []
        self._r = None  # last Rendered record and its Percept (rendered())
        self._pc = Percept()
        self._ms = 0  # virtual time, and when a setpoint was last refused
        self._reject_ms: int | None = None

    def send(self, frame: bytes) -> None:
        self.frames += 1
        reply = self.emu.handle(frame)
        if reply is not None:
            ev = P.decode_event(reply)
            if ev.get("event") == "error":
                self.errors.append(ev)
                self._reject_ms = self._ms

    def advance(self, ms: int) -> None:
        self._ms += int(ms)
        self.emu.advance(ms)

    def cue_health(self) -> CueHealth:
        # In-process and in step: the device's own state is the fresh status.
        d = self.emu.device
        return judge_cues(connected=True, needs_session=d.auth is not None, in_session=bool(d.auth and d.auth.session),
                          status_flags=d.flags, status_state=d.state, status_age_s=0.0,
                          status_period_s=DT, reject_age_s=None if self._reject_ms is None
                          else (self._ms - self._reject_ms) / 1000.0)

    def rendered(self) -> Percept:
        r = self.emu.rendered()
        # The emulator hands back the same record while the actuators hold
        # still: then so do we (Percept is immutable).
        if r is not self._r:
            self._r = r
            self._pc = Percept(r.position_mm, r.depth_mm, float(r.m1), float(r.m2))
        return self._pc


class MicroPythonDevice(DeviceLink):
    """The firmware under the MicroPython unix port on a pseudo-terminal
    (the emulation layer's pty front-end, ``emu:micropython``). Real time:
    the firmware runs on its own clock, so :meth:`advance` waits for the wall
    clock. The renderer's SETPOINT frames go to the firmware as they are
    (raw bytes through the serial transport, one per control step, so they
    also feed its link watchdog); what the worker feels is the device's
    status report (contact setpoint the firmware commands, pattern
    intensities), pushed every 10 ms."""

    name = "micropython"
    realtime = True

    def __init__(self, status_period_ms: int = 10) -> None:
        import asyncio
        import threading

        from cohaptics.device import Status
        from cohaptics.emu.pty import PtyEmulatorTransport

        self.frames = 0
        self.errors: list[dict] = []
        self.status: Status | None = None  # the last status the device pushed
        self._status_from = Status.from_event  # the SDK's one conversion to mm
        self._reject_t: float | None = None
        self._period_s = status_period_ms / 1000.0
        self._acks: dict[int, dict] = {}
        self._acked = threading.Condition()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="sim-micropython-link", daemon=True)
        self._thread.start()
        self.link = PtyEmulatorTransport()
        self.link.on_frame = self._on_frame
        try:
            self._call(self.link.open(10.0), 30.0)
            self._command(P.encode_command(P.OP_SET_CONFIG, 1, P.CONFIG_BY_NAME["status_period_ms"][0],
                                           int(status_period_ms)), 1)
        except BaseException:
            self.close()
            raise
        self._t0 = time.perf_counter()
        self._ms = 0

    def _call(self, coro: Any, timeout: float) -> Any:
        import asyncio

        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout)

    def _command(self, frame: bytes, seq: int, timeout: float = 5.0) -> None:
        """Send a command and wait for its ACK (a refusal is a one-line error)."""
        self._loop.call_soon_threadsafe(self.link.send_nowait, frame)
        with self._acked:
            if not self._acked.wait_for(lambda: seq in self._acks, timeout):
                raise CohapticsError("the MicroPython emulator did not acknowledge its configuration")
            ev = self._acks.pop(seq)
        if ev.get("event") != "ack":
            raise CohapticsError("the MicroPython emulator refused its configuration: %s"
                                 % P.ERROR_NAMES.get(ev.get("code"), ev))

    def _on_frame(self, frame: bytes) -> None:  # in the link's event loop thread
        try:
            ev = P.decode_event(frame)
        except P.ProtocolError:
            return  # not a frame of ours (the envelope's CRC passed): nothing to feel
        kind = ev.get("event")
        if kind == "status":
            self.status = self._status_from(ev, time.monotonic())
        elif kind in ("ack", "error"):
            if kind == "error" and ev.get("op") == P.OP_SETPOINT:
                self.errors.append(ev)
                self._reject_t = time.monotonic()
            with self._acked:
                self._acks[ev.get("seq", -1)] = ev
                self._acked.notify_all()

    def send(self, frame: bytes) -> None:
        frame = bytes(frame)
        if not frame or frame[0] != P.OP_SETPOINT:
            raise CohapticsError("the simulation only streams SETPOINT frames, got opcode 0x%02x"
                                 % (frame[0] if frame else 0))
        self.frames += 1
        self._loop.call_soon_threadsafe(self.link.send_nowait, frame)

    def advance(self, ms: int) -> None:
        self._ms += int(ms)
        wait = self._t0 + self._ms / 1000.0 - time.perf_counter()
        if wait > 0:
            time.sleep(wait)

    def rendered(self) -> Percept:
        st = self.status
        if st is None:
            return Percept()
        return Percept(float(st.position_mm), float(st.depth_mm), float(st.m1), float(st.m2))

    def cue_health(self) -> CueHealth:
        st, now = self.status, time.monotonic()
        return judge_cues(connected=self.link.is_open, needs_session=False, in_session=False,
                          status_flags=st.flags if st else None, status_state=st.state_code if st else None,
                          status_age_s=now - st.received if st else None, status_period_s=self._period_s,
                          reject_age_s=None if self._reject_t is None else now - self._reject_t)

    def close(self) -> None:
        if self._loop.is_closed():
            return
        try:
            self._call(self.link.close(), 5.0)
            self._call(self.link.release(), 10.0)
        except Exception:
            pass  # closing: the emulator process is stopped either way
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)
            self._loop.close()


def open_device(kind: str = "in-process") -> DeviceLink:
    """A device link by name (see :data:`EMULATORS`)."""
    if kind == "in-process":
        return InProcessDevice()
    if kind == "micropython":
        return MicroPythonDevice()
    raise CohapticsError("unknown emulator %r: use one of %s" % (kind, ", ".join(EMULATORS)))


# --- traces ---------------------------------------------------------------------------------


@dataclass
class RunTrace:
    """Full-rate (100 Hz) record of one simulated run; ``log(hz)`` decimates
    it to the logging rate the metrics use.

    d is the robot-hand distance the controller saw (inf without a worker);
    branch the controller's branch code; label the robot's trajectory number
    (object 1..4, 0 when idle); sp_* the renderer's setpoint (what was sent);
    r_* what the device rendered after the step (contact position and depth
    from the servo pulses, motor duties)."""

    experiment: str
    condition: str
    seed: int
    t: np.ndarray
    tcp: np.ndarray
    hand: np.ndarray
    d: np.ndarray
    branch: np.ndarray
    label: np.ndarray
    sp_pos_mm: np.ndarray
    sp_depth_mm: np.ndarray
    sp_slot: np.ndarray
    r_pos_mm: np.ndarray
    r_depth_mm: np.ndarray
    r_m1: np.ndarray
    r_m2: np.ndarray
    task_time: float = math.nan
    completed: bool = True
    wall_s: float = 0.0
    device: str = "in-process"
    frames_sent: int = 0
    device_errors: int = 0
    info: dict = field(default_factory=dict)
    haptics_lost_steps: int = 0  # steps in which the device did not confirm cues
    # A trace read back from a recording holds every ``stride``-th step only
    # (the logging rate the metrics use) and ``steps`` counts them all; a
    # recorded run returns no arrays at all (stride 0, the file has them).
    stride: int = 1
    steps: int | None = None

    @property
    def n(self) -> int:
        return int(len(self.t)) if self.steps is None else int(self.steps)

    @property
    def sim_s(self) -> float:
        return float(self.n * DT)

    def log(self, hz: float = 10.0) -> dict:
        """Samples at ``hz`` (every k-th control step)."""
        k = max(1, int(round(1.0 / (hz * DT))))
        if self.stride != 1 and (self.stride < 1 or k % self.stride):
            raise CohapticsError("this trace holds every %d-th step only, not a %g Hz log" % (self.stride, hz))
        names = ("t", "tcp", "hand", "d", "branch", "label", "sp_pos_mm", "sp_depth_mm", "sp_slot",
                 "r_pos_mm", "r_depth_mm", "r_m1", "r_m2")
        return {nm: getattr(self, nm)[::k // max(self.stride, 1)] for nm in names}


_NO_HAND = [math.nan] * 3


def _ints(a: np.ndarray, dtype: Any) -> np.ndarray:
    """Integer codes of a float column (NaN, e.g. no device: 0)."""
    return np.nan_to_num(a, nan=0.0).astype(dtype)


def trace_from_run(run: Any) -> "RunTrace":
    """The RunTrace of a recorded run (a cohaptics.record RunLog; its stride's steps only)."""
    from cohaptics.record.reader import restore

    m, s, c = run.meta, restore(run.summary or {}), run.columns
    col = run.col
    return RunTrace(str(m.get("experiment", "live")), str(m.get("condition", "")), int(m.get("seed", 0)),
                    col("t").copy(), c["tcp"].copy(), c["hand"].copy(), col("d").copy(),
                    _ints(col("branch"), np.int8), _ints(col("label"), np.int8), col("sp_pos_mm").copy(),
                    col("sp_depth_mm").copy(), _ints(col("sp_slot"), np.int16), col("r_pos_mm").copy(),
                    col("r_depth_mm").copy(), col("r_m1").copy(), col("r_m2").copy(),
                    task_time=float(s.get("task_time", math.nan)), completed=bool(s.get("completed", True)),
                    wall_s=float(s.get("wall_s", 0.0)), device=str(s.get("device", m.get("device", ""))),
                    frames_sent=int(s.get("frames_sent", 0)), device_errors=int(s.get("device_errors", 0)),
                    info=dict(s.get("info", {})), haptics_lost_steps=int(s.get("haptics_lost_steps", 0)),
                    stride=run.stride, steps=int(s.get("steps", run.steps)))


class _Recorder:
    """Per-step records in Python lists, made arrays once at the end:
    appending a tuple costs a tenth of writing the same values one by one
    into numpy arrays. ``rows`` gets one tuple per step: (t, d, branch code,
    label, sp position, sp depth, sp slot, r position, r depth, r m1, r m2);
    ``tcp`` and ``hand`` get 3-lists (copies: the arrays they come from may
    be reused).

    With a ``sink`` (an :class:`cohaptics.record.McapRecorder`) nothing is
    kept: each step is one recording row (``cohaptics.record.ROW``) handed
    to the sink, which streams it to disk, so memory stays flat however
    long the run; the trace then has no arrays (``steps`` counts them) and
    the metrics are computed from the file (cohaptics.sim.recorded)."""

    FIELDS = 11

    def __init__(self, sink: Any = None) -> None:
        self.rows: list[tuple] = []
        self.tcp: list[list[float]] = []
        self.hand: list[list[float]] = []  # empty without a worker: NaN
        self.sink = sink
        self.steps = 0  # steps streamed to the sink
        self.last = (0, False)  # sink: the last step's (branch code, haptics lost), for the events

    @property
    def k(self) -> int:
        return len(self.rows) if self.sink is None else self.steps

    def begin(self, experiment: str, condition: str, seed: int, n_points: int, **fields: Any) -> None:
        if self.sink is not None:
            self.sink.begin_run(dict(fields, experiment=experiment, condition=condition, seed=int(seed),
                                     period_s=DT), n_points=n_points, sim_clock=True)

    def changed(self, t: float, code: int, lost: bool) -> None:
        """A step whose stop or haptics state differs from the last one's:
        the protective_stop / haptics_lost event (sink only)."""
        from cohaptics.telemetry import Event

        was_code, was_lost = self.last
        stop = Branch.PROTECTIVE_STOP.code
        if (code == stop) != (was_code == stop):
            self.sink.event(Event(t, time.time(), "protective_stop", {"on": code == stop, "reason": "controller"}))
        if lost != was_lost:
            self.sink.event(Event(t, time.time(), "haptics_lost", {"on": lost, "reason": "cue health not OK"}))
        self.last = (code, lost)

    def list_row(self, t: float, cyc: Any, code: int, label: int, pc: Percept, health: Any,
                 hand: np.ndarray | None) -> None:
        """One step kept in memory (the trace's arrays)."""
        out, sp = cyc.out, cyc.setpoint
        self.rows.append((t, out.d_ro, code, label, sp.position_mm, sp.depth_mm, sp.slot,
                          pc.position_mm, pc.depth_mm, pc.m1, pc.m2))
        self.tcp.append(cyc.state.tcp_position.tolist())
        if hand is not None:
            self.hand.append(hand.tolist())

    def sink_row(self, t: float, cyc: Any, code: int, label: int, pc: Percept, health: Any,
                 hand: np.ndarray | None) -> None:
        """One step streamed to the recording (cohaptics.record.ROW), and
        the events of a change of stop or haptics state."""
        state, out, sp = cyc.state, cyc.out, cyc.setpoint
        lost = health not in (CueHealth.OK, None)
        if (code, lost) != self.last:
            self.changed(t, code, lost)
        s = cyc.hand.tolist() if hand is not None else []
        self.sink.add_row((t, time.time(), *state.q.tolist(), *out.qd.tolist(), *state.tcp_position.tolist(),
                           *state.tcp_pose.ravel().tolist()[:12], *s, *s, 1.0, *([out.d_ro] if s else []), out.d_ro,
                           code, float(out.protective_stop), 0.0, sp.position_mm, sp.depth_mm, sp.slot,
                           math.nan if health is None else float(not lost), pc.position_mm, pc.depth_mm, pc.m1,
                           pc.m2, *(_NO_HAND if hand is None else hand.tolist()), label))
        self.steps += 1

    def trace(self, experiment: str, condition: str, seed: int, **kw: Any) -> RunTrace:
        if self.sink is not None:
            return self._streamed(experiment, condition, seed, **kw)
        k = self.k
        a = np.array(self.rows, dtype=float).reshape(k, self.FIELDS)
        tcp = np.array(self.tcp, dtype=float).reshape(k, 3)
        hand = np.array(self.hand, dtype=float).reshape(k, 3) if self.hand else np.full((k, 3), np.nan)
        return RunTrace(experiment, condition, seed, a[:, 0].copy(), tcp, hand, a[:, 1].copy(),
                        a[:, 2].astype(np.int8), a[:, 3].astype(np.int8),
                        a[:, 4].copy(), a[:, 5].copy(), a[:, 6].astype(np.int16),
                        a[:, 7].copy(), a[:, 8].copy(), a[:, 9].copy(), a[:, 10].copy(), **kw)

    def _streamed(self, experiment: str, condition: str, seed: int, **kw: Any) -> RunTrace:
        """End the run in the recording (run_end: everything the metrics
        need besides the rows) and return the array-less trace."""
        e = np.zeros(0)
        tr = RunTrace(experiment, condition, seed, e, np.zeros((0, 3)), np.zeros((0, 3)), e, e.astype(np.int8),
                      e.astype(np.int8), e, e, e.astype(np.int16), e, e, e, e, stride=0, steps=self.steps, **kw)
        self.sink.end_run({"steps": self.steps, "task_time": tr.task_time, "completed": tr.completed,
                           "wall_s": tr.wall_s, "device": tr.device, "frames_sent": tr.frames_sent,
                           "device_errors": tr.device_errors, "info": tr.info,
                           "haptics_lost_steps": tr.haptics_lost_steps}, t=self.steps * DT)
        return tr


# --- progress -----------------------------------------------------------------------------------


class Progress:
    """A progress bar on stderr over simulated seconds (``total`` s of all
    runs). Redraws at most every 0.1 s on a terminal, every 10 % otherwise."""

    def __init__(self, total: float, label: str = "", stream: Any = None, enabled: bool = True,
                 width: int = 30) -> None:
        self.total = max(float(total), 1e-9)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self.base = 0.0
        self.now = 0.0
        self.t0 = time.perf_counter()
        self._last_draw = -1.0
        self._last_pct = -100
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.status = ""

    def update(self, sim_s: float, status: str = "") -> None:
        self.now = sim_s
        if status:
            self.status = status
        if not self.enabled:
            return
        frac = min(0.999, (self.base + sim_s) / self.total)
        pct = int(frac * 100)
        wall = time.perf_counter()
        if self.tty:
            if wall - self._last_draw < 0.1:
                return
        elif pct < self._last_pct + 10:
            return
        self._last_draw = wall
        self._last_pct = pct
        self._draw(frac)

    def _draw(self, frac: float) -> None:
        n = int(frac * self.width)
        bar = "#" * n + "." * (self.width - n)
        el = time.perf_counter() - self.t0
        msg = "%s [%s] %3d%%  %s  %.0f s" % (self.label, bar, int(frac * 100), self.status, el)
        if self.tty:
            self.stream.write("\r" + msg[:110].ljust(110))
        else:
            self.stream.write(msg + "\n")
        self.stream.flush()

    def finish_run(self, sim_s: float) -> None:
        """One run done: count its actual simulated time."""
        self.base += sim_s
        self.total = max(self.total, self.base)

    def close(self) -> None:
        if not self.enabled:
            return
        self._draw(1.0)
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


# --- seeds ------------------------------------------------------------------------------------------


def seed_streams(seed: int, n: int = 4) -> list[np.random.Generator]:
    """Independent generators for one run: [task, reactions, tracker, spare]."""
    ss = np.random.SeedSequence(int(seed))
    return [np.random.default_rng(s) for s in ss.spawn(n)]


# --- the robot loop (experiments 2 and 3) -------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run of the robot loop (experiments 2, 3, 4 and free drive): who
    and what it is, the robot's task (start TCP, waypoints at ``v_ref``; it
    holds until ``settle`` s and runs on ``tail`` s after the last waypoint,
    at most ``max_time`` s), the controller and renderer settings, the
    tracker noise (sd, m) and the logging rate.

    position_only: the controller ignores the hand (the APF's position
    controller; with an SSM layer that is the SSM controller) and the
    display takes its mode from the distance. whole_body: the renderer and
    the SSM layer use the whole-body distance (robot link capsules to the
    forearm capsule; the smaller of it and the TCP distance); it is logged
    at 10 Hz either way."""

    experiment: str
    condition: str
    seed: int
    apf: Any
    render: RenderConfig
    start: Any
    waypoints: Sequence[Waypoint]
    v_ref: float
    max_time: float
    settle: float = 0.0
    tail: float = 0.5
    tracker_noise: float = 0.0
    log_hz: float = 10.0
    position_only: bool = False
    whole_body: bool = False

    @property
    def label(self) -> str:
        return "%s/%s seed %d" % (self.experiment, self.condition, self.seed)


@dataclass(frozen=True)
class RunSinks:
    """Where a run goes besides its trace: the progress bar, the MCAP
    recorder it streams into (nothing kept in memory; see _Recorder) and
    other telemetry sinks fed every step (:mod:`cohaptics.telemetry`: the
    live view, LSL)."""

    progress: Progress | None = None
    recorder: Any = None
    telemetry: Any = None


def _robot_loop(spec: RunSpec, worker: TaskWorker | None, device: DeviceLink, rng_tracker: np.random.Generator, *,
                ssm: SSMLayer | None = None, sinks: RunSinks = RunSinks()) -> RunTrace:
    """One run of the 100 Hz loop (:func:`_run_steps`), traced. ssm: an SSM
    layer limiting the controller's output. The device may be a radio link
    model around the emulated RecyGlide (:mod:`cohaptics.sim.link`)."""
    kin_robot = SimRobot()
    robot = SimRobot(q0=ik_pose(kin_robot.kinematics, np.asarray(spec.start, float), TOOL_DOWN))
    apf = spec.apf.replace(allow_empty=True) if worker is None or spec.position_only else spec.apf
    x0 = robot.read_state().tcp_position.copy()
    via = ViaPointTracker(x0, spec.waypoints, v_ref=spec.v_ref, orientation=TOOL_DOWN)
    rec = _Recorder(sinks.recorder)
    rec.begin(spec.experiment, spec.condition, spec.seed, 0 if worker is None else 1, log_hz=spec.log_hz,
              d_at=apf.d_at, d_act=apf.d_act, window_far=spec.render.window_far, device=device.name)
    wall0 = time.perf_counter()
    frames0 = getattr(device, "frames", 0)
    noise = _noise_rows(rng_tracker, spec.tracker_noise).__next__ if spec.tracker_noise > 0 else None
    run = _SimCycle(spec, robot, APFController(apf, robot.kinematics), _ViaGoals(via, Goal(x0, None, TOOL_DOWN),
                    spec.settle, spec.tail), device, worker, noise, ssm)
    _run_steps(run, rec, sinks.progress, _StepReport(sinks.telemetry) if sinks.telemetry else None)
    completed = via.done
    trace = rec.trace(spec.experiment, spec.condition, spec.seed,
                      task_time=via.done_time - spec.settle if completed else math.nan,
                      completed=completed, wall_s=time.perf_counter() - wall0, device=device.name,
                      frames_sent=getattr(device, "frames", 0) - frames0,
                      device_errors=len(getattr(device, "errors", ())),
                      info=_run_info(worker, ssm, device, run.wb_log), haptics_lost_steps=run.guard.books.cycles)
    if sinks.progress is not None:
        sinks.progress.finish_run(trace.sim_s)
    return trace


_NO_POINTS = np.zeros((0, 3))
_NO_POINTS.setflags(write=False)


class _SimHands:
    """The estimate stage of the simulation: the tracker reports the
    worker's true hand (``hand``, moved by the loop after each step) plus
    its noise; no worker: no points."""

    def __init__(self, worker: TaskWorker | None, noise: Callable[[], np.ndarray] | None) -> None:
        self.hand = worker.position.copy() if worker is not None else None
        self.noise = noise

    def update(self, now: float) -> np.ndarray:
        hand = self.hand
        if hand is None:
            return _NO_POINTS
        return hand if self.noise is None else hand + self.noise()


class _ViaGoals:
    """The goal stage: ``hold`` until ``settle`` s, then the via-point
    tracker, then the last waypoint. ``end_k``: the step the run ends at
    (``tail`` s after the last waypoint was reached); ``tracking``: whether
    this step follows a waypoint (its label is logged)."""

    def __init__(self, via: ViaPointTracker, hold: Goal, settle: float, tail: float) -> None:
        self.via, self.hold, self.settle = via, hold, settle
        self.tail_steps = max(1, int(round(tail / DT)))  # the run always ends after the step that reached the end
        self.end_k: int | None = None
        self.tracking = False

    def goal(self, x: np.ndarray, t: float) -> Goal:
        via, settle = self.via, self.settle
        if t >= settle:
            via.update(x, t)
        if via.done and self.end_k is None:
            self.end_k = int(round(t / DT)) + self.tail_steps
        self.tracking = tracking = t >= settle and not via.done
        return via.goal(x, t) if tracking else (self.hold if t < settle else Goal(via.E, None, TOOL_DOWN))


class _PositionOnly:
    """The controller of a position-only run: the APF without the hand (its
    position controller), reporting the hand's distance for the display."""

    def __init__(self, ctrl: APFController) -> None:
        self.ctrl_step = ctrl.step

    def step(self, state: Any, sample: np.ndarray, goal: Goal, dt: float) -> Any:
        return replace(self.ctrl_step(state, _NO_POINTS, goal, dt), d_ro=_distance(state.tcp_position, sample))


class _WholeBody:
    """A stage: the whole-body distance (robot capsules to the forearm),
    logged every 10th step; with ``always`` computed every step and handed
    to the controller output when smaller."""

    def __init__(self, robot: SimRobot, worker: TaskWorker, hands: _SimHands, always: bool, log: list) -> None:
        self.robot, self.worker, self.hands, self.always, self.log = robot, worker, hands, always, log
        self.k = 0

    def __call__(self, state: Any, sample: np.ndarray, out: Any) -> Any:
        k, self.k = self.k, self.k + 1
        if self.always or k % 10 == 0:
            return _whole_body_step(self.robot, self.worker, state.q, self.hands.hand, out, self.always, self.log)
        return out


class _EmulatedDisplay:
    """The render stage: the renderer's setpoint as SETPOINT frame bytes to
    the emulated RecyGlide, whose clock then advances one tick; ``percept``
    is what it rendered (what the worker feels)."""

    def __init__(self, renderer: HapticRenderer, device: DeviceLink, by_distance: bool) -> None:
        self.render = (lambda out: renderer.render(out.d_ro, None)) if by_distance else renderer.render_output
        self.send, self.advance, self.rendered = device.send, device.advance, device.rendered
        self.seq = 0
        self.percept = Percept()

    def show(self, out: Any) -> Any:
        sp = self.render(out)
        self.send(sp.frame(self.seq))
        self.seq = (self.seq + 1) & 0xFF
        self.advance(TICK_MS)
        self.percept = self.rendered()
        return sp


class _LinkCues:
    """The cue source of the simulation: the device link's cue health (the
    SDK's rule); a link that cannot tell is not counted."""

    def __init__(self, device: DeviceLink) -> None:
        self.fn = getattr(device, "cue_health", None)
        self.health: CueHealth | None = None

    def lost(self, now: float, state: Any, out: Any) -> str | None:
        self.health = health = self.fn() if self.fn is not None else None
        return None if health in (CueHealth.OK, None) else str(health)

    def describe(self) -> str:
        return str(self.health)


class _GuidedArm:
    """The simulated arm as the cycle drives it: after each apply, a worker
    holding the arm in free drive pushes it (guide()). The simulator's time
    is the step index, so SimRobot.after_apply's clock is not advanced."""

    def __init__(self, robot: SimRobot, worker: TaskWorker | None) -> None:
        self.robot, self.read_state, self.apply = robot, robot.read_state, robot.apply
        self.push = worker.push_velocity if hasattr(worker, "push_velocity") else None

    def after_apply(self, dt: float) -> None:
        if self.push is not None and self.robot.in_free_drive:
            _guide(self.robot, self.push())


class _SimCycle:
    """The simulation's :class:`cohaptics.cycle.ControlCycle` and its stages:
    tracker sample -> controller (-> whole-body distance -> SSM) -> the
    ``ignore-unsafe`` policy (lost cues are counted, not acted on: the
    experiments model the cell as published) -> robot (and guide) ->
    renderer -> device."""

    def __init__(self, spec: RunSpec, robot: SimRobot, ctrl: APFController, goals: _ViaGoals, device: DeviceLink,
                 worker: TaskWorker | None, noise: Callable[[], np.ndarray] | None, ssm: SSMLayer | None) -> None:
        self.spec, self.goals, self.worker, self.ssm = spec, goals, worker, ssm
        self.hands = _SimHands(worker, noise)
        self.wb_log: list[tuple[float, float, int]] = []
        stages: list = []
        if worker is not None:
            stages.append(_WholeBody(robot, worker, self.hands, spec.whole_body, self.wb_log))
        if ssm is not None:
            stages.append(lambda state, sample, out: ssm.limit(out, out.d_ro))
        self.display = _EmulatedDisplay(HapticRenderer(spec.render), device, spec.position_only)
        self.cues = _LinkCues(device)
        self.guard = HapticsGuard(self.cues, HapticsLostPolicy.IGNORE)
        self.cycle = ControlCycle(_GuidedArm(robot, worker), self.hands,
                                  _PositionOnly(ctrl) if spec.position_only else ctrl, goals, self.guard,
                                  display=self.display, stages=stages, period=DT)


def _run_steps(run: _SimCycle, rec: _Recorder, progress: Progress | None, report: "_StepReport | None") -> None:
    """The 100 Hz steps (one ControlCycle each), on to ``tail`` s after the
    last via point (or ``max_time``), recorded into ``rec``; after each, the
    worker feels what the device rendered and moves its hand."""
    step, goals, hands, worker, display, cues = (run.cycle.step, run.goals, run.hands, run.worker, run.display,
                                                 run.cues)
    ssm, label = run.ssm, run.spec.label
    row = rec.sink_row if rec.sink is not None else rec.list_row
    for k in range(int(round(run.spec.max_time / DT))):
        t = k * DT
        if goals.end_k is not None and k >= goals.end_k:
            break
        cyc = step(t)
        pc, health = display.percept, cues.health
        if report is not None:
            report.step(t, cyc.state, cyc.hand, cyc.out, cyc.setpoint, pc, health)
        code = _BRANCH_CODE[cyc.out.branch] if ssm is None or not ssm.stopped else _BRANCH_CODE[Branch.PROTECTIVE_STOP]
        row(t, cyc, code, goals.via.label if goals.tracking else 0, pc, health, hands.hand)
        if worker is not None:  # the worker's one seam: it feels pc and sees the TCP the step decided on
            hands.hand = worker.step(t + DT, DT, pc, cyc.state.tcp_position)
        if progress is not None and k % 50 == 0:
            progress.update(t, "%s t=%5.1f s" % (label, t))


class _StepReport:
    """Hands each simulated step to the telemetry sinks, as the live loop
    does: a Cycle (simulated time), and the device's rendering as a STATUS
    event (the emulated RecyGlide sends one every 10 ms period)."""

    def __init__(self, telemetry: Any) -> None:
        self.telemetry = telemetry

    def step(self, t: float, state: Any, sample: np.ndarray, out: Any, sp: Any, pc: Percept, health: Any) -> None:
        wall = time.time()
        tel = self.telemetry
        tel.event(Event(t, wall, "status", {"state": "active", "position_mm": pc.position_mm,
                                            "depth_mm": pc.depth_mm, "m1": pc.m1, "m2": pc.m2, "slot": sp.slot}))
        pts = np.asarray(sample, dtype=float).reshape(-1, 3)
        d = np.asarray(out.distances, dtype=float) if len(out.distances) == len(pts) else np.array([out.d_ro])
        tel.cycle(Cycle(t, wall, state.q, state.tcp_position, pts, pts, True, None, out.branch.value, out.qd, d,
                        setpoint=sp, halt=out.protective_stop,
                        haptics_ok=None if health is None else health is CueHealth.OK,
                        extra={"cue_health": None if health is None else str(health)}))


def _noise_rows(rng: np.random.Generator, sd: float) -> Iterator[np.ndarray]:
    """Tracker noise, one 3-row per step, drawn NOISE_BLOCK steps at a time:
    one (NOISE_BLOCK, 3) draw gives exactly the values of as many draws of 3
    (the generator fills row by row), at a fraction of the per-call cost.
    The rng is this run's alone, so drawing ahead changes nothing else;
    nothing is drawn until the first row is asked for."""
    normal = rng.standard_normal
    while True:
        block = normal((NOISE_BLOCK, 3))
        block *= sd
        yield from block


def _whole_body_step(robot: SimRobot, worker: TaskWorker, q: np.ndarray, hand: np.ndarray, out: Any,
                     whole_body: bool, wb_log: list) -> Any:
    """Log the whole-body distance (robot capsules to the forearm) and, with
    ``whole_body``, hand the controller output the smaller distance."""
    wb = whole_body_distance(robot.kinematics, q, hand, elbow_point(worker.shoulder, hand))
    wb_log.append((wb.distance, wb.tcp_distance, wb.link))
    if whole_body and wb.distance < out.d_ro:
        return replace(out, d_ro=wb.distance)
    return out


def _run_info(worker: TaskWorker | None, ssm: SSMLayer | None, device: DeviceLink, wb_log: list) -> dict:
    """A run's ``info``: the worker's reactions, the SSM layer's and the
    link's counts, whichever took part."""
    info: dict[str, Any] = {}
    if worker is not None:
        info = {"reactions": worker.reactions, "visual_reactions": worker.visual_reactions,
                "felt_time_s": worker.felt_time, "suspended_time_s": worker.suspended_time,
                "median_reaction_time_s": float(np.median(worker.reaction_times)) if worker.reaction_times else math.nan,
                "missed_cues": getattr(worker, "missed_cues", 0), "distractions": getattr(worker, "distractions", 0),
                "skipped_actions": getattr(worker, "skipped_actions", 0)}
        info["whole_body"] = _whole_body_stats(wb_log)
    if ssm is not None:
        info["ssm_stopped_s"] = ssm.stopped_steps * DT
        info["ssm_scaled_s"] = ssm.scaled_steps * DT
    if hasattr(device, "stats"):
        info["link"] = device.stats()
    return info


def _guide(robot: SimRobot, v: np.ndarray | None) -> None:
    """The hand pushes the arm in free drive: the TCP follows the hand's
    velocity v (m/s) through the robot back-end's guide() (joint speeds from
    the damped least-squares inverse of the Jacobian)."""
    if v is None:
        return
    st = robot.read_state()
    J = st.jacobian if st.jacobian is not None else robot.kinematics.jacobian(st.q)
    robot.guide(dls_solve(J, np.concatenate([np.asarray(v, float), np.zeros(3)]), 0.05, 0.08).qd, DT)


def _whole_body_stats(log: list, window: float = 0.40) -> dict:
    """How often the closest robot part was not the TCP end but an arm link
    (base, upper arm, forearm), of the 10 Hz samples with the forearm within
    ``window`` of the robot's surface."""
    if not log:
        return {"samples": 0}
    a = np.array(log, dtype=float)
    near = a[:, 0] < window
    not_tcp = near & np.isin(a[:, 2], ARM_LINKS)  # an arm link, not the wrist / tool end, was closest
    n = int(np.count_nonzero(near))
    links = {int(k): int(np.count_nonzero(near & (a[:, 2] == k))) for k in np.unique(a[near, 2])} if n else {}
    return {"samples": n, "not_tcp": int(np.count_nonzero(not_tcp)),
            "not_tcp_share": float(np.count_nonzero(not_tcp) / n) if n else math.nan,
            "min_whole_body_m": float(a[:, 0].min()), "min_tcp_forearm_m": float(a[:, 1].min()),
            "closest_link_counts": links}


def _distance(x: np.ndarray, sample: np.ndarray) -> float:
    """TCP to the nearest tracked point (inf with none)."""
    pts = np.asarray(sample, dtype=float).reshape(-1, 3)
    if pts.shape[0] == 0:
        return math.inf
    return float(np.min(np.linalg.norm(pts - x, axis=1)))


def run_exp3(condition: str, seed: int = 0, scenario: Exp3Scenario | None = None, *,
             device: DeviceLink | None = None, progress: Progress | None = None, recorder: Any = None,
             telemetry: Any = None) -> RunTrace:
    """One run of experiment 3 (collaborative task). condition: ``none`` (no
    worker), ``without`` (worker without haptic feedback) or ``with``.
    recorder: stream the run into this McapRecorder (the trace has no arrays)."""
    if condition not in ("none", "without", "with"):
        raise CohapticsError("experiment 3 condition must be none, without or with, got %r" % (condition,))
    scn = scenario or Exp3Scenario()
    rng_task, rng_react, rng_tracker, rng_link = seed_streams(seed)
    worker = None
    if condition != "none":
        worker = TaskWorker(scn.worker, collab_worker_task(), feedback=(condition == "with"),
                            rng_task=rng_task, rng_react=rng_react)
    own = device is None
    dev = device if device is not None else open_device("in-process")
    if getattr(scn, "link", None) is not None:
        from .link import RadioLink

        dev = RadioLink(dev, scn.link, rng_link)
    try:
        spec = RunSpec("exp3", condition, seed, scn.apf, scn.render, scn.cell.home,
                       collab_waypoints(scn.cell, scn.objects), scn.v_ref, scn.max_time, settle=0.0,
                       tracker_noise=scn.tracker_noise, log_hz=scn.log_hz,
                       whole_body=bool(getattr(scn, "whole_body", False)))
        return _robot_loop(spec, worker, dev, rng_tracker, sinks=RunSinks(progress, recorder, telemetry))
    finally:
        if own:
            dev.close()


def run_exp2(condition: str, seed: int = 0, scenario: Exp2Scenario | None = None, *,
             device: DeviceLink | None = None, progress: Progress | None = None, recorder: Any = None) -> RunTrace:
    """One run of experiment 2. condition: ``none`` (no hand), ``static``
    (hand held static, no feedback) or ``with`` (feedback, free to react)."""
    if condition not in ("none", "static", "with"):
        raise CohapticsError("experiment 2 condition must be none, static or with, got %r" % (condition,))
    scn = scenario or Exp2Scenario()
    rng_task, rng_react, rng_tracker, _ = seed_streams(seed)
    worker = None
    if condition != "none":
        worker = TaskWorker(scn.worker.replace(jitter_sd=0.0 if condition == "static" else scn.worker.jitter_sd),
                            scn.worker_task(), feedback=(condition == "with"), visual=(condition == "with"),
                            rng_task=rng_task, rng_react=rng_react, start_index=0)
    own = device is None
    dev = device if device is not None else open_device("in-process")
    try:
        spec = RunSpec("exp2", condition, seed, scn.apf, scn.render, scn.A, [Waypoint(tuple(scn.B), 0.0, True, 1, "B")],
                       scn.v_ref, scn.max_time, settle=scn.settle, tracker_noise=scn.tracker_noise, log_hz=scn.log_hz)
        return _robot_loop(spec, worker, dev, rng_tracker, sinks=RunSinks(progress, recorder))
    finally:
        if own:
            dev.close()


def run_exp1(d_sr: float, seed: int = 0, scenario: Exp1Scenario | None = None, *,
             device: DeviceLink | None = None, progress: Progress | None = None, recorder: Any = None) -> RunTrace:
    """One case of experiment 1: the blindfolded worker circles the static
    point for ``scenario.duration`` s with rendering range d_sr (m)."""
    scn = scenario or Exp1Scenario()
    _, rng_react, rng_tracker, _ = seed_streams(seed)
    point = np.asarray(scn.point, float)
    worker = CirclingWorker(scn.worker, point, scn.start_fraction * d_sr, rng=rng_react)
    renderer = HapticRenderer(RenderConfig.experiment1(d_sr))
    own = device is None
    dev = device if device is not None else open_device("in-process")
    n = int(round(scn.duration / DT))
    rec = _Recorder(recorder)
    rec.begin("exp1", "d_sr=%.2f" % d_sr, seed, 1, log_hz=scn.log_hz, d_sr=d_sr, duration=scn.duration,
              device=dev.name)
    nan6, nan12 = [math.nan] * 6, [math.nan] * 12
    seq = 0
    wall0 = time.perf_counter()
    frames0 = getattr(dev, "frames", 0)
    try:
        hand = worker.position.copy()
        for k in range(n):
            t = k * DT
            meas = hand + scn.tracker_noise * rng_tracker.standard_normal(3)
            d = float(np.linalg.norm(meas - point))
            sp = renderer.render(d)
            dev.send(sp.frame(seq))
            seq = (seq + 1) & 0xFF
            dev.advance(TICK_MS)
            pc = dev.rendered()
            d_true = float(np.linalg.norm(hand - point))
            if recorder is not None:  # the static point stands in for the TCP; no robot
                m = meas.tolist()
                recorder.add_row((t, time.time(), *nan6, *nan6, *point.tolist(), *nan12, *m, *m, 1.0, d, d_true, 0, 0.0,
                                  0.0, sp.position_mm, sp.depth_mm, sp.slot, math.nan, pc.position_mm, pc.depth_mm,
                                  pc.m1, pc.m2, *hand.tolist(), 0))
                rec.steps += 1
            else:
                rec.rows.append((t, d_true, 0, 0, sp.position_mm, sp.depth_mm, sp.slot,
                                 pc.position_mm, pc.depth_mm, pc.m1, pc.m2))
                rec.tcp.append(point.tolist())
                rec.hand.append(hand.tolist())
            hand = worker.step(t + DT, DT, pc)
            if progress is not None and k % 50 == 0:
                progress.update(t, "exp1 d_SR=%2.0f cm seed %d t=%4.1f s" % (d_sr * 100, seed, t))
        trace = rec.trace("exp1", "d_sr=%.2f" % d_sr, seed, task_time=scn.duration, wall_s=time.perf_counter() - wall0,
                          device=dev.name, frames_sent=getattr(dev, "frames", 0) - frames0,
                          device_errors=len(getattr(dev, "errors", ())),
                          info={"d_sr": d_sr, "reactions": worker.reactions})
    finally:
        if own:
            dev.close()
    if progress is not None:
        progress.finish_run(trace.sim_s)
    return trace


# --- whole experiments -------------------------------------------------------------------------------

NOMINAL_SIM_S = {1: 120.0, 2: 8.0, 3: 100.0}  # per run, for the progress bar only


@dataclass
class ExperimentResult:
    """Everything one ``cohaptics experiment N`` produced: per-seed metrics,
    aggregates, the traces of the first seed (for the figures) and timing."""

    experiment: int
    seeds: list
    emulator: str
    scenario: Any
    metrics: dict
    traces: dict
    wall_s: float = 0.0
    sim_s: float = 0.0
    extra: dict = field(default_factory=dict)


def _worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops the pool: one
    "interrupted" line instead of a traceback from every worker. SIGINT
    arrives blocked (see _pool) and is ignored before it is unblocked, so a
    Ctrl-C during start-up cannot hit a half-started worker either."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _pool(ctx: Any, n: int) -> Any:
    """ctx.Pool(n) whose workers ignore SIGINT (a Ctrl-C meanwhile is held
    until the parent can handle it)."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        return ctx.Pool(n, initializer=_worker_init)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        return ctx.Pool(n, initializer=_worker_init)
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _job(args: tuple) -> RunTrace:
    """One planned run; a 5th element is the recording (part) it streams into."""
    if len(args) > 4 and args[4] is not None:
        from cohaptics.record import McapRecorder

        rec = McapRecorder(args[4], views=False)  # a part: rows and events; the merge writes the views
        try:
            return _job_run(args[:4], rec)
        finally:
            rec.close()
    return _job_run(args[:4], None)


def _job_run(args: tuple, recorder: Any) -> RunTrace:
    number, cond, seed, scenario = args
    if recorder is not None:
        return {3: run_exp3, 2: run_exp2, 1: run_exp1}[number](cond, seed, scenario, recorder=recorder)
    if number == 4:
        from .exp4 import run_exp4

        return run_exp4(cond, seed, scenario)
    if number == 21:
        from .freedrive import run_freedrive

        return run_freedrive(cond, seed, scenario)
    if number == 3:
        return run_exp3(cond, seed, scenario)
    if number == 2:
        return run_exp2(cond, seed, scenario)
    return run_exp1(cond, seed, scenario)


def run_jobs(plan: Sequence[tuple], jobs: int = 1, bar: Progress | None = None) -> list[RunTrace]:
    """Run (experiment, condition, seed, scenario) jobs with the in-process
    device, in ``jobs`` processes (fork) when > 1; traces in plan order."""
    traces: list[RunTrace] = []
    if jobs > 1 and len(plan) > 1:
        import multiprocessing as mp

        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with _pool(ctx, min(jobs, len(plan))) as pool:
            for tr in pool.imap(_job, plan):
                traces.append(tr)
                if bar is not None:
                    bar.finish_run(tr.sim_s)
                    bar.update(0.0, "%d/%d runs" % (len(traces), len(plan)))
        return traces
    for job in plan:
        traces.append(_job(job))
        if bar is not None:
            bar.finish_run(traces[-1].sim_s)
            bar.update(0.0, "%d/%d runs" % (len(traces), len(plan)))
    return traces


def _plan(number: int, seeds: Sequence[int], scenario: Any) -> list[tuple]:
    if number == 3:
        jobs = [(3, "none", seeds[0], scenario)]
        for s in seeds:
            jobs += [(3, "without", s, scenario), (3, "with", s, scenario)]
        return jobs
    if number == 2:
        jobs = [(2, "none", seeds[0], scenario)]
        for s in seeds:
            jobs += [(2, "static", s, scenario), (2, "with", s, scenario)]
        return jobs
    return [(1, d, s, scenario) for s in seeds for d in scenario.ranges]


def default_scenario(number: int) -> Any:
    return {1: Exp1Scenario, 2: Exp2Scenario, 3: Exp3Scenario}[number]()


def run_experiment(number: int, seeds: Sequence[int] = (0,), *, scenario: Any = None, emulator: str = "in-process",
                   jobs: int = 1, progress: bool | Progress = True, record: str | None = None,
                   telemetry: Any = None) -> ExperimentResult:
    """Run experiment 1, 2 or 3 for every seed and compute its metrics.

    jobs > 1 runs independent runs in that many processes (in-process
    emulator only; results are identical to jobs=1). progress: True draws a
    bar on stderr, or pass a :class:`Progress`. record: stream every run
    into this MCAP file and compute the metrics from it, as
    ``cohaptics analyze`` does (nothing per step is kept in memory; the
    traces returned hold the 10 Hz log read back from the file). telemetry:
    sinks fed every step of experiment 3 (one process only: with jobs > 1
    it is refused)."""
    if number not in (1, 2, 3):
        raise CohapticsError("experiment must be 1, 2 or 3, got %r" % (number,))
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise CohapticsError("need at least one seed")
    if emulator not in EMULATORS:
        raise CohapticsError("unknown emulator %r: use one of %s" % (emulator, ", ".join(EMULATORS)))
    if telemetry and (number != 3 or jobs > 1):
        raise CohapticsError("telemetry (--live, --lsl) is for experiment 3 in one process: drop --jobs")
    scn = scenario if scenario is not None else default_scenario(number)
    plan = _plan(number, seeds, scn)
    if isinstance(progress, Progress):
        bar = progress
    else:
        bar = Progress(NOMINAL_SIM_S[number] * len(plan), "exp%d" % number, enabled=bool(progress))
    wall0 = time.perf_counter()
    parallel = jobs > 1 and emulator == "in-process" and len(plan) > 1
    traces, recorder = _run_plan(plan, jobs, bar, emulator, record, parallel, telemetry)
    bar.close()
    wall = time.perf_counter() - wall0
    sim = float(sum(tr.sim_s for tr in traces))
    timing = {"wall_s": wall, "simulated_s": sim, "sim_s_per_wall_s": sim / wall if wall > 0 else math.nan,
              "runs": len(traces), "emulator": emulator, "jobs": jobs}
    if record is not None:
        traces = _recorded_traces(record, recorder, plan, traces, {
            "experiment": number, "seeds": seeds, "emulator": emulator, "timing": timing})
    by_key = {}
    for (num, cond, seed, _), tr in zip(plan, traces):
        by_key[(cond, seed)] = tr
    metrics = experiment_metrics(number, by_key, seeds, scn)
    first = {}
    for (cond, seed), tr in by_key.items():
        if seed == seeds[0]:
            first[cond] = tr
    metrics["timing"] = timing
    metrics["emulator"] = emulator
    return ExperimentResult(number, seeds, emulator, scn, metrics, first, wall, sim)


def _run_plan(plan: list, jobs: int, bar: Progress, emulator: str, record: str | None,
              parallel: bool, telemetry: Any = None) -> tuple[list, Any]:
    """The runs of the plan, in plan order, and the recorder they streamed
    into (in parallel, each job writes a part file, merged afterwards)."""
    if parallel:
        parts = None if record is None else ["%s.part%03d" % (record, i) for i in range(len(plan))]
        try:
            return run_jobs(plan if parts is None else [p + (f,) for p, f in zip(plan, parts)], jobs, bar), None
        except BaseException:  # Ctrl-C or a failed run: no table, so no recording; the parts go
            from cohaptics.record.writer import remove_parts

            remove_parts(parts or [])
            raise
    recorder = None
    if record is not None:
        from cohaptics.record import McapRecorder

        recorder = McapRecorder(record)
    dev = open_device(emulator) if emulator != "in-process" else None
    traces: list[RunTrace] = []
    try:
        for num, cond, seed, s in plan:
            d = dev if dev is not None else InProcessDevice()
            runner = {3: run_exp3, 2: run_exp2, 1: run_exp1}[num]
            kw = {"recorder": recorder} if recorder else {}
            if telemetry:
                kw["telemetry"] = telemetry  # experiment 3 only (run_experiment checks)
            traces.append(runner(cond, seed, s, device=d, progress=bar, **kw))
    except BaseException:
        if recorder is not None:
            recorder.close()  # what was recorded stays readable; the open run is reported as interrupted
        raise
    finally:
        if dev is not None:
            dev.close()
    return traces, recorder


def _recorded_traces(record: str, recorder: Any, plan: list, traces: list, info: dict) -> list:
    """Finish the recording (the experiment's metadata, or the merge of the
    parallel parts) and read the runs back at their logging rate."""
    from cohaptics.record import read_recording
    from cohaptics.record.schemas import META_NAME
    from cohaptics.record.writer import merge_parts

    if recorder is None:
        merge_parts(["%s.part%03d" % (record, i) for i in range(len(plan))], record, {META_NAME: info})
    else:
        recorder.metadata(META_NAME, info)
        recorder.close()
    rec = read_recording(record, log_hz=True)
    if len(rec.runs) != len(plan) or rec.note:
        raise CohapticsError("the recording %s is incomplete (%s)" % (record, rec.note or "runs missing"))
    return [trace_from_run(r) for r in rec.runs]
