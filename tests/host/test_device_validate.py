"""One host rule per field: cohaptics.device.validate asks the codec and only
words the answer. Pattern files, the SDK and the CLI give the same sentence;
the explicit setpoint/pattern forms replace the mixed ones."""

import ast
import asyncio
import warnings
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cohaptics_protocol as P
from cohaptics.device import DeviceArgumentError, check_loops, check_scale, check_segments, connect
from cohaptics.errors import PatternFileError
from cohaptics.patterns import Pattern

CLI = Path(__file__).resolve().parents[2] / "host" / "cohaptics" / "cli"


def _codec_refuses(op, *args):
    try:
        P.encode_command(op, 0, *args)
    except P.ProtocolError:
        return True
    return False


@settings(max_examples=300, deadline=None)
@given(st.tuples(st.integers(-2, 70000), *[st.integers(-2, 260)] * 4))
def test_segment_rule_is_the_codec_s(seg):
    refused = _codec_refuses(P.OP_DEFINE, P.USER_SLOT_FIRST, 1, 0, 1, (seg,))
    try:
        check_segments([seg])
    except DeviceArgumentError:
        assert refused
    else:
        assert not refused


@settings(max_examples=200, deadline=None)
@given(st.integers(-3, 300))
def test_scale_and_loops_rules_are_the_codec_s(v):
    for check, refused in ((check_scale, _codec_refuses(P.OP_PLAY, 1, v, 1)),
                           # 0xFF passes the codec but is the wire's "slot default" marker.
                           (check_loops, _codec_refuses(P.OP_PLAY, 1, 100, v) or v == P.LOOPS_DEFAULT)):
        try:
            check(v)
        except DeviceArgumentError:
            assert refused, (check, v)
        else:
            assert not refused, (check, v)


@pytest.mark.parametrize("seg, needle", [
    ((10, 0, 101, 0, 0), "segments[0]: m1 end 101 % is out of range 0..100 %"),
    ((0, 0, 0, 0, 0), "segments[0]: duration 0 ms is out of range 1..65535"),
    ((10, 0, 0, 0, 2.5), "segments[0]: 2.5 is not a whole number"),
])
def test_pattern_file_and_sdk_say_the_same(seg, needle):
    with pytest.raises(PatternFileError) as from_file:
        Pattern("p", [seg])

    async def go():
        dev = await connect("emu:virtual")
        try:
            with pytest.raises(DeviceArgumentError) as from_sdk:
                await dev.define_pattern(8, [seg])
            return str(from_sdk.value)
        finally:
            await dev.close()

    sdk = asyncio.run(go())
    assert needle in str(from_file.value) and needle in sdk
    assert str(from_file.value).endswith(sdk)  # the file's message is the SDK's, prefixed by the pattern's name


def test_explicit_setpoint_forms_and_the_deprecated_mixed_one():
    from cohaptics.control.renderer import HapticRenderer

    async def go():
        dev = await connect("emu:virtual")
        sp = HapticRenderer().render(0.08, "fdcm")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # the explicit forms do not warn
                dev.set_frame_setpoint(sp)
                dev.set_setpoint(12.5, 1.0, "off")
                seq = await dev.send_frame_setpoint(sp)
            with pytest.warns(DeprecationWarning, match="set_frame_setpoint"):
                dev.set_setpoint(sp)  # the old mixed form still works, once more
            with pytest.raises(DeviceArgumentError, match="renderer Setpoint"):
                dev.set_frame_setpoint(12.5)
            dev.emulator.advance(50)
            st_ = await dev.get_status()
            return sp, seq, st_
        finally:
            await dev.close()

    sp, seq, st_ = asyncio.run(go())
    assert isinstance(seq, int)
    assert st_.slot == sp.slot and abs(st_.position_mm - sp.position_mm) < 0.5


def test_upload_pattern_and_the_deprecated_define_pattern_form():
    pat = Pattern("p", [(40, 30, 30, 0, 0), (40, 0, 0, 30, 30)], loops=3)

    async def go():
        dev = await connect("emu:virtual")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                await dev.upload_pattern(9, pat)
            with pytest.warns(DeprecationWarning, match="upload_pattern"):
                await dev.define_pattern(10, pat)
            await dev.play(9)  # the device took it
            return dict(dev._connection.patterns)  # what a reconnect re-applies
        finally:
            await dev.close()

    uploaded = asyncio.run(go())
    want = (tuple(pat.segments), 3)
    assert uploaded[9] == want and uploaded[10] == want


def test_cli_imports_only_the_public_device_api():
    # The emulation modules are the emulation layer's (moving to cohaptics.emu).
    allowed = {"cohaptics.device", "cohaptics.emu.pty", "cohaptics.emu.mp_port"}
    bad = []
    for path in sorted(CLI.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cohaptics.device"):
                if node.module not in allowed or any(a.name.startswith("_") for a in node.names):
                    bad.append("%s:%d %s" % (path.name, node.lineno, node.module))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and node.value.startswith("cohaptics.device."):
                bad.append("%s:%d %r" % (path.name, node.lineno, node.value))
    assert not bad, bad


def test_blocking_device_has_the_explicit_forms():
    from cohaptics.control.renderer import HapticRenderer
    from cohaptics.device import BlockingDevice

    sp = HapticRenderer().render(0.08, "fdcm")
    pat = Pattern("p", [(40, 30, 30, 0, 0)], loops=2)
    with BlockingDevice("emu:virtual") as dev:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            dev.upload_pattern(11, pat)
            dev.set_frame_setpoint(sp)
            seq = dev.send_frame_setpoint(sp)
            dev.advance(50)
            st_ = dev.get_status()
        with pytest.warns(DeprecationWarning, match="upload_pattern"):
            dev.define_pattern(12, pat)
        with pytest.raises(DeviceArgumentError, match="renderer Setpoint"):
            dev.set_frame_setpoint((1, 2, 3))
    assert isinstance(seq, int) and st_.slot == sp.slot


def test_cli_and_sdk_word_a_bad_config_value_alike():
    from cohaptics.cli.config import parse_pairs
    from cohaptics.errors import ConfigError

    with pytest.raises(ConfigError) as from_cli:
        parse_pairs(["slew_deg_s=5"])

    async def go():
        dev = await connect("emu:virtual")
        try:
            with pytest.raises(ConfigError) as from_sdk:
                await dev.set_config("slew_deg_s", 5)
            return str(from_sdk.value)
        finally:
            await dev.close()

    assert str(from_cli.value) == asyncio.run(go()) == "slew_deg_s 5 is out of range 10..3000"


def test_blocking_device_wraps_every_public_coroutine_with_its_signature():
    import inspect

    from cohaptics.device import BlockingDevice, Device

    coros = {n for n, f in inspect.getmembers(Device, inspect.iscoroutinefunction)
             if not n.startswith("_") and n not in ("open", "close")}
    assert {"play", "define_pattern", "get_all_config", "send_frame_setpoint"} <= coros
    for name in coros:
        wrapped = getattr(BlockingDevice, name)
        assert not inspect.iscoroutinefunction(wrapped), name
        assert inspect.signature(wrapped) == inspect.signature(getattr(Device, name)), name


def test_device_options_are_frozen_and_checked():
    import dataclasses

    from cohaptics.device import Device, DeviceOptions
    from cohaptics.device.link import LinkState
    from cohaptics.emu import EmuTransport

    with pytest.raises(DeviceArgumentError, match="rate_hz"):
        DeviceOptions(rate_hz=0)
    with pytest.raises(DeviceArgumentError, match="device id"):
        DeviceOptions(device_id="xyz")
    opts = DeviceOptions(timeout=2, device_id="c0ffee01")
    assert opts.timeout == 2.0 and opts.device_id == bytes.fromhex("c0ffee01")
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.timeout = 3.0
    with pytest.raises(DeviceArgumentError, match="not both"):
        Device(EmuTransport(), opts, timeout=1.0)
    dev = Device(EmuTransport(), opts)
    assert dev.options is opts and dev.timeout == 2.0
    with pytest.raises(AttributeError):
        dev._link.undeclared = 1  # the shared state has no room for an attribute defined nowhere
    assert isinstance(dev._link, LinkState)
