#!/usr/bin/env python3
"""Benchmark one full host control step: kinematics + APF controller +
haptic renderer + setpoint frame, against a bare FK call measured in the
same run (the ratio is what to compare between machines).

    python tools/bench_control_step.py [--batches 50] [--per-batch 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cohaptics.control import APFController, Goal, HapticRenderer
from cohaptics.robot import HOME_Q, SimRobot
from cohaptics.robot.kinematics import UR10, fk

DT = 0.01


def median_call_us(fn, batches: int, per_batch: int) -> float:
    fn()  # warm up
    samples = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for _ in range(per_batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / per_batch / 1000.0)
    return statistics.median(samples)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=50)
    ap.add_argument("--per-batch", type=int, default=200)
    a = ap.parse_args()

    robot = SimRobot()
    ctrl = APFController(kinematics=robot.kinematics)
    rend = HapticRenderer()
    x0 = robot.read_state().tcp_position
    goal = Goal(x0 + np.array([0.0, 0.6, 0.0]))
    state = robot.read_state()
    seq = [0]

    def baseline():
        fk(UR10, HOME_Q)

    def make_step(hand):
        def step():
            out = ctrl.step(state, hand, goal, DT)
            rend.render_output(out).frame(seq[0])
            seq[0] += 1
        return step

    def loop_with_sim():
        s = robot.read_state()
        out = ctrl.step(s, hand_far, goal, DT)
        rend.render_output(out).frame(seq[0])
        robot.speedj(out.qd, DT)
        if robot.t > 2.5:
            robot.set_joints(HOME_Q)

    hand_far = x0 + np.array([0.0, 0.0, 2.0])
    hand_near = x0 + np.array([0.0, 0.2, 0.02])
    hands_many = x0 + np.array([[0.0, 0.2, 0.02], [0.1, 0.25, 0.0], [0.5, 0.0, 0.0], [0.0, -0.25, 0.1]])

    base = median_call_us(baseline, a.batches, a.per_batch)
    rows = [
        ("bare numpy FK (baseline)", base),
        ("control step, hand far (position)", median_call_us(make_step(hand_far), a.batches, a.per_batch)),
        ("control step, hand near (collision)", median_call_us(make_step(hand_near), a.batches, a.per_batch)),
        ("control step, 4 tracked points", median_call_us(make_step(hands_many), a.batches, a.per_batch)),
        ("sim read + step + render + speedj", median_call_us(loop_with_sim, a.batches, a.per_batch)),
    ]
    print("median time per call (%d batches x %d calls)" % (a.batches, a.per_batch))
    for name, us in rows:
        print("  %-38s %8.1f us   %6.1f x baseline" % (name, us, us / base))
    worst = max(us for _, us in rows[1:])
    print("slowest full step: %.3f ms = %.1f %% of the 10 ms control period" % (worst / 1000, worst / 100))


if __name__ == "__main__":
    main()
