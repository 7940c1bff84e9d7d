"""Ctrl-C (SIGINT) ends every long-running command the same way: a summary,
exit 130 (128 + SIGINT, what a shell expects), no traceback. Each command
runs as a real subprocess; the test waits for its first output line, then
sends SIGINT."""

import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _restore_sigint():  # a test runner may have set SIGINT to "ignore"; the child must see it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(*args, **kw):
    e = dict(os.environ)
    e.pop("COHAPTICS_DEVICE", None)
    return subprocess.Popen([sys.executable, "-m", "cohaptics", *args], stdout=subprocess.PIPE,
                            stderr=kw.pop("stderr", subprocess.PIPE), text=True, env=e, cwd=str(ROOT),
                            preexec_fn=_restore_sigint, **kw)


def wait_for_line(proc, needle, limit=60.0):
    """Read stdout until a line holding needle (bounded, so a broken command fails instead of hanging)."""
    end = time.monotonic() + limit
    seen = []
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if needle in line:
            return seen
    pytest.fail("no %r in output: %r" % (needle, seen))


def interrupt(proc):
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


def test_pattern_play_ctrl_c_is_130_with_summary():
    proc = start("pattern", "play", "pulse", "--loops", "0", "--duration", "120", "-d", "emu:")
    wait_for_line(proc, "m1 [")
    rc, out, err = interrupt(proc)
    assert rc == 130, (rc, out, err)
    assert "status events; peak m1" in out
    assert "Traceback" not in err and "interrupted" in err


def test_pattern_watch_ctrl_c_is_130():
    proc = start("pattern", "watch", "-d", "emu:")
    wait_for_line(proc, "Ctrl-C to stop")
    rc, out, err = interrupt(proc)
    assert rc == 130 and "status events" in out and "Traceback" not in err, (rc, out, err)


def test_emulate_ctrl_c_is_130():
    proc = start("emulate")
    wait_for_line(proc, "Ctrl-C to stop")
    rc, out, err = interrupt(proc)
    assert rc == 130, (rc, out, err)
    assert "stopped" in err and "Traceback" not in err


def test_run_ctrl_c_prints_the_summary_and_stops_the_robot():
    proc = start("run", "--robot", "sim", "--mocap", "sim", "--device", "emu:")
    lines = []
    # "running: ..." goes to stderr; wait for it there.
    end = time.monotonic() + 60
    while time.monotonic() < end and not any("running:" in s for s in lines):
        lines.append(proc.stderr.readline())
    time.sleep(0.3)  # let a few cycles run (not an assertion on time)
    rc, out, err = interrupt(proc)
    assert rc == 130, (rc, out, err)
    assert "cycles" in out and "robot stopped cleanly" in out, out
    assert "Traceback" not in err and "interrupted" in err


def test_demo_ctrl_c_clears_the_progress_line_then_says_interrupted(tmp_path):
    """stderr is a terminal (a pty), so the demo draws its progress bar with
    carriage returns; "interrupted" must start on a cleared line."""
    master, slave = pty.openpty()
    try:
        proc = start("demo", "--out", str(tmp_path / "o"), stderr=slave)
        os.close(slave)
        buf = b""
        end = time.monotonic() + 60
        while b"exp3 [" not in buf and time.monotonic() < end:
            r, _, _ = select.select([master], [], [], 1.0)
            if r:
                buf += os.read(master, 4096)
        assert b"exp3 [" in buf, buf
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(30)
        while True:
            r, _, _ = select.select([master], [], [], 0.5)
            if not r:
                break
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = buf.decode(errors="replace")
    assert rc == 130, text
    head, _, _ = text.rpartition("cohaptics demo: interrupted")
    assert head, text
    # Whatever the bar drew last is erased (or ended) before the message.
    assert head.endswith("\r\x1b[K") or head.endswith("\n"), repr(head[-200:])
    assert "Traceback" not in text


def test_demo_with_jobs_ctrl_c_to_the_process_group_is_one_line(tmp_path):
    """A terminal's Ctrl-C reaches every process of the group, pool workers
    included; only the parent reports it."""
    proc = start("demo", "--runs", "4", "--jobs", "2", "--no-progress", "--out", str(tmp_path / "o"),
                 start_new_session=True)
    # Wait until the workers exist (the parent forks them before any output).
    end = time.monotonic() + 60
    while time.monotonic() < end and not _children(proc.pid):
        time.sleep(0.1)
    assert _children(proc.pid), "no pool workers started"
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, err)
    lines = err.strip().splitlines()
    assert lines[-1] == "cohaptics demo: interrupted", err
    # Before it, at most the recorder's one line saying it removed the runs'
    # unfinished part files (issue 24: no leftovers, and say so); nothing else.
    assert all(ln.startswith("recording: the run was interrupted; removed") for ln in lines[:-1]), err
    assert len(lines) <= 2 and not list((tmp_path / "o").glob("*.part*")), err


def _children(pid):
    try:
        with open("/proc/%d/task/%d/children" % (pid, pid)) as fh:
            return fh.read().split()
    except OSError:
        return []


def test_render_sweep_ctrl_c_is_130_after_the_rows_so_far():
    proc = start("render", "-d", "emu:", "--sweep", "0.45:0.05:0.01", "--step-time", "0.5")
    wait_for_line(proc, "0.450")
    rc, out, err = interrupt(proc)
    assert rc == 130 and "Traceback" not in err and "interrupted" in err, (rc, out, err)
