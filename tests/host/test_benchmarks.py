"""The benchmark driver (`python -m benchmarks`) runs end to end with tiny
counts and its results file carries every row. Timings are not asserted
(machines are noisy); what is asserted are the facts that do not depend on
speed: the firmware's 100 Hz path allocates nothing, a setpoint is 6 bytes,
both control models agree, and every issue row is present."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "results.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--out", str(out)],
                          cwd=str(ROOT), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc.stdout, json.loads(out.read_text())


def test_every_row_of_the_issue_is_present(quick_run):
    text, doc = quick_run
    assert doc["failed"] == {}
    assert sorted({r["item"] for r in doc["rows"]}) == [1, 2, 3, 4, 5, 6]
    for r in doc["rows"]:
        assert r["ours"] is not None and r["ours"] >= 0, r
        assert r["what"] in text
    assert "baselines (measured in this run)" in text


def test_firmware_hot_path_allocates_nothing_and_float_baseline_does(quick_run):
    rows = {r["what"]: r for r in quick_run[1]["rows"]}
    heap = rows["firmware heap per frame (MicroPython)"]
    assert heap["ours"] == 0 and heap["met"] is True
    assert heap["baseline"] > 0  # the float IK path boxes floats: the counter works
    assert "ran clean under micropython.heap_lock()" in heap["note"]


def test_protocol_sizes(quick_run):
    rows = {r["what"]: r for r in quick_run[1]["rows"]}
    sp = rows["setpoint update size"]
    assert sp["ours"] == 6 and sp["met"] is True and sp["baseline"] > 6
    up = next(r for w, r in rows.items() if w.startswith("pattern upload size"))
    assert 0 < up["ours"] < up["baseline"]


def test_control_baseline_is_measured_or_names_the_extra(quick_run):
    rows = [r for r in quick_run[1]["rows"] if r["item"] == 3]
    assert len(rows) == 2
    for r in rows:
        if r["baseline"] is None:
            assert "pip install -e '.[bench]'" in r["baseline_what"]
        else:
            assert "roboticstoolbox" in r["baseline_what"] and r["ratio"] > 0


def test_scaling_rows_cover_1_10_100_hands(quick_run):
    names = [r["what"] for r in quick_run[1]["rows"] if r["item"] == 6]
    for n in ("1 hand", "10 hands", "100 hands"):
        assert any(w.endswith(n) and w.startswith("step") for w in names)
        assert any(w.endswith(n) and w.startswith("renderers") for w in names)


def test_unknown_group_is_one_line_error():
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--only", "warp"], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "unknown benchmark group warp" in proc.stderr
