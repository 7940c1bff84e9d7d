"""Experiment 4 on a one-object task: SSM never lets the robot move inside
S_p, its outputs (table, Pareto plot, metrics.json) say the worker is a model."""

import json

from cohaptics.cli import main
from cohaptics.sim.exp4 import CONDITIONS, Exp4Scenario, run_experiment4
from cohaptics.sim.plots import is_png
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.sweep_report import exp4_table, plot_exp4_pareto, write_sweep


def test_exp4_small(tmp_path):
    m = run_experiment4([0], scenario=Exp4Scenario(exp3=Exp3Scenario(objects=1)), progress=False)
    m.pop("first_traces")
    r = m["runs"][0]
    assert set(r) == {"seed", *CONDITIONS}
    for c in ("ssm", "ssm+haptics", "apf+ssm+haptics"):
        assert r[c]["violation_s"] == 0.0, c  # SSM: never moving inside S_p
        assert r[c]["completed"]
    assert r["ssm"]["task_time_s"] >= r["apf"]["task_time_s"]  # slowing down costs time
    table = exp4_table(m)
    assert "MODEL" in table and "violation" in table and "S_p(0) = 0.203 m" in table
    assert "min. whole-body distance (all)" in table and "time within 0.1 m, whole body" in table
    for c in CONDITIONS:  # every controller on the same criteria
        assert 0.0 <= r[c]["min_whole_body_m"] < 1.0 and r[c]["time_within_0_1_m_s"] >= 0.0, c
    fig = plot_exp4_pareto(m, tmp_path / "pareto.png")
    assert is_png(fig)
    files = write_sweep(tmp_path, "exp4", table, m, [("pareto", "pareto.png")], "test")
    js = json.loads((tmp_path / "metrics.json").read_text())
    assert "MODEL" in js["model_notice"] and js["runs"][0]["ssm"]["violation_s"] == 0.0
    assert "pareto.png" in files["files"]


def test_exp4_cli_refuses_the_micropython_emulator(tmp_path, capsys):
    assert main(["experiment", "4", "--emulator", "micropython", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "in-process" in err
