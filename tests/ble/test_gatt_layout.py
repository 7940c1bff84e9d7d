"""What a central sees on the air, checked against PROTOCOL.md "GATT layout":
advertising data, scan response and the GATT table of both virtual
peripherals (the spec's table written in Python, and the one the firmware's
own link_ble registers under MicroPython)."""

from __future__ import annotations

import asyncio

import pytest

import cohaptics_protocol as P
from bumble.controller import Controller
from bumble.device import Device as BumbleDevice, Peer
from bumble.hci import Address
from bumble.host import Host
from bumble.link import LocalLink
from bumble.transport.common import AsyncPipeSink
from cohaptics.ble import radio
from cohaptics.emu.peripheral import spec_advertising

from ble_helpers import PERIPHERALS, run, start_peripheral

GATT_SERVICES = ("00001800-0000-1000-8000-00805f9b34fb", "00001801-0000-1000-8000-00805f9b34fb")
CCCD = "00002902-0000-1000-8000-00805f9b34fb"


def test_bumble_is_the_pinned_version():
    """The BLE emulation is tested with one bumble release (pyproject pins it)."""
    from importlib.metadata import version

    assert version("bumble") == radio.BUMBLE_VERSION


def test_spec_advertising_payloads():
    adv, resp = spec_advertising()
    assert len(adv) <= 31 and len(resp) <= 31
    assert radio.parse_ad(adv) == [(0x01, b"\x06"), (0x07, radio.uuid_to_ad(P.SERVICE_UUID))]
    assert radio.parse_ad(resp) == [(0x09, b"RecyGlide")]
    info = radio.AdInfo.from_bytes(adv + resp)
    assert info.name == P.DEVICE_NAME and info.service_uuids == [P.SERVICE_UUID]


@pytest.mark.parametrize("peripheral", PERIPHERALS)
def test_what_a_central_sees(peripheral):
    async def body():
        probe = await start_peripheral(peripheral)
        central = await radio.open_device()
        try:
            if peripheral == "micropython":
                # the firmware asked for exactly the spec's payloads, at its 100 ms interval
                adv, resp = spec_advertising()
                assert [r for r in probe.per.adv_requests if r is not None][0] == (100000, adv, resp, True)
                assert probe.per.gap_name == P.DEVICE_NAME.encode()
                assert probe.per.buffers[probe.per.char(P.COMMAND_UUID).key] == (P.MAX_FRAME + 1, False)
            found = await radio.scan(central, 2.0, lambda s: s.info.name == P.DEVICE_NAME)
            assert found, "nothing named RecyGlide heard"
            seen = found[0]
            assert seen.connectable and P.SERVICE_UUID in seen.info.service_uuids and seen.info.flags == 0x06
            conn = await central.connect(seen.address)
            peer = Peer(conn)
            await peer.discover_all()
            ours = [s for s in peer.services if radio.uuid_str(s.uuid) not in GATT_SERVICES]
            assert [radio.uuid_str(s.uuid) for s in ours] == [P.SERVICE_UUID]
            chars = {radio.uuid_str(c.uuid): c for c in ours[0].characteristics}
            assert {u: int(c.properties) for u, c in chars.items()} == {
                P.COMMAND_UUID: 0x08 | 0x04,  # write, write without response
                P.EVENT_UUID: 0x10,  # notify
                P.CAPS_UUID: 0x02,  # read
            }
            assert [radio.uuid_str(d.type) for d in chars[P.EVENT_UUID].descriptors] == [CCCD]
            caps = P.decode_caps_payload(await chars[P.CAPS_UUID].read_value())
            assert caps["proto_major"] == P.PROTO_MAJOR and caps["n_slots"] == P.N_SLOTS
            # one command each way: written without response, answered by notification
            # (status pushes every 100 ms arrive on the same characteristic)
            replies = []
            await peer.subscribe(chars[P.EVENT_UUID], lambda v: replies.append(P.decode_event(bytes(v))))
            await chars[P.COMMAND_UUID].write_value(P.encode_command(P.OP_GET_CAPS, 77), with_response=False)
            while not [e for e in replies if e["event"] == "caps"]:
                await asyncio.sleep(0.01)
            ev = [e for e in replies if e["event"] == "caps"][0]
            assert ev["seq"] == 77 and ev["proto_major"] == P.PROTO_MAJOR
            assert {e["event"] for e in replies} <= {"caps", "status"}
            await conn.disconnect()
        finally:
            await radio.close_device(central)
            await probe.per.close()

    run(body())


def test_bumble_virtual_controller_drops_scan_responses_hence_scan_response_controller():
    """Canary for the pinned bumble (0.0.236): its own virtual Controller
    answers a scan with the advertising data again, so the name in the scan
    response is lost; cohaptics.ble.radio.ScanResponseController fixes that.
    If this fails after a bumble upgrade, the subclass may be unnecessary."""

    async def names(controller_cls):
        link = LocalLink()
        devs = []
        for i, name in enumerate(("peripheral", "central")):
            c = controller_cls(name, link=link)
            d = BumbleDevice(name=name, address=Address("F0:00:00:00:00:0%d" % (i + 1)),
                             host=Host(c, AsyncPipeSink(c)))
            await d.power_on()
            devs.append(d)
        adv, resp = spec_advertising()
        await devs[0].start_advertising(advertising_data=adv, scan_response_data=resp,
                                        advertising_interval_min=20, advertising_interval_max=20)
        heard = await radio.scan(devs[1], 0.3)
        for d in devs:
            await d.power_off()
        return [s.info.name for s in heard]

    assert run(names(Controller)) == [None]
    assert run(names(radio.ScanResponseController)) == [P.DEVICE_NAME]
