"""``cohaptics demo``: the main job. Runs the paper's collaborative-task
experiment (experiment 3) in simulation, without and with haptic feedback,
prints the metrics side by side with the paper's numbers and writes the
report, figures, metrics.json, 10 Hz logs and the MCAP recording of every run
(--no-record: none) to one folder.

Everything runs on this machine with no hardware: a kinematic UR10 doing
pick-and-place of four objects at <= 0.2 m/s, the APF controller at 100 Hz,
the haptic renderer, the emulated RecyGlide (the firmware's own code) fed
with the protocol's SETPOINT frames, and a MODEL of the worker's hand that
reacts to what the device actually rendered. Run time: 8.3 s measured
(2026-12-18, a shared 2-core x86-64 VM, Python 3.11: 6.1 s for the 296
simulated seconds, ~50x real time, plus start-up and the figures); the
table's last line states the time of your run.
"""

from __future__ import annotations

import argparse

from ._telemetry import add_view_options, check_view_options, open_view_sinks
from .experiment import add_sim_options, execute

__all__ = ["register", "run"]

EPILOG = """examples:
  cohaptics demo                     # seed 0, folder ./cohaptics-out/exp3-<timestamp>
  cohaptics demo --seed 3 --out demo-out
  cohaptics demo --runs 10 --jobs 2  # mean +- sd over 10 seeds, paired tests
  cohaptics demo --emulator micropython   # firmware under the MicroPython unix port (real time, ~6 min)
  cohaptics demo --record runs.mcap  # the runs' MCAP recording where you want it (default: in the folder)
  cohaptics analyze cohaptics-out/exp3-<timestamp>/recording.mcap   # the same table, from the recording

Same as 'cohaptics experiment 3'. The worker is a simulated model, not a human subject.

With --live (and --lsl) the simulation is paced to real time, so the view
shows the run as it would happen (~5 min a run instead of seconds); the
table and files are the same as without.
"""


def register(sub: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    p = sub.add_parser("demo", help="run the collaborative-task experiment in simulation (the main job)",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_sim_options(p)
    add_view_options(p, paced_note="; the simulation is then paced to real time")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    check_view_options(args)
    if not (args.live or args.lsl):
        execute(3, args, "cohaptics demo")
        return 0
    from cohaptics.liveview import RealTimeHold
    from cohaptics.robot import SimRobot
    from cohaptics.sim.scenarios import Exp3Scenario
    from cohaptics.timing import RATE_HZ

    args.telemetry = open_view_sinks(args, SimRobot().kinematics, Exp3Scenario().apf, RATE_HZ)
    args.telemetry.add(RealTimeHold())  # last: the sinks get each step, then the run waits for the clock
    try:
        execute(3, args, "cohaptics demo")
    finally:
        args.telemetry.close()
    return 0
