#!/usr/bin/env python3
"""Simulation speed of the collaborative-task experiment (simulated seconds
per wall second), with the firmware in the loop and, as a baseline measured
in the same run, the same loop without the device.

    .venv/bin/python tools/bench_sim.py [--repeat 3] [--objects 4] [--seed 0]

Rows:
  full loop      robot + APF controller + renderer + SETPOINT frames into the
                 in-process emulated RecyGlide (firmware Device.handle/tick on
                 a virtual clock) + worker model feeling the rendering
  no device      the same loop; the frames are built but handed to a stub
                 that does nothing, and the worker feels nothing
  no worker      the robot alone (reference path run), device in the loop

The best of --repeat runs is printed (machines are noisy); the ratio
full/no-device is the cost of having the firmware in the loop. The
'--emulator micropython' path runs in real time (1 simulated s per wall s)
by construction and is not benchmarked here.
"""

from __future__ import annotations

import argparse
import time

from cohaptics.sim.runner import DeviceLink, InProcessDevice, run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.worker import Percept


class NullDevice(DeviceLink):
    """Takes the frames and renders nothing."""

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


def best(fn, repeat: int) -> tuple[float, float]:
    """(simulated s, best wall s) over repeats."""
    walls = []
    sim = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        tr = fn()
        walls.append(time.perf_counter() - t0)
        sim = tr.sim_s
    return sim, min(walls)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--objects", type=int, default=4, help="pick-and-place trajectories (1..4)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    scn = Exp3Scenario(objects=a.objects)
    rows = [
        ("full loop", lambda: run_exp3("with", a.seed, scn, device=InProcessDevice(trace=True))),
        ("no device", lambda: run_exp3("with", a.seed, scn, device=NullDevice())),
        ("no worker", lambda: run_exp3("none", a.seed, scn, device=InProcessDevice(trace=True))),
    ]
    res = {}
    print("experiment 3, %d trajectories, seed %d, best of %d" % (a.objects, a.seed, a.repeat))
    print("%-12s %10s %10s %14s %12s" % ("", "sim s", "wall s", "sim s / wall s", "us / step"))
    for name, fn in rows:
        sim, wall = best(fn, a.repeat)
        res[name] = sim / wall
        print("%-12s %10.1f %10.2f %14.1f %12.0f" % (name, sim, wall, sim / wall, wall / (sim * 100) * 1e6))
    r = res["full loop"] / res["no device"]
    print("ratio full loop / no device: %.3f (firmware in the loop costs %.0f %% of the loop's speed)"
          % (r, 100 * (1 - r)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
