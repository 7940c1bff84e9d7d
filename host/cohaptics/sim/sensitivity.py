"""Sensitivity of experiment 3's headline effects to the worker model's
calibrated parameters (``cohaptics experiment 3 --sensitivity``).

One parameter at a time is set to the low and the high end of a plausible
range (all others at their defaults); every setting runs the same seeds
without and with haptics. For each effect (delta = with - without of the
minimum distance, the share under d_AT, the time avoiding and the extra
path) the band is the range of the seed-mean deltas over all settings. The
no-worker reference run does not depend on the worker and is run once.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

from .effects import EFFECT_METRICS, PAPER_EXP3, RATIO_BAND, exp3_effects
from .metrics import experiment_metrics
from .runner import Progress, run_jobs
from .scenarios import Exp3Scenario

__all__ = ["SWEEP", "SensitivityResult", "run_sensitivity"]

# parameter -> (low, high): plausible ranges (docs/worker-model.md says why)
SWEEP = {
    "visual_notice_distance": (0.20, 0.35),  # around the fit (sim/fit.py: 0.35 at its upper bound)
    "visual_notice_prob": (0.4, 0.8),  # the fit's fine grid around 0.6
    "retreat_per_stroke": (0.03, 0.10),
    "react_cue": (0.25, 0.75),
    "cue_miss_prob": (0.0, 0.25),
    "distraction_prob": (0.0, 0.40),
    "resume_backoff": (0.5, 3.0),
}


@dataclass
class SensitivityResult:
    """Per setting (parameter, value) the experiment-3 effects; per effect
    the band over all settings."""

    seeds: list
    settings: list  # dicts: parameter, value, effects, completed
    bands: dict
    default: dict
    wall_s: float
    runs: int


def _settings(base: Exp3Scenario, sweep: dict) -> list[tuple[str, float, Exp3Scenario]]:
    out = [("default", math.nan, base)]
    for name, values in sweep.items():
        for v in values:
            out.append((name, float(v), base.replace(worker=base.worker.replace(**{name: v}))))
    return out


def run_sensitivity(seeds: Sequence[int] = (0, 1, 2), *, scenario: Exp3Scenario | None = None,
                    sweep: dict | None = None, jobs: int = 1, progress: bool = True) -> SensitivityResult:
    """Run the one-at-a-time sweep (see the module docstring)."""
    base = scenario or Exp3Scenario()
    settings = _settings(base, SWEEP if sweep is None else sweep)
    seeds = [int(s) for s in seeds]
    plan = [(3, "none", seeds[0], base)]
    for _, _, scn in settings:
        plan += [(3, c, s, scn) for s in seeds for c in ("without", "with")]
    bar = Progress(100.0 * len(plan), "exp3 sensitivity", enabled=progress)
    wall0 = time.perf_counter()
    traces = run_jobs(plan, jobs, bar)
    bar.close()
    ref = traces[0]
    rows = []
    i = 1
    for name, value, scn in settings:
        by_key = {("none", seeds[0]): ref}
        for s in seeds:
            for c in ("without", "with"):
                by_key[(c, s)] = traces[i]
                i += 1
        m = experiment_metrics(3, by_key, seeds, scn)
        rows.append({"parameter": name, "value": value, "effects": exp3_effects(m["summary"]),
                     "completed": all(r[c]["completed"] for r in m["runs"] for c in ("without", "with"))})
    bands = {}
    for key, *_ in EFFECT_METRICS:
        ds = [r["effects"][key]["sim"]["delta"] for r in rows if math.isfinite(r["effects"][key]["sim"]["delta"])]
        pd = PAPER_EXP3["with"][key] - PAPER_EXP3["without"][key]
        lo, hi = (min(ds), max(ds)) if ds else (math.nan, math.nan)
        bands[key] = {"delta_min": lo, "delta_max": hi, "paper_delta": pd,
                      "ratio_min": min(lo / pd, hi / pd), "ratio_max": max(lo / pd, hi / pd),
                      "paper_inside": lo <= pd <= hi,
                      "band_overlaps_half_to_double": _overlaps(lo / pd, hi / pd)}
    return SensitivityResult(seeds, rows, bands, rows[0], time.perf_counter() - wall0, len(plan))


def _overlaps(a: float, b: float) -> bool:
    lo, hi = min(a, b), max(a, b)
    return hi >= RATIO_BAND[0] and lo <= RATIO_BAND[1]
