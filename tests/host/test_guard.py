import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.mocap import HandTracker, OneEuroFilter, RigidFit
from cohaptics.mocap.guard import SampleGuard
from cohaptics.mocap.sources import PoseSample, PoseSource

DT = 0.002  # tracker period


def s(t, pos=(0.5, 0.0, 0.2), q=(1.0, 0.0, 0.0, 0.0)):
    return PoseSample(t, pos, q)


def warmed_up(guard=None, n=5, t0=0.0):
    """A guard that has accepted n good samples; returns (guard, next t)."""
    g = guard or SampleGuard()
    for k in range(n):
        v = g.check(s(t0 + k * DT), t0 + k * DT)
    assert v.ok
    return g, t0 + n * DT


def test_needs_resume_after_samples_at_start():
    g = SampleGuard(resume_after=3)
    verdicts = [g.check(s(k * DT), k * DT) for k in range(4)]
    assert [v.ok for v in verdicts] == [False, False, True, True]
    assert verdicts[0].code == "recovering" and "no tracker sample yet" in verdicts[0].reason
    assert verdicts[2].reason is None and verdicts[2].code is None


def test_missing_flagged_on_the_very_sample():
    g, t = warmed_up()
    v = g.check(None, t)
    assert not v.ok and v.code == "missing" and "missing" in v.reason


@pytest.mark.parametrize("pos, q", [
    ((math.nan, 0, 0), (1, 0, 0, 0)),
    ((0, math.inf, 0), (1, 0, 0, 0)),
    ((0.5, 0, 0.2), (math.nan, 0, 0, 0)),
])
def test_nonfinite_flagged_on_the_very_sample(pos, q):
    g, t = warmed_up()
    v = g.check(s(t, pos, q), t)
    assert not v.ok and v.code == "nonfinite" and "NaN" in v.reason


def test_nan_timestamp_flagged():
    g, t = warmed_up()
    assert g.check(s(math.nan), t).code == "nonfinite"


def test_stale_flagged_on_the_very_sample_and_says_how_old():
    g, t = warmed_up(SampleGuard(max_age=0.05))
    assert g.check(s(t), t + 0.049).ok  # just inside the limit is still fresh
    v = g.check(s(t + DT), t + DT + 0.0501)
    assert not v.ok and v.code == "stale"
    assert "0.050 s old" in v.reason and "limit 0.050 s" in v.reason
    assert v.age == pytest.approx(0.0501)


def test_future_timestamp_is_not_fresh():
    g, t = warmed_up()
    v = g.check(s(t + 1.0), t)
    assert not v.ok and v.code == "future"


def test_out_of_order_flagged_on_the_very_sample():
    g, t = warmed_up()
    last = t - DT
    v = g.check(s(last - DT), t)  # older than the last accepted
    assert not v.ok and v.code == "out_of_order"
    g, t = warmed_up()
    v = g.check(s(t - DT, pos=(0.51, 0.0, 0.2)), t)  # same time, different data
    assert not v.ok and v.code == "out_of_order"


def test_repeat_of_same_sample_is_ok_while_fresh_but_not_new_evidence():
    g = SampleGuard(max_age=0.05, resume_after=3)
    same = s(0.0)
    assert [g.check(same, now).ok for now in (0.0, 0.01, 0.02, 0.03)] == [False] * 4  # never recovers on repeats
    g, t = warmed_up(SampleGuard(max_age=0.05))
    same = s(t)
    assert g.check(same, t).ok
    assert g.check(same, t + 0.02).ok  # re-read, still fresh
    v = g.check(same, t + 0.06)  # re-read, now too old
    assert not v.ok and v.code == "stale"
    strict, t = warmed_up(SampleGuard(allow_repeat=False))
    last = s(t)
    assert strict.check(last, t).ok
    assert strict.check(last, t + DT).code == "out_of_order"


def test_jump_flagged_on_the_very_sample():
    g, t = warmed_up(SampleGuard(max_speed=5.0, jump_slack=0.01))
    # 5 m/s * 2 ms + 10 mm = 20 mm allowed; 30 mm is a jump
    v = g.check(s(t, pos=(0.53, 0.0, 0.2)), t)
    assert not v.ok and v.code == "jump" and "0.030 m" in v.reason


def test_fast_real_motion_is_not_a_jump():
    g = SampleGuard(max_speed=5.0)
    ok = []
    for k in range(200):  # 3 m/s along x, with 1 mm noise
        t = k * DT
        x = 0.3 + 3.0 * t + 0.001 * math.sin(k * 1.7)
        ok.append(g.check(s(t, pos=(x, 0, 0.2)), t).ok)
    assert all(ok[2:])


def test_recovery_only_after_fresh_valid_samples():
    g, t = warmed_up(SampleGuard(resume_after=3))
    assert g.check(None, t).code == "missing"
    codes = []
    for k in range(1, 5):
        v = g.check(s(t + k * DT), t + k * DT)
        codes.append(v.code)
    assert codes == ["recovering", "recovering", None, None]


def test_fault_during_recovery_restarts_the_count():
    g, t = warmed_up(SampleGuard(resume_after=3))
    g.check(s(t, pos=(math.nan,) * 3), t)
    assert g.check(s(t + DT), t + DT).code == "recovering"
    assert g.check(s(t + 2 * DT), t + 2 * DT).code == "recovering"
    assert g.check(s(t + 3 * DT), t + 3 * DT + 1.0).code == "stale"
    results = [g.check(s(t + k * DT), t + k * DT).ok for k in range(4, 8)]
    assert results == [False, False, True, True]


def test_after_a_jump_the_new_position_is_the_reference():
    # A tracker that relocalises jumps once and then stays consistent: the
    # guard must recover, not stay faulted for ever.
    g, t = warmed_up(SampleGuard(resume_after=3))
    far = (1.5, 0.0, 0.2)
    assert g.check(s(t, far), t).code == "jump"
    got = [g.check(s(t + k * DT, far), t + k * DT).ok for k in range(1, 5)]
    assert got == [False, False, True, True]


def test_fault_counters():
    g, t = warmed_up()
    g.check(None, t)
    g.check(None, t)
    g.check(s(t), t + 1)
    assert g.faults["missing"] == 2 and g.faults["stale"] == 1 and g.faults["jump"] == 0


@pytest.mark.parametrize("kwargs", [{"max_age": 0}, {"max_speed": -1}, {"resume_after": 0}, {"jump_slack": -1}])
def test_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        SampleGuard(**kwargs)


@settings(max_examples=200, deadline=None)
@given(
    ages=st.lists(st.floats(-0.01, 1.0, allow_nan=False), min_size=1, max_size=30),
    max_age=st.floats(0.001, 0.5),
)
def test_stale_is_never_ok(ages, max_age):
    g = SampleGuard(max_age=max_age, resume_after=1)
    t = 0.0
    for age in ages:
        t += DT
        now = t + age
        v = g.check(s(t), now)
        if now - t > max_age:
            assert not v.ok and v.code == "stale"
        if v.ok:
            assert v.age <= max_age and v.reason is None


# -------------------------------------------------------------- HandTracker


class ListSource(PoseSource):
    def __init__(self, items):
        self.items = list(items)
        self.closed = False

    def read(self):
        return self.items.pop(0)

    def close(self):
        self.closed = True


def test_hand_tracker_stops_on_fault_and_resets_filter():
    shift = RigidFit(np.eye(3), np.array([1.0, 0.0, 0.0]))
    samples = [s(k * DT, pos=(0.0, 0.0, 0.0)) for k in range(4)]
    samples += [None]
    samples += [s((5 + k) * DT, pos=(0.01, 0.0, 0.0)) for k in range(4)]
    tr = HandTracker(ListSource(samples), shift, SampleGuard(resume_after=3), OneEuroFilter(1.0, 0.0))
    est = [tr.update(k * DT) for k in range(len(samples))]
    assert [e.ok for e in est] == [False, False, True, True, False, False, False, True, True]
    assert all(e.position is None for e in est if not e.ok)
    assert est[4].code == "missing" and "missing" in est[4].reason
    np.testing.assert_allclose(est[2].position, [1.0, 0, 0])  # transformed to base
    # filter was reset by the fault: the first ok sample after it passes through
    np.testing.assert_allclose(est[7].position, [1.01, 0, 0])
    np.testing.assert_allclose(est[7].sample.position, [1.01, 0, 0])
    tr.close()
    assert tr.source.closed
