"""BLE end to end on the virtual bumble link, in all four combinations:
central (a) bumble transport / (b) bleak transport with the bumble backend,
against peripheral (c) firmware device core under CPython / (d) the
firmware's own link_ble under the MicroPython unix port.

The link is lossless and has no radio timing: these tests check what
arrives and in which order, never how fast."""

from __future__ import annotations

import asyncio
from array import array

import pytest

import cohaptics_protocol as P
from cohaptics.errors import ProtocolMismatchError
from recyglide import config as fw_config
from recyglide.fivebar import ServoMap
from recyglide.hal_emu import KIND_MOTOR, KIND_SERVO

from ble_helpers import all_combinations, close_sdk, open_sdk, run, start_peripheral

N_SETPOINTS = 1000
WINDOW = 4  # setpoints between two status round trips: below the firmware's 8-frame BLE ring
STEP = 7  # 0.07 mm between setpoints: distinct servo pulses, always within one tick of motion


def servo_pairs(trace):
    """(pulse1, pulse2) per tick, consecutive repeats collapsed."""
    rows = trace[trace[:, 1] == KIND_SERVO]
    pairs = []
    i = 0
    while i + 1 < len(rows):
        if rows[i, 2] == 0 and rows[i + 1, 2] == 1:
            p = (int(rows[i, 3]), int(rows[i + 1, 3]))
            if not pairs or pairs[-1] != p:
                pairs.append(p)
            i += 2
        else:
            i += 1
    return pairs


CUE_MS = 3 * (80 + 80) + 320  # PROTOCOL.md, slot 7 "link-lost"


def _bursts(duty):
    """Number of on-periods in a motor duty sequence."""
    on = duty > 0
    return int(on[0]) + int(((~on[:-1]) & on[1:]).sum()) if len(on) else 0


def _cue_done(trace, cue_ms):
    """The device clock has run past the whole cue since its first pulse."""
    motors = trace[trace[:, 1] == KIND_MOTOR]
    on = motors[motors[:, 3] == 100]
    return len(on) > 0 and motors[-1, 0] - on[0, 0] >= cue_ms + 50


async def wait_trace(probe, pred, timeout=10.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        trace = await probe.trace()
        if pred(trace):
            return trace
        if loop.time() > end:
            raise AssertionError("trace never showed the expected writes (%d rows)" % len(trace))
        await asyncio.sleep(0.05)


def expected_pairs(setpoints):
    servos = ServoMap(fw_config.defaults())
    out = array("i", [0, 0])
    pairs = []
    for pos, depth in setpoints:
        servos.pulses(pos, depth * 10, out)  # the table's depth: 0.01 mm
        pairs.append((out[0], out[1]))
    return pairs


@all_combinations
def test_discovery_connect_caps_and_notifications(central, peripheral):
    async def body():
        probe = await start_peripheral(peripheral)
        try:
            dev = await open_sdk(central)
            try:
                # capabilities came from the GATT read of the capabilities characteristic
                assert dev.caps.proto_major == P.PROTO_MAJOR
                assert dev.caps.max_segments == P.MAX_SEGMENTS and dev.caps.user_slots == range(8, 16)
                # MTU exchange happened (bumble asks for 247 and both sides can do it)
                assert dev.transport.mtu == 244
                # pushed status events arrive as notifications, with no request
                got = []
                dev.on_status(got.append)
                await dev.set_config("status_period_ms", 20)
                while len(got) < 5:
                    await asyncio.sleep(0.02)
                assert all(s.state in ("idle", "active") for s in got)
                reads = [w for w in probe.per.att_log if w.value[0] == P.OP_GET_CAPS]
                assert reads == []  # caps were read from the characteristic, not asked for
            finally:
                await close_sdk(dev)
        finally:
            await probe.per.close()

    run(body())


@all_combinations
def test_1000_setpoints_without_response_all_reach_the_actuators_in_order(central, peripheral):
    async def body():
        probe = await start_peripheral(peripheral, tick_per_setpoint=True)
        try:
            dev = await open_sdk(central)
            try:
                await dev.set_config("slew_deg_s", 3000)  # with response
                await dev.set_config("contact_speed_mm_s", 300)  # each setpoint below is one tick away
                await dev.send_setpoint(0.0, 0.0, "off")
                await dev.get_status()
                await probe.clear_trace()
                setpoints = [(i * STEP, (i % 5) * 3) for i in range(N_SETPOINTS)]  # depth steps <= 1.2 mm
                seqs = []
                for i, (pos, depth) in enumerate(setpoints):
                    seqs.append(await dev.send_setpoint(pos / 100.0, depth / 10.0, "keep"))
                    if i % WINDOW == WINDOW - 1:
                        await dev.get_status()  # everything before it has been handled
                st = await dev.get_status()
                assert st.position_mm == pytest.approx(setpoints[-1][0] / 100.0)
                trace = await probe.trace()
                state = await probe.state()
            finally:
                await close_sdk(dev)
        finally:
            await probe.per.close()
        expected = expected_pairs(setpoints)
        assert all(a != b for a, b in zip(expected, expected[1:]))  # so collapsing repeats loses nothing
        got = servo_pairs(trace)
        assert expected[0] in got
        k = got.index(expected[0])
        assert got[k:k + N_SETPOINTS] == expected  # every setpoint, in order, none dropped
        assert state["frame_errors"] == 0 and state["overruns"] == 0 and state["envelope_errors"] == 0
        # on the air: every SETPOINT as an ATT Write Command, in order; config as a Write Request
        sp = [w for w in probe.per.att_log if w.value[0] == P.OP_SETPOINT]
        assert [w.value[1] for w in sp[-N_SETPOINTS:]] == seqs
        assert {w.kind for w in sp} == {"command"}
        cfg = [w for w in probe.per.att_log if w.value[0] == P.OP_SET_CONFIG]
        assert cfg and {w.kind for w in cfg} == {"request"}

    run(body(), timeout=90)


@all_combinations
def test_pattern_upload_with_response_then_play(central, peripheral):
    segs = [(60, 10, 90, 0, 0), (60, 90, 10, 50, 50), (80, 30, 30, 100, 0)]

    async def body():
        probe = await start_peripheral(peripheral)
        try:
            dev = await open_sdk(central)
            try:
                await dev.define_pattern("user-9", segs, loops=0)
                await dev.play("user-9")
                st = await probe.wait_state(lambda s: s["slot"] == 9 and (s["m1"] or s["m2"]))
                assert st["frame_errors"] == 0
                status = await dev.get_status()
                assert status.slot == 9
            finally:
                await close_sdk(dev)
        finally:
            await probe.per.close()
        defines = [w for w in probe.per.att_log if w.value[0] == P.OP_DEFINE]
        assert len(defines) == 2 and {w.kind for w in defines} == {"request"}  # ceil(3 / 2) chunks, acknowledged
        assert [w.value[4] for w in defines] == [0, 2]  # first segment index of each chunk
        assert bytes(defines[0].value) == P.encode_command(P.OP_DEFINE, defines[0].value[1], 9, 3, 0, 0,
                                                           tuple(segs[:2]))

    run(body())


@all_combinations
def test_disconnect_mid_stream_safe_state_and_reconnect_with_backoff(central, peripheral):
    async def body():
        probe = await start_peripheral(peripheral)
        try:
            dev = await open_sdk(central, backoff=(0.05, 0.4), connect_timeout=1.0)
            events = []
            reconnected = asyncio.Event()

            def on_conn(what, detail):
                events.append((what, detail))
                if what == "reconnected":
                    reconnected.set()

            dev.on_connection(on_conn)
            attempts = []
            orig_open = dev.transport.open

            async def counting_open(timeout):
                attempts.append(timeout)
                return await orig_open(timeout)

            dev.transport.open = counting_open
            try:
                await dev.set_config("link_timeout_ms", 300)
                await probe.clear_trace()
                for i in range(40):  # mid-stream: the contact is out, vibration playing
                    await dev.send_setpoint(20.0 + i * 0.1, 2.0, "near")
                    if i % WINDOW == WINDOW - 1:
                        await dev.get_status()
                before = await probe.state()
                assert before["state"] == P.STATE_ACTIVE and before["m1"] > 0

                await probe.per.drop_link()  # out of range: disconnect, no advertising
                st = await probe.wait_state(lambda s: s["state"] == P.STATE_SAFE)
                assert st["flags"] & P.FLAG_LINK_LOST
                home = array("i", [0, 0])
                ServoMap(fw_config.defaults()).home(home)
                assert (st["target1"], st["target2"]) == (home[0], home[1])  # contact going home
                # the link-lost cue plays once (3 pulses on both motors), then the motors stay off
                cue = P.SLOT_NAMES[P.SLOT_LINK_LOST]
                assert cue == "link-lost"
                trace = await wait_trace(probe, lambda t: _cue_done(t, CUE_MS))
                motors = trace[trace[:, 1] == KIND_MOTOR]
                t_cue = motors[motors[:, 3] == 100][0, 0]  # the cue runs at full duty
                before_cue = motors[(motors[:, 0] < t_cue) & (motors[:, 2] == 0)][:, 3]
                assert 40 in before_cue and before_cue.max() < 100  # "near" was playing: 40 % duty
                for motor in (0, 1):
                    duty = motors[(motors[:, 0] >= t_cue) & (motors[:, 2] == motor)][:, 3]
                    assert set(duty) == {0, 100} and _bursts(duty) == 3 and duty[-1] == 0
                servos = trace[trace[:, 1] == KIND_SERVO]
                assert (servos[-2, 3], servos[-1, 3]) == (home[0], home[1])  # the contact reached home
                assert (await probe.state())["state"] == P.STATE_SAFE

                # the SDK noticed and retries with back-off while nobody advertises
                while len(attempts) < 2:
                    await asyncio.sleep(0.02)
                assert ("lost" in [e[0] for e in events]) and not dev.connected
                await probe.per.resume()
                await asyncio.wait_for(reconnected.wait(), 15)
                detail = [d for w, d in events if w == "reconnected"][0]
                assert int(detail.split()[1]) >= 2  # "after N attempt(s)"
                assert dev.stats["reconnects"] == 1
                # the overrides were re-applied and setpoints flow again
                assert await dev.get_config("link_timeout_ms") == 300
                await dev.send_setpoint(30.0, 1.0, "off")
                st = await dev.get_status()
                assert st.state == "active" and st.position_mm == pytest.approx(30.0) and st.link_lost
            finally:
                await close_sdk(dev)
        finally:
            await probe.per.close()

    run(body(), timeout=90)


@all_combinations
def test_protocol_major_mismatch_is_refused(central, peripheral):
    async def body():
        probe = await start_peripheral(peripheral, proto_major=P.PROTO_MAJOR + 1)
        try:
            with pytest.raises(ProtocolMismatchError) as err:
                await open_sdk(central)
            assert "protocol %d." % (P.PROTO_MAJOR + 1) in str(err.value) and "\n" not in str(err.value)
            # refused means let go: the central disconnected
            loop = asyncio.get_running_loop()
            end = loop.time() + 5
            while probe.per.connection is not None and loop.time() < end:
                await asyncio.sleep(0.02)
            assert probe.per.connection is None and probe.per.connections == 1
            # and nothing that actuates was sent
            assert not [w for w in probe.per.att_log if w.value[0] in (P.OP_SETPOINT, P.OP_SET_CONFIG)]
        finally:
            await probe.per.close()

    run(body())
