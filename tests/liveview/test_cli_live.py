"""`cohaptics run --live --lsl` end to end through the CLI, and its one-line
errors (exit 2, no traceback)."""

import importlib.util
import socket
import subprocess
import sys

import pytest

# find_spec, not import: liblsl must first be loaded by test_lsl.py, after it set LSLAPICFG
pytestmark = pytest.mark.skipif(importlib.util.find_spec("foxglove") is None or importlib.util.find_spec("pylsl") is None,
                                reason="needs the live and lsl extras")


def _run(*extra, timeout=90):
    return subprocess.run([sys.executable, "-m", "cohaptics", "run", "--robot", "sim", "--mocap", "sim",
                           "--device", "emu:", *extra], capture_output=True, text=True, timeout=timeout)


def test_run_live_and_lsl_serve_on_loopback_and_the_loop_runs_as_usual():
    proc = _run("--duration", "1", "--live", "--live-port", "0", "--lsl")
    assert proc.returncode == 0, proc.stderr
    assert "live view: ws://127.0.0.1:" in proc.stderr
    assert "LSL outlets (discovered on this machine only" in proc.stderr
    assert "robot stopped cleanly" in proc.stdout and "WARNING: telemetry sink" not in proc.stderr


def test_live_port_taken_is_one_line_naming_the_option():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        proc = _run("--duration", "1", "--live", "--live-port", str(s.getsockname()[1]))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "cannot serve the live view on 127.0.0.1:" in last and "pick another --live-port" in last


def test_live_port_out_of_range_is_one_line():
    proc = _run("--live", "--live-port", "70000")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "--live-port must be 0..65535" in proc.stderr
