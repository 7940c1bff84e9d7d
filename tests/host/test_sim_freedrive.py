"""Free drive is exercised: the hand comes inside d_ACT, the controller enters
FDCM, the device plays both motors at the paper's 70 % duty, the worker
pushes the arm through guide() (the TCP moves while the robot is in free
drive), lets go, and the robot finishes its move."""

import numpy as np
import pytest

from cohaptics.cli import main
from cohaptics.sim.freedrive import FDCM, freedrive_metrics, run_freedrive


@pytest.mark.parametrize("cond", ["with", "without"])
def test_free_drive_reached_guided_and_left(cond):
    tr = run_freedrive(cond, 0)
    m = freedrive_metrics(tr)
    assert m["reached_fdcm"] and m["fdcm_entries"] == 1 and m["completed"]
    assert m["min_distance_m"] < 0.10  # inside d_ACT
    assert m["motor_duty_in_fdcm"] == [70.0, 70.0]  # the critical cue at the paper's duty
    fd = tr.branch == FDCM
    assert m["tcp_moved_in_fdcm_m"] == pytest.approx(0.10, abs=0.01)  # pushed 10 cm up by guide()
    assert tr.tcp[fd][-1][2] - tr.tcp[fd][0][2] == pytest.approx(0.10, abs=0.01)
    assert not fd[-1]  # it left free drive again


def test_felt_cue_starts_the_push_sooner():
    a = freedrive_metrics(run_freedrive("without", 0))
    b = freedrive_metrics(run_freedrive("with", 0))
    assert b["fdcm_to_push_s"] < a["fdcm_to_push_s"]


def test_free_drive_flag_only_for_experiment_2(tmp_path, capsys):
    assert main(["experiment", "3", "--free-drive", "--out", str(tmp_path / "x")]) == 2
    assert "--free-drive is for experiment 2" in capsys.readouterr().err


def test_free_drive_cli(tmp_path, capsys):
    out = tmp_path / "fd"
    assert main(["experiment", "2", "--free-drive", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "time in FDCM" in text and "MODEL" in text
    assert (out / "distance.png").is_file() and (out / "metrics.json").is_file()
