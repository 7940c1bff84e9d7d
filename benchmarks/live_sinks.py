"""The cost of the live view and the LSL outlets to the 100 Hz loop, as a
ratio: wall time per simulated step of experiment 3 (the loop `cohaptics
demo` runs: robot, APF controller, renderer, the firmware's Device, the
worker model) with a sink against the same run without any.

  live view, watched   a Foxglove WebSocket client (another process) on
                       loopback subscribed to every channel: every message built
  live view, nobody    the server up, no client (one has_sinks() per channel)
  LSL outlets          the five outlets (no inlet)

"sink us/step" is the sinks' own time on the loop's thread; the ratio also
counts their threads competing for the GIL and the 2 shared cores.

Run: ``python -m benchmarks.live_sinks [--seconds S]`` (needs the live and
lsl extras and `websockets`). Best of the repeats for each case.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import subprocess
import sys
import time
from typing import Any, Callable, List, Optional

from cohaptics.robot import SimRobot
from cohaptics.sim.runner import run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.telemetry import Telemetry


class _Timed:
    """Times a sink's calls on the loop's thread (its whole cost to the loop)."""

    def __init__(self, sink: Any) -> None:
        self.sink, self.s, self.n = sink, 0.0, 0
        self.calls: List[float] = []

    def cycle(self, c: Any) -> None:
        t0 = time.perf_counter()
        self.sink.cycle(c)
        dt = time.perf_counter() - t0
        self.s += dt
        self.n += 1
        self.calls.append(dt)

    def event(self, e: Any) -> None:
        t0 = time.perf_counter()
        self.sink.event(e)
        self.s += time.perf_counter() - t0

    def close(self) -> None:
        self.sink.close()


def _per_step(scn: Exp3Scenario, sinks: Callable[[], List[Any]], repeats: int) -> tuple:
    """(best wall s per step, the sinks' own s per step on the loop thread)."""
    best, own = float("inf"), float("inf")
    for _ in range(repeats):
        timed = [_Timed(s) for s in sinks()]
        tel = Telemetry(timed)
        t0 = time.perf_counter()
        tr = run_exp3("with", 0, scn, telemetry=tel if tel else None)
        best = min(best, (time.perf_counter() - t0) / len(tr.t))
        own = min(own, sum(t.s for t in timed) / len(tr.t))
        tel.close()
    return best, own


_CLIENT = """
import asyncio, json, sys, websockets
async def run():
    async with websockets.connect(sys.argv[1], subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels = []
        while len(channels) < 4:
            m = json.loads(await ws.recv())
            channels += m.get("channels", []) if m["op"] == "advertise" else []
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in channels]}))
        while True:
            await ws.recv()
asyncio.run(run())
"""


def _live_view(watched: bool, holder: dict) -> List[Any]:
    from cohaptics.liveview import open_live_view

    scn = Exp3Scenario()
    view = open_live_view(SimRobot().kinematics, d_at=scn.apf.d_at, d_act=scn.apf.d_act, port=0)
    if watched:  # a viewer in another process, as Foxglove would be
        holder.setdefault("clients", []).append(subprocess.Popen([sys.executable, "-c", _CLIENT, view.url]))
        while not view.channels.control.has_sinks():  # until it has subscribed
            time.sleep(0.01)
    return [view]


def _lsl(holder: dict) -> List[Any]:
    import pylsl

    from cohaptics.lsl import LOOPBACK_CONFIG, open_lsl

    if "lsl_config" not in holder:
        pylsl.set_config_content(LOOPBACK_CONFIG)
        holder["lsl_config"] = True
    return [open_lsl(100.0, prefix="bench", source_id="bench-%d" % len(holder))]


def _real_time(make: Callable[[], List[Any]], seconds: float) -> tuple:
    """run_live at 100 Hz (sim robot and hand, the emulated device) with the
    sinks: (p50, p99, max of the sinks' call per cycle in s, deadline misses)."""
    import numpy as np

    from cohaptics.device import connect
    from cohaptics.live import ControllerClock, GoalCycler, LiveHooks, LiveSpec, default_goals, open_tracker, run_live

    async def run() -> tuple:
        robot = SimRobot()
        points = default_goals(robot)
        clock = ControllerClock()
        tracker = open_tracker("sim", sim_center=points[0], clock=clock)
        device = await connect("emu:")
        timed = [_Timed(s) for s in make()]
        tel = Telemetry(timed)
        try:
            stats = await run_live(robot, tracker, device, goals=GoalCycler(points), clock=clock.tick,
                                   spec=LiveSpec(duration=seconds), hooks=LiveHooks(telemetry=tel if tel else None))
        finally:
            await device.close()
            tracker.close()
            tel.close()
        per = np.sum([t.calls for t in timed], axis=0) if timed else np.zeros(1)
        return float(np.median(per)), float(np.percentile(per, 99)), float(per.max()), stats.deadline_misses

    return asyncio.run(run())


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--real-time", type=float, default=10.0, help="seconds of run_live per case (default 10)")
    args = ap.parse_args(argv)
    scn = dataclasses.replace(Exp3Scenario(), max_time=args.seconds)
    holder: dict = {}
    cases = [("no sink", list), ("live view, watched", lambda: _live_view(True, holder)),
             ("live view, nobody", lambda: _live_view(False, holder)), ("LSL outlets", lambda: _lsl(holder))]
    try:
        rows = [(name, _per_step(scn, make, args.repeats)) for name, make in cases]
    finally:
        for p in holder.get("clients", []):
            p.kill()
    base = rows[0][1][0]
    print("simulated exp3, %g s a run, best of %d" % (args.seconds, args.repeats))
    print("%-20s %10s %8s %14s" % ("case", "us/step", "ratio", "sink us/step"))
    for name, (v, own) in rows:
        print("%-20s %10.1f %7.2fx %14.1f" % (name, v * 1e6, v / base, own * 1e6))
    print("\nrun_live at 100 Hz for %g s: the sinks' call per cycle on the loop" % args.real_time)
    print("%-20s %8s %8s %8s %8s" % ("case", "p50 us", "p99 us", "max us", "misses"))
    try:
        for name, make in cases:
            p50, p99, mx, misses = _real_time(make, args.real_time)
            print("%-20s %8.1f %8.1f %8.1f %8d" % (name, p50 * 1e6, p99 * 1e6, mx * 1e6, misses))
    finally:
        for p in holder.get("clients", []):
            p.kill()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
