"""Reconnection: the emulated RecyGlide (MicroPython unix port on a pty) is
killed and restarted under a connected Device, which must notice, reconnect
with back-off and re-apply the config changes and patterns it made."""

import asyncio
import time

import pytest

from cohaptics.device import connect
from cohaptics.emu.pty import PtyEmulator
from cohaptics.errors import DeviceDisconnectedError, DeviceTimeoutError


def run(coro, limit=60):
    return asyncio.run(asyncio.wait_for(coro, limit))


async def wait_for(pred, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return pred()


async def session_state(dev):
    """What the (possibly new) firmware holds now."""
    period = await dev.get_config("status_period_ms")
    slew = await dev.get_config("slew_deg_s")
    await dev.play(9)  # refused (bad slot) if the upload was not restored
    st = await dev.wait_for_status(lambda s: s.slot == 9, timeout=2.0)
    await dev.stop()
    return period, slew, st


@pytest.mark.parametrize("new_pty", [False, True], ids=["same-pty-silence", "pty-hangup"])
def test_kill_and_restart_reconnects_and_restores(tmp_path, new_pty):
    # same-pty-silence: the firmware dies but the pty stays (a USB bridge whose
    # MCU reset): only missing replies tell. pty-hangup: the pty goes away and
    # comes back under the same (symlinked) path, like a replugged cable.
    link = str(tmp_path / "recyglide")
    emu = PtyEmulator("micropython", link=link).start()
    try:
        async def go():
            dev = await connect("serial:" + link, backoff=(0.05, 0.5))
            events = []
            dev.on_connection(lambda what, detail: events.append((what, detail)))
            await dev.set_config("status_period_ms", 30)
            await dev.set_config("slew_deg_s", 900)
            await dev.define_pattern(9, [(80, 60, 60, 0, 0), (80, 0, 0, 60, 60)], loops=0)
            first = dev.status.uptime_ms if dev.status else 0

            emu.kill(close_pty=new_pty)
            assert await wait_for(lambda: any(w == "lost" for w, _ in events), 10), events
            assert not dev.connected
            with pytest.raises(DeviceDisconnectedError):
                await dev.get_status(timeout=0.3)  # waits for the link, then gives up
            await asyncio.sleep(0.5)  # a few failed attempts with back-off
            await asyncio.get_running_loop().run_in_executor(None, lambda: emu.restart(new_pty=new_pty))
            assert await wait_for(lambda: dev.connected, 20), events
            state = await session_state(dev)
            await dev.close()
            return events, state, dev.stats, first

        events, (period, slew, st), stats, first = run(go())
        assert [w for w, _ in events][:2] == ["lost", "reconnected"]
        assert stats["reconnects"] == 1 and stats["reboots"] == 0  # restored once, not twice
        assert period == 30 and slew == 900
        assert st.slot == 9 and st.uptime_ms < 20000
        assert emu.restarts == 1
    finally:
        emu.close()


def test_quick_reboot_is_noticed_from_the_uptime():
    # Restarted faster than the link is declared dead: the SDK sees the
    # device's uptime go backwards and re-applies its state anyway.
    emu = PtyEmulator("micropython").start()
    try:
        async def go():
            dev = await connect("serial:" + emu.path, dead_after=30.0)
            await dev.set_config("slew_deg_s", 777)
            await dev.define_pattern(9, [(50, 20, 20, 20, 20)])
            await asyncio.sleep(1.3)  # uptime beyond the 1 s reboot margin
            await asyncio.get_running_loop().run_in_executor(None, emu.restart)
            assert await wait_for(lambda: dev.stats["reboots"] == 1, 10)
            await asyncio.sleep(0.5)
            state = await session_state(dev)
            await dev.close()
            return state, dev.stats

        (_, slew, st), stats = run(go())
        assert slew == 777 and st.slot == 9
        assert stats["reconnects"] == 0
    finally:
        emu.close()


def test_without_reconnect_every_call_ends_within_its_timeout():
    emu = PtyEmulator("micropython").start()
    try:
        async def go():
            dev = await connect("serial:" + emu.path, reconnect=False, timeout=0.5)
            emu.kill()  # silent death: no hang-up
            times = []
            for call in (lambda: dev.get_config("slew_deg_s"), dev.get_status, dev.heartbeat,
                         lambda: dev.play("pulse"), lambda: dev.set_config("slew_deg_s", 500),
                         lambda: dev.define_pattern(8, [(10, 1, 1, 1, 1)] * 5)):
                t0 = time.monotonic()
                with pytest.raises((DeviceTimeoutError, DeviceDisconnectedError)) as ei:
                    await call()
                times.append(time.monotonic() - t0)
                assert "\n" not in str(ei.value)
            await dev.close()
            return times

        times = run(go())
        assert max(times) < 5.0  # 0.5 s timeouts, nothing hangs
    finally:
        emu.close()


def test_back_off_gives_up_after_max_attempts():
    emu = PtyEmulator("micropython").start()
    try:
        async def go():
            dev = await connect("serial:" + emu.path, backoff=(0.05, 0.1), max_attempts=3,
                                connect_timeout=0.5)
            what = []
            dev.on_connection(lambda w, d: what.append(w))
            emu.kill(close_pty=True)
            assert await wait_for(lambda: "failed" in what, 15), what
            with pytest.raises(DeviceDisconnectedError, match="after 3 attempts"):
                await dev.get_status()
            await dev.close()
            return what

        what = run(go())
        assert what[0] == "lost" and "failed" in what
    finally:
        emu.close()
