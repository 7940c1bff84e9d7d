"""The recording through the command line: a simulated run recorded and then
analysed prints exactly the table the simulator printed (the issue's "done
when"), ``cohaptics run --record`` with the simulated robot, hand and the
emulated device, Ctrl-C mid-recording, and the one-line errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cohaptics.cli import main
from mcap.reader import make_reader

from cohaptics.record import read_recording

ROOT = Path(__file__).resolve().parents[2]


def _table(stdout: str) -> str:
    """The table part of demo/experiment/analyze output (up to its blank line before report:/figures:)."""
    return stdout.split("\n\nreport:")[0].split("\n\nfigures:")[0]


def test_demo_recording_analysed_gives_byte_for_byte_the_printed_table(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    rec = out / "recording.mcap"
    assert rec.is_file() and "recording: %s" % rec in printed
    assert main(["analyze", str(rec), "--out", str(tmp_path / "an")]) == 0
    analysed = capsys.readouterr().out
    assert _table(analysed) + "\n" == (out / "table.txt").read_text(encoding="utf-8")
    assert _table(analysed) == _table(printed)
    assert "minimum robot-hand distance" in analysed and "3 runs, 296 simulated s" in analysed
    for fig in ("distance.png", "histogram.png", "tcp_from_base.png"):
        assert (tmp_path / "an" / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiment_2_record_to_a_chosen_file_and_no_record(tmp_path, capsys):
    chosen = tmp_path / "exp2.mcap"
    assert main(["experiment", "2", "--out", str(tmp_path / "a"), "--no-progress", "--record", str(chosen)]) == 0
    printed = capsys.readouterr().out
    assert chosen.is_file() and not (tmp_path / "a" / "recording.mcap").exists()
    assert main(["analyze", str(chosen), "--out", str(tmp_path / "an")]) == 0
    assert _table(capsys.readouterr().out) == _table(printed)
    assert main(["experiment", "2", "--out", str(tmp_path / "b"), "--no-progress", "--no-record"]) == 0
    unrecorded = capsys.readouterr().out
    assert not list((tmp_path / "b").glob("*.mcap")) and "recording:" not in unrecorded
    # the same runs with and without recording: the same table but for the wall-time line
    assert _table(unrecorded).splitlines()[:-1] == _table(printed).splitlines()[:-1]


def test_run_record_sim_robot_sim_mocap_emulated_device(tmp_path, capsys):
    path = tmp_path / "live.mcap"
    assert main(["run", "--robot", "sim", "--mocap", "sim", "--device", "emu:", "--duration", "2",
                 "--record", str(path)]) == 0
    assert "recording: %s" % path in capsys.readouterr().err
    rec = read_recording(path)
    assert rec.complete and rec.note == "" and len(rec.runs) == 1
    run = rec.runs[0]
    assert run.meta["condition"] == "with" and run.meta["mocap"] == "sim" and run.summary["steps"] == run.steps
    assert run.steps > 100  # ~200 cycles of 10 ms in 2 s, less any deadline misses
    with open(path, "rb") as fh:  # the device's STATUS, as the live view shows it: in each device message
        device = [json.loads(m.data) for _, ch, m in make_reader(fh).iter_messages(topics=["/cohaptics/device"])]
    assert len(device) == run.steps and device[-1]["status"] is not None and device[-1]["link"] == "up"
    t = run.col("t")
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(run.columns["q"]))
    assert np.nanmax(run.col("sp_depth_mm")) > 0  # setpoints were sent


def test_analyze_real_runs_with_a_baseline(tmp_path, capsys):
    runs = {"with": ["--device", "emu:"], "without": ["--device", "none"],
            "none": ["--device", "none", "--condition", "none"]}
    for name, extra in runs.items():
        assert main(["run", "--robot", "sim", "--mocap", "sim", "--duration", "1", "--record",
                     str(tmp_path / ("%s.mcap" % name))] + extra) == 0
    capsys.readouterr()
    assert main(["analyze", str(tmp_path / "with.mcap"), str(tmp_path / "without.mcap"),
                 "--baseline", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "an")]) == 0
    out = capsys.readouterr().out
    assert "RECORDED RUNS" in out and "runs w/o" in out and "extra path to avoid" in out


def test_ctrl_c_mid_recording_leaves_a_complete_file_whose_run_ended(tmp_path):
    path = tmp_path / "ctrlc.mcap"
    env = dict(os.environ)
    env.pop("COHAPTICS_DEVICE", None)
    proc = subprocess.Popen([sys.executable, "-m", "cohaptics", "run", "--robot", "sim", "--mocap", "sim",
                             "--device", "emu:", "--record", str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=str(ROOT),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while (not path.exists() or path.stat().st_size < 20_000) and time.monotonic() < deadline:
            time.sleep(0.05)  # the first batches are on disk: the loop is running
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "recording: %s" % path in err
    rec = read_recording(path)
    assert rec.complete and rec.note == ""
    assert rec.runs[0].summary is not None and rec.runs[0].summary["steps"] == rec.runs[0].steps > 0


@pytest.mark.parametrize("argv, message", [
    (["analyze", "{tmp}/missing.mcap"], "no recording"),
    (["analyze", "{tmp}/junk.mcap"], "is not a cohaptics MCAP recording"),
    (["run", "--duration", "1", "--record", "{tmp}/no/such/x.mcap"], "does not exist"),
    (["experiment", "2", "--free-drive", "--record", "{tmp}/x.mcap"], "--record is for"),
])
def test_recording_errors_are_one_line_exit_2(tmp_path, capsys, argv, message):
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_analyze_without_a_baseline_says_what_to_record(tmp_path, capsys):
    path = tmp_path / "with.mcap"
    assert main(["run", "--robot", "sim", "--mocap", "sim", "--device", "emu:", "--duration", "0.5",
                 "--record", str(path)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "without" in err and len(err.splitlines()) == 1


def test_ctrl_c_during_a_parallel_experiment_leaves_no_part_files(tmp_path):
    """Parallel runs write part files merged at the end; interrupted, there
    is no table and no recording: the parts are removed, and said so."""
    out = tmp_path / "exp"
    proc = subprocess.Popen([sys.executable, "-m", "cohaptics", "experiment", "3", "--runs", "2", "--jobs", "2",
                             "--out", str(out), "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=str(ROOT), preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("recording.mcap.part*")) and time.monotonic() < deadline:
            time.sleep(0.05)  # the workers are recording
        assert list(out.glob("recording.mcap.part*")), "no part file appeared"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "removed its" in err
    assert list(out.glob("recording.mcap.part*")) == []
