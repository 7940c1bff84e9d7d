"""bleak's public API (BleakScanner, BleakClient) on the bumble backend
classes, against the virtual RecyGlide: what the SDK's bleak transport
relies on, checked directly."""

from __future__ import annotations

import asyncio

import pytest

from bleak import BleakClient, BleakScanner
from bleak.exc import BleakGATTProtocolError

import cohaptics_protocol as P
from cohaptics.ble.bleak_bumble_backend import make_backends
from cohaptics.emu.peripheral import VirtualPeripheral

from ble_helpers import run


def test_scan_connect_read_write_notify_disconnect_through_bleak():
    async def body():
        per = VirtualPeripheral()
        await per.start()
        client_cls, scanner_cls = make_backends("virtual")
        try:
            # discovery, filtered by service UUID, name from the scan response
            dev = await BleakScanner.find_device_by_filter(
                lambda d, ad: ad.local_name == P.DEVICE_NAME, timeout=5.0,
                service_uuids=[P.SERVICE_UUID], backend=scanner_cls)
            assert dev is not None and dev.address == per.address
            seen = await BleakScanner.discover(0.3, return_adv=True, service_uuids=["0000180f-0000-1000-8000-00805f9b34fb"],
                                               backend=scanner_cls)
            assert seen == {}  # a filter that does not match hides it

            dropped = asyncio.Event()
            client = BleakClient(dev, disconnected_callback=lambda c: dropped.set(), backend=client_cls)
            await client.connect()
            assert client.is_connected and client.mtu_size == 247
            svc = client.services.get_service(P.SERVICE_UUID)
            props = {c.uuid: sorted(c.properties) for c in svc.characteristics}
            assert props == {P.COMMAND_UUID: ["write", "write-without-response"], P.EVENT_UUID: ["notify"],
                             P.CAPS_UUID: ["read"]}
            assert client.services.get_characteristic(P.COMMAND_UUID).max_write_without_response_size == 244
            caps = P.decode_caps_payload(bytes(await client.read_gatt_char(P.CAPS_UUID)))
            assert caps["proto_major"] == P.PROTO_MAJOR

            events = []
            await client.start_notify(P.EVENT_UUID, lambda ch, data: events.append((ch.uuid, bytes(data))))
            await client.write_gatt_char(P.COMMAND_UUID, P.encode_command(P.OP_HEARTBEAT, 5), response=True)
            await client.write_gatt_char(P.COMMAND_UUID, P.encode_command(P.OP_GET_STATUS, 6), response=False)
            def decoded():
                return [P.decode_event(d) for u, d in events if u == P.EVENT_UUID]

            while not ({"event": "ack", "seq": 5, "op": P.OP_HEARTBEAT} in decoded()
                       and [e for e in decoded() if e["event"] == "status" and e["seq"] == 6]):
                await asyncio.sleep(0.01)
            # (pushed status events may arrive in between: same characteristic)
            assert {e["event"] for e in decoded()} == {"ack", "status"}
            assert [w.kind for w in per.att_log] == ["request", "command"]

            # ATT errors surface as bleak's protocol error (the event value is not readable)
            with pytest.raises(BleakGATTProtocolError) as err:
                await client.read_gatt_char(P.EVENT_UUID)
            assert err.value.code == 0x02  # read not permitted
            with pytest.raises(BleakGATTProtocolError):
                await client.write_gatt_char(P.CAPS_UUID, b"\x00", response=True)
            await client.stop_notify(P.EVENT_UUID)

            # a drop the client did not ask for reaches disconnected_callback
            await per.drop_link()
            await asyncio.wait_for(dropped.wait(), 5)
            assert not client.is_connected
            await client.disconnect()  # harmless when already down
        finally:
            await client_cls.radio.close()
            await per.close()

    run(body())


def test_backend_selected_by_environment_for_the_cli(monkeypatch):
    """COHAPTICS_BLE_BACKEND names this module: the SDK's plain ``ble:``
    transport (what every CLI command uses) then runs on bumble."""
    monkeypatch.setenv("COHAPTICS_BLE_BACKEND", "cohaptics.ble.bleak_bumble_backend")
    monkeypatch.setenv("COHAPTICS_BUMBLE_HCI", "virtual")
    from cohaptics.ble import bleak_bumble_backend
    from cohaptics.device.ble_transport import BleTransport
    from cohaptics.device.client import Device

    async def body():
        per = VirtualPeripheral()
        await per.start()
        tr = BleTransport(name=P.DEVICE_NAME, scan_timeout=2.0)
        assert tr.client_backend is bleak_bumble_backend.CLIENT_BACKEND
        dev = Device(tr, connect_timeout=5.0)
        try:
            await dev.open()
            await dev.play("double-pulse")
            assert (await dev.get_status()).slot == P.SLOT_DOUBLE_PULSE
        finally:
            await dev.close()
            await bleak_bumble_backend.CLIENT_BACKEND.radio.close()
            await per.close()

    run(body())
