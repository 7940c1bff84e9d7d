"""Metric functions of the simulated experiments against synthetic traces
with known answers, and the paired statistics against exact values."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.sim.metrics import (
    AVOID_CODES,
    BRANCH_CODES,
    collab_metrics,
    median_iqr,
    min_distance,
    paired_test,
    path_length,
    share_under,
    sign_test,
    summarize,
    time_in,
    wilcoxon_signed_rank,
)


def test_path_length_of_a_square_and_degenerate_cases():
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]], float)
    assert path_length(sq) == pytest.approx(4.0)
    assert path_length(sq[:1]) == 0.0
    assert path_length(np.zeros((0, 3))) == 0.0
    # a 3-4-5 step
    assert path_length(np.array([[0, 0, 0], [3, 4, 0]], float)) == pytest.approx(5.0)


def test_path_length_of_a_sampled_circle():
    th = np.linspace(0, 2 * np.pi, 10001)
    c = np.stack([0.5 * np.cos(th), 0.5 * np.sin(th), np.zeros_like(th)], 1)
    assert path_length(c) == pytest.approx(np.pi, rel=1e-6)


def test_min_distance_ignores_inf_and_nan():
    assert min_distance(np.array([np.inf, 0.5, np.nan, 0.2, 0.3])) == pytest.approx(0.2)
    assert math.isnan(min_distance(np.array([np.inf, np.nan])))


def test_share_under_with_and_without_window():
    d = np.array([0.05, 0.15, 0.25, 0.35, 0.45, 0.55, np.inf, np.nan])
    # finite samples: 6; under 0.30: 3
    assert share_under(d, 0.30) == pytest.approx(3 / 6)
    # within 0.40: 4 samples, 3 of them under 0.30
    assert share_under(d, 0.30, within=0.40) == pytest.approx(3 / 4)
    assert math.isnan(share_under(np.array([0.5, 0.6]), 0.3, within=0.4))


def test_time_in_branches():
    b = np.array([0, 1, 1, 2, 3, 3, 3, 0, 4])
    assert time_in(b, AVOID_CODES, 0.1) == pytest.approx(0.3)
    assert time_in(b, (BRANCH_CODES["fdcm"],), 0.1) == pytest.approx(0.3)
    assert time_in(b, (BRANCH_CODES["protective_stop"],), 0.01) == pytest.approx(0.01)


def test_median_iqr_known_values():
    med, iqr, q1, q3 = median_iqr(np.arange(1, 10, dtype=float))  # 1..9
    assert (med, q1, q3, iqr) == (5.0, 3.0, 7.0, 4.0)
    assert all(math.isnan(v) for v in median_iqr(np.array([np.nan])))


def test_collab_metrics_on_a_synthetic_run():
    # 10 Hz log of 20 s: the TCP moves 2 m along x at 0.1 m/s; the hand
    # distance dips below d_AT for 3 s and below the 40 cm window for 5 s;
    # the branch is collision I for 2 s, collision II for 1 s, fdcm 0.5 s.
    t = np.arange(200) * 0.1
    tcp = np.stack([t * 0.1, np.zeros_like(t), np.zeros_like(t)], 1)
    d = np.full(200, 0.8)
    d[50:100] = 0.35  # 5 s inside the window, above d_AT
    d[60:90] = 0.25  # 3 s of those under d_AT
    d[75] = 0.12
    br = np.zeros(200, dtype=np.int8)
    br[60:80] = 1
    br[80:90] = 2
    br[90:95] = 3
    m = collab_metrics(t, tcp, d, br, d_at=0.30, window_far=0.40, task_time=19.9, reference_path=1.5)
    assert m["min_distance_m"] == pytest.approx(0.12)
    assert m["share_under_d_at"] == pytest.approx(30 / 50)
    assert m["share_under_d_at_all_samples"] == pytest.approx(30 / 200)
    assert m["samples_under_window"] == 50
    assert m["time_avoiding_s"] == pytest.approx(3.0)
    assert m["time_collision_I_s"] == pytest.approx(2.0)
    assert m["time_collision_II_s"] == pytest.approx(1.0)
    assert m["time_fdcm_s"] == pytest.approx(0.5)
    assert m["path_m"] == pytest.approx(1.99)
    assert m["extra_path_m"] == pytest.approx(0.49)
    assert m["task_time_s"] == 19.9


def test_collab_metrics_without_a_worker():
    t = np.arange(50) * 0.1
    tcp = np.zeros((50, 3))
    m = collab_metrics(t, tcp, np.full(50, np.inf), np.zeros(50), d_at=0.3)
    assert math.isnan(m["min_distance_m"]) and math.isnan(m["share_under_d_at"])
    assert m["time_avoiding_s"] == 0.0 and math.isnan(m["extra_path_m"])


def test_summarize():
    s = summarize([1.0, 2.0, 3.0, np.nan])
    assert s == {"mean": 2.0, "sd": 1.0, "min": 1.0, "max": 3.0, "n": 3}
    assert summarize([np.nan])["n"] == 0


# --- statistics -----------------------------------------------------------------------------------


def test_sign_test_exact_values():
    assert sign_test([1.0] * 10) == (10, 10, pytest.approx(1 / 1024))
    k, n, p = sign_test([1, 1, 1, -1, 0, 0])  # zeros dropped
    assert (k, n) == (3, 4) and p == pytest.approx(5 / 16)
    # 16 of 20: sum_{i>=16} C(20,i) / 2^20
    k, n, p = sign_test([1] * 16 + [-1] * 4)
    assert p == pytest.approx((4845 + 1140 + 190 + 20 + 1) / 2 ** 20)


def test_wilcoxon_exact_small_samples():
    # all 5 positive: W+ = 15, only one of 32 sign patterns reaches it
    w, n, p = wilcoxon_signed_rank([0.1, 0.2, 0.3, 0.4, 0.5])
    assert (w, n) == (15.0, 5) and p == pytest.approx(1 / 32)
    # ranks 1..4, the smallest negative: W+ = 9; patterns with W+ >= 9: {2,3,4}, {1,2,3,4} -> 2/16
    w, n, p = wilcoxon_signed_rank([-1.0, 2.0, 3.0, 4.0])
    assert w == 9.0 and p == pytest.approx(2 / 16)
    # all negative: W+ = 0 -> p = 1
    assert wilcoxon_signed_rank([-1.0, -2.0, -3.0])[2] == pytest.approx(1.0)


def test_wilcoxon_ties_use_average_ranks():
    # |d| = 1, 1, 2: ranks 1.5, 1.5, 3; signs +,-,+ -> W+ = 4.5
    w, n, p = wilcoxon_signed_rank([1.0, -1.0, 2.0])
    assert w == 4.5
    # sign patterns (8 equally likely): W+ in {0,1.5,1.5,3,3,4.5,4.5,6}: P(W+ >= 4.5) = 3/8
    assert p == pytest.approx(3 / 8)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-5, 5, allow_nan=False).filter(lambda v: abs(v) > 1e-6), min_size=1, max_size=12))
def test_wilcoxon_exact_matches_enumeration(diffs):
    w, n, p = wilcoxon_signed_rank(diffs)
    a = np.abs(np.asarray(diffs))
    # brute force over all sign patterns with the same average ranks
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(len(a))
    sa = a[order]
    i = 0
    while i < len(a):
        j = i
        while j + 1 < len(a) and sa[j + 1] == sa[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    count = 0
    for mask in range(2 ** len(a)):
        s = sum(ranks[k] for k in range(len(a)) if mask >> k & 1)
        if s >= w - 1e-9:
            count += 1
    assert p == pytest.approx(count / 2 ** len(a))


def test_paired_test_direction():
    a = np.arange(20.0)
    better = a + 1.0 + 0.1 * np.arange(20)
    t = paired_test("x", a, better, larger_is_better=True)
    assert t.improved == 20 and t.significant and t.sign_p < 1e-5
    t2 = paired_test("x", a, better, larger_is_better=False)
    assert t2.improved == 0 and not t2.significant and t2.sign_p == pytest.approx(1.0)
