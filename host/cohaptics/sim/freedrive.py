"""Free drive exercised (``cohaptics experiment 2 --free-drive``): the worker
takes hold of the arm on purpose, so the hand comes inside d_ACT, the
controller enters FDCM (robot stopped, hand-guidable), the display plays the
critical cue (both motors), and the worker pushes the arm through the robot
back-end's ``guide()`` before letting go; the robot then resumes its A -> B
move. A MODEL of the worker (reaches are minimum-jerk, reaction times
log-normal), not a human.

Conditions: ``with`` (the worker starts pushing once it feels the FDCM cue,
after a tactile reaction time) and ``without`` (no display: it pushes once it
sees the arm has stopped, after a visual reaction time). Seeing the TCP is
legitimate here: the worker looks at the arm it means to grab.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cohaptics.control.apf import BRANCH_CODES

from .metrics import path_length, summarize
from .runner import DT, RunSpec, RunTrace, _robot_loop, open_device, seed_streams
from .scenarios import Exp2Scenario, Waypoint
from .worker import Percept, WorkerParams, _lognormal, min_jerk

__all__ = ["FreeDriveScenario", "GuidingWorker", "run_freedrive", "freedrive_metrics", "freedrive_table"]

FDCM = BRANCH_CODES["fdcm"]


@dataclass(frozen=True)
class FreeDriveScenario:
    """Experiment 2's A -> B move; the hand waits beside the path and grabs
    the TCP when it comes within ``grab_distance``."""

    exp2: Exp2Scenario = field(default_factory=Exp2Scenario)
    rest_offset: tuple = (-0.25, 0.0, -0.05)  # where the hand waits, from the path's midpoint
    grab_distance: float = 0.45  # m: the worker reaches for the TCP when it is this close
    grip_offset: tuple = (-0.05, 0.0, 0.0)  # where the hand ends up, from the TCP (inside d_ACT)
    reach_time: float = 0.8  # s
    push: tuple = (0.0, 0.0, 0.10)  # m, how far the worker moves the arm (up, out of its way)
    push_time: float = 1.5  # s
    release: tuple = (-0.30, 0.0, 0.0)  # m, the hand withdraws after the push
    release_time: float = 0.8  # s
    max_time: float = 40.0

    @property
    def worker(self) -> WorkerParams:
        return self.exp2.worker

    def replace(self, **kw: Any) -> "FreeDriveScenario":
        return replace(self, **kw)


class GuidingWorker:
    """Wait -> reach for the TCP -> (FDCM cue felt / arm seen stopped) ->
    push -> release -> wait. ``push_velocity()`` is the hand's velocity while
    pushing (the runner moves the arm with it through ``guide()``)."""

    def __init__(self, scn: FreeDriveScenario, *, feedback: bool, rng: np.random.Generator) -> None:
        self.s = scn
        self.p = scn.worker
        self.feedback = feedback
        self.rng = rng
        e2 = scn.exp2
        self.shoulder = np.asarray(e2.shoulder, float)
        self.position = e2.hand + np.asarray(scn.rest_offset, float)
        self.phase = "wait"
        self._from = self.position.copy()
        self._to = self.position.copy()
        self._t0, self._T = 0.0, 0.0
        self._cue_at: float | None = None
        self._vel = np.zeros(3)
        self.reactions = 0
        self.visual_reactions = 0
        self.felt_time = 0.0
        self.suspended_time = 0.0
        self.reaction_times: list[float] = []
        self.events: dict = {}

    def _move(self, t: float, to: np.ndarray, T: float, phase: str) -> None:
        self._from, self._to = self.position.copy(), np.asarray(to, float)
        self._t0, self._T = t, T
        self.phase = phase
        self.events.setdefault(phase, t)

    def _cue(self, t: float, percept: Percept | None, tcp: np.ndarray, last: np.ndarray | None) -> bool:
        """The push trigger: both motors felt (with) or the arm seen still (without)."""
        if self.feedback:
            felt = percept is not None and percept.m1 > self.p.vib_detect_duty and percept.m2 > self.p.vib_detect_duty
            if felt:
                self.felt_time += DT
            return felt
        return last is not None and float(np.linalg.norm(tcp - last)) / DT < 0.002

    def step(self, t: float, dt: float, percept: Percept | None, tcp: np.ndarray | None) -> np.ndarray:
        s = self.s
        tcp = np.asarray(tcp, float)
        last, self._last_tcp = getattr(self, "_last_tcp", None), tcp.copy()
        if self.phase == "wait" and float(np.linalg.norm(tcp - self.position)) < s.grab_distance \
                and "reach" not in self.events:
            self._move(t, tcp + np.asarray(s.grip_offset), s.reach_time, "reach")
        elif self.phase == "hold":
            if self._cue_at is None and self._cue(t, percept, tcp, last):
                rt = (_lognormal(self.rng, self.p.rt_tactile_median, self.p.rt_sigma, self.p.rt_tactile_min,
                                 self.p.rt_tactile_max) if self.feedback else
                      _lognormal(self.rng, self.p.rt_visual_median, self.p.rt_sigma, self.p.rt_visual_min,
                                 self.p.rt_visual_max))
                self._cue_at = t + rt
                self.reaction_times.append(rt)
                self.events["cue"] = t
            if self._cue_at is not None and t >= self._cue_at:
                self.reactions += 1
                self._move(t, self.position + np.asarray(s.push), s.push_time, "push")
        grip = tcp + np.asarray(s.grip_offset)
        if self.phase == "reach":
            self._to = grip  # a visually guided reach: it aims at where the arm is now
        elif self.phase == "hold" and self._cue_at is None:
            self._T = 0.0
            self.position = grip.copy() if float(np.linalg.norm(grip - self.position)) < 0.05 else self.position
        if self._T > 0.0:
            tau = (t - self._t0) / self._T
            new = self._from + (self._to - self._from) * min_jerk(tau)
            if tau >= 1.0:
                self._T = 0.0
                if self.phase == "reach":
                    self.phase = "hold"
                    self.events["hold"] = t
                elif self.phase == "push":
                    self._move(t, new + np.asarray(s.release), s.release_time, "release")
                elif self.phase == "release":
                    self.phase = "done"
                    self.events["done"] = t
        else:
            new = self.position
        self._vel = (new - self.position) / dt if dt > 0 else np.zeros(3)
        self.position = np.asarray(new, float).copy()
        return self.position

    def push_velocity(self) -> np.ndarray | None:
        return self._vel.copy() if self.phase == "push" else None


def run_freedrive(condition: str, seed: int = 0, scenario: FreeDriveScenario | None = None) -> RunTrace:
    """One run (``with`` / ``without`` the display)."""
    if condition not in ("with", "without"):
        raise ValueError("free-drive condition must be with or without, got %r" % (condition,))
    scn = scenario or FreeDriveScenario()
    e2 = scn.exp2
    _, rng_react, rng_tracker, _ = seed_streams(seed)
    worker = GuidingWorker(scn, feedback=condition == "with", rng=rng_react)
    dev = open_device("in-process")
    try:
        spec = RunSpec("freedrive", condition, seed, e2.apf, e2.render, e2.A, [Waypoint(tuple(e2.B), 0.0, True, 1, "B")],
                       e2.v_ref, scn.max_time, settle=e2.settle, tracker_noise=e2.tracker_noise)
        tr = _robot_loop(spec, worker, dev, rng_tracker)
    finally:
        dev.close()
    tr.info["events"] = dict(worker.events)
    return tr


def freedrive_metrics(tr: RunTrace) -> dict:
    """FDCM reached and left, the cue the device played in it, the push."""
    fd = tr.branch == FDCM
    n_fd = int(np.count_nonzero(fd))
    entries = int(np.count_nonzero(fd[1:] & ~fd[:-1]) + int(fd[0])) if tr.n else 0
    first = float(tr.t[np.argmax(fd)]) if n_fd else math.nan
    both = fd & (tr.r_m1 >= 70) & (tr.r_m2 >= 70)
    ev = tr.info.get("events", {})
    guided = path_length(tr.tcp[fd]) if n_fd > 1 else 0.0
    return {"reached_fdcm": n_fd > 0, "fdcm_entries": entries, "time_in_fdcm_s": n_fd * DT,
            "first_fdcm_t_s": first, "min_distance_m": float(np.nanmin(tr.d[np.isfinite(tr.d)])),
            "critical_cue_share_in_fdcm": float(np.count_nonzero(both) / n_fd) if n_fd else math.nan,
            "motor_duty_in_fdcm": [float(np.median(tr.r_m1[fd])), float(np.median(tr.r_m2[fd]))] if n_fd else None,
            "push_reaction_s": (ev["push"] - ev["cue"]) if "push" in ev and "cue" in ev else math.nan,
            "fdcm_to_push_s": (ev["push"] - first) if "push" in ev and n_fd else math.nan,
            "tcp_moved_in_fdcm_m": guided, "completed": bool(tr.completed), "task_time_s": float(tr.task_time)}


KEYS = ("time_in_fdcm_s", "fdcm_entries", "min_distance_m", "critical_cue_share_in_fdcm", "fdcm_to_push_s",
        "tcp_moved_in_fdcm_m", "task_time_s")


def run_freedrive_experiment(seeds=(0,), *, scenario: FreeDriveScenario | None = None, jobs: int = 1) -> dict:
    from .runner import run_jobs

    scn = scenario or FreeDriveScenario()
    seeds = [int(s) for s in seeds]
    plan = [(21, c, s, scn) for s in seeds for c in ("without", "with")]
    traces = run_jobs(plan, jobs)
    runs = []
    for i, s in enumerate(seeds):
        runs.append({"seed": s, "without": freedrive_metrics(traces[2 * i]), "with": freedrive_metrics(traces[2 * i + 1])})
    summary = {c: {k: summarize([r[c][k] for r in runs]) for k in KEYS} for c in ("without", "with")}
    return {"seeds": seeds, "runs": runs, "summary": summary,
            "reached_fdcm_share": {c: float(np.mean([r[c]["reached_fdcm"] for r in runs])) for c in ("without", "with")},
            "first": {"without": traces[0], "with": traces[1]}}


def freedrive_table(m: dict) -> str:
    from .report import BANNER

    rows = (("time in FDCM", "time_in_fdcm_s", "s", 1.0, 2), ("FDCM entries", "fdcm_entries", "", 1.0, 1),
            ("minimum distance", "min_distance_m", "cm", 100.0, 1),
            ("both motors >= 70 % while in FDCM", "critical_cue_share_in_fdcm", "%", 100.0, 0),
            ("FDCM entry -> push starts", "fdcm_to_push_s", "s", 1.0, 2),
            ("TCP moved by hand in FDCM", "tcp_moved_in_fdcm_m", "cm", 100.0, 1),
            ("time A -> B", "task_time_s", "s", 1.0, 2))
    w = 36
    lines = ["CoHaptics free drive exercised: the worker grabs the arm, FDCM, guide(), release", BANNER,
             "seeds %s" % (m["seeds"],), "", "%-*s %18s %18s" % (w, "metric", "without display", "with display"),
             "-" * (w + 38)]
    for label, key, unit, sc, dg in rows:
        cells = []
        for c in ("without", "with"):
            st = m["summary"][c][key]
            txt = "-" if st["n"] == 0 else ("%." + str(dg) + "f") % (st["mean"] * sc)
            if st["n"] > 1:
                txt += (" +- %." + str(dg) + "f") % (st["sd"] * sc)
            cells.append(txt + (" " + unit if unit and st["n"] else ""))
        lines.append("%-*s %18s %18s" % (w, label, cells[0], cells[1]))
    lines.append("%-*s %18.0f%% %17.0f%%" % (w, "runs that reached FDCM", 100 * m["reached_fdcm_share"]["without"],
                                            100 * m["reached_fdcm_share"]["with"]))
    return "\n".join(lines)
