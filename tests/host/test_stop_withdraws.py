"""stop() drops a setpoint that was posted but not yet streamed: otherwise
the stream loop sends it just after the STOP and the contact goes back on
the skin (seen as a device left 'active' after a run ended on an error)."""

import asyncio

from cohaptics.device import connect


def test_a_setpoint_posted_before_stop_is_not_sent_after_it():
    async def go():
        dev = await connect("emu:")
        try:
            await dev.send_setpoint(30.0, 2.0)  # the stream's last send: the next post waits a period
            sent = dev.stats["setpoints_sent"]
            dev.set_setpoint(60.0, 3.0)  # posted; the stream loop sends it a period after the last send
            await dev.stop()
            await asyncio.sleep(0.1)  # ten stream periods: a withdrawn post never goes out
            st = await dev.get_status()
            return sent, dev.stats["setpoints_sent"], st.state
        finally:
            await dev.close()

    before, after, state = asyncio.run(go())
    assert after == before and state == "idle", (before, after, state)
