"""`cohaptics run`'s loop with in-process sources: they share the
controller's clock, so a loaded machine cannot make a simulated hand look
like a sample from the future (a spurious protective stop)."""

import asyncio
import time

import numpy as np

from cohaptics.live import ControllerClock, GoalCycler, LiveSpec, default_goals, open_tracker, run_live
from cohaptics.robot.sim import SimRobot


class LoadedSimRobot(SimRobot):
    """The kinematic UR10, on a machine so loaded that reading the robot state
    takes 20 ms (four times the guard's 5 ms future allowance)."""

    def read_state(self):
        time.sleep(0.02)
        return super().read_state()


def _run(**clock_kw):
    robot = LoadedSimRobot()
    points = default_goals(robot)
    tracker = open_tracker("sim:static", None, sim_center=np.mean(points, axis=0), **clock_kw.get("tracker", {}))
    try:
        return asyncio.run(run_live(robot, tracker, None, goals=GoalCycler(points), spec=LiveSpec(duration=0.5),
                                    **clock_kw.get("loop", {})))
    finally:
        tracker.close()
        robot.close()


def test_simulated_hand_shares_the_controller_clock_under_load():
    clock = ControllerClock()
    stats = _run(tracker={"clock": clock}, loop={"clock": clock.tick})
    assert stats.cycles > 3
    assert "future" not in (stats.last_reason or "")
    # Only the guard's start-up (3 fresh samples before trusting the hand) stops the robot.
    assert stats.protective_stops <= 3, stats.summary()


def test_controller_clock_reads_the_last_tick():
    t = iter([1.0, 2.0, 3.0])
    c = ControllerClock(lambda: next(t))
    assert c() == 1.0 and c() == 1.0
    assert c.tick() == 2.0 and c() == 2.0


def test_the_load_is_enough_to_fool_a_separate_clock():
    """Control for the test above: with its own clock the same hand is read
    20 ms after the controller's now, and the guard calls it the future."""
    stats = _run()
    assert "future" in (stats.last_reason or ""), stats.summary()
