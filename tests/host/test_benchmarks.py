"""The benchmark driver (`python -m benchmarks`) runs end to end with tiny
counts and its results file carries every row. Timings are not asserted
(machines are noisy); what is asserted are the facts that do not depend on
speed: the firmware's 100 Hz path allocates nothing, a setpoint is 6 bytes,
the control models agree, every issue row is present, every wall-clock row
has a median and a minimum, the load is recorded, and each `met` follows
from the figures. The instruction mode is exercised on the cheapest subjects
under the real valgrind (skipped where valgrind is not installed)."""

import json
import os
import shutil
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
    assert {1, 2, 3, 4, 5, 6} <= {r["item"] for r in doc["rows"]}
    for r in doc["rows"]:
        if r["note"].startswith("placeholder"):
            assert r["ours"] is None and r["met"] is None
        else:
            assert r["ours"] is not None and r["ours"] >= 0, r
        assert r["what"] in text
    names = [r["what"] for r in doc["rows"]]
    assert "memory over a long run" in " | ".join(names)  # measured, or its placeholder
    assert any(w.startswith("experiment 3, ") and "--jobs 2" in w for w in names)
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


def test_control_baselines_are_measured_or_name_the_extra(quick_run):
    rows = [r for r in quick_run[1]["rows"] if r["item"] == 3 and r["baseline_what"]]
    libs = {"pinocchio": 2, "roboticstoolbox": 2}
    assert len(rows) == sum(libs.values())
    assert rows[0]["baseline_what"].startswith("same step with pinocchio") and "solve" in rows[0]["baseline_what"]
    for lib, n in libs.items():
        got = [r for r in rows if lib in r["baseline_what"]]
        assert len(got) == n
        for r in got:
            if r["baseline"] is None:
                assert "pip install -e '.[bench]'" in r["baseline_what"]
            else:
                assert r["ratio"] > 0 and r["baseline_min"] <= r["baseline"]


def test_fast_float_ik_baseline_was_checked_bit_identical(quick_run):
    rows = {r["what"]: r for r in quick_run[1]["rows"]}
    fw = rows["firmware 100 Hz path (MicroPython)"]
    assert "single-pass" in fw["baseline_what"]
    assert "bit-identical pulses to the firmware's float IK at all 8323 grid points" in fw["note"]
    assert "four actuator writes" in fw["note"]  # the measured floor
    old = rows["firmware 100 Hz path vs old float IK (MicroPython)"]
    # Which float IK is faster is a timing of the --quick run (tiny counts, any
    # load: at load 13 the two read 59.9 and 64.1 us the wrong way round); the
    # table's Ir rows carry that claim. What holds on any machine: both rows
    # share our path's one measurement, against a measured baseline each.
    assert old["ours"] == fw["ours"] and old["baseline"] > 0 and fw["baseline"] > 0


def test_scaling_rows_cover_1_to_1000_points(quick_run):
    names = [r["what"] for r in quick_run[1]["rows"] if r["item"] == 6]
    for n in ("1 tracked point", "10 tracked points", "100 tracked points", "1000 tracked points"):
        assert any(w.endswith(n) and w.startswith("step") for w in names)
        assert any(w.endswith(n) and w.startswith("renderers") for w in names)


def test_wall_rows_have_median_and_min_and_the_load_is_recorded(quick_run):
    doc = quick_run[1]
    for k in ("start", "end"):
        assert len(doc["load"][k]) == 3 and all(x >= 0 for x in doc["load"][k])
    timed = [r for r in doc["rows"] if r["unit"] in ("us", "ms", "us/frame", "sim s/wall s")
             and "MicroPython subprocess" not in r["what"] and "p99" not in r["what"]]
    assert len(timed) >= 15
    for r in timed:
        assert r["ours_min"] is not None and r["ours_min"] <= r["ours"] * (1 + 1e-12), r
        if r["baseline"] is not None:
            assert r["baseline_min"] <= r["baseline"] * (1 + 1e-12), r
    for r in doc["rows"]:
        if not r["note"].startswith("placeholder"):
            assert len(r["load"]["start"]) == 3 and len(r["load"]["end"]) == 3, r
    assert "median over repeats" in quick_run[0] and "load average" in quick_run[0]


def test_met_follows_from_the_figures(quick_run):
    rows = {r["what"]: r for r in quick_run[1]["rows"]}
    checks = {
        "firmware 100 Hz path (MicroPython)": lambda r: r["ratio"] >= 3.0,
        "control step, median": lambda r: r["ours"] <= 25.0,
        "setpoint -> status over pty, p50": lambda r: r["ours"] <= 0.35,
        "setpoint -> status over pty, p99": lambda r: r["ours"] <= 1.0,
        "step + renderers, 100 tracked points": lambda r: r["ours"] <= 150.0,
        "step + renderers, 1000 tracked points": lambda r: r["ours"] <= 1000.0,
        "experiment 3 sim speed, in-process device": lambda r: r["ours"] >= 300.0,
        # judged only when the traced baseline shows the measure sees growth
        "memory over a 600 s live run (cohaptics run --device emu:, no recording)":
            lambda r: (r["ours"] <= 1.0) if r["baseline"] > 4.0 else None,
    }
    for what, rule in checks.items():
        assert rows[what]["met"] is rule(rows[what]), rows[what]


def test_unknown_group_is_one_line_error():
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--only", "warp"], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "unknown benchmark group warp" in proc.stderr


def _no_valgrind_path(tmp_path):
    # A PATH with this Python but without valgrind.
    d = tmp_path / "bin"
    d.mkdir()
    (d / "python").symlink_to(sys.executable)
    return str(d)


def test_instructions_without_valgrind_is_one_line_error(tmp_path):
    env = dict(os.environ, PATH=_no_valgrind_path(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--instructions", "--only", "protocol"],
                          cwd=str(ROOT), capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "apt-get install valgrind" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_parse_parts_orders_the_dumps(tmp_path):
    from benchmarks import instructions

    for part, ir in ((3, 30), (1, 10), (2, 20)):
        (tmp_path / ("cg.out.%d" % part)).write_text("version: 1\npart: %d\nsummary: %d\ntotals: %d\n" % (part, ir, ir))
    (tmp_path / "valgrind.log").write_text("not a dump\n")
    assert instructions.parse_parts(str(tmp_path)) == [10, 20, 30]


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed (apt-get install valgrind)")
def test_host_instruction_counts_under_callgrind():
    # The real callgrind on the codec: start-up is not counted (a few
    # thousand Ir per call, not the millions an import costs), and JSON
    # costs more than the codec, in the same process.
    from benchmarks import instructions

    ir, missing, _ = instructions.host_ir(["codec", "codec_json"], 5, True)
    assert missing == {}
    assert 1000 < ir["codec"] < 200000
    assert ir["codec_json"] > ir["codec"]
