"""Authenticated control over BLE: the SDK's handshake and sealed frames
through both centrals (bumble transport, bleak on bumble) to the virtual
peripheral whose firmware logic has a provisioned secret; a new connection
starts without a session."""

from __future__ import annotations

import pytest

import cohaptics_protocol as P
from cohaptics.emu.peripheral import VirtualPeripheral
from cohaptics.emu.runner import EmulatedRecyGlide
from cohaptics.device.keystore import KeyStore

from ble_helpers import CENTRALS, close_sdk, open_sdk, run

DEV_ID, SECRET = bytes.fromhex("b1e00001"), bytes(range(100, 132))


@pytest.mark.parametrize("central", CENTRALS)
def test_authenticated_session_over_ble(central, tmp_path):
    store = KeyStore(tmp_path / "keys.json")
    store.put(DEV_ID, SECRET)

    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        per = VirtualPeripheral(emulator=emu, tick_per_setpoint=True)
        await per.start()
        try:
            dev = await open_sdk(central, keystore=store, reconnect=False)
            try:
                assert dev.caps.auth_required and emu.device.flags & P.FLAG_AUTHENTICATED
                await dev.send_setpoint(50.0, 1.0, "near")
                await dev.define_pattern(9, [(60, 0, 80, 0, 0), (60, 80, 0, 0, 0), (40, 0, 0, 50, 50)], loops=1)
                st = await dev.get_status()
                assert st.state == "active" and st.flags & P.FLAG_AUTHENTICATED
                assert emu.device.position == 5000 and emu.device.bank.count(9) == 3
            finally:
                await close_sdk(dev)
            # the session belonged to that connection
            assert not emu.device.flags & P.FLAG_AUTHENTICATED
            before = emu.device.position
            reply = P.decode_event(emu.handle(P.encode_setpoint(1, 100, 0, 0)))
            assert reply["code"] == P.ERR_NOT_AUTHENTICATED and emu.device.position == before
        finally:
            await per.close()

    run(go())
