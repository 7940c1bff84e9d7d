"""The paper's metrics, computed from logged traces, and the statistics used
to compare conditions over seeds.

All functions are pure and take plain numpy arrays, so they can be checked
against synthetic traces with known answers. Branch codes are those of
:data:`BRANCH_CODES` (position 0, collision_I 1, collision_II 2, fdcm 3,
protective_stop 4).

Our reading of the paper's definitions (the paper does not spell them out):

* **minimum distance**: the smallest robot-hand distance d_RO in the log;
* **share under d_AT**: of the logged samples with d_RO below the 40 cm at
  which the display starts rendering (the samples of the paper's histogram),
  the fraction below d_AT = 30 cm; the share among *all* samples is reported
  too;
* **time avoiding**: time the controller spent in collision controller I or
  II; time in FDCM separately;
* **extra path**: TCP path length with the worker minus the path of the same
  task without any worker;
* **task time**: from start until the robot reached its last via-point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from cohaptics.control.apf import BRANCH_CODES, BRANCH_NAMES  # beside Branch; re-exported for the metrics' readers

from .effects import PAPER_EXP3, P_VALUE_NOTE, exp1_per_seed_claims, exp3_effects, exp3_per_seed_claims

__all__ = [
    "BRANCH_CODES",
    "BRANCH_NAMES",
    "AVOID_CODES",
    "path_length",
    "min_distance",
    "share_under",
    "time_in",
    "median_iqr",
    "collab_metrics",
    "summarize",
    "sign_test",
    "wilcoxon_signed_rank",
    "PairedTest",
    "paired_test",
    "PAPER_EXP3",
    "experiment_metrics",
    "exp1_metrics",
]

AVOID_CODES = (1, 2)


def path_length(xyz: np.ndarray) -> float:
    """Length of a polyline of points (N, 3), m."""
    xyz = np.asarray(xyz, dtype=float)
    if len(xyz) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(xyz, axis=0), axis=1)))


def min_distance(d: np.ndarray) -> float:
    """Smallest finite distance (nan if there is none)."""
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d)]
    return float(d.min()) if d.size else math.nan


def share_under(d: np.ndarray, threshold: float, within: float | None = None) -> float:
    """Fraction of samples with d < threshold, among the samples with
    d < within (all finite samples if within is None). nan if none."""
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d)]
    if within is not None:
        d = d[d < within]
    if d.size == 0:
        return math.nan
    return float(np.count_nonzero(d < threshold) / d.size)


def time_in(branch: np.ndarray, codes: Iterable[int], dt: float) -> float:
    """Time (s) spent in the given branch codes, each sample lasting dt."""
    b = np.asarray(branch)
    return float(np.count_nonzero(np.isin(b, list(codes))) * dt)


def median_iqr(x: np.ndarray) -> tuple[float, float, float, float]:
    """(median, IQR, q1, q3) of the finite values (linear interpolation)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan,) * 4
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return float(med), float(q3 - q1), float(q1), float(q3)


def collab_metrics(t: np.ndarray, tcp: np.ndarray, d: np.ndarray, branch: np.ndarray, *, d_at: float,
                   window_far: float = 0.40, task_time: float = math.nan,
                   reference_path: float | None = None) -> dict:
    """Metrics of one run of experiment 3 (or 2) from its log.

    t (N,) s, tcp (N, 3) m, d (N,) m (inf/nan without a worker), branch (N,)
    codes. dt of the log is taken from t. reference_path: the no-worker
    path, for the extra path."""
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    path = path_length(tcp)
    out = {
        "min_distance_m": min_distance(d),
        "share_under_d_at": share_under(d, d_at, window_far),
        "share_under_d_at_all_samples": share_under(d, d_at),
        "samples_under_window": int(np.count_nonzero(np.asarray(d, float) < window_far)),
        "samples": int(len(t)),
        "time_avoiding_s": time_in(branch, AVOID_CODES, dt),
        "time_collision_I_s": time_in(branch, (1,), dt),
        "time_collision_II_s": time_in(branch, (2,), dt),
        "time_fdcm_s": time_in(branch, (3,), dt),
        "time_protective_stop_s": time_in(branch, (4,), dt),
        "path_m": path,
        "task_time_s": float(task_time),
    }
    out["extra_path_m"] = path - reference_path if reference_path is not None else math.nan
    return out


def summarize(values: Sequence[float]) -> dict:
    """mean, sd (ddof=1), min, max, n of finite values."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": math.nan, "sd": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "min": float(x.min()), "max": float(x.max()), "n": int(x.size)}


# --- paired statistics (no scipy) ------------------------------------------------------


def _binom_tail_ge(k: int, n: int) -> float:
    """P(X >= k), X ~ Binomial(n, 1/2), exact."""
    return float(sum(math.comb(n, i) for i in range(k, n + 1)) / 2.0 ** n)


def sign_test(diffs: Sequence[float]) -> tuple[int, int, float]:
    """One-sided exact sign test of H1 "differences tend to be > 0".

    Zeros are dropped. Returns (positives, n used, p-value)."""
    d = np.asarray(diffs, dtype=float)
    d = d[np.isfinite(d) & (d != 0.0)]
    n = int(d.size)
    k = int(np.count_nonzero(d > 0))
    return k, n, (_binom_tail_ge(k, n) if n else 1.0)


def wilcoxon_signed_rank(diffs: Sequence[float]) -> tuple[float, int, float]:
    """One-sided Wilcoxon signed-rank test of H1 "differences tend to be > 0".

    Zeros dropped, ties get average ranks. Exact null distribution (by
    enumeration over integer doubled ranks, which handles average ranks of
    ties) for n <= 50, else the normal approximation with tie correction.
    Returns (W+, n used, p-value)."""
    d = np.asarray(diffs, dtype=float)
    d = d[np.isfinite(d) & (d != 0.0)]
    n = int(d.size)
    if n == 0:
        return 0.0, 0, 1.0
    a = np.abs(d)
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(n)
    i = 0
    sa = a[order]
    while i < n:
        j = i
        while j + 1 < n and sa[j + 1] == sa[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    w_plus = float(ranks[d > 0].sum())
    if n <= 50:
        # doubled ranks are integers even with ties (average of integers).
        r2 = np.rint(ranks * 2).astype(int)
        total = int(r2.sum())
        counts = np.zeros(total + 1, dtype=float)
        counts[0] = 1.0
        for r in r2:
            counts[r:] = counts[r:] + counts[:-r].copy()
        probs = counts / counts.sum()
        k = int(round(w_plus * 2))
        return w_plus, n, float(probs[k:].sum())
    mu = n * (n + 1) / 4.0
    _, tc = np.unique(a, return_counts=True)
    var = n * (n + 1) * (2 * n + 1) / 24.0 - float(np.sum(tc ** 3 - tc)) / 48.0
    z = (w_plus - mu - 0.5) / math.sqrt(var)
    return w_plus, n, 0.5 * math.erfc(z / math.sqrt(2.0))


@dataclass(frozen=True)
class PairedTest:
    """Result of a paired one-sided comparison 'b > a' over seeds."""

    metric: str
    n: int
    improved: int  # pairs where b - a > 0 (in the tested direction)
    sign_p: float
    wilcoxon_w: float
    wilcoxon_p: float
    mean_diff: float
    alpha: float

    @property
    def significant(self) -> bool:
        return self.sign_p < self.alpha and self.wilcoxon_p < self.alpha


def paired_test(metric: str, a: Sequence[float], b: Sequence[float], *, larger_is_better: bool = True,
                alpha: float = 0.01) -> PairedTest:
    """Test whether condition b beats condition a on paired runs (same seeds):
    H1 is b > a (or b < a when larger_is_better is False)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    diff = (b - a) if larger_is_better else (a - b)
    k, n, p_sign = sign_test(diff)
    w, _, p_w = wilcoxon_signed_rank(diff)
    return PairedTest(metric, n, k, p_sign, w, p_w, float(np.nanmean(b - a)), alpha)


# --- per experiment ---------------------------------------------------------------------------

# The paper's numbers (one trial per condition) live in effects.py, with the effect sizes.

EXP3_KEYS = ("min_distance_m", "share_under_d_at", "share_under_d_at_all_samples", "samples_under_window",
             "time_avoiding_s", "time_collision_I_s", "time_collision_II_s", "time_fdcm_s", "extra_path_m",
             "path_m", "task_time_s")
EXP2_KEYS = ("min_distance_m", "time_avoiding_s", "time_fdcm_s", "extra_path_m", "path_m", "task_time_s")

# Paired tests reported when there are several seeds: (metric, larger is better).
PAIRED = (("min_distance_m", True), ("time_avoiding_s", False), ("share_under_d_at", False), ("extra_path_m", False))


def _robot_run_metrics(tr, hz: float, d_at: float, window: float, ref_path: float | None) -> dict:
    log = tr.log(hz)
    m = collab_metrics(log["t"], log["tcp"], log["d"], log["branch"], d_at=d_at, window_far=window,
                       task_time=tr.task_time, reference_path=ref_path)
    m["completed"] = bool(tr.completed)
    m["worker"] = dict(tr.info)
    m["frames_sent"] = int(tr.frames_sent)
    m["device_errors"] = int(tr.device_errors)
    return m


def _robot_experiment(number: int, traces: dict, seeds: Sequence[int], scn, conds: tuple, keys: tuple) -> dict:
    d_at = scn.apf.d_at
    window = scn.render.window_far
    ref = traces[("none", seeds[0])]
    ref_m = _robot_run_metrics(ref, scn.log_hz, d_at, window, None)
    ref_path = ref_m["path_m"]
    runs = []
    for s in seeds:
        row = {"seed": int(s)}
        for c in conds:
            row[c] = _robot_run_metrics(traces[(c, s)], scn.log_hz, d_at, window, ref_path)
        runs.append(row)
    summary = {c: {k: summarize([r[c][k] for r in runs]) for k in keys} for c in conds}
    out = {
        "experiment": number,
        "seeds": [int(s) for s in seeds],
        "log_hz": scn.log_hz,
        "d_at_m": d_at,
        "window_m": window,
        "no_worker": {"path_m": ref_path, "task_time_s": ref_m["task_time_s"], "completed": ref_m["completed"]},
        "runs": runs,
        "summary": summary,
    }
    a, b = conds
    if len(seeds) >= 2:
        tests = []
        for k, larger in PAIRED:
            if k not in keys:
                continue
            pt = paired_test(k, [r[a][k] for r in runs], [r[b][k] for r in runs], larger_is_better=larger)
            tests.append({"metric": k, "direction": "%s %s" % (b, ">" if larger else "<") + " " + a, "n": pt.n,
                          "pairs_improved": pt.improved, "sign_test_p": pt.sign_p, "wilcoxon_w_plus": pt.wilcoxon_w,
                          "wilcoxon_p": pt.wilcoxon_p, "mean_difference": pt.mean_diff, "alpha": pt.alpha,
                          "significant": pt.significant})
        out["paired_tests"] = tests
    return out


def exp1_metrics(traces: dict, seeds: Sequence[int], scn) -> dict:
    """Median, IQR and min of the distance per rendering range, per seed and
    averaged; whether the paper's orderings (medians and IQRs increasing with
    the range) hold."""
    runs = []
    for s in seeds:
        row = {"seed": int(s), "cases": []}
        for i, d_sr in enumerate(scn.ranges):
            log = traces[(d_sr, s)].log(scn.log_hz)
            med, iqr, q1, q3 = median_iqr(log["d"])
            row["cases"].append({"case": i + 1, "d_sr_m": d_sr, "median_m": med, "iqr_m": iqr, "q1_m": q1, "q3_m": q3,
                                 "min_m": min_distance(log["d"]), "reactions": traces[(d_sr, s)].info.get("reactions")})
        meds = [c["median_m"] for c in row["cases"]]
        iqrs = [c["iqr_m"] for c in row["cases"]]
        row["medians_increasing"] = bool(all(x < y for x, y in zip(meds[:-1], meds[1:])))
        row["iqrs_increasing"] = bool(all(x < y for x, y in zip(iqrs[:-1], iqrs[1:])))
        runs.append(row)
    summary = []
    for i, d_sr in enumerate(scn.ranges):
        summary.append({"case": i + 1, "d_sr_m": d_sr,
                        "median_m": summarize([r["cases"][i]["median_m"] for r in runs]),
                        "iqr_m": summarize([r["cases"][i]["iqr_m"] for r in runs]),
                        "min_m": summarize([r["cases"][i]["min_m"] for r in runs])})
    return {
        "experiment": 1,
        "seeds": [int(s) for s in seeds],
        "duration_s": scn.duration,
        "runs": runs,
        "summary": summary,
        "medians_increasing_share": float(np.mean([r["medians_increasing"] for r in runs])),
        "iqrs_increasing_share": float(np.mean([r["iqrs_increasing"] for r in runs])),
        "paper": "median(case1) < ... < median(case4); IQR(case1) < ... < IQR(case4); case 4 never below 0.1 m",
        "per_seed_claims": exp1_per_seed_claims(runs),
    }


def experiment_metrics(number: int, traces: dict, seeds: Sequence[int], scn) -> dict:
    """Metrics of a whole experiment from its traces, keyed (condition, seed)
    (experiment 1: (d_SR, seed))."""
    if number == 3:
        out = _robot_experiment(3, traces, seeds, scn, ("without", "with"), EXP3_KEYS)
        out["paper"] = PAPER_EXP3
        out["effects"] = exp3_effects(out["summary"])
        out["whole_body"] = {c: summarize([r[c]["worker"].get("whole_body", {}).get("not_tcp_share", math.nan)
                                           for r in out["runs"]]) for c in ("without", "with")}
        out["per_seed_claims"] = exp3_per_seed_claims(out["runs"])
        out["p_value_note"] = P_VALUE_NOTE
        return out
    if number == 2:
        return _robot_experiment(2, traces, seeds, scn, ("static", "with"), EXP2_KEYS)
    return exp1_metrics(traces, seeds, scn)
