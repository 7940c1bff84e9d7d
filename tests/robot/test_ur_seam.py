"""pip's unmodified ur_rtde (RTDEControlInterface, RTDEReceiveInterface)
through our back-end against the emulated controller, each on its own
loopback address. Timings wait on events (ur_rtde's own state, the
controller's events), never on wall-clock windows."""
import asyncio
import re
import time

import numpy as np
import pytest
from ur_fixtures import address, controller, free_address, wait_until  # noqa: F401  (fixtures)
from proxy import PausingProxy

from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, default_goals, run_live
from cohaptics.mocap import open_tracker
from cohaptics.robot import HOME_Q, ProtectiveStopError, RobotError
from cohaptics.robot.rtde import LinkPolicy, URRTDEBackend
from cohaptics.uremu import ControllerConfig
from cohaptics.uremu.process import ControllerProcess


# Each test injects one fault. The thresholds of the others are set loose
# (no watchdog, states up to 1 s old) where a test is not about them, so
# that this loaded machine's own stalls do not stand in for the fault.
LOOSE = LinkPolicy(max_state_age_periods=100)
WATCHDOG_HZ = 4.0  # the stall test's watchdog: 250 ms, well above this machine's own scheduling stalls


@pytest.fixture
def backend(controller, address):
    b = URRTDEBackend(address, watchdog_hz=0.0, link=LOOSE)
    yield b
    b.close()


@pytest.fixture
def strict_watchdog(controller, address):
    # a first short run loads what the loop loads lazily: its first cycles
    # can stall for a second on this machine, which is not the stall tested
    warm = URRTDEBackend(address, watchdog_hz=0.0, link=LOOSE)
    _live(warm, None, duration=1.0)
    warm.close()
    b = URRTDEBackend(address, watchdog_hz=WATCHDOG_HZ, link=LOOSE)
    yield b
    b.close()


def test_connect_read_and_disconnect(controller, address):
    b = URRTDEBackend(address)
    st = b.read_state()
    np.testing.assert_allclose(st.q, HOME_Q)
    assert st.t > 0 and not st.protective_stop and st.info["robot_mode"] == 7
    kinds = [e[1] for e in controller.events()]
    assert kinds == ["program_started"]  # the control script was uploaded over the script port
    b.close()
    assert b.close_errors == []
    ev = controller.wait_for("program_stopped", 10.0)
    assert ev is not None and ev[2] == "stopScript"


def test_not_in_remote_control_is_refused_with_one_line():
    host = free_address()  # not 127.0.0.1: the wheel asks the dashboard
    with ControllerProcess(host, ControllerConfig(remote_control=False)):
        with pytest.raises(RobotError) as ei:
            URRTDEBackend(host)
    msg = str(ei.value)
    assert "remote control" in msg and "\n" not in msg


def test_speedj_at_100_hz_reaches_the_speed_and_speedstop_decelerates(controller, backend):
    qd = np.array([0.2, -0.1, 0.0, 0.0, 0.0, 0.05])
    seen = []
    for _ in range(60):  # 0.6 s at 100 Hz; ramp at speedj_accel 1.5 rad/s^2 takes 0.13 s
        t0 = time.monotonic()
        backend.apply(qd, 0.01)
        seen.append(backend.read_state().qd)
        time.sleep(max(0.0, 0.01 - (time.monotonic() - t0)))
    np.testing.assert_allclose(seen[-1], qd, atol=1e-9)
    lead = [s[0] for s in seen]
    assert all(b >= a - 1e-12 for a, b in zip(lead, lead[1:]))  # a ramp, no overshoot
    state = controller.state()
    assert state["commands"] >= 60 and state["mode"] == "speed"
    backend.stop()
    wait_until(lambda: not np.any(backend.read_state().qd), 5.0, "the arm at rest after speedStop")
    assert controller.state()["mode"] == "hold"


def test_speed_slider_scales_the_motion(controller, backend):
    controller.set_speed_slider(0.5)
    qd = np.array([0.2, 0, 0, 0, 0, 0])
    for _ in range(60):
        backend.apply(qd, 0.01)
        time.sleep(0.01)
    assert backend.read_state().qd[0] == pytest.approx(0.1)
    assert backend.receive.getSpeedScaling() == pytest.approx(0.5)


def test_teach_mode_entered_and_left_in_fdcm(controller, backend):
    backend.apply(np.zeros(6), 0.01, free_drive=True)  # the controller's FDCM branch
    assert backend.in_free_drive and controller.state()["mode"] == "teach"
    controller.push([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])  # a hand turns the wrist

    def cycle(free_drive):  # the loop keeps kicking the watchdog in FDCM too
        backend.apply(np.zeros(6), 0.01, free_drive=free_drive)
        time.sleep(0.005)
        return backend.read_state()

    wait_until(lambda: cycle(True).q[5] > 0.05, 10.0, "the pushed wrist to move")
    cycle(False)  # back to the controller: teach mode is left first
    assert not backend.in_free_drive and controller.state()["mode"] != "teach"
    wait_until(lambda: not np.any(cycle(False).qd), 5.0, "the arm at rest")
    q = backend.read_state().q[5]
    for _ in range(20):
        backend.apply(np.zeros(6), 0.01)
        time.sleep(0.01)
    assert backend.read_state().q[5] == pytest.approx(q)  # the push no longer moves it


def _live(backend, on_cycle, device=None, duration=20.0):
    points = default_goals(backend)
    tracker = open_tracker("sim", sim_center=sum(points) / len(points) + [0.0, 0.0, -0.1])
    try:
        return asyncio.run(run_live(backend, tracker, device, goals=GoalCycler(points), spec=LiveSpec(duration=duration),
                                    hooks=LiveHooks(on_cycle=on_cycle)))
    finally:
        tracker.close()


def test_host_loop_stall_trips_the_controller_watchdog_and_is_reported(controller, strict_watchdog):
    backend = strict_watchdog
    cycles, stalled = [], []

    def on_cycle(out):
        cycles.append(out)
        if not stalled and len(cycles) >= 20 and np.any(controller.state()["qd"]):  # moving when the host stalls
            stalled.append(len(cycles))
            assert controller.wait_for("watchdog", 10.0) is not None  # the host blocks until the robot reacts

    with pytest.raises(RobotError) as ei:
        _live(backend, on_cycle)
    assert "watchdog stopped the control script" in str(ei.value), (str(ei.value), controller.events())
    assert "\n" not in str(ei.value) and len(cycles) == stalled[0]  # reported on the first cycle after the stall
    ev = controller.wait_for("watchdog", 1.0)
    gap_ms = float(re.search(r"for (\d+) ms", ev[2]).group(1))
    limit_ms = 1000.0 / WATCHDOG_HZ
    assert limit_ms < gap_ms <= limit_ms + 2 * 2  # within the watchdog's period and one 2 ms tick of controller time
    wait_until(lambda: not any(controller.state()["qd"]), 5.0, "the arm stopped by the watchdog")


def test_protective_stop_mid_run_raised_within_one_cycle(controller, backend):
    cycles = []

    def on_cycle(out):
        cycles.append(out)
        if len(cycles) == 40:
            controller.protective_stop("injected mid-run")
            wait_until(backend.receive.isProtectiveStopped, 5.0, "ur_rtde to see the protective stop")

    with pytest.raises(ProtectiveStopError, match="protective stop") as ei:
        _live(backend, on_cycle)
    assert "\n" not in str(ei.value) and len(cycles) == 40  # the next cycle raised
    assert backend.receive.getSafetyStatusBits() & (1 << 2)


def test_controller_killed_mid_run_stops_the_loop_and_the_device_goes_safe(controller, backend):
    from cohaptics.device import connect

    cycles = []

    def on_cycle(out):
        cycles.append(out)
        if len(cycles) == 40:
            controller.kill()  # SIGKILL: sockets close, no goodbye
            wait_until(lambda: not backend.receive.isConnected(), 5.0, "ur_rtde to see the connection close")

    async def go():
        device = await connect("emu:")
        points = default_goals(backend)
        tracker = open_tracker("sim", sim_center=sum(points) / len(points) + [0.0, 0.0, -0.1])
        try:
            with pytest.raises(RobotError) as ei:
                await run_live(backend, tracker, device, goals=GoalCycler(points), spec=LiveSpec(duration=20.0),
                               hooks=LiveHooks(on_cycle=on_cycle))
            assert "lost the connection" in str(ei.value), (str(ei.value), len(cycles))
            st = await device.get_status()
            return ei.value, st
        finally:
            tracker.close()
            await device.close()

    t0 = time.monotonic()
    err, st = asyncio.run(go())
    assert "\n" not in str(err) and "not supported" in str(err)
    assert len(cycles) == 40  # the first cycle after the connection closed stopped the loop
    assert st.state == "idle"  # the device got its safe cue: STOP, patterns and motors stopped, contact home
    backend.close()  # nothing is sent to a dead controller: the close does not hang
    assert time.monotonic() - t0 < 15.0


def test_rtde_stall_behind_a_proxy_is_a_protective_stop():
    target, front = free_address(), free_address()
    with ControllerProcess(target) as ctl:
        proxy = PausingProxy(front, target)
        link = LinkPolicy(period_s=0.01, max_state_age_periods=5)
        b = URRTDEBackend(front, watchdog_hz=1.0, link=link)
        try:
            for _ in range(20):
                b.read_state()
                time.sleep(0.01)
            proxy.pause()
            reads = [time.monotonic()]
            with pytest.raises(ProtectiveStopError) as ei:
                for _ in range(10000):
                    b.read_state()
                    reads.append(time.monotonic())
                    time.sleep(0.01)
            reads.append(time.monotonic())
            age_ms = float(re.search(r"state is (\d+) ms old", str(ei.value)).group(1))
            assert "stalled" in str(ei.value) and "\n" not in str(ei.value)
            # seen on the first read past the limit: older by at most the last read interval
            assert 50 < age_ms <= 50 + (reads[-1] - reads[-2]) * 1000 + 5
            assert len(reads) >= 3  # it was not the first read after the pause: a stall, not load
            assert ctl.state()["program_running"]  # the controller itself saw nothing wrong
        finally:
            proxy.resume()
            b.close()
            proxy.close()


def test_reconnect_is_not_supported_the_run_must_start_again(address):
    ctl = ControllerProcess(address).start()
    b = URRTDEBackend(address)
    b.read_state()
    ctl.kill()
    wait_until(lambda: not b.receive.isConnected(), 5.0, "the connection to close")
    with ControllerProcess(address):  # the controller is back
        for _ in range(3):
            with pytest.raises(RobotError, match="reconnecting is not supported"):
                b.read_state()  # the old back-end stays down
        b.close()
        fresh = URRTDEBackend(address)  # a new run connects
        np.testing.assert_allclose(fresh.read_state().q, HOME_Q)
        fresh.close()
