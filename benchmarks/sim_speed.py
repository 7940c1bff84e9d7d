"""Row 5: simulation speed of experiment 3 (the collaborative task), in
simulated seconds per wall second.

  in-process     robot + APF controller + renderer + SETPOINT frames into
                 the firmware's own Device on a virtual clock + worker model
                 feeling what the device rendered (what ``cohaptics demo``
                 runs). Best of the repeats.
  replay         baseline, same run: the same loop with the frames handed to
                 a stand-in that replays the percepts the firmware rendered
                 in a recorded run, so robot and worker do exactly the same
                 (checked); the ratio is the cost of the firmware in the loop.
  MicroPython    the firmware under the MicroPython unix port on a pty
                 (``--emulator micropython``). It keeps its own wall clock,
                 so this loop is paced to real time by construction; the
                 row shows that it keeps up (about 1.0).
"""

from __future__ import annotations

import time

import numpy as np

from cohaptics.sim.runner import DeviceLink, InProcessDevice, MicroPythonDevice, RunTrace, run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.worker import Percept

from .common import Row


class RecordingDevice(InProcessDevice):
    """The in-process device, keeping every percept it hands the worker."""

    def __init__(self) -> None:
        super().__init__(trace=True)
        self.percepts: list[Percept] = []

    def rendered(self) -> Percept:
        pc = super().rendered()
        self.percepts.append(pc)
        return pc


class ReplayDevice(DeviceLink):
    """The baseline's device: takes the frames and hands back, in order, the
    percepts the firmware rendered in a recorded run, so the worker and the
    robot do exactly the same as with the firmware, without running it."""

    name = "replay"

    def __init__(self, percepts: list[Percept]) -> None:
        self.percepts = percepts
        self.k = 0
        self.frames = 0
        self.errors: list = []

    def send(self, frame: bytes) -> None:
        self.frames += 1

    def advance(self, ms: int) -> None:
        pass

    def rendered(self) -> Percept:
        pc = self.percepts[self.k]
        self.k += 1
        return pc


def best_rate(run, repeat: int) -> tuple[float, float]:
    """(simulated s, best simulated s per wall s) over the repeats."""
    best = 0.0
    sim = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        tr: RunTrace = run()
        wall = time.perf_counter() - t0
        sim = tr.sim_s
        best = max(best, sim / wall)
    return sim, best


def rows(quick: bool = False) -> list[Row]:
    scn = Exp3Scenario(objects=1, max_time=3.0) if quick else Exp3Scenario()
    repeat = 1 if quick else 3
    rec = RecordingDevice()
    ref = run_exp3("with", 0, scn, device=rec)  # unmeasured: the percepts to replay
    sim, full = best_rate(lambda: run_exp3("with", 0, scn, device=InProcessDevice(trace=True)), repeat)
    replays: list[ReplayDevice] = []

    def baseline() -> RunTrace:
        replays.append(ReplayDevice(rec.percepts))
        return run_exp3("with", 0, scn, device=replays[-1])

    _, bare = best_rate(baseline, repeat)
    replayed = run_exp3("with", 0, scn, device=ReplayDevice(rec.percepts))
    if not (np.array_equal(replayed.branch, ref.branch) and np.array_equal(replayed.tcp, ref.tcp)
            and all(r.k == len(rec.percepts) for r in replays)):
        raise RuntimeError("the replayed baseline did not simulate the same run")
    mp_scn = Exp3Scenario(objects=1, max_time=1.0 if quick else 20.0)

    dev = MicroPythonDevice()  # started and connected outside the timing
    try:
        mp_sim, mp = best_rate(lambda: run_exp3("with", 0, mp_scn, device=dev), 1)
    finally:
        dev.close()
    return [
        Row(5, "experiment 3 sim speed, in-process device", full, "sim s/wall s", bare,
            "same run with the firmware's percepts replayed instead of running it", full / bare,
            ">= 100x real time",
            full >= 100.0,
            "%.0f simulated s, seed 0, condition 'with', best of %d; ratio < 1 is the firmware's share of the "
            "loop; the worker is a model" % (sim, repeat)),
        Row(5, "experiment 3 sim speed, MicroPython subprocess", mp, "sim s/wall s", 1.0, "real time", mp,
            "-", None,
            "%.0f simulated s; the firmware runs on its own wall clock, so this is real time by construction"
            % mp_sim),
    ]
