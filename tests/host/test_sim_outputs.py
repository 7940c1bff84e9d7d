"""Outputs of the simulated experiments: every figure is a valid non-empty
PNG, metrics.json / report.md / CSV logs say the worker is a model, and the
command line (`cohaptics demo`, `cohaptics experiment N`) writes them all
to the folder it prints."""

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from cohaptics.cli import build_parser, main
from cohaptics.sim.plots import is_png
from cohaptics.sim.report import format_table, write_outputs
from cohaptics.sim.runner import MicroPythonDevice, run_exp2, run_experiment
from cohaptics.sim.scenarios import Exp2Scenario, Exp3Scenario
from cohaptics.sim.worker import MODEL_NOTICE

PNG_SIG = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == PNG_SIG and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _check_folder(folder: Path, figures):
    for name in figures:
        p = folder / name
        assert is_png(p), name
        w, h = _png_size(p)
        assert w > 300 and h > 200 and p.stat().st_size > 5000
    m = json.loads((folder / "metrics.json").read_text())
    assert m["model_notice"] == MODEL_NOTICE
    assert "worker" in m["parameters"]
    report = (folder / "report.md").read_text()
    assert "MODEL" in report
    for link in re.findall(r"\]\(([^)]+)\)", report):
        assert (folder / link).is_file(), link  # every link in the report resolves
    for f in figures:
        assert "](%s)" % f in report
    table = (folder / "table.txt").read_text()
    assert "MODEL" in table
    return m, report, table


def test_exp3_outputs(tmp_path):
    res = run_experiment(3, [0], scenario=Exp3Scenario(objects=1), progress=False)
    files = write_outputs(res, tmp_path / "o", "test")
    out = tmp_path / "o"
    assert set(files["figures"]) == {"distance.png", "histogram.png", "tcp_from_base.png"}
    m, report, table = _check_folder(out, files["figures"])
    for col in ("paper w/o", "paper with", "sim w/o", "sim with", "12.4 cm", "16.6 cm", "38 %", "19 %", "9.44 s",
                "4.35 s", "38.0 cm", "7.0 cm", "19.37 m", "19.75 m", "19.44 m"):
        assert col in table, col
    assert "Effect sizes" in report and "calibrated" in report and "seed noise" in report
    for col in ("paper D (rel.)", "sim D (rel.)", "verdict on D", "-53.9%", "-81.6%"):
        assert col in table, col  # the paper's -54 % and -81.6 %, not its printed -50 % and 81.49 %
    assert set(m["effects"]) == {"min_distance_m", "share_under_d_at", "time_avoiding_s", "extra_path_m"}
    # metrics.json holds the same numbers as the run
    assert m["runs"][0]["without"]["path_m"] == pytest.approx(res.metrics["runs"][0]["without"]["path_m"])
    # 10 Hz CSV logs of the first seed
    for c in ("none", "without", "with"):
        lines = (out / ("log_%s.csv" % c)).read_text().splitlines()
        assert "MODEL" in lines[0]
        t = np.array([float(r.split(",")[0]) for r in lines[3:]])
        assert np.allclose(np.diff(t), 0.1)


def test_table_with_several_seeds_shows_spread_and_tests():
    res = run_experiment(3, [0, 1], scenario=Exp3Scenario(objects=1), progress=False)
    t = format_table(res.metrics)
    assert "+-" in t and "2 seeds" in t and "sign test" in t
    assert "seed noise" in t and "per seed: minimum distance larger with haptics in" in t


def test_cli_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "output folder: %s" % out in text
    assert "paper w/o" in text and "MODEL" in text
    _check_folder(out, ["distance.png", "histogram.png", "tcp_from_base.png"])


@pytest.mark.parametrize("number,figs", [(1, ["exp1_boxplot.png", "exp1_distance.png"]),
                                         (2, ["exp2_paths.png", "distance.png"])])
def test_cli_experiment_1_and_2(tmp_path, capsys, number, figs):
    out = tmp_path / ("e%d" % number)
    assert main(["experiment", str(number), "--seed", "3", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert str(out) in text
    m, _, _ = _check_folder(out, figs)
    assert m["seeds"] == [3]


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["experiment", "3", "--runs", "0", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--runs" in err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["demo", "--out", str(f), "--no-progress"]) == 2
    assert "--out" in capsys.readouterr().err


def test_help_has_examples():
    p = build_parser()
    sub = [a for a in p._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    for name in ("demo", "experiment"):
        h = sub.choices[name].format_help()
        assert "examples:" in h and "cohaptics %s" % name in h


def test_micropython_unix_port_in_the_loop():
    # The firmware under the MicroPython unix port, through the SDK's serial
    # transport on a pty, in real time: experiment 2 with feedback (~8 s).
    dev = MicroPythonDevice()
    try:
        tr = run_exp2("with", 0, Exp2Scenario(), device=dev)
    finally:
        dev.close()
    assert tr.completed and tr.device == "micropython"
    assert tr.frames_sent == tr.n and tr.device_errors == 0
    # the worker felt what the firmware reported: the cue and the near-mode motor
    assert tr.r_pos_mm.max() > 30.0 and 40.0 in set(tr.r_m1.tolist())
    assert tr.info["reactions"] >= 1
