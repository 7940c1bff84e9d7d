"""Over 20 fixed seeds, paired: haptic feedback raises the minimum
robot-hand distance and lowers the time the robot spends avoiding.

A statistical statement about the simulation, not one lucky run: for each
seed the worker model does the same task schedule with and without
feedback; the one-sided exact sign test and the exact Wilcoxon signed-rank
test must both reject "no effect" at alpha = 0.01. The seeds are fixed, so
the test is deterministic. To keep the suite fast the robot does the first
two of its four pick-and-place trajectories.
"""

import numpy as np
import pytest

from cohaptics.sim.runner import run_experiment
from cohaptics.sim.scenarios import Exp3Scenario

SEEDS = list(range(100, 120))
ALPHA = 0.01


@pytest.fixture(scope="module")
def result():
    return run_experiment(3, SEEDS, scenario=Exp3Scenario(objects=2), jobs=2, progress=False)


def _test(result, metric):
    (t,) = [t for t in result.metrics["paired_tests"] if t["metric"] == metric]
    return t


@pytest.mark.parametrize("metric", ["min_distance_m", "time_avoiding_s"])
def test_feedback_effect_is_significant(result, metric):
    t = _test(result, metric)
    assert t["alpha"] == ALPHA
    assert t["sign_test_p"] < ALPHA, t
    assert t["wilcoxon_p"] < ALPHA, t
    runs = result.metrics["runs"]
    a = np.array([r["without"][metric] for r in runs])
    b = np.array([r["with"][metric] for r in runs])
    if metric == "min_distance_m":
        assert np.mean(b - a) > 0.02  # at least 2 cm more on average
    else:
        assert np.mean(a - b) > 1.0  # at least 1 s less avoiding on average


def test_runs_completed_without_device_errors(result):
    for r in result.metrics["runs"]:
        for c in ("without", "with"):
            assert r[c]["completed"] and r[c]["device_errors"] == 0
