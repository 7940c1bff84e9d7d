"""Effect sizes against the paper: ratios, the 1/2-2x band, per-seed checks
of the paper's per-trial claims (hand-computed cases)."""

import math

import pytest

from cohaptics.sim.effects import (
    PAPER_EXP3,
    PAPER_RELATIVE,
    exp1_per_seed_claims,
    exp3_effects,
    exp3_per_seed_claims,
    ratio,
    verdict,
)


def _summary(without: dict, with_: dict) -> dict:
    return {"without": {k: {"mean": v} for k, v in without.items()},
            "with": {k: {"mean": v} for k, v in with_.items()}}


def test_paper_relative_changes_are_recomputed_not_quoted():
    # the paper prints -50 % and 81.49 %; its own numbers give -53.9 % and -81.6 %
    assert PAPER_RELATIVE["time_avoiding_s"] == pytest.approx(-0.539, abs=5e-4)
    assert PAPER_RELATIVE["extra_path_m"] == pytest.approx(-0.816, abs=5e-4)


def test_ratio_and_band():
    assert ratio(2.0, 4.0) == 0.5 and verdict(0.5) == "reproduced" and verdict(2.0) == "reproduced"
    assert verdict(0.49) == "not reproduced" and verdict(2.01) == "not reproduced"
    assert verdict(-1.0) == "not reproduced"  # the wrong direction is never reproduced
    assert math.isnan(ratio(1.0, 0.0)) and verdict(math.nan) == "n/a"


def test_audit_table_of_issue_16():
    # the audit's 20-seed numbers: minimum distance 13.8 -> 24.4 cm, extra path 31 -> 1.9 cm
    keys = ("share_under_d_at", "time_avoiding_s")
    w = {"min_distance_m": 0.138, "extra_path_m": 0.31, **{k: PAPER_EXP3["without"][k] for k in keys}}
    h = {"min_distance_m": 0.244, "extra_path_m": 0.019, **{k: PAPER_EXP3["with"][k] for k in keys}}
    e = exp3_effects(_summary(w, h))
    md = e["min_distance_m"]
    assert md["sim"]["delta"] == pytest.approx(0.106) and md["ratio"]["delta"] == pytest.approx(0.106 / 0.042)
    assert md["verdict"]["delta"] == "not reproduced"  # 2.5x the paper's effect
    ep = e["extra_path_m"]
    assert ep["ratio"]["with"] == pytest.approx(0.019 / 0.07) and ep["verdict"]["with"] == "not reproduced"
    assert ep["ratio"]["delta"] == pytest.approx(0.291 / 0.31) and ep["verdict"]["delta"] == "reproduced"
    assert e["time_avoiding_s"]["ratio"]["delta"] == pytest.approx(1.0)


def test_per_seed_claims_name_the_failing_seeds():
    runs = [{"seed": 0, "without": {"min_distance_m": 0.10, "share_under_d_at": 0.4, "time_avoiding_s": 9.0,
                                    "extra_path_m": 0.3},
             "with": {"min_distance_m": 0.15, "share_under_d_at": 0.2, "time_avoiding_s": 4.0, "extra_path_m": 0.1}},
            {"seed": 1, "without": {"min_distance_m": 0.12, "share_under_d_at": 0.4, "time_avoiding_s": 9.0,
                                    "extra_path_m": 0.3},
             "with": {"min_distance_m": 0.11, "share_under_d_at": 0.5, "time_avoiding_s": 4.0, "extra_path_m": 0.1}}]
    c = {x["metric"]: x for x in exp3_per_seed_claims(runs)}
    assert c["min_distance_m"]["seeds_holding"] == 1 and c["min_distance_m"]["failing_seeds"] == [1]
    assert c["min_distance_m"]["delta_min"] == pytest.approx(-0.01)
    assert c["time_avoiding_s"]["seeds_holding"] == 2 and c["time_avoiding_s"]["failing_seeds"] == []


def test_exp1_claim_checked_per_seed_not_on_the_mean():
    # mean of the case-4 minima is 0.104 m (above 0.1 m), but seed 2 went to 8.8 cm
    runs = [{"seed": s, "cases": [{"min_m": 0.05}, {"min_m": m}]} for s, m in ((1, 0.12), (2, 0.088))]
    c = exp1_per_seed_claims(runs)
    assert not c["reproduced"] and c["seeds_below"] == [2] and c["minima_below_m"] == [0.088]
    assert c["seeds_holding"] == 1 and c["seeds"] == 2
