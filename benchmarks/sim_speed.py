"""Row 5: simulation speed of experiment 3 (the collaborative task), in
simulated seconds per wall second.

  in-process     robot + APF controller + renderer + SETPOINT frames into
                 the firmware's own Device on a virtual clock + worker model
                 feeling what the device rendered (what ``cohaptics demo``
                 runs). Best of the repeats.
  no device      baseline, same run: the same loop with the frames handed
                 to a stand-in that renders nothing (the worker feels
                 nothing); the ratio is the cost of the firmware in the loop.
  MicroPython    the firmware under the MicroPython unix port on a pty
                 (``--emulator micropython``). It keeps its own wall clock,
                 so this loop is paced to real time by construction; the
                 row shows that it keeps up (about 1.0).
"""

from __future__ import annotations

import time

from cohaptics.sim.runner import DeviceLink, InProcessDevice, MicroPythonDevice, RunTrace, run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.worker import Percept

from .common import Row


class NullDevice(DeviceLink):
    """Takes the frames and renders nothing (the baseline's device)."""

    name = "none"

    def __init__(self) -> None:
        self.frames = 0
        self.errors: list = []

    def send(self, frame: bytes) -> None:
        self.frames += 1

    def advance(self, ms: int) -> None:
        pass

    def rendered(self) -> Percept:
        return Percept()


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
    sim, full = best_rate(lambda: run_exp3("with", 0, scn, device=InProcessDevice(trace=True)), repeat)
    _, bare = best_rate(lambda: run_exp3("with", 0, scn, device=NullDevice()), repeat)
    mp_scn = Exp3Scenario(objects=1, max_time=1.0 if quick else 20.0)

    dev = MicroPythonDevice()  # started and connected outside the timing
    try:
        mp_sim, mp = best_rate(lambda: run_exp3("with", 0, mp_scn, device=dev), 1)
    finally:
        dev.close()
    return [
        Row(5, "experiment 3 sim speed, in-process device", full, "sim s/wall s", bare,
            "same loop, device replaced by a stand-in that renders nothing", full / bare, ">= 100x real time",
            full >= 100.0,
            "%.0f simulated s, seed 0, condition 'with', best of %d; ratio < 1 is the firmware's share of the "
            "loop; the worker is a model" % (sim, repeat)),
        Row(5, "experiment 3 sim speed, MicroPython subprocess", mp, "sim s/wall s", 1.0, "real time", mp,
            "-", None,
            "%.0f simulated s; the firmware runs on its own wall clock, so this is real time by construction"
            % mp_sim),
    ]
