"""The command line against the emulated controller with the real ur_rtde:
``cohaptics run --robot ur:127.0.0.1`` end to end, a protective stop and a
dying controller mid-run, and ``cohaptics emulate --ur`` itself."""
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from ur_fixtures import address, controller, free_address, wait_until  # noqa: F401  (fixtures)

from cohaptics.robot import HOME_Q
from cohaptics.robot.rtde import URRTDEBackend
from cohaptics.uremu.process import ControllerProcess


def _run(host, duration):
    return subprocess.Popen([sys.executable, "-m", "cohaptics", "run", "--robot", "ur:" + host, "--mocap", "sim",
                             "--device", "emu:", "--duration", str(duration)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _errors(stderr):
    assert "Traceback" not in stderr, stderr
    return [line for line in stderr.splitlines() if line.startswith("cohaptics run: error:")]


def test_run_against_the_emulator_on_localhost_end_to_end():
    with ControllerProcess("127.0.0.1") as ctl:  # the address the issue names (the wheel skips its remote check)
        proc = _run("127.0.0.1", 5)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        assert "robot stopped cleanly" in out and _errors(err) == []
        state = ctl.state()
        kinds = [e[1] for e in ctl.events()]
    assert np.max(np.abs(np.array(state["q"]) - HOME_Q)) > 0.05  # the robot moved
    assert kinds[:2] == ["program_started", "watchdog_set"] and "watchdog" not in kinds
    assert kinds[-1] == "program_stopped"
    branches = dict(re.findall(r"(collision_I+|fdcm|position) (\d+)", out))
    assert int(branches.get("collision_I", 0)) + int(branches.get("collision_II", 0)) > 0  # the hand came close
    assert float(re.search(r"min hand distance ([\d.]+) m", out).group(1)) > 0.03  # and was avoided


@pytest.mark.parametrize("fault", ["protective_stop", "kill"])
def test_fault_mid_run_ends_the_run_with_one_line(fault):
    host = free_address()  # not localhost: the wheel asks the dashboard for remote control
    with ControllerProcess(host) as ctl:
        proc = _run(host, 60)
        try:
            assert ctl.wait_for("watchdog_set", 60.0) is not None  # the loop runs
            wait_until(lambda: ctl.state()["commands"] > 50 or proc.poll() is not None, 30.0, "speedJ commands")
            assert proc.poll() is None, proc.communicate()
            if fault == "kill":
                ctl.kill()
            else:
                ctl.protective_stop("injected mid-run")
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 2
    errors = _errors(err)
    want = "lost the connection to the robot" if fault == "kill" else "UR protective stop"
    assert len(errors) == 1 and want in errors[0], err


def test_emulate_ur_serves_until_terminated():
    host = free_address()
    proc = subprocess.Popen([sys.executable, "-m", "cohaptics", "emulate", "--ur", "--ur-host", host],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "Ctrl-C to stop" in line:
                break
        assert "emulated UR controller" in lines[0] and host in lines[0]
        b = URRTDEBackend(host)
        np.testing.assert_allclose(b.read_state().q, HOME_Q)
        b.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM
    assert "program_started" in out and "stopScript" in out
    assert "data packages sent" in err and "Traceback" not in err


@pytest.mark.parametrize("args, says", [(["--ur-host", "0.0.0.0"], "loopback only"),
                                        (["--micropython"], "not of --ur"),
                                        (["--rtde-hz", "5000"], "--rtde-hz")])
def test_emulate_ur_refuses_bad_options_in_one_line(args, says):
    proc = subprocess.run([sys.executable, "-m", "cohaptics", "emulate", "--ur", *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and says in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
