"""A MODEL of the worker's hand for the simulated experiments (not human data).

Every parameter lives in :class:`WorkerParams`, with its value's source or
the reason for the choice. The model has three parts:

1. **Own task.** The hand does the worker's job in the shared workspace:
   minimum-jerk reaches (Flash & Hogan 1985) between task points, dwells with
   a small band-limited manipulation jitter, in a seeded random schedule.
2. **Reaction to haptic cues.** The worker feels what the *emulated device
   actually rendered* (contact position along the forearm and its depth,
   decoded from the servo pulses the firmware wrote; the motor duties), never
   the host's intent. Any felt cue makes the worker hold off starting a new
   reach (up to ``wait_max``). The felt contact position, with a localisation
   error, maps linearly to a wanted clearance (the worker has learned the
   display: 0 mm = no cue, 75 mm = robot close; vibration adds urgency); from
   ``react_cue`` of the stroke on, or with any vibration, the worker reacts
   after a tactile reaction time (log-normal, clipped to 0.2-0.5 s) with a
   minimum-jerk retreat submovement away from the TCP (never downwards,
   biased towards the body), scaled by the cue strength. Submovements
   superpose (Flash & Henis 1991), so later, stronger cues add to an ongoing
   retreat; a cue still above the comfortable level after a retreat
   (vibration, or more than ``comfort_cue`` of the stroke) adds another step.
   While reacting the task is suspended; once nothing has been felt for a
   resume delay, or after ``suspend_max`` with only a mild cue left
   (habituation), the hand goes back to its task.
3. **Vision (both conditions; the only channel without haptics).** The worker
   sees the robot only through :mod:`cohaptics.sim.perception` (latency,
   one percept per fixation, a field of view around where it looks, a
   localisation error): :meth:`TaskWorker.step` takes a
   :class:`~cohaptics.sim.perception.Sighting`, never the true TCP. Only when
   the SEEN TCP is within ``visual_notice_distance`` of the hand may the
   worker notice it (with a probability per approach, after a longer visual
   reaction time) and pull back by a fixed amount. It looks where its hand
   is going (its task target); after an alarming cue it looks at its own
   hand (a "look-up"), and a sighting from that look is its visual fix.

The blindfolded circling worker of experiment 1 is :class:`CirclingWorker`.

Everything random comes from the numpy Generators passed in, so a run is a
pure function of its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams

from .perception import Sighting

__all__ = [
    "MODEL_NOTICE",
    "WorkerParams",
    "Percept",
    "TaskAction",
    "WorkerTask",
    "min_jerk",
    "TaskWorker",
    "CirclingWorker",
]

MODEL_NOTICE = (
    "The worker is a simulated MODEL (minimum-jerk reaches, log-normal reaction times, "
    "cue-scaled retreats), not a human subject: numbers show what the model does, not what people do."
)

STROKE_MM = 75.0


@dataclass(frozen=True)
class WorkerParams(DictParams):
    """All parameters of the worker model, SI units (m, s, m/s).

    Values marked *lit.* follow the motor-control / human-factors literature;
    *calib.* were chosen so the simulated collaborative task lands in the
    direction and rough magnitude of the paper's with/without-haptics contrast
    (see the report); *geom.* describe the simulated cell.
    """

    # --- own task: reaches and dwells ----------------------------------------------
    reach_speed: float = 0.35  # mean speed of a task reach, m/s (peak = 1.875x for
    # min-jerk: 0.66 m/s); lit.: unhurried table-top reaches 0.3-0.8 m/s peak
    reach_time_min: float = 0.45  # s; lit.: even short reaches take ~0.4-0.5 s
    reach_time_cv: float = 0.15  # spread of reach durations (log-normal CV)
    dwell_scale: float = 1.0  # multiplies every dwell of the task
    dwell_cv: float = 0.35  # spread of dwell durations (log-normal CV)
    point_scatter: float = 0.02  # m, sd (per axis) of where the hand lands around a task point
    jitter_sd: float = 0.004  # m, manipulation jitter during dwells (per axis)
    jitter_tau: float = 0.4  # s, its correlation time (Ornstein-Uhlenbeck)

    # --- touch perception -------------------------------------------------------------
    touch_depth_mm: float = 0.5  # the contact is felt when pressed deeper than this
    position_noise_mm: float = 5.0  # sd of the felt contact position along the forearm;
    # lit.: point localisation on the forearm is ~1 cm, two-point threshold ~3-4 cm
    vib_detect_duty: float = 10.0  # motor duty (%) a coin motor must exceed to be felt

    # --- reaction to a tactile cue ---------------------------------------------------------
    rt_tactile_median: float = 0.30  # s; lit.: simple tactile RT ~0.2-0.3 s, choice ~0.4 s
    rt_tactile_min: float = 0.20
    rt_tactile_max: float = 0.50
    rt_sigma: float = 0.25  # log-normal shape of reaction times
    retreat_per_stroke: float = 0.06  # calib.: wanted extra clearance at full stroke, m
    retreat_near_vib: float = 0.02  # calib.: extra when one motor runs (avoidance mode)
    retreat_critical_vib: float = 0.15  # calib.: extra when both motors run (FDCM)
    notice_step: float = 0.03  # a new submovement when the wanted clearance grows by this
    retreat_peak_speed: float = 0.6  # m/s peak speed of a retreat submovement (lit.:
    # evasive hand motions 0.5-1 m/s; ISO 13855 assumes 1.6 m/s as an upper bound)
    retreat_time_min: float = 0.30  # s, shortest retreat submovement
    direction_noise_deg: float = 15.0  # sd of the retreat direction around "away from TCP"
    body_bias: float = 0.5  # weight of "towards the body" in the retreat direction
    react_cue: float = 0.50  # calib.: a slide cue weaker than this stroke fraction is felt but
    # not acted on (the worker is busy with the task); vibration always is
    comfort_cue: float = 0.5  # felt stroke fraction the worker tolerates without vibration
    recheck_time: float = 0.5  # s after a retreat before a still-alarming cue adds a step
    recheck_step: float = 0.05  # m, such an additional retreat step
    resume_delay_median: float = 0.8  # s without any cue before going back to work
    resume_delay_sigma: float = 0.3
    suspend_max: float = 3.0  # s: after this long the worker goes back to work although a
    # steady cue is still felt (habituation); only a cue stronger by notice_step than the
    # one felt then starts a new reaction
    # --- attention: missed cues and distraction (docs/worker-model.md) ---------------------
    cue_miss_prob: float = 0.10  # lit.: chance a new cue level goes unnoticed; MoveTouch (arXiv
    # 2405.04899): 75.6 % recognition of 10 wrist patterns, all of 4 chosen patterns answered
    # correctly in a real task -> 0..0.25; a missed level is noticed once the cue grows
    distraction_prob: float = 0.20  # lit.: chance a noticed cue finds the worker absorbed in the
    # task, adding distraction_delay to the reaction time (MoveTouch: mean response 0.24-2.41 s)
    distraction_delay_min: float = 0.5
    distraction_delay_max: float = 2.0

    # --- where the worker thinks the robot is (no hidden knowledge) -------------------------
    fix_memory: float = 1.5  # s a visual fix of the TCP (seen on a visual notice) stays usable
    motion_tau: float = 0.2  # s, time constant of the worker's sense of its own hand motion
    motion_min_speed: float = 0.05  # m/s: slower than this, the own motion gives no direction
    resume_backoff: float = 1.5  # s of extra wait before redoing a reach, per retreat from it
    max_retries: int = 2  # retreats from the same reach after which the worker skips it
    wait_while_cued: bool = True  # with feedback: a new reach waits while a cue is felt
    wait_max: float = 2.0  # s, longest such wait
    # --- the designed encounter (experiment 3, scenarios.collab_worker_task) -----------------
    takt_delay_min: float = 0.5  # geom.: s from the cell's "part arriving" signal to the reach for
    takt_delay_max: float = 2.5  # the part: the hand arrives while the TCP comes down, releases and
    # leaves (descent 2 s at 0.2 m/s, release 0.5 s), so the reach crosses the robot's path by design

    # --- late visual notice (both conditions; the only channel without haptics) ------------
    # FITTED (sim/fit.py, cohaptics/data/exp3_fit.json: training seeds 100-109, the paper's
    # without-haptics row): a SEEN TCP is noticed this close, with this chance per approach
    visual_notice_distance: float = 0.35
    visual_notice_prob: float = 0.6
    rt_visual_median: float = 0.60  # s; lit.: visual choice RT with divided attention
    rt_visual_min: float = 0.40
    rt_visual_max: float = 1.00
    visual_retreat: float = 0.10  # m, fixed pull-back after a visual notice

    # --- where the hand can be ----------------------------------------------------------------
    hand_min_z: float = 0.03  # geom.: m above the table top (z = 0)
    reach_radius: float = 0.72  # geom.: max distance wrist-shoulder, m
    reach_min: float = 0.30  # geom.: min distance wrist-shoulder (the body is in the way)

    # --- experiment 1: blindfolded circling of a static point ----------------------------------
    circle_speed: float = 0.05  # m/s tangential hand speed while circling
    circle_target_cue: float = 0.25  # calib.: the felt stroke fraction the worker tries to keep
    circle_deadband: float = 0.05  # no correction while the felt cue is this close to target
    circle_gain: float = 0.03  # calib.: m of radial correction per unit of felt cue error
    circle_search_step: float = 0.01  # m inwards per decision while nothing is felt
    circle_radial_noise: float = 0.01  # m/sqrt(s): the walked radius diffuses (sloppy steps)
    circle_drift_sd: float = 0.002  # m, sd of the wandering of the believed centre
    circle_drift_tau: float = 4.0  # s, its correlation time
    circle_centre_error: float = 0.01  # m, sd (per axis) of where the blindfolded worker believes
    # the point is (shown before the blindfold; lit.: blind reaching errors of ~1-3 cm)
    circle_centre_adapt: float = 0.5  # calib.: share of each radial correction the worker puts
    # down to a misplaced centre (it shifts the believed centre, the rest changes the radius)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError("WorkerParams.%s must be a finite number, got %r" % (f.name, v))
            if v < 0:
                raise ConfigError("WorkerParams.%s must be >= 0, got %r" % (f.name, v))
        for lo, mid, hi in (("rt_tactile_min", "rt_tactile_median", "rt_tactile_max"),
                            ("rt_visual_min", "rt_visual_median", "rt_visual_max")):
            if not getattr(self, lo) <= getattr(self, mid) <= getattr(self, hi):
                raise ConfigError("WorkerParams needs %s <= %s <= %s" % (lo, mid, hi))
        for nm in ("reach_speed", "retreat_peak_speed", "jitter_tau", "circle_drift_tau", "reach_radius"):
            if not getattr(self, nm) > 0:
                raise ConfigError("WorkerParams.%s must be > 0, got %r" % (nm, getattr(self, nm)))
        for nm in ("visual_notice_prob", "cue_miss_prob", "distraction_prob"):
            if not 0.0 <= getattr(self, nm) <= 1.0:
                raise ConfigError("WorkerParams.%s must be in [0, 1], got %r" % (nm, getattr(self, nm)))
        if not self.distraction_delay_min <= self.distraction_delay_max:
            raise ConfigError("WorkerParams needs distraction_delay_min <= distraction_delay_max")
        if self.motion_tau <= 0:
            raise ConfigError("WorkerParams.motion_tau must be > 0, got %r" % self.motion_tau)


@dataclass(frozen=True)
class Percept:
    """What the worker's forearm can feel right now: the device's actual
    rendering. position_mm / depth_mm of the contact point (from the servo
    pulses), m1 / m2 motor duties in percent."""

    position_mm: float = 0.0
    depth_mm: float = 0.0
    m1: float = 0.0
    m2: float = 0.0


NO_PERCEPT = Percept()


@dataclass(frozen=True)
class TaskAction:
    """Go to task point ``point`` and work there for about ``dwell`` s."""

    point: str
    dwell: float


@dataclass(frozen=True)
class WorkerTask:
    """The worker's own job: named hand positions (base frame, m), a cyclic
    list of actions, where the hand starts and where the shoulder is."""

    points: dict
    actions: tuple
    start: str
    shoulder: tuple = (-1.35, -0.15, 0.45)
    # The cell's "part arriving" signal (a stack light as the robot starts down
    # into a box): robot waypoint name -> the task point the worker reaches
    # for, to take the part out. Empty: no such signal (the worker's own schedule only).
    takt: tuple = ()  # ((waypoint name, task point), ...)
    takt_dwell: float = 1.5  # s at the box taking the part out
    eye_above_shoulder: float = 0.27  # geom.: m from the shoulder up to the eyes (adult, seated at a table)

    def point(self, name: str) -> np.ndarray:
        return np.asarray(self.points[name], dtype=float)

    @property
    def eye(self) -> np.ndarray:
        return np.asarray(self.shoulder, dtype=float) + np.array([0.0, 0.0, self.eye_above_shoulder])


def min_jerk(tau: float) -> float:
    """Minimum-jerk position profile s(tau), tau in [0, 1] -> [0, 1]."""
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    t3 = tau * tau * tau
    s = t3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    return 1.0 if s > 1.0 else s  # rounding can overshoot by an ulp or two near tau = 1


def _lognormal(rng: np.random.Generator, median: float, sigma: float, lo: float = 0.0, hi: float = math.inf) -> float:
    v = median * math.exp(sigma * float(rng.standard_normal())) if median > 0 else 0.0
    return min(hi, max(lo, v))


def _cv_sigma(cv: float) -> float:
    return math.sqrt(math.log(1.0 + cv * cv))


class _Sub:
    """One minimum-jerk submovement: displacement D over [t0, t0 + T]."""

    __slots__ = ("t0", "T", "D")

    def __init__(self, t0: float, T: float, D: np.ndarray) -> None:
        self.t0, self.T, self.D = t0, T, D


class TaskWorker:
    """The hand of a worker doing their own task next to the robot.

    feedback: the worker wears RecyGlide and reacts to what it renders.
    visual: the late visual notice is on (off = hand held static on purpose,
    as in experiment 2 without feedback). rng_task drives the task schedule
    and jitter, rng_react the perception and reactions (separate streams, so
    paired runs with and without feedback share the same task schedule).
    """

    def __init__(self, params: WorkerParams, task: WorkerTask, *, feedback: bool, visual: bool = True,
                 rng_task: np.random.Generator, rng_react: np.random.Generator,
                 start_index: int | None = None) -> None:
        self.p = params
        self.task = task
        self.feedback = bool(feedback)
        self.visual = bool(visual)
        self.rt = rng_task
        self.rr = rng_react
        self.shoulder = np.asarray(task.shoulder, dtype=float)
        self.eye = task.eye
        n = len(task.actions)
        self.idx = int(self.rt.integers(n)) if start_index is None else int(start_index) % n
        p0 = task.point(task.start)
        # base: task motion (min-jerk reach from _from to _to over [_t0, _t0 + _T])
        self._from = p0.copy()
        self._to = p0.copy()
        self._t0 = 0.0
        self._T = 0.0
        self._dwell_until = self._draw_dwell(self.task.actions[self.idx], 0.0) * float(self.rt.uniform())
        self._at_target = True
        self._wait_since: float | None = None
        # retreat offset: finished part + active submovements
        self._done = np.zeros(3)
        self._subs: list[_Sub] = []
        self._planned = 0.0  # clearance already planned in this alert episode, m
        self._suspended = False
        self._suspended_since = 0.0
        self._habit = 0.0  # wanted clearance the worker got used to (0 = none)
        # (fire time, wanted clearance, visual reaction, look up first)
        self._pending: tuple[float, float, bool, bool] | None = None
        self._last_move_end = -math.inf
        self._last_felt = -math.inf
        self._resume_after = 0.0
        self._visual_episode = False
        self._visual_noticed = False
        # what the worker knows about where the robot is: the last visual fix
        # (time, TCP position), the own task motion (filtered velocity of the
        # planned hand path) and the retreat direction of this episode
        self._fix: tuple[float, np.ndarray] | None = None
        self._sighting: Sighting | None = None  # what the worker sees of the robot now (perception.py)
        self._look_since: float | None = None  # looking at its own hand since (a look-up after a cue)
        self._vel = np.zeros(3)
        self._prev_base = p0.copy()
        self._away: np.ndarray | None = None
        self._away_fix: float | None = None
        self._missed = 0.0  # a cue level that went unnoticed: only a stronger one is noticed
        self._retries = 0  # retreats from the current action
        self._redo = False
        self._takt_due: list[tuple[float, str]] = []  # (time, task point) of signalled reaches
        self._interrupt: TaskAction | None = None  # the signalled action under way
        self.takt_reaches = 0
        # jitter (OU) state, 3 floats; its coefficients (a, c) for the step dt _jit_dt
        self._jit = (0.0, 0.0, 0.0)
        self._jit_dt = math.nan
        self._jit_a = self._jit_c = 0.0
        self.position = p0.copy()
        self._base_now = p0.copy()
        # counters for the report
        self.reactions = 0
        self.visual_reactions = 0
        self.felt_time = 0.0
        self.suspended_time = 0.0
        self.reaction_times: list[float] = []
        self.missed_cues = 0
        self.distractions = 0
        self.skipped_actions = 0

    # --- task ---------------------------------------------------------------------------
    def cell_signal(self, t: float, waypoint_name: str) -> None:
        """The cell signals that the robot starts the move to ``waypoint_name``
        (a stack light, not the robot's position): for a "part arriving" the
        worker plans to reach for the part after a delay drawn in
        [takt_delay_min, takt_delay_max] (its task schedule stream)."""
        for name, point in self.task.takt:
            if name == waypoint_name:
                delay = float(self.rt.uniform(self.p.takt_delay_min, self.p.takt_delay_max))
                self._takt_due.append((t + delay, point))

    def _takt_reach(self, t: float) -> bool:
        """Start a signalled reach that is due (at a task point or dwelling:
        the dwell is cut short and the interrupted action redone after)."""
        if not self._takt_due or self._takt_due[0][0] > t:
            return False
        _, point = self._takt_due.pop(0)
        self._interrupt = TaskAction(point, self.task.takt_dwell)
        self.idx = (self.idx - 1) % len(self.task.actions)  # redo the interrupted action afterwards
        self._redo = True
        self.takt_reaches += 1
        self._start_reach(t, self._to, self.task.point(point))
        return True

    def _draw_dwell(self, action: TaskAction, t: float) -> float:
        mean = action.dwell * self.p.dwell_scale
        return t + _lognormal(self.rt, mean, _cv_sigma(self.p.dwell_cv)) if mean > 0 else t

    def _reach_time(self, dist: float) -> float:
        T = max(self.p.reach_time_min, dist / self.p.reach_speed)
        return T * math.exp(_cv_sigma(self.p.reach_time_cv) * float(self.rt.standard_normal()))

    def _base(self, t: float) -> np.ndarray:
        if self._T <= 0.0:
            return self._to
        s = min_jerk((t - self._t0) / self._T)
        return self._from + (self._to - self._from) * s

    def _start_reach(self, t: float, start: np.ndarray, target: np.ndarray) -> None:
        self._from = start.copy()
        if self.p.point_scatter > 0:
            target = target + self.p.point_scatter * self.rt.standard_normal(3)
        self._to = self._clamp_point(target.copy())
        self._t0 = t
        self._T = self._reach_time(float(np.linalg.norm(self._to - self._from)))
        self._at_target = False

    def _offset(self, t: float) -> np.ndarray:
        """The retreat offset now (callers only read it)."""
        if not self._subs:
            return self._done  # no submovement under way (usual): nothing to add, no copy
        off = self._done.copy()
        keep = []
        for s in self._subs:
            tau = (t - s.t0) / s.T
            if tau >= 1.0:
                self._done = self._done + s.D  # a new array: an offset handed out stays as it was
                off += s.D
            else:
                off += s.D * min_jerk(tau)
                keep.append(s)
        self._subs = keep
        return off

    def _planned_end(self) -> np.ndarray:
        end = self._base(math.inf) + self._done
        for s in self._subs:
            end = end + s.D
        return end

    # --- workspace ---------------------------------------------------------------------------
    def _clamp_point(self, x: np.ndarray) -> np.ndarray:
        x = x.copy()
        if x[2] < self.p.hand_min_z:
            x[2] = self.p.hand_min_z
        v = x - self.shoulder
        r = float(np.linalg.norm(v))
        if r > self.p.reach_radius:
            x = self.shoulder + v * (self.p.reach_radius / r)
        elif 1e-9 < r < self.p.reach_min:
            x = self.shoulder + v * (self.p.reach_min / r)
        return x

    # --- perception -------------------------------------------------------------------------------
    def _felt(self, pc: Percept) -> tuple[bool, float, bool]:
        """(anything felt, wanted clearance in m, alarm) from the device's
        rendering. alarm: the cue is above the comfortable level (felt
        contact beyond comfort_cue of the stroke, or a motor running)."""
        p = self.p
        touching = pc.depth_mm >= p.touch_depth_mm
        c = 0.0
        if touching:
            pos = pc.position_mm + p.position_noise_mm * float(self.rr.standard_normal())
            c = min(1.0, max(0.0, pos / STROKE_MM))
        motors = (pc.m1 > p.vib_detect_duty) + (pc.m2 > p.vib_detect_duty)
        felt = (touching and pc.position_mm > 0.0) or motors > 0
        want = p.retreat_per_stroke * c if c >= p.react_cue else 0.0
        if motors == 1:
            want += p.retreat_near_vib
        elif motors >= 2:
            want += p.retreat_critical_vib
        return felt, want, (motors > 0 or c > p.comfort_cue)

    def _draw_rt(self, visual: bool) -> float:
        p = self.p
        if visual:
            return _lognormal(self.rr, p.rt_visual_median, p.rt_sigma, p.rt_visual_min, p.rt_visual_max)
        return _lognormal(self.rr, p.rt_tactile_median, p.rt_sigma, p.rt_tactile_min, p.rt_tactile_max)

    # --- one step ----------------------------------------------------------------------------------
    def gaze_point(self) -> np.ndarray:
        """Where the worker looks (base frame): its own hand during a
        look-up, else the target of its task motion (gaze leads the hand to
        the next action's target, Land & Hayhoe 2001)."""
        return self.position if self._look_since is not None else self._to

    def step(self, t: float, dt: float, percept: Percept | None, sighting: Sighting | None) -> np.ndarray:
        """Advance to time t (s) and return the hand position (base frame, m).

        percept: the device's rendering now (ignored without feedback);
        sighting: what the worker sees of the robot (perception.Vision), or
        None when it is out of view. The true robot state is refused: the
        worker perceives only through the perception model."""
        if sighting is not None and not isinstance(sighting, Sighting):
            raise TypeError("TaskWorker.step takes a perception.Sighting (what the worker sees), not %s: "
                            "pass the true state through cohaptics.sim.perception.Vision" % type(sighting).__name__)
        felt, want, alarm, visual = self._perceive(t, dt, percept, sighting)
        if self._pending is None and felt and want > 0.0:
            self._decide(t, want, alarm, visual)
        if self._pending is not None and t >= self._pending[0]:
            self._react(t)
        off = self._offset(t)
        if self._suspended:
            self.suspended_time += dt
            off = self._maybe_resume(t, want, alarm, off)
        else:
            self._advance_task(t, felt)
        return self._place_hand(t, dt, off)

    def _perceive(self, t: float, dt: float, percept: Percept | None,
                  sighting: Sighting | None) -> tuple[bool, float, bool, bool]:
        """What the worker notices now: (felt, want, alarm, visual) -- a cue
        felt (or the robot seen), the retreat it asks for (m), whether it is
        an alarm, whether the retreat comes from seeing the robot."""
        p = self.p
        felt = False
        want = 0.0
        alarm = False
        visual = False
        if self.feedback and percept is not None:
            felt, want, alarm = self._felt(percept)
        self._sighting = sighting if self.visual else None
        if self.visual and sighting is not None:
            seen = sighting.vector()
            v = self.position - seen
            d = math.sqrt(float(v.dot(v)))  # = np.linalg.norm(v), without its overhead
            if d < p.visual_notice_distance:
                if not self._visual_episode:
                    self._visual_episode = True
                    self._visual_noticed = bool(self.rr.uniform() < p.visual_notice_prob)
                if self._visual_noticed:
                    self._fix = (sighting.t, seen)  # seen (with its error and latency): a visual fix
                    felt = alarm = True
                    if p.visual_retreat > want:
                        want = p.visual_retreat
                        visual = True
            else:
                self._visual_episode = False
        if felt:
            self._last_felt = t
            self.felt_time += dt
        else:
            self._habit = 0.0
            self._missed = 0.0
        return felt, want, alarm, visual

    def _react(self, t: float) -> None:
        """The pending reaction fires: suspend the task (once per episode)
        and add a retreat submovement for what the cue asks beyond the
        retreat already planned. After a look-up, a sighting taken since the
        look began is a visual fix (none if the robot was out of view)."""
        _, want_c, was_visual, look = self._pending
        self._pending = None
        if look:
            s = self._sighting
            if s is not None and self._look_since is not None and s.t >= self._look_since:
                self._fix = (s.t, s.vector())
            self._look_since = None
        if not self._suspended:
            here = self._base(t)
            self._from = here.copy()
            self._to = here.copy()
            self._T = 0.0
            self._suspended = True
            self._suspended_since = t
            self._planned = self._habit
            self._wait_since = None
            self._away = None  # a new episode: pick its direction afresh
        extra = want_c - self._planned
        if extra > 0.0:
            self._add_retreat(t, extra)
            self._planned = want_c
            if was_visual:
                self.visual_reactions += 1
            else:
                self.reactions += 1

    def _maybe_resume(self, t: float, want: float, alarm: bool, off: np.ndarray) -> np.ndarray:
        """Suspended: back to work once nothing has been felt for a while, or
        after suspend_max with only a mild cue left (habituation), hand at
        rest. Returns the retreat offset to add to the task position."""
        calm = t - self._last_felt >= self._resume_after
        habituated = t - self._suspended_since >= self.p.suspend_max and not alarm
        if self._pending is None and not self._subs and (calm or habituated):
            self._habit = want if not calm else 0.0
            # Hold here, then redo the interrupted action: its reach goes
            # through the same gate as any new reach (wait_while_cued).
            here = self._base(t) + off
            self._done = np.zeros(3)
            off = self._done.copy()
            self._suspended = False
            self._planned = 0.0
            self._from = here.copy()
            self._to = here.copy()
            self._prev_base = here.copy()  # the retreat becomes the task's start: no motion sensed
            self._T = 0.0
            self._at_target = True
            self._dwell_until = t
            self._wait_since = None
            self._resume_task(t)
        return off

    def _place_hand(self, t: float, dt: float, off: np.ndarray) -> np.ndarray:
        """The hand now: task position + retreat offset (+ jitter at a task
        point), never below the table; sets ``position`` and senses motion.

        Jitter is an OU process (jit = a * jit + c * N(0, 1)); a and c
        depend on dt only. On floats: numpy's per-call cost on 3 elements is
        many times the arithmetic (the same IEEE operations, so the same
        values)."""
        p = self.p
        if dt != self._jit_dt:
            a = math.exp(-dt / p.jitter_tau)
            self._jit_dt, self._jit_a, self._jit_c = dt, a, p.jitter_sd * math.sqrt(1.0 - a * a)
        a, c = self._jit_a, self._jit_c
        z0, z1, z2 = self.rt.standard_normal(3).tolist()
        j0, j1, j2 = self._jit
        j0, j1, j2 = self._jit = (a * j0 + c * z0, a * j1 + c * z1, a * j2 + c * z2)
        base = self._base(t)
        self._base_now = base
        x, y, z = (base + off).tolist()
        if self._at_target:
            x, y, z = x + j0, y + j1, z + j2
        pos = np.array((x, y, p.hand_min_z if z < p.hand_min_z else z))  # never below the table
        self.position = pos
        self._sense_motion(dt)
        return pos

    def _decide(self, t: float, want: float, alarm: bool, visual: bool) -> None:
        """Plan a reaction (one pending at a time): to a cue stronger than
        the one already acted on, or, once a retreat is over, to a cue still
        above the comfortable level -- then the worker also looks up (a
        visual fix of the TCP when the reaction fires) and steps further."""
        p = self.p
        look = False
        if self._suspended:
            target = want if want >= self._planned + p.notice_step else None
        else:
            threshold = self._habit + p.notice_step if self._habit > 0.0 else 0.0
            target = want if want >= threshold else None
        if target is not None and not visual:
            target = self._attend(target)
        if target is None and self._suspended and alarm and not self._subs \
                and t - self._last_move_end >= p.recheck_time:
            # still alarming after a retreat, whatever was missed: look up, step further
            target = self._planned + p.recheck_step
            look = True
        if target is None:
            return
        rt = self._draw_rt(visual or look)
        if not (visual or look) and p.distraction_prob > 0 and self.rr.uniform() < p.distraction_prob:
            rt += float(self.rr.uniform(p.distraction_delay_min, p.distraction_delay_max))
            self.distractions += 1
        self._pending = (t + rt, target, visual, look)
        if look:
            self._look_since = t  # eyes to the own hand until the reaction fires
        self.reaction_times.append(rt)
        if not self._suspended:
            self._resume_after = _lognormal(self.rr, p.resume_delay_median, p.resume_delay_sigma)

    def _sense_motion(self, dt: float) -> None:
        """Low-pass the velocity of the planned task path (not the retreats):
        the worker knows where its own arm was heading."""
        b = self._base_now
        if dt > 0:
            k = min(1.0, dt / self.p.motion_tau)
            self._vel = self._vel + k * ((b - self._prev_base) / dt - self._vel)
        self._prev_base = b

    def _attend(self, target: float) -> float | None:
        """A new cue level is missed with cue_miss_prob; a missed level is
        noticed once the cue grows by notice_step (or ends and comes back)."""
        p = self.p
        if self._missed > 0.0 and target < self._missed + p.notice_step:
            return None
        if p.cue_miss_prob > 0 and self.rr.uniform() < p.cue_miss_prob:
            self._missed = target
            self.missed_cues += 1
            return None
        return target

    def _resume_task(self, t: float) -> None:
        """Back to the interrupted action after a back-off that grows with
        each retreat from it; after max_retries the worker skips it (does the
        next one) rather than reaching into the same place again."""
        self._retries += 1
        if self._retries > self.p.max_retries:
            self._retries = 0
            self.skipped_actions += 1
            return
        self.idx = (self.idx - 1) % len(self.task.actions)
        self._redo = True
        self._dwell_until = t + self.p.resume_backoff * self._retries

    def _advance_task(self, t: float, felt: bool) -> None:
        if not self._at_target:
            if t >= self._t0 + self._T:
                self._at_target = True
                self._from = self._to.copy()
                self._T = 0.0
                action, self._interrupt = self._interrupt or self.task.actions[self.idx], None
                self._dwell_until = self._draw_dwell(action, t)
            return
        if self._takt_reach(t):
            return
        if t < self._dwell_until:
            return
        if self.feedback and self.p.wait_while_cued and felt:
            if self._wait_since is None:
                self._wait_since = t
            if t - self._wait_since < self.p.wait_max:
                return
        self._wait_since = None
        if self._redo:
            self._redo = False  # redoing an interrupted action: its retreats still count
        else:
            self._retries = 0  # the previous action was done
        self.idx = (self.idx + 1) % len(self.task.actions)
        action = self.task.actions[self.idx]
        self._start_reach(t, self._to, self.task.point(action.point))

    def _threat_direction(self, t: float) -> np.ndarray:
        """Where "away" is, from what the worker can know (never the true
        TCP: the display encodes distance and mode, not direction): away from
        the last visual fix if it is recent, else against the own task motion
        (the arm was heading into the robot), else towards the body (the
        task layout: the robot works on the far side of the table)."""
        p = self.p
        if self._fix is not None and t - self._fix[0] <= p.fix_memory:
            return self.position - self._fix[1]
        v = self._vel
        if float(v.dot(v)) > p.motion_min_speed ** 2:
            return -v
        b = self.shoulder - self.position
        b[2] = 0.0
        return b

    def _add_retreat(self, t: float, extra: float) -> None:
        """A retreat submovement of length ``extra``: away from where the
        worker believes the robot is (:meth:`_threat_direction`, kept for the
        whole episode), never downwards (the hand pulls back, it does not dive
        into the table), biased towards the body, within reach."""
        p = self.p
        here = self.position
        fix_t = self._fix[0] if self._fix is not None else None
        if self._away is None or (fix_t is not None and fix_t != self._away_fix and t - fix_t <= p.fix_memory):
            self._away = self._threat_direction(t)  # once per episode, or on a newer visual fix
            self._away_fix = fix_t
        a = self._away.copy()
        a[2] = max(a[2], 0.0)
        na = float(np.linalg.norm(a))
        a = a / na if na > 1e-9 else np.array([0.0, 0.0, 1.0])
        b = self.shoulder - here
        b[2] = 0.0
        nb = float(np.linalg.norm(b))
        u = a + (p.body_bias * b / nb if nb > 1e-9 else 0.0)
        if p.direction_noise_deg > 0:
            u = u / float(np.linalg.norm(u)) + math.radians(p.direction_noise_deg) * self.rr.standard_normal(3)
        u = u / float(np.linalg.norm(u))
        end0 = self._planned_end()
        target = self._clamp_point(end0 + u * extra)
        D = target - end0
        dist = float(np.linalg.norm(D))
        if dist < 1e-4:
            return
        T = max(p.retreat_time_min, 1.875 * dist / p.retreat_peak_speed)
        self._subs.append(_Sub(t, T, D))
        self._last_move_end = max(self._last_move_end, t + T)


class CirclingWorker:
    """Experiment 1: a blindfolded worker goes around a static point keeping a
    constant distance, guided only by the rendered distance (a MODEL).

    Intermittent control (one decision per reaction time, then a minimum-jerk
    radial submovement): the worker aims for a light cue,
    ``circle_target_cue`` of the stroke. With nothing felt they step
    ``circle_search_step`` inwards (searching); with a felt cue they correct
    the radius by ``circle_gain`` x (felt cue - target), outwards when the
    cue is too strong. The walked radius diffuses a little and the believed
    centre wanders (Ornstein-Uhlenbeck); the believed centre starts off the
    true one by ``circle_centre_error`` (no hidden knowledge). Because the worker perceives and
    corrects in units of the felt cue, a longer rendering range (fewer mm of
    contact per cm of distance) makes the loop weaker in distance terms: the
    distance kept grows, and so does its spread -- the effect experiment 1
    measured.
    """

    def __init__(self, params: WorkerParams, centre: Sequence[float], r0: float, *,
                 rng: np.random.Generator) -> None:
        self.p = params
        # The worker walks around where it believes the point is (shown before
        # the blindfold, remembered with an error), never the true centre: the
        # display tells it only how close it is.
        true_c = np.asarray(centre, dtype=float)
        err = np.zeros(3)
        err[:2] = params.circle_centre_error * rng.standard_normal(2)
        self.c = true_c + err
        self.rng = rng
        self.r = float(r0)  # intended radius
        self.phi = float(rng.uniform(0.0, 2.0 * math.pi))
        self._drift = np.zeros(2)
        self._subs: list[tuple[float, float, float]] = []  # (t0, T, dr)
        self._pending: tuple[float, float] | None = None
        self.reactions = 0
        self.position = self._pos(0.0)

    def _pos(self, t: float) -> np.ndarray:
        r = self.r
        for t0, T, dr in self._subs:
            r += dr * min_jerk((t - t0) / T)
        r = max(0.005, r)
        return self.c + np.array([r * math.cos(self.phi) + self._drift[0],
                                  r * math.sin(self.phi) + self._drift[1], 0.0])

    def step(self, t: float, dt: float, percept: Percept | None) -> np.ndarray:
        p = self.p
        if self._pending is None and not self._subs:
            touching = percept is not None and percept.depth_mm >= p.touch_depth_mm and percept.position_mm > 0.0
            if touching:
                pos = percept.position_mm + p.position_noise_mm * float(self.rng.standard_normal())
                err = min(1.0, max(0.0, pos / STROKE_MM)) - p.circle_target_cue
                dr = p.circle_gain * err if abs(err) > p.circle_deadband else 0.0
            else:
                dr = -p.circle_search_step
            rt = _lognormal(self.rng, p.rt_tactile_median, p.rt_sigma, p.rt_tactile_min, p.rt_tactile_max)
            self._pending = (t + rt, dr)
        if self._pending is not None and t >= self._pending[0]:
            dr = self._pending[1]
            self._pending = None
            if dr != 0.0:
                T = max(p.retreat_time_min, 1.875 * abs(dr) / p.retreat_peak_speed)
                self._subs.append((t, T, dr))
                self.reactions += 1
        if p.circle_radial_noise > 0:
            self.r += p.circle_radial_noise * math.sqrt(dt) * float(self.rng.standard_normal())
        keep = []
        k = p.circle_centre_adapt
        for s in self._subs:
            if (t - s[0]) / s[1] >= 1.0:
                # Part of a correction is put down to a misplaced centre: a cue
                # too strong here means the point is nearer this side.
                u = np.array([math.cos(self.phi), math.sin(self.phi), 0.0])
                self.c = self.c + k * s[2] * u
                self.r += s[2] * (1.0 - k)
            else:
                keep.append(s)
        self._subs = keep
        r_now = max(0.02, float(np.linalg.norm(self.position[:2] - self.c[:2])))
        self.phi += p.circle_speed * dt / r_now
        a = math.exp(-dt / p.circle_drift_tau)
        self._drift = a * self._drift + p.circle_drift_sd * math.sqrt(1.0 - a * a) * self.rng.standard_normal(2)
        self.position = self._pos(t)
        return self.position
