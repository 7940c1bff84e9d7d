"""`cohaptics cell` end to end: real node processes on a loopback Zenoh bus
(scouting off), the launcher's line protocol, the recorder's log and the
per-pair table. Small and short (1 robot, 2 workers, 3 s of cell time)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("zenoh")

from cohaptics.cell.launcher import Control, Supervisor, read_go  # noqa: E402
from cohaptics.errors import CohapticsError  # noqa: E402


def test_cell_runs_and_prints_the_per_pair_table(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "cohaptics", "cell", "--robots", "1", "--workers", "2", "--duration",
                        "3", "--seed", "1", "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert p.returncode == 0, p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    table = p.stdout
    assert "MODEL worker" in table
    assert "per pair" in table and "per robot" in table and "per worker" in table
    lines = table.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("per pair"))
    end = lines.index("", start)
    pair_rows = [ln.split() for ln in lines[start + 1:end]]
    assert [r[1] for r in pair_rows] == ["w0", "w1"]
    m = json.loads((out / "cell_metrics.json").read_text())
    assert [(q["robot"], q["worker"]) for q in m["pairs"]] == [("r0", "w0"), ("r0", "w1")]
    assert set(m["nodes"]) == {"recorder", "r0", "workers-w0-w1", "tracker"}
    assert all(n["exit"] == 0 for n in m["nodes"].values())
    # The robot was heard: ~3 s of states at 100 Hz, and every pair distance finite somewhere.
    assert m["robots"]["r0"]["samples"] >= 10
    for q in m["pairs"]:
        assert np.isfinite(q["min_distance_m"])
    assert (out / "cell_distance.png").stat().st_size > 1000
    _every_state_in_the_mcap(out / "cell_log.mcap", m["robots"]["r0"]["samples"])
    keys = json.loads((out / "keys.json").read_text())  # the run's own key store, not the user's
    assert keys


def _every_state_in_the_mcap(path, samples):
    """The recorder wrote each verified robot state to one MCAP file, read
    here with the mcap library's own reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        every = list(make_reader(fh).iter_messages())
    rows = [(ch.topic, msg.log_time, json.loads(msg.data)) for _, ch, msg in every if ch.message_encoding == "json"]
    tf = [msg.log_time for _, ch, msg in every if ch.topic == "/cohaptics/cell/tf"]
    assert tf == [lt for _, lt, _ in rows]  # each state's TCP as a frame transform, at its log time
    msgs = [(t, body) for t, _, body in rows]
    assert len(msgs) >= samples  # every state (100 Hz); the metrics' log keeps 10 Hz of them
    assert all(a[1] <= b[1] for a, b in zip(rows, rows[1:]))
    assert {t for t, _ in msgs} == {"cohaptics/v2/cell/robot/r0/state"}
    assert all({"tcp", "branch", "workers"} <= set(body) for _, body in msgs)


def _child(tmp_path, body: str) -> list:
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(body))
    return [sys.executable, str(script)]


def test_supervisor_releases_collects_results_and_reports_a_dead_node(tmp_path):
    ok = _child(tmp_path, """
        import sys, time
        sys.path.insert(0, %r)
        from cohaptics.cell.launcher import Control
        c = Control(True)
        c.ready(); c.wait_go()
        while not c.stopped:
            time.sleep(0.01)
        c.result({"end_after_t0": time.monotonic() - c.t0})
    """ % os.path.dirname(os.path.dirname(os.path.abspath(__import__("cohaptics").__file__))))
    with Supervisor(tmp_path / "a") as sup:
        sup.start("n1", ok)
        sup.start("n2", ok)
        sup.wait_ready(60)
        import time

        t0 = time.monotonic() + 0.1
        sup.go(t0, 0.3)
        assert sup.wait(["n1", "n2"], 30)
        for n in sup.nodes:
            assert n.popen.returncode == 0
            assert n.result["end_after_t0"] == pytest.approx(0.3, abs=0.25)
    bad = _child(tmp_path, "import sys; print('cannot open the device', file=sys.stderr); sys.exit(3)\n")
    with Supervisor(tmp_path / "b") as sup:
        sup.start("broken", bad)
        with pytest.raises(CohapticsError, match="broken exited with code 3.*cannot open the device"):
            sup.wait_ready(30)


def test_control_stops_when_the_launcher_goes_away():
    import io

    c = Control(True, stdin=io.StringIO("go 1.0 2.0\n"), stdout=io.StringIO())
    c.ready()
    assert c.wait_go(5)
    import time

    deadline = time.monotonic() + 5
    while not c.stopped and time.monotonic() < deadline:
        time.sleep(0.01)
    assert c.stopped  # EOF on stdin: stop, never run on unsupervised
    assert read_go("go 12.5 3") == (12.5, 3.0)
    assert read_go("go x 3") is None and read_go("stop") is None


def test_ctrl_c_stops_every_node_prints_a_summary_and_exits_130(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "cohaptics", "cell", "--robots", "1", "--workers", "1", "--duration",
                          "120", "--out", str(out), "--no-plots"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The launcher prints its progress bar once every node is released.
        seen = ""
        while "cell [" not in seen:
            line = p.stderr.readline()
            assert line, "cohaptics cell ended before it ran: " + seen[-500:]
            seen += line
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, stderr[-2000:]
    assert "INTERRUPTED" in stdout and "per pair" in stdout
    assert "interrupted after" in stderr and "Traceback" not in stderr
    m = json.loads((out / "cell_metrics.json").read_text())
    assert m["interrupted"] is True
    assert all(n["exit"] is not None for n in m["nodes"].values())  # no node left running


def _children(pid: int) -> dict:
    """pid -> command line of the direct children of ``pid`` (Linux /proc)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open("/proc/%s/stat" % d) as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                with open("/proc/%s/cmdline" % d, "rb") as f:
                    out[int(d)] = f.read().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    return out


def test_a_node_killed_mid_run_is_one_line_and_stops_the_cell(tmp_path):
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "cohaptics", "cell", "--robots", "1", "--workers", "1", "--duration",
                          "120", "--out", str(tmp_path / "run"), "--no-plots"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = ""
        while "cell [" not in seen:
            line = p.stderr.readline()
            assert line, seen[-500:]
            seen += line
        kids = _children(p.pid)
        robot = [pid for pid, cmd in kids.items() if " node robot " in cmd]
        assert len(robot) == 1 and len(kids) == 4, kids
        os.kill(robot[0], signal.SIGKILL)
        _, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 2
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("cohaptics cell: error: node r0 exited with code -9 mid-run"), stderr[-1500:]
    assert "Traceback" not in stderr
    time.sleep(0.5)
    assert all(not os.path.exists("/proc/%d" % k) or open("/proc/%d/stat" % k).read().split()[2] == "Z"
               for k in kids)  # every other node was stopped too
