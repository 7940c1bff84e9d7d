"""The live loop: runs, counts, and always stops the robot."""

import asyncio
import subprocess
import sys

import numpy as np
import pytest

from cohaptics.live import GoalCycler, default_goals, open_robot, open_tracker, run_live
from cohaptics.robot.sim import SimRobot


def test_run_cli_sim_sim_emu_exits_cleanly():
    proc = subprocess.run([sys.executable, "-m", "cohaptics", "run", "--robot", "sim", "--mocap", "sim",
                           "--device", "emu:", "--duration", "2"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "cycles" in proc.stdout and "robot stopped cleanly" in proc.stdout


def test_loop_stops_robot_on_error():
    robot = SimRobot()
    points = default_goals(robot)
    tracker = open_tracker("sim", sim_center=points[0])

    class Boom:
        calls = 0

        def set_frame_setpoint(self, sp):
            Boom.calls += 1
            if Boom.calls == 20:
                raise RuntimeError("device exploded")

        async def stop(self):
            pass

    with pytest.raises(RuntimeError):
        asyncio.run(run_live(robot, tracker, Boom(), goals=GoalCycler(points), duration=5))
    assert np.all(robot.read_state().qd == 0)  # stopped, not coasting


def test_stale_tracker_means_protective_stop_not_far_away():
    robot = SimRobot()
    points = default_goals(robot)

    class Frozen:
        """A source that delivered one sample and then stalled."""

        def __init__(self):
            from cohaptics.mocap.sources import PoseSample

            self.s = PoseSample(t=0.0, position=np.array(points[0]))

        def read(self):
            return self.s

        def close(self):
            pass

    from cohaptics.mocap import HandTracker

    outs = []
    stats = asyncio.run(run_live(robot, HandTracker(Frozen()), None, goals=GoalCycler(points), duration=0.3,
                                 clock=_fake_clock(), on_cycle=outs.append))
    assert stats.protective_stops == stats.cycles and all(o.protective_stop for o in outs)
    assert "stale" in stats.last_reason


def _fake_clock():
    t = [1.0]

    def clock():
        t[0] += 0.0025
        return t[0]

    return clock


def test_bad_robot_spec():
    from cohaptics.errors import CohapticsError

    with pytest.raises(CohapticsError, match="use sim or ur:HOST"):
        open_robot("kuka")
