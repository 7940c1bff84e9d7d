"""The named steps of the worker's and the loop's 100 Hz step (issue 13 §2),
each exercised alone: what it reads, what it changes, what it returns."""

import math

import numpy as np
import pytest

from cohaptics.sim import runner
from cohaptics.sim.perception import Sighting
from cohaptics.sim.worker import Percept, TaskAction, TaskWorker, WorkerParams, WorkerTask

DT = 0.01
STILL = dict(point_scatter=0.0, jitter_sd=0.0, direction_noise_deg=0.0, cue_miss_prob=0.0, distraction_prob=0.0)


def _worker(feedback=True, visual=False, **kw):
    task = WorkerTask({"a": (-0.9, 0.0, 0.10), "b": (-0.9, 0.3, 0.10)},
                      (TaskAction("a", 1.0), TaskAction("b", 1.0)), "a", shoulder=(-1.4, 0.15, 0.45))
    return TaskWorker(WorkerParams(**{**STILL, **kw}), task, feedback=feedback, visual=visual,
                      rng_task=np.random.default_rng(100), rng_react=np.random.default_rng(0), start_index=0)


def test_perceive_sees_a_close_tcp_and_nothing_far_away():
    w = _worker(feedback=False, visual=True, visual_notice_prob=1.0, visual_notice_distance=0.15)
    hand = w.position.copy()
    assert w._perceive(1.0, DT, None, Sighting(1.0, tuple(hand + [0.3, 0, 0]), 0.0)) == (False, 0.0, False, False)
    assert w.felt_time == 0.0 and w._fix is None
    felt, want, alarm, visual = w._perceive(1.0, DT, None, Sighting(1.0, tuple(hand + [0.1, 0, 0]), 0.0))
    assert (felt, alarm, visual) == (True, True, True) and want == w.p.visual_retreat
    assert w._fix[0] == 1.0 and w._last_felt == 1.0 and w.felt_time == DT
    assert w.reactions == 0 and w._pending is None  # perceiving decides nothing


def test_perceive_ignores_the_device_without_feedback():
    strong = Percept(70.0, 2.0, 52.0, 0.0)
    assert _worker(feedback=False)._perceive(1.0, DT, strong, None) == (False, 0.0, False, False)
    felt, want, alarm, _ = _worker(feedback=True)._perceive(1.0, DT, strong, None)
    assert felt and alarm and want > 0.0


def test_react_suspends_once_and_retreats_only_for_more_clearance():
    w = _worker()
    w._pending = (1.0, 0.08, False, False)
    w._react(1.0)
    assert w._pending is None and w._suspended and w._suspended_since == 1.0
    assert w.reactions == 1 and w._planned == 0.08 and len(w._subs) == 1
    w._pending = (1.2, 0.05, True, False)  # less than already planned: no new retreat
    w._react(1.2)
    assert w._suspended_since == 1.0 and w.reactions == 1 and w.visual_reactions == 0 and len(w._subs) == 1
    w._pending = (1.3, 0.12, True, True)  # more, after a look-up: a visual reaction, a fix from the look
    w._look_since = 1.25
    w._sighting = Sighting(1.28, (-0.8, 0.0, 0.2), 5.0)  # seen during the look
    w._react(1.3)
    assert w.visual_reactions == 1 and w._planned == 0.12 and w._fix[0] == 1.28 and w._look_since is None
    w._pending = (1.5, 0.2, True, True)
    w._look_since = 1.45
    w._sighting = Sighting(1.40, (-0.7, 0.0, 0.2), 5.0)  # older than the look: not a fix from it
    w._react(1.5)
    assert w._fix[0] == 1.28


def test_maybe_resume_waits_until_calm_then_starts_from_the_retreat():
    w = _worker()
    w._pending = (1.0, 0.08, False, False)
    w._react(1.0)
    off = w._offset(1.0)
    assert w._maybe_resume(1.0, 0.0, False, off) is off and w._suspended  # a retreat under way
    w._last_felt = 1.0
    t = 1.0 + 5.0  # retreat over, nothing felt for longer than any resume delay
    off = w._offset(t)
    here = w._base(t) + off
    new = w._maybe_resume(t, 0.0, False, off)
    assert not w._suspended and w._planned == 0.0 and w._habit == 0.0
    np.testing.assert_array_equal(new, np.zeros(3))
    np.testing.assert_array_equal(w._prev_base, here)  # the retreat is the task's new start


def test_place_hand_adds_the_offset_and_keeps_above_the_table():
    w = _worker()
    base = w._base(0.5).copy()
    pos = w._place_hand(0.5, DT, np.array([0.0, 0.02, -1.0]))
    assert pos is w.position
    assert pos.tolist() == [base[0], base[1] + 0.02, w.p.hand_min_z]


def test_place_hand_jitters_only_at_a_task_point():
    w = _worker(jitter_sd=0.002)
    w._at_target = False
    base = w._base(0.5).copy()
    assert w._place_hand(0.5, DT, np.zeros(3)).tolist() == base.tolist()
    assert w._jit != (0.0, 0.0, 0.0)  # the jitter state still advances (same draws either way)
    w._at_target = True
    assert not np.array_equal(w._place_hand(0.51, DT, np.zeros(3)), base)


def test_noise_rows_are_the_per_step_draws_and_draw_nothing_until_asked(monkeypatch):
    monkeypatch.setattr(runner, "NOISE_BLOCK", 7)
    rng = np.random.default_rng(5)
    rows = runner._noise_rows(rng, 0.004)
    assert rng.bit_generator.state == np.random.default_rng(5).bit_generator.state
    ref = np.random.default_rng(5)
    for _ in range(20):  # across block boundaries
        np.testing.assert_array_equal(next(rows), ref.standard_normal(3) * 0.004)


def test_run_info_reports_only_what_took_part():
    assert runner._run_info(None, None, runner.InProcessDevice(), []) == {}
    w = _worker()
    w.reactions, w.reaction_times = 2, [0.3, 0.5]
    info = runner._run_info(w, None, runner.InProcessDevice(), [(0.2, 0.3, 5, 0.1), (0.25, 0.25, -1, 0.0)])
    assert info["reactions"] == 2 and info["median_reaction_time_s"] == pytest.approx(0.4)
    assert info["whole_body"]["samples"] == 2 and "ssm_stopped_s" not in info and "link" not in info
    assert math.isnan(runner._run_info(_worker(), None, runner.InProcessDevice(), [(0.2, 0.2, -1, 0.0)])
                      ["median_reaction_time_s"])
