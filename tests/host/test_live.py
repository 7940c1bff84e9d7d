"""The live loop: runs, counts, and always stops the robot."""

import asyncio
import subprocess
import sys

import numpy as np
import pytest

from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, default_goals, open_robot, open_tracker, run_live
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
        asyncio.run(run_live(robot, tracker, Boom(), goals=GoalCycler(points), spec=LiveSpec(duration=5)))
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
    stats = asyncio.run(run_live(robot, HandTracker(Frozen()), None, goals=GoalCycler(points),
                                 spec=LiveSpec(duration=0.3), clock=_fake_clock(),
                                 hooks=LiveHooks(on_cycle=outs.append)))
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


def test_sim_clock_keeps_the_loop_pace_through_stops_via_after_apply():
    """The loop no longer special-cases SimRobot: after_apply lets a cycle
    that sent no speeds (protective stop here: no hand) pass on the
    simulated clock, and a moving cycle is not counted twice."""
    from cohaptics.mocap import HandTracker

    class Nothing:
        def read(self):
            return None

        def close(self):
            pass

    robot = SimRobot()
    points = default_goals(robot)
    stats = asyncio.run(run_live(robot, HandTracker(Nothing()), None, goals=GoalCycler(points),
                                 spec=LiveSpec(duration=0.1), clock=_fake_clock()))
    assert stats.protective_stops == stats.cycles > 0
    assert robot.t == pytest.approx(stats.cycles * 0.01)
    r = SimRobot()
    r.apply(np.full(6, 0.01), 0.01)
    r.after_apply(0.01)  # speeds were sent: speedj already advanced the clock
    r.apply(np.zeros(6), 0.01, stop=True)
    r.after_apply(0.01)  # none were sent: the period passes anyway
    assert r.t == pytest.approx(0.02)


def test_run_live_takes_its_period_from_the_config_by_default():
    from cohaptics.control import APFConfig
    from cohaptics.mocap import HandTracker

    periods = []

    class Recording(SimRobot):
        def after_apply(self, dt):
            periods.append(dt)
            super().after_apply(dt)

    class Far:
        def __init__(self):
            self.t = 1.0

        def read(self):
            from cohaptics.mocap.sources import PoseSample
            self.t += 0.0025
            return PoseSample(t=self.t, position=np.array([5.0, 5.0, 5.0]))

        def close(self):
            pass

    robot = Recording()
    asyncio.run(run_live(robot, HandTracker(Far()), None, goals=GoalCycler(default_goals(robot)),
                         spec=LiveSpec(duration=0.1, config=APFConfig(rate_hz=50.0)), clock=_fake_clock()))
    assert periods and set(periods) == {0.02}


def test_open_robot_and_open_tracker_live_beside_their_back_ends():
    import cohaptics.live as live
    import cohaptics.mocap as mocap
    import cohaptics.robot as robot_pkg
    from cohaptics.robot.base import RobotError

    assert live.open_robot is robot_pkg.open_robot and live.open_tracker is mocap.open_tracker
    assert isinstance(robot_pkg.open_robot("sim"), SimRobot)
    with pytest.raises(RobotError, match="use sim or ur:HOST"):
        robot_pkg.open_robot("ur:")
    assert "SimRobot" not in open(live.__file__).read()  # no back-end special case in the loop


def test_one_control_period_on_each_side():
    """The host's period (cohaptics.timing) and the firmware's tick agree."""
    from recyglide.app import PERIOD_MS

    from cohaptics.control import APFConfig
    from cohaptics.timing import PERIOD_S, RATE_HZ

    assert PERIOD_S == 1.0 / RATE_HZ and PERIOD_S * 1000.0 == PERIOD_MS
    assert APFConfig().dt == PERIOD_S
