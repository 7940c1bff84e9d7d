"""What the SDK (and so `info` and the live view) shows is what the device
commands: after STOP the contact is home, not the last setpoint (issue 12
section 7; link loss: tests/firmware/test_status_applied.py). The in-process
emulator runs the firmware's own code."""

import asyncio

from cohaptics.device import connect


def test_status_after_stop_shows_home():
    async def go():
        dev = await connect("emu:")
        try:
            seq = await dev.send_setpoint(50.0, 2.0, "off")
            active = await dev.wait_for_status(lambda s: s.seq == seq, timeout=2.0)
            await dev.stop()
            stopped = await dev.get_status()
            return active, stopped
        finally:
            await dev.close()

    active, stopped = asyncio.run(asyncio.wait_for(go(), 20))
    assert (active.state, active.position_mm, active.depth_mm) == ("active", 50.0, 2.0)
    assert (stopped.state, stopped.position_mm, stopped.depth_mm) == ("idle", 0.0, 0.0)
