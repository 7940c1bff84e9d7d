"""A relay that injects plain (unsealed) frames into an authenticated
session cannot make the host redo its handshake once per frame (issue 22
§3): renewals are at most one per RENEW_MIN_GAP_S, and the device counts as
not connected meanwhile. Against the firmware in-process; the relay is
test_sealed_events' wrapper transport."""

import asyncio

import cohaptics_protocol as P
from cohaptics.device.client import Device
from cohaptics.device.session import RENEW_MIN_GAP_S
from cohaptics.emu import EmuTransport, EmulatedRecyGlide
from test_sealed_events import DEV_ID, SECRET, Relay, store  # noqa: F401  (store is a fixture)


class CountingRelay(Relay):
    """Counts the handshakes the host starts."""

    def __init__(self, inner):
        super().__init__(inner)
        self.hellos = []

    async def send(self, frame, response):
        if frame[0] == P.OP_AUTH_HELLO:
            self.hellos.append(asyncio.get_running_loop().time())
        await super().send(frame, response)


def test_a_burst_of_plain_statuses_renews_the_session_at_a_bounded_rate(store):  # noqa: F811
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        relay = CountingRelay(EmuTransport(emu, realtime=True))
        dev = Device(relay, keystore=store, backoff=(0.05, 0.5), dead_after=2.0)
        await dev.open()
        loop = asyncio.get_running_loop()
        start = loop.time()
        buf = bytearray(P.STATUS_LEN)
        P.pack_status_into(buf, 0, P.STATE_IDLE, 0, 0, 0, 0, 0, 0, 0, 0, 255, 1)
        plain = bytes(buf)
        injected = 0
        while injected < 20:  # one forged plain STATUS every 20 ms, whatever the host is doing
            relay._deliver(plain)
            injected += 1
            await asyncio.sleep(0.02)
        burst = loop.time() - start
        renewals = len(relay.hellos) - 1  # the first hello opened the session
        for _ in range(400):  # then the host settles into a working session again
            if dev.connected and dev.stats["reauths"] >= 1:
                break
            await asyncio.sleep(0.01)
        await dev.vibrate(30, 30)
        stats = dict(dev.stats)
        await dev.close()
        return renewals, burst, stats

    renewals, burst, stats = asyncio.run(go())
    assert stats["session_losses"] >= 1 and renewals >= 1  # it did renew: the statuses were not ignored
    assert renewals <= 1 + burst / RENEW_MIN_GAP_S, (renewals, burst)  # not one per injected frame
    assert stats["renewals_deferred"] >= 1
