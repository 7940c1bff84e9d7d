"""Fault injection, asserting what the worker or the robot experiences:
a link dropped mid-stream makes the device safe within its watchdog timeout
(in virtual time, and for the firmware under MicroPython over a real pty);
tracker stalls, NaN, jumps and out-of-order samples stop the robot in the
same control step and it resumes only after fresh valid samples."""

import asyncio
import math
import time

import numpy as np
import pytest

import cohaptics_protocol as P
from cohaptics.control import APFConfig, APFController, Goal
from cohaptics.device import connect
from cohaptics.emu import EmulatedRecyGlide, EmuTransport
from cohaptics.emu.pty import PtyEmulator
from cohaptics.mocap import HandTracker
from cohaptics.mocap.guard import SampleGuard
from cohaptics.mocap.sources import PoseSample
from cohaptics.robot.sim import SimRobot


def test_link_drop_mid_stream_makes_device_safe_within_watchdog_timeout():
    async def go():
        emu = EmulatedRecyGlide()
        dev = await connect("emu:virtual", emulator=emu, reconnect=False)
        timeout = dev.link_timeout_ms
        for i in range(100):  # 1 s of 100 Hz streaming with the FDCM cue on
            dev.set_setpoint(10.0 + 0.5 * i, 2.0, "critical")
            emu.advance(10)
        assert emu.device.state == P.STATE_ACTIVE and emu.rendered().m1 > 0
        # the radio goes away: nothing more arrives
        waited = 0
        while emu.device.state != P.STATE_SAFE:
            emu.advance(10)
            waited += 10
            assert waited <= timeout + 10, "device not safe %d ms after the last frame" % waited
        emu.advance(1000)  # link-lost cue (720 ms), then motors off; contact lifted home
        r = emu.rendered()
        home = [0, 0]
        emu.device.servos.home(home)
        assert (r.m1, r.m2) == (0, 0) and list(emu.device.pulse) == home
        return waited, timeout

    waited, timeout = asyncio.run(go())
    assert timeout - 10 <= waited <= timeout + 10


def test_serial_link_dropped_mid_stream_firmware_goes_safe():
    """The firmware under the MicroPython unix port, the real serial
    transport: the host vanishes mid-stream; a later connection finds the
    device in its safe state with the cue over and the motors off."""
    with PtyEmulator("micropython") as emu:
        async def stream_then_vanish():
            dev = await connect("serial:" + emu.path, reconnect=False, heartbeat=False)
            for i in range(50):
                dev.set_setpoint(20.0 + i * 0.5, 1.0, "critical")
                await asyncio.sleep(0.01)
            st = await dev.get_status()
            await dev.transport.close()  # no STOP, no goodbye: the cable is pulled
            return st, dev.link_timeout_ms

        before, timeout_ms = asyncio.run(stream_then_vanish())
        assert before.state == "active" and before.m1 == 70
        time.sleep(timeout_ms / 1000.0 + 1.0)  # past the watchdog and the 720 ms cue

        async def look():
            dev = await connect("serial:" + emu.path, reconnect=False, heartbeat=False)
            st = await dev.get_status()
            await dev.close()
            return st

        after = asyncio.run(look())
        assert after.flags & P.FLAG_LINK_LOST
        assert (after.m1, after.m2) == (0, 0)


class ScriptedSource:
    def __init__(self):
        self.sample = None

    def read(self):
        return self.sample

    def close(self):
        pass


def _setup():
    robot = SimRobot()
    src = ScriptedSource()
    tracker = HandTracker(src, guard=SampleGuard(max_age=0.05, max_speed=5.0, resume_after=3))
    ctrl = APFController(APFConfig(), robot.kinematics)
    goal = Goal(robot.read_state().tcp_position + np.array([0.0, 0.3, 0.0]))
    return robot, src, tracker, ctrl, goal


FAR = np.array([0.9, -0.6, 0.9])  # well outside d_AT


def _step(robot, tracker, ctrl, goal, now):
    out = ctrl.step(robot.read_state(), tracker.update(now), goal, 0.01)
    robot.apply(out.qd, 0.01, free_drive=out.free_drive, stop=out.protective_stop)
    return out


@pytest.mark.parametrize("fault", ["stall", "nan", "jump", "out_of_order", "missing"])
def test_tracker_fault_stops_robot_in_one_step_and_resumes_after_fresh_samples(fault):
    robot, src, tracker, ctrl, goal = _setup()
    t = 1.0
    for _ in range(10):  # healthy: moving under the position controller
        src.sample = PoseSample(t, FAR)
        out = _step(robot, tracker, ctrl, goal, t)
        t += 0.01
    assert not out.protective_stop and np.linalg.norm(out.qd) > 0
    # the fault, on the very next step
    if fault == "stall":
        t += 0.2  # the last sample is now 200 ms old
    elif fault == "nan":
        src.sample = PoseSample(t, [math.nan, 0.0, 0.0])
    elif fault == "jump":
        src.sample = PoseSample(t, FAR + [1.0, 0.0, 0.0])  # 1 m in 10 ms
    elif fault == "out_of_order":
        src.sample = PoseSample(t - 0.05, FAR + [0.001, 0, 0])
    else:
        src.sample = None
        tracker = HandTracker(src, guard=SampleGuard())  # a source that never delivered
    out = _step(robot, tracker, ctrl, goal, t)
    assert out.protective_stop and np.all(out.qd == 0) and out.reason
    assert np.all(robot.read_state().qd == 0)
    # it stays stopped until fresh valid samples have come in, then moves on
    resumed_after = None
    for k in range(1, 8):
        t += 0.01
        src.sample = PoseSample(t, FAR)
        out = _step(robot, tracker, ctrl, goal, t)
        if not out.protective_stop:
            resumed_after = k
            break
    assert resumed_after is not None and resumed_after >= 2
    assert np.linalg.norm(out.qd) > 0
