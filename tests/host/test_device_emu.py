"""The asyncio Device and BlockingDevice against the in-process emulator
(the firmware's own device code on an emulated clock)."""

import asyncio
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cohaptics_protocol as P
from cohaptics.device import BlockingDevice, Device, DeviceArgumentError, connect, parse_target
from cohaptics.device.connect import BadTargetError
from cohaptics.emu import KIND_MOTOR, KIND_SERVO, EmulatedRecyGlide, EmuTransport
from cohaptics.device.transport import Transport
from cohaptics.errors import (
    CohapticsError,
    ConfigError,
    DeviceDisconnectedError,
    DeviceRejectedError,
    DeviceTimeoutError,
    ProtocolMismatchError,
)


def run(coro):
    return asyncio.run(coro)


# --- pattern upload, then playback checked against the actuator trace ------------------------
def expected_intensity(segments, loops, elapsed):
    """Independent model of the documented pattern semantics (not the firmware's code)."""
    length = sum(s[0] for s in segments)
    if elapsed < 0 or (loops and elapsed >= loops * length):
        return 0, 0
    t = elapsed % length
    for dur, a1, b1, a2, b2 in segments:
        if t < dur:
            return a1 + (b1 - a1) * t // dur, a2 + (b2 - a2) * t // dur
        t -= dur
    raise AssertionError("unreachable")


def test_uploaded_pattern_plays_exactly_as_defined_in_the_actuator_trace():
    segs = [(200, 0, 100, 0, 0), (100, 40, 40, 0, 0), (50, 0, 0, 100, 20), (300, 0, 0, 0, 0), (120, 10, 20, 30, 40)]

    async def go():
        dev = await connect("emu:virtual", emulator=EmulatedRecyGlide(trace=True))
        emu = dev.emulator
        # Thresholds 0: motor duty == pattern intensity, so the trace shows the pattern itself.
        await dev.set_config("m1_threshold_pct", 0)
        await dev.set_config("m2_threshold_pct", 0)
        # Virtual time has no heartbeat task: keep the link watchdog out of the way.
        await dev.set_config("link_timeout_ms", 10000)
        await dev.define_pattern(9, segs, loops=2)
        emu.advance(7)  # play between ticks: the player works in ms, ticks every 10
        emu.clear_trace()
        t_play = emu.now_ms
        await dev.play(9)
        emu.advance(2 * 770 + 200)
        m1 = emu.motor_trace(0)
        m2 = emu.motor_trace(1)
        await dev.close()
        return t_play, m1, m2

    t_play, m1, m2 = run(go())
    assert len(m1) > 150
    exp = np.array([expected_intensity(segs, 2, int(t) - t_play) for t in m1[:, 0]])
    assert np.array_equal(m1[:, 1], exp[:, 0])
    assert np.array_equal(m2[:, 1], exp[:, 1])
    assert m1[:, 1].max() > 90 and m2[:, 1].max() > 90  # the ramps were really played
    assert m1[-1, 1] == 0 and m2[-1, 1] == 0  # both passes ended: motors off


def test_setpoint_reaches_the_servos_and_rendered_contact_matches():
    async def go():
        dev = await connect("emu:virtual", emulator=EmulatedRecyGlide(trace=True))
        dev.set_setpoint(42.5, 2.5, "off")
        dev.emulator.advance(400)  # slew settles (within the 500 ms link timeout)
        r = dev.emulator.rendered()
        st = await dev.get_status()
        servo = dev.emulator.trace(KIND_SERVO)
        await dev.close()
        return r, st, servo

    r, st, servo = run(go())
    assert r.position_mm == pytest.approx(42.5, abs=0.2)
    assert r.depth_mm == pytest.approx(2.5, abs=0.1)
    assert st.state == "active" and st.position_mm == 42.5 and st.depth_mm == 2.5
    assert len(np.unique(servo[:, 3])) > 10  # slewed there over many ticks, not one jump


def test_renderer_setpoint_object_and_vibration_mode():
    from cohaptics.control.renderer import HapticRenderer

    async def go():
        dev = await connect("emu:virtual")
        sp = HapticRenderer().render(0.08, "fdcm")
        dev.set_frame_setpoint(sp)
        dev.emulator.advance(100)
        st = await dev.get_status()
        await dev.close()
        return sp, st

    sp, st = run(go())
    assert st.slot == P.SLOT_CRITICAL and st.m1 == 70 and st.m2 == 70
    assert st.position_mm == pytest.approx(sp.position_mm)


def test_status_callbacks_and_async_iterator_see_pushed_statuses():
    async def go():
        dev = await connect("emu:virtual")
        seen = []
        off = dev.on_status(seen.append)
        got = []

        async def consume():
            async for s in dev.statuses():
                got.append(s)
                if len(got) == 5:
                    return

        task = asyncio.ensure_future(consume())
        await asyncio.sleep(0)
        for _ in range(10):
            dev.emulator.advance(100)
            await asyncio.sleep(0)
        await task
        off()
        dev.emulator.advance(300)
        await dev.close()
        return seen, got

    seen, got = run(go())
    assert len(seen) == 10  # status_period 100 ms, 1000 ms advanced
    assert got == seen[:5]
    assert [s.uptime_ms for s in seen] == sorted(s.uptime_ms for s in seen)


def test_statuses_iterator_ends_on_close():
    async def go():
        dev = await connect("emu:")
        n = 0
        async def consume():
            nonlocal n
            async for _ in dev.statuses():
                n += 1
        task = asyncio.ensure_future(consume())
        await asyncio.sleep(0.25)
        await dev.close()
        await asyncio.wait_for(task, 2)
        return n

    assert run(go()) >= 1


def test_config_checked_locally_and_applied():
    async def go():
        dev = await connect("emu:virtual")
        with pytest.raises(ConfigError, match=r"status_period_ms 99999 is out of range 0\.\.5000"):
            await dev.set_config("status_period_ms", 99999)
        with pytest.raises(ConfigError, match="unknown config key 'nope'"):
            await dev.get_config("nope")
        sent = dev.stats["frames_rx"]
        await dev.set_config("status_period_ms", 20)
        assert await dev.get_config("status_period_ms") == 20
        assert dev.stats["frames_rx"] == sent + 2
        cfg = await dev.get_all_config()
        await dev.save_config()
        await dev.close()
        return cfg

    cfg = run(go())
    assert cfg["status_period_ms"] == 20 and cfg["distal_um"] == 50000
    assert list(cfg) == [r[1] for r in P.CONFIG_KEYS]


def test_pattern_argument_errors_are_caught_before_sending():
    async def go():
        dev = await connect("emu:virtual")
        rx = dev.stats["frames_rx"]
        with pytest.raises(DeviceRejectedError) as ei:
            await dev.define_pattern(8, [(10, 1, 1, 1, 1)] * (P.MAX_SEGMENTS + 1))
        assert ei.value.code == P.ERR_PATTERN_TOO_LARGE
        assert "at most 16" in str(ei.value)
        with pytest.raises(DeviceArgumentError, match="built in"):
            await dev.define_pattern("pulse", [(10, 1, 1, 1, 1)])
        with pytest.raises(DeviceArgumentError, match=r"segments\[0\]: m1 start 101 % is out of range 0\.\.100 %"):
            await dev.define_pattern(8, [(10, 101, 1, 1, 1)])
        with pytest.raises(DeviceArgumentError):
            await dev.play("nonsense")
        with pytest.raises(DeviceArgumentError):
            dev.set_setpoint(80.0)
        with pytest.raises(DeviceArgumentError):
            await dev.vibrate(120, 0)
        assert dev.stats["frames_rx"] == rx  # nothing went out
        # An empty user slot is the device's call.
        with pytest.raises(DeviceRejectedError):
            await dev.play(12)
        await dev.close()

    run(go())


def test_chunked_upload_of_a_loaded_pattern_object(tmp_path):
    from cohaptics.patterns import load_pattern

    path = tmp_path / "p.json"
    path.write_text('{"name": "t", "loops": 3, "segments": [[100, 50, 50, 0, 0], [50, 0, 0, 0, 0], [10, 1, 2, 3, 4]]}')
    pat = load_pattern(path)

    async def go():
        dev = await connect("emu:virtual")
        await dev.upload_pattern(15, pat)
        bank = dev.emulator.device.bank
        got = bank.segments(15), bank.loops[15]
        await dev.close()
        return got

    segs, loops = run(go())
    assert [tuple(s) for s in segs] == [tuple(s) for s in pat.segments] and loops == 3


class SilentTransport(Transport):
    """A link that delivers nothing back: a device that went quiet."""

    def __init__(self):
        super().__init__("silent:")
        self.sent = []

    async def open(self, timeout):
        self._open = True

    async def close(self):
        self._open = False

    async def send(self, frame, response):
        self.sent.append(frame)


def test_no_answer_gives_timeout_with_one_line_message():
    async def go():
        dev = Device(SilentTransport(), connect_timeout=0.5)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError) as ei:
            await dev.open()
        return time.monotonic() - t0, str(ei.value), dev.transport.sent

    dt, msg, sent = run(go())
    assert "\n" not in msg and "no answer from silent:" in msg
    assert len(sent) >= 2 and all(f[0] == P.OP_GET_CAPS for f in sent)  # retried with fresh seqs
    assert len({f[1] for f in sent}) == len(sent)
    assert dt < 5  # bounded by the timeout, not hung


class MajorTwo(EmuTransport):
    """Rewrites the capability replies to the next protocol major."""

    def _deliver(self, frame):
        if frame[0] == P.EV_CAPS:
            frame = frame[:2] + bytes([P.PROTO_MAJOR + 1]) + frame[3:]
        super()._deliver(frame)


def test_protocol_major_mismatch_refused_with_clear_message():
    async def go():
        dev = Device(MajorTwo(realtime=False))
        with pytest.raises(ProtocolMismatchError) as ei:
            await dev.open()
        return str(ei.value), dev.transport.is_open

    msg, still_open = run(go())
    assert "speaks protocol %d.%d but this SDK speaks %d.x" % (P.PROTO_MAJOR + 1, P.PROTO_MINOR, P.PROTO_MAJOR) in msg
    assert "\n" not in msg
    assert not still_open


def test_heartbeat_keeps_the_idle_device_out_of_safe_state():
    async def go(heartbeat):
        emu = EmulatedRecyGlide({"link_timeout_ms": 1000})
        dev = Device(EmuTransport(emu), heartbeat=heartbeat)
        await dev.open()
        dev.set_setpoint(30.0, 1.0)
        await asyncio.sleep(2.5)  # idle: 2.5 link timeouts
        st = await dev.get_status()
        hb = dev.stats["heartbeats"]
        await dev.close()
        return st, hb

    st, hb = run(go(True))
    assert st.state == "active" and not st.link_lost and hb >= 3
    st, hb = run(go(False))  # control: without heartbeats the watchdog trips
    assert st.link_lost and hb == 0


def test_setpoints_latest_wins_and_paced():
    async def go():
        dev = await connect("emu:", rate_hz=50)
        for i in range(100):  # no await in between: one send, the last value
            dev.set_setpoint(i * 0.5)
        await asyncio.sleep(0.1)
        burst = dev.stats["setpoints_sent"]
        pos = (await dev.get_status()).position_mm
        t0 = dev._link.now()
        n0 = dev.stats["setpoints_sent"]
        while dev._link.now() - t0 < 0.5:
            dev.set_setpoint(10.0 + (dev._link.now() - t0))
            await asyncio.sleep(0.001)
        elapsed = dev._link.now() - t0
        paced = dev.stats["setpoints_sent"] - n0
        await dev.close()
        return burst, pos, paced, elapsed

    burst, pos, paced, elapsed = run(go())
    assert burst == 1 and pos == 49.5
    assert 5 <= paced <= elapsed * 50 + 2  # never faster than rate_hz


def test_reconnect_after_drop_restores_config_and_patterns():
    async def go():
        emu = EmulatedRecyGlide()
        tr = EmuTransport(emu)
        dev = Device(tr, backoff=(0.05, 0.2))
        await dev.open()
        events = []
        dev.on_connection(lambda what, detail: events.append(what))
        await dev.set_config("slew_deg_s", 300)
        await dev.define_pattern(10, [(100, 30, 30, 30, 30)], loops=0)
        tr.simulate_drop()
        emu.reboot()  # and the device lost its RAM meanwhile
        assert emu.device.cfg[P.CFG_SLEW_DEG_S] == 600 and emu.device.bank.count(10) == 0
        with pytest.raises(DeviceDisconnectedError):
            await dev._requests.request(P.OP_HEARTBEAT, timeout=0.0001)
        for _ in range(100):
            if dev.connected:
                break
            await asyncio.sleep(0.02)
        await dev.play(10)  # waits for the link if needed
        state = emu.device.cfg[P.CFG_SLEW_DEG_S], emu.device.bank.count(10)
        await dev.close()
        return events, state, dev.stats["reconnects"]

    events, (slew, nseg), reconnects = run(go())
    assert events[:2] == ["lost", "reconnected"] and reconnects == 1
    assert slew == 300 and nseg == 1


def test_device_reboot_without_link_drop_is_detected_and_state_restored():
    async def go():
        emu = EmulatedRecyGlide()
        dev = Device(EmuTransport(emu))
        await dev.open()
        await dev.set_config("status_period_ms", 20)
        await dev.define_pattern(8, [(50, 10, 10, 10, 10)])
        await asyncio.sleep(1.5)  # uptime > 1 s
        emu.reboot()
        # Until the SDK has seen the reboot and re-applied both (an event; the
        # bound is a fail-safe a loaded machine does not reach).
        end = asyncio.get_running_loop().time() + 20.0
        while asyncio.get_running_loop().time() < end and not (
                dev.stats["reboots"] and emu.device.bank.count(8)
                and emu.device.cfg[P.CFG_STATUS_PERIOD_MS] == 20):
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.1)  # a second reboot, wrongly seen, would count here
        got = dev.stats["reboots"], emu.device.cfg[P.CFG_STATUS_PERIOD_MS], emu.device.bank.count(8)
        await dev.close()
        return got

    assert run(go()) == (1, 20, 1)


def test_drop_without_reconnect_fails_iterators_and_calls():
    async def go():
        tr = EmuTransport()
        dev = Device(tr, reconnect=False)
        await dev.open()
        err = None

        async def consume():
            nonlocal err
            try:
                async for _ in dev.statuses():
                    pass
            except DeviceDisconnectedError as e:
                err = e

        task = asyncio.ensure_future(consume())
        await asyncio.sleep(0.05)
        tr.simulate_drop("radio gone")
        await asyncio.wait_for(task, 2)
        with pytest.raises(DeviceDisconnectedError, match="radio gone"):
            await dev.get_status()
        await dev.close()
        return err

    err = run(go())
    assert err is not None and "radio gone" in str(err)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=24), max_size=20))
def test_garbage_events_never_break_the_client(frames):
    async def go():
        dev = await connect("emu:virtual")
        for f in frames:
            dev._requests.on_frame(f)
        st = await dev.get_status()
        await dev.close()
        return st

    assert run(go()).state in ("idle", "active", "safe")


@given(st.text(max_size=40))
def test_connection_strings_parse_or_fail_with_one_line(text):
    try:
        t = parse_target(text)
    except BadTargetError as e:
        assert "\n" not in str(e)
    else:
        assert t.kind in ("emu", "serial", "ble")


def test_connection_string_forms():
    assert parse_target("serial:/dev/ttyUSB0@9600").baudrate == 9600
    assert parse_target("serial:COM3").value == "COM3"
    assert parse_target("ble:aa:bb:cc:dd:ee:ff").is_address
    assert parse_target("ble:RecyGlide").value == "RecyGlide"
    assert parse_target("emu:micropython").value == "micropython"
    for bad in ("usb:x", "serial:", "serial:/dev/x@fast", "emu:qemu", "nonsense"):
        with pytest.raises(BadTargetError):
            parse_target(bad)


def test_blocking_device_real_time_and_virtual():
    with BlockingDevice("emu:") as dev:
        assert dev.caps.proto_major == P.PROTO_MAJOR
        dev.play("pulse")
        dev.set_setpoint(20.0, 1.0, "near")
        st = dev.wait_for_status(lambda s: s.position_mm == 20.0, timeout=2.0)
        assert st.slot == P.SLOT_NEAR
        n = 0
        for _ in dev.statuses(timeout=2.0):
            n += 1
            if n == 2:
                break
        with pytest.raises(ConfigError):
            dev.set_config("link_timeout_ms", 1)
    with pytest.raises(DeviceDisconnectedError):
        dev.get_status()
    with BlockingDevice("emu:virtual") as dev:
        pushed = []
        for _ in range(10):  # virtual time: keep sending as time advances
            dev.set_setpoint(10.0)
            pushed += dev.advance(100)
        assert len(pushed) == 10
        assert dev.get_status().position_mm == 10.0
        assert dev.emulator.rendered().position_mm == pytest.approx(10.0, abs=0.2)


def test_the_emulator_keeps_no_trace_unless_asked():
    # Flat memory in long runs (issue 26 §5): no trace by default, and asking
    # one of it is a clear error rather than an empty array.
    emu = EmulatedRecyGlide()
    emu.handle(P.encode_setpoint(1, 3000, 20, P.VIB_OFF))
    emu.advance(60_000)
    assert emu._chunks == [] and emu._n_chunk == 0  # 24,000 writes harvested and dropped, none kept
    with pytest.raises(CohapticsError, match="trace=True"):
        emu.trace()


def test_emulator_is_fast_enough_for_long_simulations():
    # Not a timing assertion: checks the trace keeps everything over minutes of
    # virtual time (4 records per tick) and the clock unwraps.
    emu = EmulatedRecyGlide(start_ms=(1 << 30) - 5000, trace=True)  # crosses the 2**30 tick wrap
    emu.handle(P.encode_command(P.OP_PLAY, 1, P.SLOT_NEAR, 100, 0))
    emu.clear_trace()
    emu.advance(3 * 60 * 1000)
    tr = emu.trace(KIND_MOTOR, 0)
    assert len(tr) == 18000 and np.all(np.diff(tr[:, 0]) == 10)
    assert emu.status()["uptime_ms"] == 180000
