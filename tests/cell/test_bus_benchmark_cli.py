"""Issue 24 §5 item 17: ``python -m benchmarks.bus_latency --help`` prints help, not the nine-size run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bus_latency_help_prints_help_and_runs_nothing():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bus_latency", "--help"], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage: python -m benchmarks.bus_latency") and "--quick" in proc.stdout
    assert "p99" not in proc.stdout  # no table: nothing was measured


def test_bus_latency_refuses_an_unknown_option_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bus_latency", "--bogus"], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "unrecognized arguments: --bogus" in proc.stderr
    assert "Traceback" not in proc.stderr
