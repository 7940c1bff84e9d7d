"""Row 9 (issue 26 §5): memory over a 600 s live run, no recording.

The loop is ``cohaptics run --robot sim --mocap sim --device emu:``'s own:
``live.run_live`` with the simulated UR10, the simulated hand behind the
guard and filter, and the in-process emulator running the firmware. It runs
on a virtual clock (``run_live`` takes its clock; the emulator is
``emu:virtual`` and is advanced one 10 ms tick per cycle), so 600 s of loop
cost what the cycles cost, not 600 s of waiting: every cycle does the same
work as on the wall clock, only the sleeps are zero.

The figure is the RSS growth (``/proc/self/statm``) from 20 % to 95 % of the
run, scaled to 600 s (the whole 600 s are run unless ``--quick``), each run
in a fresh process (a reused heap hides growth). The baseline is the same
run with the emulator keeping its actuator trace, as it did by default
before (4 records a tick, capped at 2M records, ~64 MB): it shows the
measure can see growth, and the row is judged only when it does.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
from typing import List, Tuple

from .common import Row

__all__ = ["rows"]

RUN_S = 600.0  # the live run
QUICK_S = 5.0  # --quick: checks it runs; growth over 500 cycles says little


def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


async def _live(seconds: float, keep_trace: bool) -> Tuple[List[Tuple[float, int]], int]:
    """(virtual time, RSS) every virtual second, and the cycles run."""
    from cohaptics.device import connect
    from cohaptics.emu import EmulatedRecyGlide
    from cohaptics.live import ControllerClock, GoalCycler, LiveHooks, LiveSpec, default_goals, run_live
    from cohaptics.mocap import open_tracker
    from cohaptics.robot import open_robot

    virtual = [1000.0]
    clock = ControllerClock(lambda: virtual[0])
    robot = open_robot("sim")
    points = default_goals(robot)
    tracker = open_tracker("sim", None, sim_center=sum(points) / len(points) + [0.0, 0.0, -0.1], clock=clock)
    device = await connect("emu:virtual", emulator=EmulatedRecyGlide(trace=keep_trace))
    emu = device.emulator
    samples: List[Tuple[float, int]] = []
    period = 0.01

    def on_cycle(_out: object) -> None:
        virtual[0] += period  # the loop's next reading: one period on, so its sleep is zero
        emu.advance(10)
        k = len(samples)
        if virtual[0] - 1000.0 >= k:
            samples.append((virtual[0] - 1000.0, _rss()))

    try:
        stats = await run_live(robot, tracker, device, goals=GoalCycler(points), clock=clock.tick,
                               spec=LiveSpec(rate_hz=1.0 / period, duration=seconds),
                               hooks=LiveHooks(on_cycle=on_cycle))
    finally:
        await device.close()
        tracker.close()
        robot.close()
    return samples, stats.cycles


def _growth_here(seconds: float, keep_trace: bool) -> Tuple[float, int]:
    samples, cycles = asyncio.run(_live(seconds, keep_trace))
    a = samples[int(len(samples) * 0.20)]
    b = samples[min(len(samples) - 1, int(len(samples) * 0.95))]
    per_s = (b[1] - a[1]) / max(1e-9, b[0] - a[0])
    return per_s * RUN_S, cycles


def _growth(seconds: float, keep_trace: bool) -> Tuple[float, int]:
    """Bytes of RSS growth over RUN_S seconds, and the cycles, in a fresh process."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_growth_here, (seconds, keep_trace))


def rows(quick: bool = False) -> List[Row]:
    seconds = QUICK_S if quick else RUN_S
    ours, cycles = _growth(seconds, keep_trace=False)
    traced, _ = _growth(seconds, keep_trace=True)
    mb = 1024.0 * 1024.0
    can_tell = traced > 4 * mb  # the old trace grows ~130 B a cycle: ~7.4 MB over 600 s
    return [
        Row(9, "memory over a 600 s live run (cohaptics run --device emu:, no recording)", ours / mb, "MB",
            traced / mb, "same loop, emulator keeping its actuator trace (the old default)",
            traced / ours if ours > 0 else None, "<= 1 MB over 600 s", (ours <= mb) if can_tell else None,
            "RSS growth from 20 %% to 95 %% of a %.0f s run (%d cycles at 100 Hz, virtual clock: the same "
            "work per cycle, no sleeps), scaled to 600 s, each in a fresh process; %.1f B/cycle against "
            "%.1f B/cycle with the trace" % (seconds, cycles, ours / (RUN_S * 100), traced / (RUN_S * 100))),
    ]
