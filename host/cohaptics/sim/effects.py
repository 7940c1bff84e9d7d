"""Effect sizes: how far the simulation's magnitudes agree with the paper's.

The direction of an effect is the weak test: the worker model is built so
that a felt cue makes the hand move away, so "with haptics the hand stays
farther away" is close to structural. What a reader needs is the size: for
each metric the change with haptics (delta = with - without), the paper's
delta, and the ratio sim / paper per condition and for the effect. A ratio
outside [1/2, 2] (or of the wrong sign) is marked **not reproduced**.

The paper reports one trial of one person per condition; its per-trial
claims (e.g. "in case 4 the user never came within 0.1 m") are checked per
seed, not on the mean. Paired p-values over seeds measure only the seed noise
of the model, not how likely a person would show the effect.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = [
    "RATIO_BAND",
    "EFFECT_METRICS",
    "PAPER_EXP3",
    "PAPER_RELATIVE",
    "ratio",
    "verdict",
    "exp3_effects",
    "exp3_per_seed_claims",
    "exp1_per_seed_claims",
    "DIRECTION_GOAL",
    "bootstrap_effects",
    "power_analysis",
    "CALIBRATED",
    "STRUCTURAL",
    "P_VALUE_NOTE",
]

RATIO_BAND = (0.5, 2.0)
DIRECTION_GOAL = 0.70  # issue 23 §7: the paper's direction in at least this share of seeds, per metric
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 23  # the bootstrap's own generator: intervals are reproducible

# The paper's experiment-3 numbers (one trial per condition).
PAPER_EXP3 = {
    "without": {"min_distance_m": 0.124, "share_under_d_at": 0.38, "time_avoiding_s": 9.44, "extra_path_m": 0.38,
                "path_m": 19.75},
    "with": {"min_distance_m": 0.166, "share_under_d_at": 0.19, "time_avoiding_s": 4.35, "extra_path_m": 0.07,
             "path_m": 19.44},
    "none": {"path_m": 19.37},
}

# (key, label, unit, scale for display, digits, larger is better)
EFFECT_METRICS = (
    ("min_distance_m", "minimum distance", "cm", 100.0, 1, True),
    ("share_under_d_at", "samples < d_AT (of < 40 cm)", "pp", 100.0, 0, False),
    ("time_avoiding_s", "time avoiding", "s", 1.0, 2, False),
    ("extra_path_m", "extra path", "cm", 100.0, 1, False),
)

# The paper's own relative changes, recomputed from its numbers (it prints
# "-50 %" for the time avoiding, 9.44 -> 4.35 s, which is -53.9 %, and
# "81.49 %" for the extra path, 38 -> 7 cm, which is -81.6 %).
PAPER_RELATIVE = {k: (PAPER_EXP3["with"][k] - PAPER_EXP3["without"][k]) / PAPER_EXP3["without"][k]
                  for k in ("min_distance_m", "share_under_d_at", "time_avoiding_s", "extra_path_m")}

# Which parameters were calibrated, and to which of the paper's numbers.
CALIBRATED = (
    ("visual_notice_distance, visual_notice_prob",
     "FITTED by code ('cohaptics experiment 3 --fit', sim/fit.py) on training seeds 100-109 against the paper's "
     "without-haptics row only (12.4 cm, 38 % under d_AT, 9.44 s avoiding, 38 cm extra path); tables use the "
     "held-out seeds 2000-2199"),
    ("retreat_per_stroke, retreat_near_vib, retreat_critical_vib, react_cue, visual_retreat",
     "chosen before issue 23 (on seeds 0-19, outside every table's seeds), not refitted: the with-haptics effect "
     "is a prediction of the model, not a fit"),
    ("cue_miss_prob, distraction_prob, perception (sim/perception.py)",
     "not fitted: set inside the band the HRI and vision literature gives (docs/worker-model.md)"),
    ("circle_target_cue, circle_gain",
     "experiment 1: medians and IQRs growing with d_SR, and case 4 staying above 0.1 m"),
)

STRUCTURAL = (
    "The direction of every experiment-3 effect is structural: without haptics the modelled worker has only a late "
    "visual notice, with haptics every felt cue it does not miss starts a retreat, so the hand stays farther away "
    "and the robot avoids less by construction.",
    "Experiment 1's ordering (distance and spread growing with d_SR) is structural: the worker corrects in units of "
    "the felt stroke, so a longer range means a weaker loop in metres.",
    "The magnitudes are not structural: they follow from the calibrated parameters below and are reported as "
    "ratios to the paper's.",
)

P_VALUE_NOTE = ("p-values compare seeds of the same model: they measure the model's seed noise, not how likely "
                "the effect is in people (the paper has one trial of one person per condition).")


def ratio(sim: float, paper: float) -> float:
    """sim / paper (nan when either is missing or the paper's value is 0)."""
    if not (math.isfinite(sim) and math.isfinite(paper)) or paper == 0:
        return math.nan
    return sim / paper


def verdict(r: float, band: tuple[float, float] = RATIO_BAND) -> str:
    """"reproduced" for a ratio within the band, else "not reproduced"."""
    if not math.isfinite(r):
        return "n/a"
    return "reproduced" if band[0] <= r <= band[1] else "not reproduced"


def exp3_effects(summary: dict, paper: dict = PAPER_EXP3) -> dict:
    """Per metric: paper and sim values (without, with, delta, relative
    change), ratios sim/paper per condition and for the delta, verdicts.
    summary: experiment_metrics()["summary"] (means over seeds)."""
    out = {}
    for key, *_ in EFFECT_METRICS:
        pa, pb = paper["without"][key], paper["with"][key]
        sa, sb = summary["without"][key]["mean"], summary["with"][key]["mean"]
        pd, sd = pb - pa, sb - sa
        r = {"without": ratio(sa, pa), "with": ratio(sb, pb), "delta": ratio(sd, pd)}
        out[key] = {
            "paper": {"without": pa, "with": pb, "delta": pd, "relative": pd / pa if pa else math.nan},
            "sim": {"without": sa, "with": sb, "delta": sd, "relative": sd / sa if sa else math.nan},
            "ratio": r,
            "verdict": {c: verdict(v) for c, v in r.items()},
        }
    return out


def exp3_per_seed_claims(runs: Sequence[dict]) -> list[dict]:
    """The paper's per-trial claims of experiment 3, each checked per seed:
    with haptics the minimum distance is larger and the share under d_AT, the
    time avoiding and the extra path are smaller. Reports how many seeds
    hold it and the per-seed deltas' range."""
    out = []
    for key, label, unit, sc, dg, larger in EFFECT_METRICS:
        deltas = [r["with"][key] - r["without"][key] for r in runs]
        ok = [d > 0 if larger else d < 0 for d in deltas if math.isfinite(d)]
        fin = [d for d in deltas if math.isfinite(d)]
        out.append({"claim": "%s %s with haptics" % (label, "larger" if larger else "smaller"), "metric": key,
                    "seeds_holding": int(sum(ok)), "seeds": len(ok),
                    "delta_min": min(fin) if fin else math.nan, "delta_max": max(fin) if fin else math.nan,
                    "failing_seeds": [int(r["seed"]) for r, d in zip(runs, deltas)
                                      if math.isfinite(d) and not (d > 0 if larger else d < 0)]})
    return out


def bootstrap_effects(runs: Sequence[dict], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                      paper: dict = PAPER_EXP3) -> dict:
    """Per metric: the effect D (seed mean of with - without), its ratio to
    the paper's D with a 95 % percentile bootstrap interval over seeds
    (paired: a resample draws whole seeds), the share of seeds with the
    paper's direction, and the goal's verdict (ratio within RATIO_BAND and
    the direction in at least DIRECTION_GOAL of the seeds)."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, _label, _unit, _sc, _dg, larger in EFFECT_METRICS:
        d = np.array([r["with"][key] - r["without"][key] for r in runs], dtype=float)
        d = d[np.isfinite(d)]
        pd = paper["with"][key] - paper["without"][key]
        if d.size == 0:
            out[key] = {"n": 0, "verdict": "n/a"}
            continue
        boot = d[rng.integers(0, d.size, size=(resamples, d.size))].mean(axis=1)
        lo, hi = np.percentile(boot, [2.5, 97.5])
        share = float(np.mean(d > 0 if larger else d < 0))
        r = float(d.mean() / pd)
        ok = RATIO_BAND[0] <= r <= RATIO_BAND[1] and share >= DIRECTION_GOAL
        out[key] = {"n": int(d.size), "delta": float(d.mean()), "delta_ci95": [float(lo), float(hi)],
                    "ratio": r, "ratio_ci95": sorted([float(lo / pd), float(hi / pd)]),
                    "direction_share": share, "verdict": "reproduced" if ok else "not reproduced"}
    return out


Z_ALPHA = 1.959964  # two-sided alpha = 0.05
Z_POWER = 0.841621  # power 0.8


def power_analysis(runs: Sequence[dict], paper: dict = PAPER_EXP3) -> dict:
    """MODEL-BASED sample size: paired trials (with and without haptics, one
    pair per participant or trial) a real study needs to detect each effect
    at two-sided alpha 0.05 with power 0.8, n = ((z_a + z_b) sd / D)^2 + 2
    (normal approximation with the usual small-sample allowance), from the
    model's between-seed sd of the paired difference; for the model's D and
    for the paper's D. Only as good as the model's spread."""
    out = {}
    for key, *_ in EFFECT_METRICS:
        d = np.array([r["with"][key] - r["without"][key] for r in runs], dtype=float)
        d = d[np.isfinite(d)]
        if d.size < 2:
            continue
        sd = float(d.std(ddof=1))
        pd = paper["with"][key] - paper["without"][key]

        def need(effect: float) -> float:
            return math.ceil(((Z_ALPHA + Z_POWER) * sd / abs(effect)) ** 2) + 2 if effect else math.inf

        out[key] = {"sd_of_difference": sd, "n_for_model_effect": need(float(d.mean())),
                    "n_for_paper_effect": need(pd), "seeds": int(d.size)}
    return out


def exp1_per_seed_claims(runs: Sequence[dict], floor: float = 0.10) -> dict:
    """The paper's per-trial claim of experiment 1, per seed: in case 4 the
    user never came within ``floor`` (0.1 m) of the point."""
    mins = [(int(r["seed"]), r["cases"][-1]["min_m"]) for r in runs]
    below = [(s, m) for s, m in mins if math.isfinite(m) and m < floor]
    return {"claim": "case 4 never within %.2f m" % floor, "seeds": len(mins), "seeds_holding": len(mins) - len(below),
            "seeds_below": [s for s, _ in below], "minima_below_m": [m for _, m in below],
            "reproduced": not below}
