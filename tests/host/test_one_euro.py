import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.mocap.one_euro import OneEuroFilter


def reference_scalar(ts, xs, min_cutoff, beta, d_cutoff):
    """Straight transcription of Casiez et al. 2012 (one axis, plain floats)."""
    def alpha(fc, dt):
        tau = 1.0 / (2 * math.pi * fc)
        return 1.0 / (1.0 + tau / dt)

    out = []
    x_hat = dx_hat = t_prev = None
    for t, x in zip(ts, xs):
        if x_hat is None:
            x_hat, dx_hat, t_prev = x, 0.0, t
        else:
            dt = t - t_prev
            dx = (x - x_hat) / dt
            dx_hat = dx_hat + alpha(d_cutoff, dt) * (dx - dx_hat)
            fc = min_cutoff + beta * abs(dx_hat)
            x_hat = x_hat + alpha(fc, dt) * (x - x_hat)
            t_prev = t
        out.append(x_hat)
    return out


def test_first_sample_passes_through():
    f = OneEuroFilter()
    x = np.array([0.1, -0.2, 0.3])
    np.testing.assert_array_equal(f(0.0, x), x)


def test_static_signal_converges_to_true_value():
    rng = np.random.default_rng(0)
    truth = np.array([0.5, -0.1, 0.25])
    f = OneEuroFilter(min_cutoff=1.0, beta=0.0)
    est = None
    for k in range(2000):  # 4 s at 2 ms
        est = f(k * 0.002, truth + rng.normal(0, 0.002, 3))
    # raw noise is 2 mm per axis; filtered at 1 Hz it must be well below
    assert np.all(np.abs(est - truth) < 0.001)


def test_constant_input_is_a_fixed_point():
    f = OneEuroFilter()
    x = np.array([1.0, 2.0, 3.0])
    for k in range(50):
        out = f(k * 0.01, x)
    np.testing.assert_allclose(out, x, rtol=0, atol=1e-15)


def test_step_response_follows_and_beta_speeds_it_up():
    ts = np.arange(0, 0.5, 0.002)
    slow, fast = OneEuroFilter(1.0, 0.0), OneEuroFilter(1.0, 10.0)
    for t in ts:
        x = np.array([0.0 if t < 0.1 else 0.2])
        ys, yf = slow(t, x), fast(t, x)
    assert 0.0 < ys[0] < yf[0] < 0.2
    assert yf[0] > 0.19


def test_reset_forgets_state():
    f = OneEuroFilter()
    for k in range(100):
        f(k * 0.01, [1.0, 1.0])
    f.reset()
    assert f.value is None
    # after reset the next sample passes through unchanged, even far away and
    # at an earlier time (a restarted clock)
    np.testing.assert_array_equal(f(0.0, [5.0, -5.0]), [5.0, -5.0])
    # and the derivative state is gone: a fresh filter gives the same result
    g = OneEuroFilter()
    g(0.0, [5.0, -5.0])
    np.testing.assert_array_equal(f(0.01, [5.1, -5.0]), g(0.01, [5.1, -5.0]))
    # reset also allows a new dimension
    f.reset()
    assert f(1.0, [1.0, 2.0, 3.0]).shape == (3,)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    min_cutoff=st.floats(0.05, 20.0),
    beta=st.floats(0.0, 50.0),
    d_cutoff=st.floats(0.05, 20.0),
)
def test_vectorised_equals_per_axis_scalar(seed, n, min_cutoff, beta, d_cutoff):
    rng = np.random.default_rng(seed)
    ts = np.cumsum(rng.uniform(0.0005, 0.05, n))  # irregular dt
    xs = np.cumsum(rng.normal(0, 0.01, (n, 4)), axis=0)
    f = OneEuroFilter(min_cutoff, beta, d_cutoff)
    got = np.array([f(t, x) for t, x in zip(ts, xs)])
    for axis in range(4):
        ref = reference_scalar(ts, xs[:, axis], min_cutoff, beta, d_cutoff)
        np.testing.assert_allclose(got[:, axis], ref, rtol=1e-12, atol=1e-15)


def test_per_axis_parameters():
    ts = np.arange(0, 0.2, 0.004)
    xs = np.c_[np.sin(ts * 20), np.sin(ts * 20)]
    f = OneEuroFilter(min_cutoff=[0.5, 8.0], beta=[0.0, 2.0], d_cutoff=1.0)
    got = np.array([f(t, x) for t, x in zip(ts, xs)])
    np.testing.assert_allclose(got[:, 0], reference_scalar(ts, xs[:, 0], 0.5, 0.0, 1.0), rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], reference_scalar(ts, xs[:, 1], 8.0, 2.0, 1.0), rtol=1e-12)


def test_irregular_dt_uses_the_timestamps():
    # Same samples, different timestamps: a long gap lets the estimate move
    # further towards the new value than a short one.
    a, b = OneEuroFilter(1.0, 0.0), OneEuroFilter(1.0, 0.0)
    a(0.0, [0.0]), b(0.0, [0.0])
    short = a(0.002, [1.0])[0]
    long = b(0.5, [1.0])[0]
    assert 0 < short < long < 1
    tau = 1 / (2 * math.pi)
    assert short == pytest.approx(1 / (1 + tau / 0.002))
    assert long == pytest.approx(1 / (1 + tau / 0.5))


def test_non_increasing_timestamp_is_ignored():
    f = OneEuroFilter()
    f(0.0, [0.0])
    before = f(0.01, [0.1])
    again = f(0.01, [9.0])  # same time
    older = f(0.005, [-9.0])  # older time
    np.testing.assert_array_equal(again, before)
    np.testing.assert_array_equal(older, before)
    assert f.ignored == 2
    # state untouched: the next sample behaves as if the ignored ones never came
    g = OneEuroFilter()
    g(0.0, [0.0]), g(0.01, [0.1])
    np.testing.assert_array_equal(f(0.02, [0.2]), g(0.02, [0.2]))


def test_output_is_a_copy():
    f = OneEuroFilter()
    y = f(0.0, [1.0, 2.0])
    y[0] = 99
    np.testing.assert_array_equal(f.value, [1.0, 2.0])


@pytest.mark.parametrize("kwargs", [{"min_cutoff": 0}, {"d_cutoff": -1}, {"beta": -0.1}])
def test_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        OneEuroFilter(**kwargs)


def test_nonfinite_input_rejected_without_poisoning_state():
    f = OneEuroFilter()
    f(0.0, [1.0])
    with pytest.raises(ValueError, match="finite"):
        f(0.01, [float("nan")])
    with pytest.raises(ValueError, match="shape"):
        f(0.02, [1.0, 2.0])
    assert np.isfinite(f(0.03, [1.0])).all()
