"""Run as a script: set the host's rate in cohaptics.timing (its one
constant, RATE_HZ, rewritten before anything imports it) and print, as JSON,
the period every host loop actually runs at. tests/host/test_rate.py runs it
at 125 Hz and checks every loop follows.

    python tests/host/rate_probe.py 125
"""

import asyncio
import importlib.util
import json
import sys
import tempfile
import types
from dataclasses import replace
from pathlib import Path

import numpy as np


def set_host_rate(rate_hz: float) -> None:
    """Load the real cohaptics/timing.py with its RATE_HZ line rewritten, as
    ``cohaptics.timing``, before the rest of the package is imported."""
    spec = importlib.util.find_spec("cohaptics")
    src_path = Path(spec.submodule_search_locations[0]) / "timing.py"
    src = src_path.read_text(encoding="utf-8")
    lines = [ln for ln in src.splitlines() if ln.startswith("RATE_HZ = ")]
    assert len(lines) == 1, "timing.py must define RATE_HZ once"
    mod = types.ModuleType("cohaptics.timing")
    mod.__file__ = str(src_path)
    exec(compile(src.replace(lines[0], "RATE_HZ = %r" % float(rate_hz)), str(src_path), "exec"), mod.__dict__)
    sys.modules["cohaptics.timing"] = mod


def live_period() -> dict:
    """run_live with its defaults: the period handed to the robot each
    cycle, and the period the run reports."""
    from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, default_goals, run_live
    from cohaptics.mocap import HandTracker
    from cohaptics.mocap.sources import PoseSample
    from cohaptics.robot import SimRobot

    periods, starts = [], []

    class Recording(SimRobot):
        def after_apply(self, dt):
            periods.append(dt)
            super().after_apply(dt)

    class Far:
        t = 1.0

        def read(self):
            Far.t += 0.001
            return PoseSample(t=Far.t, position=np.array([5.0, 5.0, 5.0]))

        def close(self):
            pass

    class Starts:
        def cycle(self, c):
            pass

        def event(self, e):
            if e.kind == "run_start":
                starts.append(e.fields["period_s"])

        def close(self):
            pass

    t = [1.0]

    def clock():
        t[0] += 0.001
        return t[0]

    robot = Recording()
    asyncio.run(run_live(robot, HandTracker(Far()), None, goals=GoalCycler(default_goals(robot)),
                         spec=LiveSpec(duration=0.1), clock=clock, hooks=LiveHooks(telemetry=Starts())))
    return {"live: robot period": sorted(set(periods)), "live: run_start period_s": starts}


def sim_periods(tmp: Path) -> dict:
    """Experiment 2 for 0.5 s with its defaults, recorded: the trace's time
    step, how far the emulated device's clock moved per step and the
    recording's period."""
    from cohaptics.record import McapRecorder, read_recording
    from cohaptics.sim.runner import InProcessDevice, run_exp2
    from cohaptics.sim.scenarios import Exp2Scenario

    scn = replace(Exp2Scenario(), max_time=0.5, settle=0.1)
    dev = InProcessDevice()
    tr = run_exp2("with", 0, scn, device=dev)
    steps = np.diff(tr.t)
    path = tmp / "run.mcap"
    rec = McapRecorder(str(path))
    try:
        run_exp2("with", 0, scn, recorder=rec)
    finally:
        rec.close()
    runs = read_recording(str(path)).runs
    return {"simulator: trace time step": sorted(set(np.round(steps, 9).tolist())),
            "simulator: device ms per step / 1000": [dev._ms / tr.n / 1000.0],
            "recorder (MCAP): run period_s": [r.meta.get("period_s") for r in runs]}


def cell_periods() -> dict:
    """Every cell node built with its defaults: the period it paces at (and
    the robot node's control period)."""
    from cohaptics.cell.bus import BusConfig, Keys
    from cohaptics.cell.config import CellKeys, HapticsNodeConfig, RobotNodeConfig, Roster
    from cohaptics.cell.haptics import HapticsNode
    from cohaptics.cell.recorder import RecorderNode
    from cohaptics.cell.robot import RobotNode
    from cohaptics.cell.tracker import TrackerNode
    from cohaptics.cli import build_parser
    from cohaptics.robot import SimRobot

    roster = Roster(("w1",), ("r1",))
    ck = CellKeys.generate(roster)
    bus, keys = BusConfig(connect=("tcp/127.0.0.1:9",)), Keys("cell")
    robot = RobotNode(bus, keys, RobotNodeConfig("r1", roster), SimRobot(), ck)
    tracker = TrackerNode(bus, keys, {}, ck.tracker)
    haptics = HapticsNode(bus, keys, HapticsNodeConfig("w1", roster), None, ck.robot, ck.haptics["w1"])
    recorder = RecorderNode(bus, keys, ck.robot, roster.workers)
    rate = build_parser().parse_args(["node", "robot"]).rate
    return {"cell robot node: paced": [1.0 / robot.rate_hz], "cell robot node: control period": [robot._cycle.period],
            "cell tracker node": [1.0 / tracker.rate_hz], "cell haptics node": [1.0 / haptics.rate_hz],
            "cell recorder node": [1.0 / recorder.rate_hz], "cohaptics node --rate default": [1.0 / rate]}


def main(argv: list) -> int:
    set_host_rate(float(argv[1]))
    import cohaptics.timing as timing

    with tempfile.TemporaryDirectory() as tmp:
        found = {"timing.PERIOD_S": [timing.PERIOD_S]}
        for probe in (live_period, lambda: sim_periods(Path(tmp)), cell_periods):
            found.update(probe())
    print(json.dumps(found))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
