"""Calibration as code: the worker model's calibrated parameters are FITTED
here, on declared training seeds, against declared targets (issue 23 §1).

Contract:

* the seed ranges are declared below, before any fit runs:
  :data:`TRAINING_SEEDS` (the fit sees only these) and :data:`HELD_OUT_SEEDS`
  (every table: demo, ``experiment 3``, the README); the two never overlap,
  and ``experiment 3`` refuses to tabulate training seeds;
* only the paper's WITHOUT-haptics condition is fitted
  (:data:`FIT_TARGETS`), so the with-haptics effect is a prediction;
* the search starts from :data:`FIT_START` inside :data:`FIT_BOUNDS`, never
  from the shipped values: a 3 x 3 grid around the start spanning the
  bounds, then grids of half the step around the best point so far
  (coarse-to-fine, ``FIT_LEVELS`` levels), every grid point's runs in one
  pool (``--jobs``);
* the loss is the mean squared log ratio of the training-seed mean to the
  target, over the four metrics;
* ``cohaptics experiment 3 --fit`` writes fit.json (parameters, seeds,
  targets, every evaluation, residuals, wall time); the shipped result is
  ``cohaptics/data/exp3_fit.json`` and :class:`WorkerParams`' defaults are
  its best point (a test checks they agree).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Sequence

import numpy as np

from .effects import PAPER_EXP3
from .scenarios import Exp3Scenario

__all__ = [
    "TRAINING_SEEDS",
    "HELD_OUT_SEEDS",
    "AUDIT_SEED_SETS",
    "FIT_TARGETS",
    "FIT_BOUNDS",
    "FIT_START",
    "FIT_LEVELS",
    "overlaps_training",
    "fit_loss",
    "coarse_to_fine",
    "run_fit",
]

TRAINING_SEEDS = range(100, 110)  # the fit's seeds, and only the fit's
HELD_OUT_SEEDS = range(2000, 2200)  # tables: demo / experiment 3 default to the start of this range
AUDIT_SEED_SETS = (range(300, 320), range(1000, 1020))  # the audit's sets (issue 23), reported as they come out

FIT_METRICS = ("min_distance_m", "share_under_d_at", "time_avoiding_s", "extra_path_m")
FIT_TARGETS = {k: PAPER_EXP3["without"][k] for k in FIT_METRICS}  # the paper's without-haptics row
# The without-haptics worker meets the robot only by seeing it: how close a
# seen TCP must come to be noticed, and how likely a notice is per approach.
FIT_BOUNDS = {"visual_notice_distance": (0.05, 0.35), "visual_notice_prob": (0.2, 1.0)}
FIT_START = {"visual_notice_distance": 0.20, "visual_notice_prob": 0.6}  # the centre of the bounds
FIT_LEVELS = 2  # 3 x 3 grid spanning the bounds, then one at half the step


def overlaps_training(seeds: Sequence[int]) -> list[int]:
    """The seeds among ``seeds`` that the fit trained on (tables refuse them)."""
    return [int(s) for s in seeds if int(s) in TRAINING_SEEDS]


def fit_loss(means: dict, targets: dict = FIT_TARGETS) -> tuple[float, dict]:
    """(mean squared log ratio, per-metric log residuals) of the seed means."""
    res = {}
    for k, target in targets.items():
        v = means.get(k, math.nan)
        res[k] = math.log(v / target) if (math.isfinite(v) and v > 0) else math.inf
    return float(np.mean([r * r for r in res.values()])), res


def _grid(centre: dict, step: dict, bounds: dict) -> list[dict]:
    names = sorted(centre)
    axes = [sorted({min(bounds[n][1], max(bounds[n][0], round(centre[n] + k * step[n], 6))) for k in (-1, 0, 1)})
            for n in names]
    return [dict(zip(names, combo)) for combo in np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(names), -1).T
            .tolist()]


def coarse_to_fine(evaluate: Callable[[list[dict]], list[float]], start: dict = FIT_START,
                   bounds: dict = FIT_BOUNDS, levels: int = FIT_LEVELS) -> tuple[dict, list[tuple[dict, float]]]:
    """Minimise ``evaluate`` (a batch of points -> their losses): a 3 x 3
    grid around ``start`` with steps of half the bounds' width, then grids
    of half the previous step around the best point. Returns (best point,
    every (point, loss) evaluated)."""
    step = {n: (hi - lo) / 2.0 for n, (lo, hi) in bounds.items()}
    best, seen = dict(start), {}
    for _ in range(levels):
        todo = [p for p in _grid(best, step, bounds) if tuple(sorted(p.items())) not in seen]
        for p, loss in zip(todo, evaluate(todo)):
            seen[tuple(sorted(p.items()))] = loss
        best = dict(min(seen.items(), key=lambda kv: (kv[1], kv[0]))[0])
        step = {n: s / 2.0 for n, s in step.items()}
    return best, [(dict(k), v) for k, v in seen.items()]


def _without_means(traces: list, seeds: Sequence[int], scn: Exp3Scenario, ref_path: float) -> dict:
    from .metrics import _robot_run_metrics

    ms = [_robot_run_metrics(tr, scn.log_hz, scn.apf.d_at, scn.render.window_far, ref_path) for tr in traces]
    return {k: float(np.nanmean([m[k] for m in ms])) for k in FIT_METRICS}


def run_fit(seeds: Sequence[int] = TRAINING_SEEDS, *, jobs: int = 1, scenario: Exp3Scenario | None = None,
            levels: int = FIT_LEVELS, progress: bool = False) -> dict:
    """The fit (see the module docstring); returns what fit.json holds."""
    from .metrics import _robot_run_metrics
    from .runner import Progress, run_jobs

    seeds = [int(s) for s in seeds]
    held = [s for s in seeds if s in HELD_OUT_SEEDS]
    if held:
        raise ValueError("the fit may not use held-out seeds (%s)" % held[:5])
    base = scenario or Exp3Scenario()
    wall0 = time.perf_counter()
    ref = run_jobs([(3, "none", seeds[0], base)], 1)[0]
    ref_path = _robot_run_metrics(ref, base.log_hz, base.apf.d_at, base.render.window_far, None)["path_m"]
    evaluations: list[dict] = []

    def evaluate(points: list[dict]) -> list[float]:
        scns = [base.replace(worker=base.worker.replace(**p)) for p in points]
        plan = [(3, "without", s, scn) for scn in scns for s in seeds]
        bar = Progress(120.0 * len(plan), "fit", enabled=progress)
        traces = run_jobs(plan, jobs, bar)
        bar.close()
        out = []
        for i, p in enumerate(points):
            means = _without_means(traces[i * len(seeds):(i + 1) * len(seeds)], seeds, base, ref_path)
            loss, res = fit_loss(means)
            evaluations.append({"params": p, "means": means, "log_residuals": res, "loss": loss})
            out.append(loss)
        return out

    best, _ = coarse_to_fine(evaluate, FIT_START, FIT_BOUNDS, levels)
    best_eval = min((e for e in evaluations if e["params"] == best), key=lambda e: e["loss"])
    return {"fitted_condition": "without", "training_seeds": [seeds[0], seeds[-1]],
            "held_out_seeds": [HELD_OUT_SEEDS.start, HELD_OUT_SEEDS.stop - 1],
            "targets": FIT_TARGETS, "bounds": FIT_BOUNDS, "start": FIT_START, "levels": levels,
            "loss": "mean over the four metrics of log(training mean / target)^2",
            "best": best, "best_means": best_eval["means"], "residuals": best_eval["log_residuals"],
            "best_loss": best_eval["loss"], "evaluations": evaluations, "reference_path_m": ref_path,
            "wall_s": time.perf_counter() - wall0, "jobs": jobs}
