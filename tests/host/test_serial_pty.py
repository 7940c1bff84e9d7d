"""The real serial transport (pyserial, COBS + CRC envelope) over a real
pseudo-terminal, with the firmware running under the MicroPython unix port
in a subprocess (and, for comparison, in-process under CPython)."""

import asyncio
import fcntl
import os
import struct
import termios
import time

import pytest

import cohaptics_protocol as P
from cohaptics.device import connect
from cohaptics.emu.pty import PtyEmulator
from cohaptics.device.serial_transport import PortBusyError
from cohaptics.errors import DeviceDisconnectedError, DeviceNotFoundError, DeviceTimeoutError


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module", params=["micropython", "cpython"])
def emu(request):
    with PtyEmulator(request.param) as e:
        yield e


def test_handshake_config_setpoint_and_pattern_over_the_pty(emu):
    async def go():
        dev = await connect("serial:" + emu.path)
        assert dev.caps.proto_major == P.PROTO_MAJOR and dev.caps.persist
        cfg = await dev.get_all_config()
        await dev.set_config("status_period_ms", 20)
        seq = await dev.send_setpoint(33.3, 1.5, "near")
        st = await dev.wait_for_status(lambda s: s.seq == seq, timeout=2.0)
        await dev.define_pattern(11, [(60, 80, 80, 0, 0), (60, 0, 0, 80, 80)], loops=0)
        await dev.play(11)
        seen = set()
        async for s in dev.statuses():
            seen.add((s.m1, s.m2))
            if (80, 0) in seen and (0, 80) in seen:
                break
        await dev.stop()
        await dev.set_config("status_period_ms", cfg["status_period_ms"])
        await dev.close()
        return cfg, st

    cfg, st = run(asyncio.wait_for(go(), 20))
    assert cfg["link_timeout_ms"] == 500
    assert st.state == "active" and st.position_mm == 33.3 and st.depth_mm == 1.5 and st.slot == P.SLOT_NEAR


def test_corrupt_envelopes_are_dropped_and_counted(emu):
    async def go():
        dev = await connect("serial:" + emu.path)
        before = (await dev.get_status()).envelope_errors
        good = P.wrap(P.encode_command(P.OP_HEARTBEAT, 7))
        bad = bytearray(good)
        bad[2] ^= 0x40  # CRC no longer matches
        os.write(dev.transport._fd, bytes(bad) + b"\x05\x01\x02\x03\x04\x00")
        after = await dev.get_status()
        await dev.close()
        return before, after

    before, after = run(go())
    assert after.envelope_errors == before + 2


def test_busy_and_missing_ports_give_one_line_errors(emu):
    async def go():
        dev = await connect("serial:" + emu.path)
        try:
            with pytest.raises(PortBusyError) as ei:
                await connect("serial:" + emu.path)
        finally:
            await dev.close()
        return str(ei.value)

    msg = run(go())
    assert "busy" in msg and "\n" not in msg
    with pytest.raises(DeviceNotFoundError) as ei:
        run(connect("serial:/dev/does-not-exist"))
    assert "not found" in str(ei.value) and "\n" not in str(ei.value)


def test_a_pty_with_no_firmware_times_out():
    e = PtyEmulator("cpython").start()
    try:
        e.kill()  # pty open, nothing behind it
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="no answer"):
            run(connect("serial:" + e.path, connect_timeout=0.8))
        assert time.monotonic() - t0 < 10
    finally:
        e.close()


@pytest.mark.parametrize("close_pty", [True, False])
def test_device_gone_mid_command_raises_instead_of_hanging(close_pty):
    e = PtyEmulator("micropython").start()
    try:
        async def go():
            dev = await connect("serial:" + e.path, reconnect=False, timeout=1.0)
            e.kill(close_pty=close_pty)  # hang-up, or silence (MCU died, bridge alive)
            t0 = time.monotonic()
            with pytest.raises((DeviceDisconnectedError, DeviceTimeoutError)) as ei:
                for _ in range(50):
                    await dev.get_config("slew_deg_s")
                    await asyncio.sleep(0.05)
            dt = time.monotonic() - t0
            await dev.close()
            return dt, str(ei.value)

        dt, msg = run(asyncio.wait_for(go(), 30))
        assert "\n" not in msg
        assert dt < 10
    finally:
        e.close()


def _waiting(fd):
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


def test_emulator_with_no_reader_does_not_stall():
    # Nobody reads the device's output while it produces far more than the
    # pty buffers hold (replies to a flood of GET_STATUS written straight into
    # the pty). A firmware blocked writing to a full pty would stop reading
    # its input: check it still consumes a command afterwards.
    e = PtyEmulator("micropython").start()
    try:
        flood = P.wrap(P.encode_command(P.OP_GET_STATUS, 1)) * 50
        os.set_blocking(e.slave, False)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            try:
                os.write(e.slave, flood)
            except BlockingIOError:
                pass
            time.sleep(0.002)
        time.sleep(0.5)
        assert e.alive
        try:
            os.write(e.slave, P.wrap(P.encode_command(P.OP_HEARTBEAT, 2)))
        except BlockingIOError:
            pytest.fail("the firmware stopped reading its input (stalled on a full pty)")
        finally:
            os.set_blocking(e.slave, True)
        waiting = 1
        for _ in range(150):
            waiting = _waiting(e.master)
            if waiting == 0:
                break
            time.sleep(0.02)
        assert waiting == 0

        async def check():
            dev = await connect("serial:" + e.path, connect_timeout=3.0)
            st = await dev.get_status()
            await dev.close()
            return st

        assert run(check()).state in ("idle", "safe")
    finally:
        e.close()


def test_emu_micropython_connection_string_starts_and_stops_the_emulator():
    async def go():
        dev = await connect("emu:micropython")
        emu = dev.transport.emulator
        st = await dev.get_status()
        assert emu.alive and dev.name == "emu:micropython"
        await dev.close()
        return st, emu

    st, emu = run(go())
    assert st.state in ("idle", "safe") and not emu.alive and emu.master == -1
