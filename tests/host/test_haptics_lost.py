"""Haptics never die silently (issue 12 §2).

The firmware runs under the MicroPython unix port on a real pty, with a
provisioned secret; the SDK drives it through the serial transport while
``run_live`` drives a simulated UR10. Each trigger that used to leave the
SDK "connected" with a dead session is reproduced: a device reboot, one
AUTH_HELLO from another host, and the session counter running out. The SDK
must authenticate again by itself, and while the cues are not confirmed the
loop must apply its declared policy to the robot and count it.
"""

import asyncio
import os
import time

import numpy as np
import pytest

import cohaptics_protocol as P
from cohaptics.device import connect
from cohaptics.device.client import REKEY_MARGIN
from cohaptics.device.cue_health import CueHealth, judge_cues
from cohaptics.device.keystore import KeyStore, secret_file
from cohaptics.emu.pty import PtyEmulator
from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, LiveStats, default_goals, open_tracker, run_live
from cohaptics.robot.sim import SimRobot

DEV_ID, SECRET = bytes.fromhex("c0ffee02"), bytes(range(32, 64))


class RecordingRobot(SimRobot):
    """The simulated UR10, remembering how it was commanded each cycle."""

    def __init__(self):
        super().__init__()
        self.last = None

    def speedj(self, qd, dt):
        self.last = ("speedj", float(np.linalg.norm(qd)))
        super().speedj(qd, dt)

    def stop(self):
        self.last = ("stop", 0.0)
        super().stop()


async def wait_for(pred, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return pred()


@pytest.fixture
def board(tmp_path):
    flash = tmp_path / "flash"
    flash.mkdir()
    (flash / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))
    store = KeyStore(tmp_path / "keys.json")
    store.put(DEV_ID, SECRET, "bench")
    emu = PtyEmulator("micropython", config_dir=str(flash)).start()
    yield emu, store
    emu.close()


def live_run(emu, store, trigger, policy="slow", after=None):
    """Run the live loop; fire ``trigger(dev)`` once cues are confirmed,
    stop once the session was renewed and cues are confirmed again. Returns
    the stats, the device's stats and, for each cycle after the trigger,
    (cued, robot command, controller speed)."""

    async def go():
        dev = await connect("serial:" + emu.path, keystore=store, backoff=(0.05, 0.5))
        await dev.set_config("status_period_ms", 20)
        events = []
        dev.on_connection(lambda what, detail: events.append(what))
        robot = RecordingRobot()
        points = default_goals(robot)
        tracker = open_tracker("sim", sim_center=points[0] + np.array([0.0, 0.0, -0.6]))  # far: normal motion
        cycles = []
        phase = {"fired": False, "lost": False}
        seen = {"lost": False}  # the loop's own view (on_haptics), not a second reading
        stop = asyncio.Event()

        def on_haptics(lost, reason):
            seen["lost"] = lost

        def on_cycle(out):
            cued = not seen["lost"]
            if phase["fired"]:
                cycles.append((cued, robot.last, float(np.linalg.norm(out.qd))))
            elif cued and len(events) == 0 and robot.commands > 30:
                phase["fired"] = True
                trigger(dev)
            renewed = dev.stats["reauths"] + dev.stats["reconnects"] > 0
            if renewed and len(cycles) >= 20 and all(c[0] for c in cycles[-20:]):
                stop.set()  # session renewed and cues confirmed for 20 cycles

        task = asyncio.ensure_future(run_live(robot, tracker, dev, goals=GoalCycler(points),
                                              spec=LiveSpec(haptics_lost=policy), stop=stop,
                                              hooks=LiveHooks(on_cycle=on_cycle, on_haptics=on_haptics)))
        done = await wait_for(task.done, 30)
        if not done:
            stop.set()
        stats = await task
        if after is not None:
            await after(dev)
        await dev.close()
        return stats, dict(dev.stats), cycles, events, done

    return asyncio.run(asyncio.wait_for(go(), 90))


def check_policy(stats: LiveStats, cycles, policy):
    """Every cycle after the trigger that ran without confirmed cues had the
    policy applied to the robot, and the stats say so."""
    lost = [c for c in cycles if not c[0]]
    assert lost, "the loss was never seen"
    assert stats.haptics_lost_events >= 1 and stats.haptics_lost_cycles >= len(lost) - 1
    assert stats.haptics_lost_s > 0 and "haptics LOST" in stats.summary()
    for cued, cmd, ctrl_speed in lost:
        if policy == "stop":
            assert cmd == ("stop", 0.0)
        else:
            assert cmd[0] == "stop" or cmd[1] <= 0.25 * ctrl_speed + 1e-9


def test_device_reboot_is_noticed_and_the_session_renewed(board):
    emu, store = board
    restarted = []

    def reboot(dev):
        # The MCU resets behind a USB bridge: the port stays open.
        asyncio.get_running_loop().run_in_executor(None, lambda: (emu.restart(), restarted.append(1)))

    stats, dstats, cycles, events, done = live_run(emu, store, reboot, policy="stop")
    # Usually the unauthenticated status after the boot is seen first (re-auth
    # on the open port); a boot slower than dead_after goes the reconnect way.
    assert done and restarted and dstats["reauths"] + dstats["reconnects"] >= 1, (events, dstats)
    assert ("session-lost" in events and "reauthenticated" in events) or "reconnected" in events
    # The board now boots (servo table) and re-authenticates fast enough that
    # the gap can fall between two control cycles; any cycle it covered had
    # the policy applied.
    if any(not c[0] for c in cycles):
        check_policy(stats, cycles, "stop")
    assert cycles[-1][0] and cycles[-1][1][0] == "speedj"  # moving again once cues are back


def intrude(emu, *frames):
    """Another host on the same line writes these frames."""
    fd = os.open(emu.path, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, b"".join(P.wrap(f) for f in frames))
    finally:
        os.close(fd)


HELLO = P.encode_auth_hello(7, b"\x11" * P.HOST_NONCE_LEN)
BAD_PROVE = P.encode_auth_prove(8, b"\x00" * P.PROOF_LEN)


def test_hello_from_another_host_is_noticed_and_the_session_renewed(board):
    # One handshake start drops our session. The SDK renews it at once, often
    # within one control period; any cycle the gap covered had the policy.
    emu, store = board
    stats, dstats, cycles, events, done = live_run(emu, store, lambda dev: intrude(emu, HELLO))
    assert done and dstats["reauths"] >= 1 and "session-lost" in events, (events, dstats)
    if any(not c[0] for c in cycles):
        check_policy(stats, cycles, "slow")


@pytest.mark.parametrize("policy", ["slow", "stop"])
def test_lockout_by_another_host_holds_the_robot_until_renewed(board, policy):
    # A failed proof after the hello locks handshakes out for 1 s: the SDK
    # backs off and retries, and the robot is held by the policy meanwhile.
    emu, store = board
    stats, dstats, cycles, events, done = live_run(emu, store, lambda dev: intrude(emu, HELLO, BAD_PROVE),
                                                   policy=policy)
    assert done and dstats["reauths"] >= 1, (events, dstats)
    assert sum(1 for c in cycles if not c[0]) >= 20  # about a second of the lockout, at 100 Hz
    check_policy(stats, cycles, policy)


def test_counter_exhaustion_renews_the_session_before_it_runs_out(board):
    emu, store = board
    counters = []

    def near_the_end(dev):
        dev._session.jump_counter(P.CTR_MAX - REKEY_MARGIN - 20)

    async def after(dev):
        counters.append(dev._session.current.counter)
        st = await dev.get_status()  # sealed traffic works in the new session
        counters.append(st.flags & P.FLAG_AUTHENTICATED)

    stats, dstats, cycles, events, done = live_run(emu, store, near_the_end, after=after)
    assert done and dstats["reauths"] == 1, (events, dstats)
    assert counters[0] < 10000 and counters[1]
    # Renewed before the end: no sealed frame was refused. The short gap may
    # fall between two cycles; any cycle it covered had the policy applied.
    assert dstats["setpoints_rejected"] == 0
    if any(not c[0] for c in cycles):
        check_policy(stats, cycles, "slow")


def test_ignore_policy_drives_on_but_still_counts(board):
    emu, store = board

    stats, dstats, cycles, events, done = live_run(emu, store, lambda dev: intrude(emu, HELLO, BAD_PROVE),
                                                   policy="ignore-unsafe")
    assert done and stats.haptics_lost_events >= 1 and stats.haptics_policy == "ignore-unsafe"
    lost = [c for c in cycles if not c[0]]
    assert lost and all(c[1] == ("speedj", c[2]) for c in lost)  # full speed: what 'ignore' means


def test_cue_health_rule():
    ok = dict(connected=True, needs_session=True, in_session=True, status_flags=P.FLAG_AUTHENTICATED,
              status_state=P.STATE_ACTIVE, status_age_s=0.01, status_period_s=0.02, reject_age_s=None)
    assert judge_cues(**ok) is CueHealth.OK
    for change, want in ((dict(connected=False), CueHealth.NOT_CONNECTED),
                         (dict(in_session=False), CueHealth.NOT_AUTHENTICATED),
                         (dict(status_flags=0), CueHealth.NOT_AUTHENTICATED),
                         (dict(status_flags=None), CueHealth.NO_STATUS),
                         (dict(status_age_s=1.0), CueHealth.NO_STATUS),
                         (dict(status_state=P.STATE_SAFE), CueHealth.SAFE_STATE),
                         (dict(reject_age_s=0.0), CueHealth.REJECTED)):
        assert judge_cues(**dict(ok, **change)) is want, change
    assert judge_cues(**dict(ok, reject_age_s=5.0)) is CueHealth.OK
    assert judge_cues(**dict(ok, needs_session=False, in_session=False, status_flags=0)) is CueHealth.OK


def test_simulator_counts_steps_without_cues():
    # The in-process firmware on the virtual clock: a link that drops every
    # setpoint for 2 s lets the device's watchdog trip (safe state). The
    # simulator judges cues with the same rule and counts those steps.
    from cohaptics.sim.runner import InProcessDevice, run_exp3
    from cohaptics.sim.scenarios import Exp3Scenario

    class Cut(InProcessDevice):
        def send(self, frame):
            if not 3000 <= self._ms < 5000:
                super().send(frame)

    healthy = run_exp3("with", 0, Exp3Scenario(objects=1))
    cut = run_exp3("with", 0, Exp3Scenario(objects=1), device=Cut())
    assert healthy.haptics_lost_steps == 0
    # 2 s cut, of which the first link_timeout_ms (500 ms) the device still holds.
    assert 100 <= cut.haptics_lost_steps <= 200


def test_cli_policy_flags_reach_the_summary_and_bad_values_are_one_line():
    import subprocess
    import sys

    ok = subprocess.run([sys.executable, "-m", "cohaptics", "run", "--device", "emu:", "--duration", "0.5",
                         "--haptics-lost", "stop"], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "policy stop" in ok.stdout, ok.stderr
    loud = subprocess.run([sys.executable, "-m", "cohaptics", "run", "--device", "emu:", "--duration", "0.2",
                           "--haptics-lost", "ignore-unsafe"], capture_output=True, text=True, timeout=60)
    assert loud.returncode == 0 and "WARNING" in loud.stderr and "ignore-unsafe" in loud.stdout
    bad = subprocess.run([sys.executable, "-m", "cohaptics", "run", "--device", "emu:", "--duration", "0.2",
                          "--slow-fraction", "1.5"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "slow fraction" in bad.stderr
    assert "Traceback" not in bad.stderr
