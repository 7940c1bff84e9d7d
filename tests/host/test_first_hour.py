"""Issue 24 §5: what a new user hit in the first hour, each a one-line
error (or the right answer) instead of a traceback or a silent mistake."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from cohaptics.cli import build_parser, main


def _cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "cohaptics", *args], capture_output=True, text=True, timeout=120,
                          env=env, cwd=cwd)


def _one_line_error(proc, *words):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    for w in words:
        assert w in last, last
    return last


def test_negative_seed_is_one_line(tmp_path):
    _one_line_error(_cli("cell", "--seed", "-1", "--duration", "1", "--out", str(tmp_path)), "--seed", ">= 0")
    _one_line_error(_cli("experiment", "3", "--seed", "-1", "--out", str(tmp_path)), "--seed")


@pytest.mark.parametrize("argv", [["demo"], ["experiment", "3"], ["experiment", "2"],
                                  ["cell", "--duration", "1"]])
def test_an_output_folder_that_cannot_be_made_is_one_line_before_running(argv):
    _one_line_error(_cli(*argv, "--out", "/proc/cohaptics-x"), "cannot create --out /proc/cohaptics-x")


def test_key_store_path_naming_a_directory_is_one_line(tmp_path):
    env = dict(os.environ, COHAPTICS_KEYS=str(tmp_path))
    for argv in (("keys", "tracker", "new", "z"), ("keys", "tracker", "list")):
        _one_line_error(_cli(*argv, env=env), "not a regular file", "COHAPTICS_KEYS")


def test_a_readable_key_store_warns_in_one_line(tmp_path):
    store = tmp_path / "keys.json"
    assert _cli("keys", "tracker", "new", "z", env=dict(os.environ, COHAPTICS_KEYS=str(store))).returncode == 0
    store.chmod(0o644)
    proc = _cli("keys", "tracker", "list", env=dict(os.environ, COHAPTICS_KEYS=str(store)))
    assert proc.returncode == 0
    warning = [ln for ln in proc.stderr.splitlines() if "readable by other users" in ln]
    assert len(warning) == 1 and warning[0].startswith("cohaptics: warning: key store")
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr  # no line of source code after it


def test_esp32_estimate_reproducing_names_code_that_exists():
    text = (ROOT / "docs" / "esp32-estimate.md").read_text()
    assert "frame.py" not in text
    from benchmarks.firmware_path import ir_cmd  # noqa: F401  what the doc's command imports
    from benchmarks.instructions import callgrind  # noqa: F401


def test_load_pattern_takes_a_shipped_example_by_name_anywhere(tmp_path, monkeypatch):
    from cohaptics.patterns import load_pattern

    monkeypatch.chdir(tmp_path)  # not the data folder
    assert load_pattern("heartbeat.json").name == "heartbeat"
    assert load_pattern("heartbeat").name == "heartbeat"
    assert load_pattern("alert.ahap").name == "alert.ahap"
    (tmp_path / "heartbeat.json").write_text('{"name": "mine", "segments": [[100, 0, 50, 0, 50]]}')
    assert load_pattern("heartbeat.json").name == "mine"  # a file of that name wins


@pytest.mark.parametrize("argv, words", [
    (["--march", "bogus", "--compile"], ["invalid choice: 'bogus'"]),
    (["--march", "x64"], ["--march applies to --compile only"]),
    (["--boot-wait", "nan"], ["--boot-wait", ">= 0"]),
    (["--boot-wait", "-5"], ["--boot-wait", ">= 0"]),
])
def test_flash_options_are_checked(argv, words):
    _one_line_error(_cli("flash", "--port", "/dev/ttyUSB9", "--dry-run", *argv), *words)


def test_flash_dry_run_numbers_its_steps_in_order():
    for extra in ((), ("--compile",)):
        proc = _cli("flash", "--port", "/dev/ttyUSB9", "--dry-run", "--no-auth", *extra)
        assert proc.returncode == 0, proc.stderr
        steps = [int(n) for n in re.findall(r"^# (\d+)\. ", proc.stdout, re.M)]
        assert steps == list(range(1, len(steps) + 1)) and len(steps) == 3 + bool(extra), proc.stdout


def test_vendor_source_port_out_of_range_is_refused():
    from cohaptics.mocap.bodies import host_port
    from cohaptics.mocap._errors import PoseSourceError

    with pytest.raises(PoseSourceError, match="port must be 1..65535, got 99999"):
        host_port("127.0.0.1:99999", 1510, "natnet:127.0.0.1:99999?bodies=a", "natnet:HOST[:PORT]")
    assert host_port("127.0.0.1:1511", 1510, "x", "u") == ("127.0.0.1", 1511)


def test_help_texts_carry_no_rest_markup():
    parser = build_parser()
    stack = [parser]
    seen = 0
    while stack:
        p = stack.pop()
        seen += 1
        text = p.format_help()
        assert "``" not in text and ":class:`" not in text, p.prog
        for a in p._actions:
            if hasattr(a, "choices") and isinstance(a.choices, dict):
                stack.extend(a.choices.values())
    assert seen > 15


def test_negative_baud_rate_says_out_of_range():
    from cohaptics.device.connect import BadTargetError, parse_target

    with pytest.raises(BadTargetError, match="out of range"):
        parse_target("serial:/dev/ttyUSB0@-9600")


def test_collinear_calibration_reports_the_lines_real_length():
    from cohaptics.mocap.calibration import CalibrationError, fit_rigid

    line = np.c_[np.linspace(0, 0.4, 9), np.zeros(9), np.zeros(9)]
    with pytest.raises(CalibrationError, match="span 400 mm"):
        fit_rigid(line, line + 0.1)


def test_ur_extra_hint_is_quoted_with_its_pin(monkeypatch):
    import builtins

    from cohaptics.robot.base import RobotError
    from cohaptics.robot.rtde import load_ur_rtde

    real = builtins.__import__
    monkeypatch.setattr(builtins, "__import__", lambda name, *a, **k: (_ for _ in ()).throw(ImportError(name=name))
                        if name.startswith("rtde_") else real(name, *a, **k))
    with pytest.raises(RobotError) as e:
        load_ur_rtde()
    assert "pip install 'cohaptics[ur]'" in str(e.value) and "ur_rtde" in str(e.value).split("cohaptics[ur]'")[1]


def test_run_without_a_device_does_not_claim_haptics_were_confirmed():
    proc = _cli("run", "--mocap", "sim", "--device", "none", "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert "haptics confirmed" not in proc.stdout and "the worker was never cued" in proc.stdout
