"""The worker model: minimum-jerk profile, parameters, task motion, reaction
to the device's rendering (timing, direction, scaling), the no-haptics
behaviour and the circling worker of experiment 1."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.errors import ConfigError
from cohaptics.sim.perception import Sighting
from cohaptics.sim.worker import (
    MODEL_NOTICE,
    CirclingWorker,
    Percept,
    TaskAction,
    TaskWorker,
    WorkerParams,
    WorkerTask,
    min_jerk,
)

DT = 0.01
FAR_TCP = np.array([5.0, 5.0, 5.0])


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0))
def test_min_jerk_profile(tau):
    s = min_jerk(tau)
    assert 0.0 <= s <= 1.0
    assert min_jerk(1.0 - tau) == pytest.approx(1.0 - s, abs=1e-12)  # point symmetric
    assert min_jerk(min(1.0, tau + 1e-3)) >= s  # monotone


def test_min_jerk_ends_at_rest():
    h = 1e-5
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0
    assert (min_jerk(h) - min_jerk(0.0)) / h < 1e-6  # zero velocity at both ends
    assert (min_jerk(1.0) - min_jerk(1.0 - h)) / h < 1e-6
    # peak velocity 1.875 at mid-way
    assert (min_jerk(0.5 + h) - min_jerk(0.5 - h)) / (2 * h) == pytest.approx(1.875, rel=1e-6)


def test_params_validate_and_roundtrip():
    p = WorkerParams()
    assert WorkerParams.from_dict(p.to_dict()) == p
    with pytest.raises(ConfigError):
        WorkerParams(rt_tactile_min=0.6)  # min above median
    with pytest.raises(ConfigError):
        WorkerParams(reach_speed=0.0)
    with pytest.raises(ConfigError):
        WorkerParams(visual_notice_prob=1.5)
    with pytest.raises(ConfigError, match="unknown"):
        WorkerParams.from_dict({"bogus": 1})
    assert "MODEL" in MODEL_NOTICE


def _task():
    pts = {"a": (-0.9, 0.0, 0.10), "b": (-0.9, 0.3, 0.10)}
    return WorkerTask(pts, (TaskAction("a", 1.0), TaskAction("b", 1.0)), "a", shoulder=(-1.4, 0.15, 0.45))


def _worker(feedback=True, visual=False, seed=0, **kw):
    kw.setdefault("cue_miss_prob", 0.0)  # attention is tested on its own below
    kw.setdefault("distraction_prob", 0.0)
    rng = np.random.default_rng(seed)
    return TaskWorker(WorkerParams(**kw), _task(), feedback=feedback, visual=visual,
                      rng_task=np.random.default_rng(seed + 100), rng_react=rng, start_index=0)


def _seen(t, tcp):
    """A sighting of the TCP exactly where it is, now: these tests check what
    the worker decides on a given percept (the perception model has its own)."""
    return None if tcp is None else Sighting(t, tuple(np.asarray(tcp, float).tolist()), 0.0)


def _run(w, seconds, percept=None, tcp=FAR_TCP, t0=0.0):
    xs = []
    for k in range(int(round(seconds / DT))):
        t = t0 + (k + 1) * DT
        pc = percept(t) if callable(percept) else percept
        xs.append(w.step(t, DT, pc, _seen(t, tcp(t) if callable(tcp) else tcp)).copy())
    return np.array(xs)


def test_task_reaches_are_smooth_and_visit_the_task_points():
    w = _worker(point_scatter=0.0, jitter_sd=0.0)
    xs = _run(w, 12.0)
    a, b = np.array(_task().points["a"]), np.array(_task().points["b"])
    assert np.min(np.linalg.norm(xs - b, axis=1)) < 1e-6
    assert np.min(np.linalg.norm(xs[300:] - a, axis=1)) < 1e-6
    v = np.linalg.norm(np.diff(xs, axis=0), axis=1) / DT
    assert v.max() < 1.5  # realistic reach speeds (m/s)
    acc = np.abs(np.diff(v)) / DT
    assert acc.max() < 10.0  # no velocity steps: smooth (min-jerk) motion


def test_no_reaction_without_feedback_or_cue():
    strong = Percept(70.0, 2.0, 52.0, 0.0)
    w1 = _worker(feedback=False, point_scatter=0.0, jitter_sd=0.0)
    w2 = _worker(feedback=False, point_scatter=0.0, jitter_sd=0.0)
    x1 = _run(w1, 5.0, strong, tcp=np.array([-0.8, 0.0, 0.2]))
    x2 = _run(w2, 5.0, None, tcp=np.array([-0.8, 0.0, 0.2]))
    np.testing.assert_array_equal(x1, x2)  # the rendering is not felt without the device
    assert w1.reactions == 0


def test_reaction_time_and_retreat_away_from_the_tcp():
    # Hand dwells at "a"; from t = 0.5 s the device renders a strong cue
    # (80 % of the stroke and the one-motor vibration) with the TCP 20 cm
    # in +x of the hand.
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, dwell_scale=20.0)
    w = _worker(**kw)
    hand0 = np.array(_task().points["a"])
    tcp = hand0 + np.array([0.2, 0.0, 0.0])
    pc = lambda t: Percept(60.0, 2.0, 52.0, 0.0) if t >= 0.5 else Percept()  # noqa: E731
    xs = _run(w, 3.0, pc, tcp)
    moved = np.linalg.norm(xs - hand0, axis=1) > 1e-4
    t_first = (np.argmax(moved) + 1) * DT
    assert 0.5 + 0.2 - 1e-9 <= t_first <= 0.5 + 0.5 + DT  # tactile reaction time 0.2-0.5 s
    assert 0.2 <= w.reaction_times[0] <= 0.5  # (a later look-up, with the cue still alarming, is visual)
    d0 = np.linalg.norm(hand0 - tcp)
    assert np.linalg.norm(xs[-1] - tcp) > d0 + 0.03  # it retreated away from the TCP
    assert xs[-1][0] < hand0[0]  # backwards, towards the body
    assert np.all(xs[:, 2] >= WorkerParams().hand_min_z - 1e-12)


def test_retreat_scales_with_cue_strength():
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, dwell_scale=20.0, react_cue=0.0,
              recheck_step=0.0)
    hand0 = np.array(_task().points["a"])
    tcp = hand0 + np.array([0.25, 0.0, 0.0])
    out = []
    for pos in (20.0, 45.0, 70.0):
        w = _worker(**kw)
        xs = _run(w, 2.0, Percept(pos, 2.0, 0.0, 0.0), tcp)
        out.append(np.linalg.norm(xs[-1] - hand0))
    assert out[0] < out[1] < out[2]


def test_lifted_contact_is_not_felt():
    w = _worker(point_scatter=0.0, jitter_sd=0.0, dwell_scale=20.0, react_cue=0.0)
    hand0 = np.array(_task().points["a"])
    xs = _run(w, 2.0, Percept(60.0, -3.0, 0.0, 0.0), hand0 + [0.2, 0, 0])  # contact lifted off the skin
    assert w.reactions == 0 and np.allclose(xs, hand0)


def test_visual_notice_only_when_close():
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, dwell_scale=20.0, visual_notice_prob=1.0,
              visual_notice_distance=0.15)
    hand0 = np.array(_task().points["a"])
    w = _worker(feedback=False, visual=True, **kw)
    _run(w, 2.0, None, hand0 + [0.2, 0, 0])
    assert w.visual_reactions == 0  # 20 cm: not noticed without haptics
    w = _worker(feedback=False, visual=True, **kw)
    xs = _run(w, 2.0, None, hand0 + [0.1, 0, 0])
    assert w.visual_reactions >= 1 and xs[:, 0].min() < hand0[0] - 0.08  # pulled back ~10 cm
    assert all(0.4 <= r <= 1.0 for r in w.reaction_times)  # visual RT, slower than touch


def test_same_seed_same_motion():
    pc = lambda t: Percept(50.0 + 20 * math.sin(t), 2.0, 52.0 if t > 2 else 0.0, 0.0)  # noqa: E731
    tcp = lambda t: np.array([-0.7 + 0.05 * math.sin(t), 0.0, 0.2])  # noqa: E731
    a = _run(_worker(seed=3), 6.0, pc, tcp)
    b = _run(_worker(seed=3), 6.0, pc, tcp)
    c = _run(_worker(seed=4), 6.0, pc, tcp)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def _circle(d_sr, seed=0, seconds=60.0):
    """Closed loop with an ideal renderer: contact position = stroke * (1 - d/d_SR)."""
    w = CirclingWorker(WorkerParams(), (0.0, 0.0, 0.0), 0.9 * d_sr, rng=np.random.default_rng(seed))
    ds = []
    for k in range(int(seconds / DT)):
        d = float(np.linalg.norm(w.position))
        pc = Percept(75.0 * (1 - d / d_sr), 2.0, 0, 0) if d < d_sr else Percept(0.0, 0.0, 0, 0)
        w.step((k + 1) * DT, DT, pc)
        ds.append(d)
    return np.array(ds[1000:])


def test_circling_worker_keeps_a_distance_that_grows_with_the_range():
    med = [np.median(_circle(r)) for r in (0.05, 0.10, 0.20)]
    assert med[0] < med[1] < med[2]
    for m, r in zip(med, (0.05, 0.10, 0.20)):
        assert 0.4 * r < m < r  # inside the rendering range, near its light-cue end


def test_dwell_jitter_is_the_ou_process_for_each_dt():
    # The OU coefficients are cached per dt: a change of dt must use the new
    # ones. A long dwell at a task point draws nothing but the jitter, so a
    # copy of the task generator predicts every step exactly.
    import copy

    w = TaskWorker(WorkerParams(dwell_scale=100.0), _task(), feedback=False, visual=False,
                   rng_task=np.random.default_rng(7), rng_react=np.random.default_rng(8), start_index=0)
    rng = copy.deepcopy(w.rt)
    p = w.p
    base = w.position.copy()
    jit = np.zeros(3)
    t = 0.0
    for dt in (0.01, 0.01, 0.05, 0.002, 0.01):
        t += dt
        a = math.exp(-dt / p.jitter_tau)
        jit = a * jit + p.jitter_sd * math.sqrt(1.0 - a * a) * rng.standard_normal(3)
        pos = w.step(t, dt, None, None)
        np.testing.assert_array_equal(pos, base + jit)


# --- no hidden knowledge, attention, no oscillation (issue 16) ---------------------------


def test_haptic_retreat_does_not_know_where_the_tcp_is():
    # The same felt cue with the TCP on either side of the hand (never seen:
    # visual off): the display does not encode direction, so the hand moves
    # the same way in both runs.
    kw = dict(point_scatter=0.0, jitter_sd=0.0, dwell_scale=20.0)
    hand0 = np.array(_task().points["a"])
    pc = lambda t: Percept(60.0, 2.0, 52.0, 0.0) if t >= 0.5 else Percept()  # noqa: E731
    # (until the worker, still alarmed after its first retreat, looks up: ~2.4 s)
    xa = _run(_worker(**kw), 2.2, pc, hand0 + [0.2, 0.0, 0.0])
    xb = _run(_worker(**kw), 2.2, pc, hand0 + [-0.2, 0.0, 0.0])
    assert np.linalg.norm(xa[-1] - hand0) > 0.03  # it did retreat
    np.testing.assert_array_equal(xa, xb)


def test_haptic_retreat_during_a_reach_goes_back_against_the_own_motion():
    # Reaching from a to b (+y); a strong cue mid-reach: the worker pulls back
    # against its own arm's motion (-y), wherever the TCP really is.
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, body_bias=0.0, dwell_scale=0.5)
    w = _worker(**kw)
    _run(w, 0.55, None)  # dwell at a ends at 0.5 s: the reach to b starts
    y0 = w.position[1]
    xs = _run(w, 1.4, Percept(70.0, 2.0, 52.0, 0.0), tcp=np.array([-0.9, -0.5, 0.1]), t0=0.55)  # before a look-up
    assert w.reactions >= 1
    b_y = _task().points["b"][1]
    assert xs[:, 1].max() < b_y - 0.05 and xs[-1, 1] < xs[:, 1].max() - 0.03  # stopped short, went back (-y)


def test_missed_cues_and_distraction():
    kw = dict(point_scatter=0.0, jitter_sd=0.0, dwell_scale=20.0, react_cue=0.0)
    steady = Percept(60.0, 2.0, 0.0, 0.0)
    w = _worker(cue_miss_prob=1.0, **kw)
    _run(w, 3.0, steady, FAR_TCP)
    assert w.reactions == 0 and w.missed_cues == 1  # one cue level, missed once, not re-drawn every step
    w = _worker(cue_miss_prob=1.0, **kw)
    _run(w, 3.0, lambda t: Percept(30.0 if t < 1.0 else 70.0, 2.0, 0.0, 0.0), FAR_TCP)
    assert w.missed_cues == 2  # a stronger cue is a new chance (and missed again at p = 1)
    w = _worker(distraction_prob=1.0, **kw)
    _run(w, 4.0, steady, FAR_TCP)
    assert w.reactions >= 1 and w.distractions >= 1
    assert w.reaction_times[0] >= 0.2 + 0.5 - 1e-9  # tactile RT plus a distraction delay
    misses = sum(_miss_once(s, kw) for s in range(200))
    assert 30 <= misses <= 90  # ~ 0.3 of 200 first cues


def _miss_once(seed, kw):
    w = _worker(cue_miss_prob=0.3, seed=seed, **kw)
    _run(w, 0.05, Percept(60.0, 2.0, 0.0, 0.0), FAR_TCP)
    return w.missed_cues == 1


def test_no_approach_retreat_oscillation_at_a_blocked_reach():
    # The TCP parks 8 cm from task point b, always noticed (visual_notice_prob
    # = 1): the worker must not keep reaching into it after every retreat.
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, visual_notice_prob=1.0,
              visual_notice_distance=0.15)
    b = np.array(_task().points["b"])
    w = _worker(feedback=False, visual=True, **kw)
    _run(w, 40.0, None, b + [0.08, 0.0, 0.0])
    assert w.skipped_actions >= 1
    assert w.visual_reactions <= 12  # redoing the reach at once after every retreat: 21 cycles in 40 s


def test_a_still_alarming_cue_is_rechecked_even_if_cues_are_missed():
    # After a first retreat, a cue that stays alarming (a motor running) makes
    # the worker look up and step further; that deliberate check is never
    # "missed" (it was, and the hand then froze inside d_AT for the rest of
    # the run: two seeds of the 20-seed experiment 3 never finished).
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, dwell_scale=50.0)
    hand0 = np.array(_task().points["a"])
    w = _worker(**kw)
    alarm = Percept(60.0, 2.0, 40.0, 0.0)
    _run(w, 1.5, alarm, hand0 + [0.2, 0.0, 0.0])
    assert w.reactions == 1
    w.p = w.p.replace(cue_miss_prob=1.0)  # from now on every new cue level is missed
    xs = _run(w, 6.0, alarm, hand0 + [0.2, 0.0, 0.0], t0=1.5)
    assert w.reactions >= 3  # the look-up rechecks went on
    assert np.linalg.norm(xs[-1] - hand0) > np.linalg.norm(xs[0] - hand0) + 0.05


def test_a_missed_stronger_cue_does_not_block_the_recheck():
    # Suspended after a retreat, the cue grows (a new level) and that level
    # is missed: the recheck of a still-alarming cue must go on anyway (it
    # did not: seeds 10 and 12 of experiment 3 froze inside d_AT).
    kw = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, dwell_scale=50.0, react_cue=0.0)
    hand0 = np.array(_task().points["a"])
    w = _worker(**kw)
    _run(w, 1.5, Percept(30.0, 2.0, 0.0, 0.0), hand0 + [0.2, 0.0, 0.0])
    assert w.reactions == 1
    w.p = w.p.replace(cue_miss_prob=1.0)
    xs = _run(w, 6.0, Percept(75.0, 2.0, 40.0, 0.0), hand0 + [0.2, 0.0, 0.0], t0=1.5)  # stronger, alarming
    assert w.missed_cues >= 1 and w.reactions >= 3
    assert np.linalg.norm(xs[-1] - hand0) > np.linalg.norm(xs[0] - hand0) + 0.05
