"""The factory envelope (issue 12 section 4): hard physical limits that
SET_CONFIG cannot leave, impossible configs refused rather than clamped,
factory.json read at boot and failing closed. CPython and MicroPython."""

import sys

import pytest

import cohaptics_protocol as P
from conftest import ROOT, run_micropython
from recyglide import config
from recyglide.device import Device
from recyglide.hal_emu import EmuHal

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import envelope_checks  # noqa: E402

LINE = 45000  # the default contact line, um below the servo axes


def test_set_config_cannot_leave_the_envelope():
    got = envelope_checks.refusals()
    assert got[0] == ("deepest", LINE + 4000)
    assert got[1:7] == [(P.CFG_CONTACT_Y, P.ERR_OUTSIDE_ENVELOPE), (P.CFG_S1_TRIM, P.ERR_OUTSIDE_ENVELOPE),
                        (P.CFG_S1_PULSE_MIN, P.ERR_OUTSIDE_ENVELOPE), (P.CFG_S2_PULSE_MAX, P.ERR_OUTSIDE_ENVELOPE),
                        (P.CFG_DISTAL, P.ERR_OUTSIDE_ENVELOPE), (P.CFG_S1_DIR, P.ERR_OUTSIDE_ENVELOPE)]
    assert got[7] == ("unchanged", True)
    assert got[8:10] == [("min above max", P.ERR_CONFIG_CONFLICT), ("unchanged", True)]
    assert got[10] == ("after reboot", LINE)
    assert got[11] == ("inside", 0, 0, 0)
    assert got[12][1] <= LINE + 4000  # a raised contact line never presses deeper


def test_factory_file_caps_depth_and_stroke_and_refuses_an_open_linkage():
    assert envelope_checks.factory_file() == [
        ("caps", 20, 6000), ("fault", 0), ("distal 52 mm", 0),
        ("distal 10 mm", P.ERR_CONFIG_CONFLICT, 52000), ("capped", 6000, 20, P.FLAG_CLAMPED)]


def test_unreadable_factory_file_fails_closed():
    assert envelope_checks.broken_factory_file() == [P.FLAG_ENVELOPE_FAULT, 0, 0]


def test_factory_directory_fails_closed_real_filesystem(tmp_path):
    (tmp_path / P.ENVELOPE_FILE).mkdir()
    dev = Device(EmuHal(), config.FileSystem(str(tmp_path)))
    assert dev.flags & P.FLAG_ENVELOPE_FAULT and dev.depth_cap == 0


def test_stored_config_outside_the_envelope_is_not_loaded():
    assert envelope_checks.stored_outside() == [0, P.FLAG_CONFIG_DEFAULTED]


def test_envelope_checks_identical_under_micropython():
    expect = [envelope_checks.refusals(), envelope_checks.factory_file(),
              envelope_checks.broken_factory_file(), envelope_checks.stored_outside()]
    out = run_micropython("import envelope_checks as E\nprint([E.refusals(), E.factory_file(), "
                          "E.broken_factory_file(), E.stored_outside()])")
    assert out.strip() == str(expect)


@pytest.mark.parametrize("obj, why", [
    ({"v": 2}, "version"), ({"v": 1, "depth_max": 41}, "depth_max"), ({"v": 1, "stroke": -1}, "stroke"),
    ({"v": 1, "limits": {"nope": [0, 1]}}, "unknown"), ({"v": 1, "limits": {"s1_trim_ddeg": [10, -10]}}, "max"),
    ({"v": 1, "limits": {"s1_pulse_min_us": [300, 2500]}}, "min"), ({"v": 1, "limits": {"s1_direction": [0, 0]}}, "0"),
    ({"v": 1, "limits": {"s1_trim_ddeg": [0.5, 10]}}, "whole"),
])
def test_parse_envelope_refuses_bad_files(obj, why):
    with pytest.raises(ValueError, match=why):
        P.parse_envelope(obj)


def test_envelope_json_round_trip_and_defaults_inside_it():
    env = P.default_envelope()
    assert P.parse_envelope(P.envelope_json(env)) == env
    for key, value in config.defaults(env).items():
        assert P.check_envelope(env, key, value) == 0 and P.check_config(key, value) == 0


GOLDEN = r"""
import json
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
out = []
for v in json.load(open(%r))['envelope_commands']['vectors']:
    dev = Device(EmuHal(), MemFS())
    f = bytes.fromhex(v['hex'])
    r = P.decode_event(bytes(dev.handle(f, len(f))))
    out.append(r['code'] if r['event'] == 'error' else 0)
print(out)
"""


def test_golden_envelope_commands_cpython_and_micropython():
    import contextlib
    import io
    import json

    path = ROOT / "protocol" / "golden_vectors.json"
    vecs = json.loads(path.read_text())["envelope_commands"]["vectors"]
    script = GOLDEN % str(path)
    expect = str([v["error"] for v in vecs])
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(script, {})
    assert buf.getvalue().strip() == expect
    assert run_micropython(script).strip() == expect
