"""BLE transport logic: discovery filter, write modes, notifications, MTU,
disconnection and reconnection.

THIS USES A STAND-IN, NOT A BLUETOOTH STACK. No Bluetooth stack runs in
this environment (no adapter, no BlueZ/D-Bus, no bumble virtual controller
wired up yet), so ``fake_bleak_backend`` provides fake bleak *backend*
classes that are passed to the real ``bleak.BleakScanner`` /
``bleak.BleakClient`` through their ``backend=`` argument; behind the fake
GATT server runs the firmware's own device code. bleak's front end and our
transport run for real; the radio, ATT and the OS stack do not. Another
issue replaces the stand-in with bumble's virtual controller.
"""

import asyncio

import pytest

import cohaptics_protocol as P
import fake_bleak_backend as fake
from cohaptics.device import Device, connect
from cohaptics.device.ble_transport import BleTransport, scan
from cohaptics.errors import DeviceNotFoundError, ProtocolMismatchError

B = dict(ble_backend=fake.FakeClient, scanner_backend=fake.FakeScanner)


def run(coro, limit=30):
    return asyncio.run(asyncio.wait_for(coro, limit))


@pytest.fixture
def peripherals(monkeypatch):
    devs = [
        fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:01", rssi=-70),
        fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:02", rssi=-40),  # same name, stronger
        fake.FakePeripheral("RecyGlide-2", "AA:BB:CC:DD:EE:03", rssi=-60),
        fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:04", rssi=-10, uuids=["0000180d-0000-1000-8000-00805f9b34fb"]),
        fake.FakePeripheral(None, "AA:BB:CC:DD:EE:05", rssi=-5, uuids=[]),
    ]
    monkeypatch.setattr(fake, "PERIPHERALS", devs)
    return devs


def test_discovery_keeps_only_our_service_and_filters_by_name_and_address(peripherals):
    found = run(scan(0.2, backend=fake.FakeScanner))
    # 04 has our name but not our service, 05 advertises nothing: both dropped.
    assert [f.address for f in found] == ["AA:BB:CC:DD:EE:02", "AA:BB:CC:DD:EE:03", "AA:BB:CC:DD:EE:01"]
    assert [f.address for f in run(scan(0.2, name="RecyGlide-2", backend=fake.FakeScanner))] == ["AA:BB:CC:DD:EE:03"]
    assert run(scan(0.2, address="aa:bb:cc:dd:ee:01", backend=fake.FakeScanner))[0].rssi == -70


def test_connect_by_name_never_picks_a_device_without_the_service(peripherals):
    peripherals[0].advertising = peripherals[1].advertising = False
    peripherals[2].name = "Other"

    async def go():
        with pytest.raises(DeviceNotFoundError) as ei:
            await connect("ble:RecyGlide", scan_timeout=0.3, **B)  # only 04 (wrong service) has the name
        return str(ei.value)

    msg = run(go())
    assert "no RecyGlide named 'RecyGlide' found" in msg and "\n" not in msg


def test_write_modes_notifications_and_caps_read(peripherals):
    p = peripherals[2]

    async def go():
        dev = await connect("ble:AA:BB:CC:DD:EE:03", **B)
        assert P.CAPS_UUID in p.reads  # handshake read the capabilities characteristic
        await dev.set_config("status_period_ms", 20)
        await dev.define_pattern(8, [(50, 50, 50, 0, 0)] * 3)
        await dev.play(8)
        dev.set_setpoint(12.0, 1.0, "near")
        st = await dev.wait_for_status(lambda s: s.position_mm == 12.0, timeout=2)
        # Idle until a heartbeat has reached the peripheral (an event, not a
        # window: a loaded machine only makes it later); the bound is a fail-safe.
        end = asyncio.get_running_loop().time() + 20.0
        while (not any(d[0] == P.OP_HEARTBEAT for _, d, _ in p.writes)
               and asyncio.get_running_loop().time() < end):
            await asyncio.sleep(0.02)
        await dev.close()
        return st, dev.stats

    st, stats = run(go())
    by_op = {}
    for uuid, data, response in p.writes:
        assert uuid == P.COMMAND_UUID and len(data) <= 20
        by_op.setdefault(data[0], set()).add(response)
    assert by_op[P.OP_SETPOINT] == {False} and by_op[P.OP_HEARTBEAT] == {False}
    for op in (P.OP_SET_CONFIG, P.OP_DEFINE, P.OP_PLAY, P.OP_GET_CONFIG):
        assert by_op[op] == {True}, op
    assert sum(1 for _, d, _ in p.writes if d[0] == P.OP_DEFINE) == 2  # 3 segments in 2 chunks
    assert st.slot == P.SLOT_NEAR and stats["frames_rx"] > 10 and stats["heartbeats"] >= 1


def test_mtu_is_read_and_a_too_small_one_refused(peripherals):
    peripherals[1].mtu = 185
    peripherals[2].mtu = 20  # impossible in BLE (23 minimum): must be refused

    async def go():
        dev = await connect("ble:AA:BB:CC:DD:EE:02", **B)
        mtu = dev.transport.mtu
        await dev.close()
        with pytest.raises(DeviceNotFoundError, match="MTU"):
            await connect("ble:AA:BB:CC:DD:EE:03", **B)
        return mtu

    assert run(go()) == 182


def test_missing_write_without_response_is_reported(peripherals):
    peripherals[1].props[P.COMMAND_UUID] = ["write"]

    async def go():
        with pytest.raises(DeviceNotFoundError, match="write-without-response"):
            await connect("ble:AA:BB:CC:DD:EE:02", **B)

    run(go())


def test_protocol_major_from_the_caps_characteristic(peripherals):
    peripherals[1].proto_major = P.PROTO_MAJOR + 1

    async def go():
        with pytest.raises(ProtocolMismatchError, match="speaks protocol %d.%d" % (P.PROTO_MAJOR + 1, P.PROTO_MINOR)):
            await connect("ble:AA:BB:CC:DD:EE:02", **B)
        return peripherals[1].client

    assert run(go()) is None  # disconnected again


def test_disconnected_callback_then_reconnect_by_address_restores_state(peripherals):
    p = peripherals[1]

    async def go():
        dev = await connect("ble:RecyGlide", backoff=(0.05, 0.2), **B)
        assert dev.transport.address == p.address  # the one advertising our service under that name
        events = []
        dev.on_connection(lambda w, d: events.append(w))
        await dev.set_config("slew_deg_s", 1234)
        p.drop()
        p.emulator.reboot()
        for _ in range(200):
            if dev.connected and events[-1:] == ["reconnected"]:
                break
            await asyncio.sleep(0.02)
        slew = await dev.get_config("slew_deg_s")
        await dev.close()
        return events, slew

    peripherals[0].advertising = False  # one candidate, so the address is known
    events, slew = run(go())
    assert events[:2] == ["lost", "reconnected"] and slew == 1234


def test_bleak_errors_become_one_line_messages(peripherals):
    async def go():
        tr = BleTransport(address="AA:BB:CC:DD:EE:99", client_backend=fake.FakeClient,
                          scanner_backend=fake.FakeScanner, scan_timeout=0.3)
        with pytest.raises(DeviceNotFoundError) as ei:
            await Device(tr).open()
        return str(ei.value)

    msg = run(go())
    assert "AA:BB:CC:DD:EE:99" in msg and "\n" not in msg
