"""Over 20 fixed seeds, paired: haptic feedback raises the minimum
robot-hand distance and shortens the robot's detour.

A statement about the simulation over seeds, not one lucky run: for each
seed the worker model starts the same task schedule with and without
feedback. The effect must hold in at least two thirds of the seeds, on
average by a clear margin, and the one-sided exact Wilcoxon signed-rank
test must reject "no effect" at 0.05. Since the worker model can miss cues, be
distracted and knows nothing of the TCP's direction (issue 16), the short
two-object task no longer reaches the 0.01 level; the p-values measure the
model's seed noise only. The seeds are fixed, so the test is deterministic.
To keep the suite fast the robot does the first two of its four
pick-and-place trajectories.
"""

import numpy as np
import pytest

from cohaptics.sim.runner import run_experiment
from cohaptics.sim.scenarios import Exp3Scenario

SEEDS = list(range(5000, 5020))  # neither the fit's training seeds nor the tables' held-out ones
ALPHA = 0.01  # what the report uses
TEST_ALPHA = 0.05


@pytest.fixture(scope="module")
def result():
    return run_experiment(3, SEEDS, scenario=Exp3Scenario(objects=2), jobs=2, progress=False)


def _test(result, metric):
    (t,) = [t for t in result.metrics["paired_tests"] if t["metric"] == metric]
    return t


# The two effects that hold on the held-out seeds (README: 74 % and 82 % of 100 seeds); the share under
# d_AT and the time avoiding move the paper's way in only 68 % and 61 % of them and are reported as not
# reproduced, so they are not asserted here.
@pytest.mark.parametrize("metric", ["min_distance_m", "extra_path_m"])
def test_feedback_effect_holds_over_seeds(result, metric):
    t = _test(result, metric)
    assert t["alpha"] == ALPHA
    assert t["pairs_improved"] >= 2 * t["n"] / 3, t
    assert t["wilcoxon_p"] < TEST_ALPHA, t
    runs = result.metrics["runs"]
    a = np.array([r["without"][metric] for r in runs])
    b = np.array([r["with"][metric] for r in runs])
    if metric == "min_distance_m":
        assert np.mean(b - a) > 0.01  # at least 1 cm more on average
    else:
        assert np.mean(a - b) > 0.05  # at least 5 cm less detour on average


def test_runs_completed_without_device_errors(result):
    for r in result.metrics["runs"]:
        for c in ("without", "with"):
            assert r[c]["completed"] and r[c]["device_errors"] == 0
