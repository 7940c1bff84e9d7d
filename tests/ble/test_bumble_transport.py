"""The SDK's ``bumble:`` transport on its own: connection strings, clear
errors, and a real HCI transport (bumble's TCP HCI, what a serial or USB
controller looks like to bumble) in front of the virtual link -- the path
``cohaptics emulate --ble`` offers to another process."""

from __future__ import annotations

import asyncio
import socket

import pytest

import cohaptics_protocol as P
from cohaptics.ble import radio
from cohaptics.emu.peripheral import VirtualPeripheral, serve
from cohaptics.device.bumble_transport import BumbleTransport, parse_bumble_target
from cohaptics.device.client import Device
from cohaptics.errors import CohapticsError, DeviceNotFoundError

from ble_helpers import run


@pytest.mark.parametrize("text,expected", [
    ("virtual", ("virtual", None, None)),
    ("", ("virtual", None, None)),
    ("RecyGlide@virtual", ("virtual", "RecyGlide", None)),
    ("usb:0", ("usb:0", None, None)),
    ("RecyGlide@usb:0", ("usb:0", "RecyGlide", None)),
    ("usb:0b05:17cb#1", ("usb:0b05:17cb#1", None, None)),  # bumble's own '#': the second such dongle
    ("Lab bench 2@usb:[driver=rtk]0", ("usb:[driver=rtk]0", "Lab bench 2", None)),
    ("c0:ff:ee:00:00:01@serial:/dev/ttyACM0,1000000", ("serial:/dev/ttyACM0,1000000", None, "C0:FF:EE:00:00:01")),
    ("AA:BB:CC:DD:EE:FF/P@tcp-client:127.0.0.1:9100", ("tcp-client:127.0.0.1:9100", None, "AA:BB:CC:DD:EE:FF/P")),
])
def test_connection_strings(text, expected):
    assert parse_bumble_target(text) == expected
    tr = BumbleTransport.from_target(text)
    assert (tr.spec, tr.name, tr.address) == expected


@pytest.mark.parametrize("text", ["@usb:0", "x" * 30 + "@virtual"])
def test_bad_connection_strings_are_one_line_errors(text):
    with pytest.raises(CohapticsError) as err:
        parse_bumble_target(text)
    assert "\n" not in str(err.value) and "bumble:" in str(err.value)


def test_nothing_advertising_is_a_clear_error():
    async def body():
        dev = Device(BumbleTransport("virtual", name="RecyGlide", scan_timeout=0.2), connect_timeout=2.0,
                     reconnect=False)
        with pytest.raises(DeviceNotFoundError) as err:
            await dev.open()
        await dev.close()
        return str(err.value)

    msg = run(body())
    assert "no RecyGlide named 'RecyGlide' advertising on virtual" in msg and "\n" not in msg


def test_controller_that_cannot_be_opened_is_a_clear_error():
    port = _free_port()  # nobody listens there

    async def body():
        with pytest.raises(DeviceNotFoundError) as err:
            await radio.open_device("tcp-client:127.0.0.1:%d" % port)
        return str(err.value)

    msg = run(body())
    assert "cannot open the Bluetooth controller 'tcp-client:127.0.0.1:%d'" % port in msg and "\n" not in msg


def test_over_a_real_hci_transport():
    """Peripheral on the virtual link; the central's controller reached
    through bumble's TCP HCI transport, as a USB or serial dongle would be."""
    port = _free_port()

    async def body():
        bridge = await radio.serve_virtual_hci("tcp-server:127.0.0.1:%d" % port)
        per = VirtualPeripheral()
        await per.start()
        tr = BumbleTransport("tcp-client:127.0.0.1:%d" % port, name=P.DEVICE_NAME, scan_timeout=2.0)
        dev = Device(tr, connect_timeout=5.0)
        try:
            await dev.open()
            assert dev.caps.proto_major == P.PROTO_MAJOR and tr.att_mtu == 247
            await dev.set_config("status_period_ms", 0)
            assert await dev.get_config("status_period_ms") == 0
            await dev.send_setpoint(12.5, 1.0, "off")
            st = await dev.get_status()
            assert st.position_mm == pytest.approx(12.5)
            assert [w.kind for w in per.att_log if w.value[0] == P.OP_SETPOINT] == ["command"]
        finally:
            await dev.close()
            await per.close()
            await bridge.close()

    run(body())


@pytest.mark.parametrize("micropython", [False, True])
def test_serve_for_the_command_line(micropython):
    """cohaptics emulate --ble [--micropython]: a virtual RecyGlide plus an
    HCI bridge that another process reaches with bumble:tcp-client:127.0.0.1:PORT."""
    port = _free_port()
    lines = []

    async def body():
        stop = asyncio.Event()
        task = asyncio.get_running_loop().create_task(
            serve(hci_bridge="tcp-server:127.0.0.1:%d" % port, micropython=micropython, until=stop.is_set,
                  out=lines.append))
        while not lines:
            await asyncio.sleep(0.02)
        hint = lines[0].split("connect with: ")[1]
        assert hint == "bumble:tcp-client:127.0.0.1:%d" % port
        tr = BumbleTransport.from_target("RecyGlide@" + hint[len("bumble:"):], scan_timeout=2.0)
        dev = Device(tr, connect_timeout=5.0)
        try:
            await dev.open()
            await dev.play("pulse")
        finally:
            await dev.close()
            stop.set()
            await asyncio.wait_for(task, 5)

    run(body())
    assert ("MicroPython" if micropython else "CPython") + " firmware logic" in lines[0]


def test_firmware_process_dying_drops_the_link():
    """The MicroPython firmware stops (crash, power loss): the peripheral
    goes silent and the SDK reports the link lost in one line."""
    from cohaptics.emu.peripheral import MicroPythonPeripheral

    async def body():
        per = MicroPythonPeripheral()
        await per.start()
        dev = Device(BumbleTransport("virtual", name=P.DEVICE_NAME, scan_timeout=0.3), connect_timeout=2.0,
                     reconnect=False)
        lost = asyncio.Event()
        details = []
        try:
            await dev.open()
            dev.on_connection(lambda what, detail: (details.append((what, detail)), lost.set()))
            per.proc.kill()
            await asyncio.wait_for(lost.wait(), 10)
            assert not dev.connected and per.connection is None
        finally:
            await dev.close()
            await per.close()
        return details

    details = run(body())
    assert details[0][0] in ("lost", "failed") and "\n" not in details[0][1]


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_bumble_connection_strings_parse():
    from cohaptics.device.connect import BadTargetError, parse_target

    t = parse_target("bumble:RecyGlide@usb:0")
    assert t.kind == "bumble" and t.value == "RecyGlide@usb:0"
    assert parse_target("bumble:").value == "virtual"
    import pytest

    with pytest.raises(BadTargetError):
        parse_target("bumble:@@")
