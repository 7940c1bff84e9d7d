"""Experiment 4 (beyond the paper): ISO/TS 15066 speed and separation
monitoring against the paper's APF, with and without haptics, in the same
cell, robot task and worker model as experiment 3.

Conditions: ``ssm`` (the position controller under the SSM layer: slows
down and stops, never bends the path), ``apf`` (the paper's controller),
``apf+haptics``, ``ssm+haptics`` (the display takes its mode from the
distance: slide beyond d_AT, one motor inside d_AT, both inside d_ACT), and
``apf+ssm+haptics`` (the SSM layer as an outer safety layer around the APF).

Safety: minimum distance, time in separation violation (the robot moving
while the separation is below S_p for its actual speed), time the robot was
halted by safety (SSM stop, FDCM). Productivity: task time and robot idle
time beyond the no-worker run's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from cohaptics.control.ssm import SSMConfig, SSMLayer, protective_distance

from .metrics import path_length, summarize
from .runner import DT, Progress, RunSpec, RunTrace, _robot_loop, open_device, run_exp3, run_jobs, seed_streams
from .scenarios import Exp3Scenario, collab_waypoints, collab_worker_task
from .worker import TaskWorker

__all__ = ["CONDITIONS", "Exp4Scenario", "run_exp4", "exp4_run_metrics", "run_experiment4"]

CONDITIONS = ("ssm", "apf", "apf+haptics", "ssm+haptics", "apf+ssm+haptics")
IDLE_SPEED = 0.005  # m/s: slower than this the robot counts as idle
VIOLATION_TOL = 0.001  # m: numerical slack of the S_p comparison


@dataclass(frozen=True)
class Exp4Scenario:
    """Experiment 3's cell and worker, plus the SSM parameters."""

    exp3: Exp3Scenario = field(default_factory=lambda: Exp3Scenario())
    ssm: SSMConfig = field(default_factory=SSMConfig)

    @property
    def worker(self):
        return self.exp3.worker

    def replace(self, **kw: Any) -> "Exp4Scenario":
        return replace(self, **kw)


def run_exp4(condition: str, seed: int = 0, scenario: Exp4Scenario | None = None) -> RunTrace:
    """One run of experiment 4 (``none`` = no worker, the reference)."""
    scn = scenario or Exp4Scenario()
    if condition == "none":
        return run_exp3("none", seed, scn.exp3)
    if condition not in CONDITIONS:
        raise ValueError("experiment 4 condition must be one of %s, got %r" % (", ".join(CONDITIONS), condition))
    e3 = scn.exp3
    rng_task, rng_react, rng_tracker, _ = seed_streams(seed)  # the same streams as experiment 3
    worker = TaskWorker(e3.worker, collab_worker_task(), feedback=condition.endswith("+haptics"),
                        rng_task=rng_task, rng_react=rng_react)
    ssm_on = "ssm" in condition
    dev = open_device("in-process")
    try:
        spec = RunSpec("exp4", condition, seed, e3.apf, e3.render, e3.cell.home, collab_waypoints(e3.cell, e3.objects),
                       e3.v_ref, e3.max_time, settle=0.0, tracker_noise=e3.tracker_noise,
                       position_only=condition.startswith("ssm"))
        return _robot_loop(spec, worker, dev, rng_tracker, ssm=SSMLayer(scn.ssm) if ssm_on else None)
    finally:
        dev.close()


def _sp_vec(v: np.ndarray, cfg: SSMConfig) -> np.ndarray:
    """S_p for an array of robot speeds (same formula as ssm.separation_terms)."""
    t_s = v / cfg.a_stop
    return (cfg.v_human * (cfg.t_reaction + t_s) + v * cfg.t_reaction + v * v / (2.0 * cfg.a_stop)
            + cfg.intrusion + cfg.z_human + cfg.z_robot)


def exp4_run_metrics(tr: RunTrace, cfg: SSMConfig, ref: dict | None = None) -> dict:
    """Safety and productivity of one run from its full-rate trace."""
    # the speed the robot moved at after the decision of step k (d[k] is what that decision saw)
    v = np.zeros(tr.n)
    if tr.n > 1:
        v[:-1] = np.linalg.norm(np.diff(tr.tcp, axis=0), axis=1) / DT
    d = np.asarray(tr.d, float)
    moving = v > IDLE_SPEED
    viol = moving & np.isfinite(d) & (d < _sp_vec(v, cfg) - VIOLATION_TOL)
    idle = float(np.count_nonzero(~moving) * DT)
    fin = d[np.isfinite(d)]
    path = path_length(tr.tcp)
    m = {
        "min_distance_m": float(fin.min()) if fin.size else math.nan,
        "violation_s": float(np.count_nonzero(viol) * DT),
        "violation_episodes": int(np.count_nonzero(viol[1:] & ~viol[:-1]) + int(viol[0])) if tr.n else 0,
        "halted_s": float(np.count_nonzero(np.isin(tr.branch, (3, 4))) * DT),
        "task_time_s": float(tr.task_time),
        "idle_s": idle,
        "path_m": path,
        "completed": bool(tr.completed),
    }
    if ref is not None:
        m["idle_extra_s"] = idle - ref["idle_s"]
        m["extra_path_m"] = path - ref["path_m"]
        m["task_time_extra_s"] = m["task_time_s"] - ref["task_time_s"]
    m["worker"] = dict(tr.info)
    return m


KEYS = ("min_distance_m", "violation_s", "violation_episodes", "halted_s", "task_time_s", "task_time_extra_s",
        "idle_extra_s", "extra_path_m")


def run_experiment4(seeds: Sequence[int] = (0,), *, scenario: Exp4Scenario | None = None, jobs: int = 1,
                    progress: bool = True) -> dict:
    """All conditions for every seed; per-seed metrics and summaries."""
    scn = scenario or Exp4Scenario()
    seeds = [int(s) for s in seeds]
    plan = [(4, "none", seeds[0], scn)] + [(4, c, s, scn) for s in seeds for c in CONDITIONS]
    bar = Progress(100.0 * len(plan), "exp4", enabled=progress)
    traces = run_jobs(plan, jobs, bar)
    bar.close()
    ref = exp4_run_metrics(traces[0], scn.ssm)
    runs = []
    i = 1
    for s in seeds:
        row = {"seed": s}
        for c in CONDITIONS:
            row[c] = exp4_run_metrics(traces[i], scn.ssm, ref)
            i += 1
        runs.append(row)
    summary = {c: {k: summarize([r[c][k] for r in runs]) for k in KEYS} for c in CONDITIONS}
    return {"experiment": 4, "seeds": seeds, "conditions": list(CONDITIONS), "no_worker": ref, "runs": runs,
            "summary": summary, "ssm": scn.ssm.to_dict(), "sp0_m": protective_distance(0.0, scn.ssm),
            "first_traces": {c: traces[1 + j] for j, c in enumerate(CONDITIONS)}}
