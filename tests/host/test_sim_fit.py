"""Calibration as code (issue 23 §1, §7): declared seed ranges, the
coarse-to-fine search from its declared start, the shipped parameters are
the shipped fit's result, tables refuse training seeds, and the bootstrap
intervals of the headline."""

import json
import math
from importlib import resources

import numpy as np
import pytest

from cohaptics.cli import main
from cohaptics.cli.experiment import HELD_OUT_START
from cohaptics.sim.effects import DIRECTION_GOAL, PAPER_EXP3, bootstrap_effects
from cohaptics.sim.fit import (
    AUDIT_SEED_SETS,
    FIT_BOUNDS,
    FIT_START,
    FIT_TARGETS,
    HELD_OUT_SEEDS,
    TRAINING_SEEDS,
    coarse_to_fine,
    fit_loss,
    overlaps_training,
)
from cohaptics.sim.worker import WorkerParams


def _shipped_fit():
    return json.loads(resources.files("cohaptics").joinpath("data/exp3_fit.json").read_text())


def test_seed_ranges_are_declared_and_disjoint():
    assert not set(TRAINING_SEEDS) & set(HELD_OUT_SEEDS)
    for audit in AUDIT_SEED_SETS:
        assert not set(audit) & set(TRAINING_SEEDS)
    assert HELD_OUT_START == HELD_OUT_SEEDS.start  # the CLI's default is the held-out range
    assert len(HELD_OUT_SEEDS) >= 100
    assert overlaps_training([99, 100, 2000]) == [100]


def test_start_is_inside_the_bounds_and_targets_are_the_papers_without_row():
    for name, (lo, hi) in FIT_BOUNDS.items():
        assert lo <= FIT_START[name] <= hi
        assert FIT_START[name] == pytest.approx((lo + hi) / 2)  # declared: the centre, not the shipped value
    assert FIT_TARGETS == {k: PAPER_EXP3["without"][k] for k in FIT_TARGETS}


def test_coarse_to_fine_starts_at_the_declared_start_and_finds_the_grid_minimum():
    batches = []
    best_true = {"visual_notice_distance": 0.13, "visual_notice_prob": 0.35}

    def evaluate(points):
        batches.append(points)
        return [sum((p[k] - best_true[k]) ** 2 / (FIT_BOUNDS[k][1] - FIT_BOUNDS[k][0]) ** 2 for k in p)
                for p in points]

    best, seen = coarse_to_fine(evaluate)
    assert FIT_START in batches[0] and len(batches[0]) == 9
    lo = {k: min(p[k] for p in batches[0]) for k in FIT_START}
    hi = {k: max(p[k] for p in batches[0]) for k in FIT_START}
    assert lo == {k: b[0] for k, b in FIT_BOUNDS.items()} and hi == {k: b[1] for k, b in FIT_BOUNDS.items()}
    assert best == {"visual_notice_distance": 0.125, "visual_notice_prob": 0.4}  # the best of the fine grid
    assert len(seen) == len({tuple(sorted(p.items())) for b in batches for p in b})  # nothing evaluated twice


def test_fit_loss_is_zero_on_target_and_symmetric_in_log():
    loss, res = fit_loss(dict(FIT_TARGETS))
    assert loss == 0.0 and all(v == 0.0 for v in res.values())
    up, _ = fit_loss({k: 2 * v for k, v in FIT_TARGETS.items()})
    down, _ = fit_loss({k: v / 2 for k, v in FIT_TARGETS.items()})
    assert up == pytest.approx(down) == pytest.approx(math.log(2) ** 2)
    assert fit_loss({**FIT_TARGETS, "extra_path_m": 0.0})[0] == math.inf


def test_shipped_parameters_are_the_shipped_fit():
    fit = _shipped_fit()
    assert fit["start"] == FIT_START and fit["bounds"] == {k: list(v) for k, v in FIT_BOUNDS.items()}
    assert range(fit["training_seeds"][0], fit["training_seeds"][1] + 1) == TRAINING_SEEDS
    assert fit["fitted_condition"] == "without"
    for name, value in fit["best"].items():
        assert getattr(WorkerParams(), name) == pytest.approx(value)
    best = min(fit["evaluations"], key=lambda e: e["loss"])
    assert best["params"] == fit["best"]  # the best evaluated point is what ships
    assert fit["wall_s"] > 0


def test_tables_refuse_training_seeds(capsys, tmp_path):
    rc = main(["experiment", "3", "--seed", str(TRAINING_SEEDS.start + 2), "--runs", "3", "--no-progress",
               "--no-record", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "training seeds" in err and "--seed %d" % HELD_OUT_SEEDS.start in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def _runs(deltas, key="time_avoiding_s"):
    return [{"without": {k: 1.0 for k in FIT_TARGETS}, "with": {**{k: 1.0 for k in FIT_TARGETS}, key: 1.0 + d}}
            for d in deltas]


def test_bootstrap_interval_and_direction_share():
    pd = PAPER_EXP3["with"]["time_avoiding_s"] - PAPER_EXP3["without"]["time_avoiding_s"]
    rng = np.random.default_rng(0)
    deltas = pd + 1.0 * rng.standard_normal(200)
    b = bootstrap_effects(_runs(deltas))["time_avoiding_s"]
    assert b["ratio"] == pytest.approx(np.mean(deltas) / pd)
    lo, hi = b["ratio_ci95"]
    assert lo < 1.0 < hi and hi - lo < 0.2  # the true ratio is 1; 200 seeds make it tight
    assert b["direction_share"] == pytest.approx(np.mean(deltas < 0))
    assert b["verdict"] == "reproduced"
    mixed = bootstrap_effects(_runs([3 * pd, 3 * pd, -pd, -pd, -pd]))["time_avoiding_s"]  # size ok, 40 % direction
    assert mixed["ratio"] == pytest.approx(0.6) and mixed["direction_share"] == pytest.approx(0.4)
    assert mixed["direction_share"] < DIRECTION_GOAL and mixed["verdict"] == "not reproduced"


def test_the_shipped_best_point_reproduces_its_training_means():
    # The fit's numbers are the code's: its best point rerun on the training seeds (without haptics) gives
    # the means fit.json recorded, to the last digit (runs are deterministic per seed). The search itself is
    # 'cohaptics experiment 3 --fit' (~20 min on 2 loaded cores); its logic is tested above.
    from cohaptics.sim.fit import _without_means
    from cohaptics.sim.metrics import _robot_run_metrics
    from cohaptics.sim.runner import run_jobs
    from cohaptics.sim.scenarios import Exp3Scenario

    fit = _shipped_fit()
    scn = Exp3Scenario()
    seeds = list(TRAINING_SEEDS)
    traces = run_jobs([(3, "none", seeds[0], scn)] + [(3, "without", s, scn) for s in seeds], 2)
    ref = _robot_run_metrics(traces[0], scn.log_hz, scn.apf.d_at, scn.render.window_far, None)["path_m"]
    assert ref == pytest.approx(fit["reference_path_m"], abs=1e-12)
    means = _without_means(traces[1:], seeds, scn, ref)
    for k, v in fit["best_means"].items():
        assert means[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
