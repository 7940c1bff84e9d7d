"""The simulator's telemetry hook (what `demo --live` / `--lsl` see): every
step reaches the sinks with the values the run's trace records, the run
itself is unchanged by it, and the pacer holds a simulation to real time."""

import dataclasses
import subprocess
import sys

import numpy as np

from cohaptics.liveview import RealTimeHold
from cohaptics.sim.runner import run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.telemetry import Telemetry


class _Keep:
    def __init__(self):
        self.cycles, self.status = [], []

    def cycle(self, c):
        self.cycles.append((c.t, c.tcp.copy(), np.array(c.points), c.branch, np.array(c.d_ro), c.setpoint))

    def event(self, e):
        if e.kind == "status":
            self.status.append(dict(e.fields))

    def close(self):
        pass


def test_every_simulated_step_reaches_the_sinks_and_changes_nothing():
    scn = dataclasses.replace(Exp3Scenario(), max_time=3.0)
    plain = run_exp3("with", 0, scn)
    keep = _Keep()
    traced = run_exp3("with", 0, scn, telemetry=Telemetry([keep]))
    assert np.array_equal(plain.d, traced.d) and np.array_equal(plain.tcp, traced.tcp)  # the hook only watches
    assert len(keep.cycles) == len(traced.t) == len(keep.status)
    from cohaptics.sim.metrics import BRANCH_CODES

    for k, (t, tcp, pts, branch, d_ro, sp) in enumerate(keep.cycles):
        assert t == traced.t[k] and np.allclose(tcp, traced.tcp[k])
        assert BRANCH_CODES[branch] == traced.branch[k]
        assert np.nanmin(d_ro) == traced.d[k]
        assert sp.position_mm == traced.sp_pos_mm[k]
        assert keep.status[k]["m1"] == traced.r_m1[k] and keep.status[k]["position_mm"] == traced.r_pos_mm[k]
        assert pts.shape == (1, 3)


class _FakeTime:
    def __init__(self):
        self.now, self.slept = 100.0, []

    def monotonic(self):
        return self.now

    def sleep(self, s):
        self.slept.append(s)
        self.now += s


class _C:
    def __init__(self, t):
        self.t = t


def test_pacer_holds_the_loop_to_real_time_and_restarts_with_a_new_run():
    p, clock = RealTimeHold(), _FakeTime()
    p._time = clock
    p.cycle(_C(0.0))
    p.cycle(_C(0.01))
    clock.now += 0.004  # the step itself took 4 ms
    p.cycle(_C(0.02))
    assert np.allclose(clock.slept, [0.01, 0.006])
    p.cycle(_C(0.0))  # next run: the simulated clock starts again
    assert len(clock.slept) == 2


def test_demo_live_refuses_parallel_jobs_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "cohaptics", "demo", "--live", "--live-port", "0", "--runs", "2",
                           "--jobs", "2", "--no-progress", "--out", "/nonexistent-never-written"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr and "drop --jobs" in err[-1]

