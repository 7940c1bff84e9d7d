"""``cohaptics run``: the live loop (tracker, controller, robot, haptics)."""

from __future__ import annotations

import argparse
import asyncio
import sys

from ._args import MAX_RATE_HZ, positive
from ._device import interrupted, quiet_bumble, stop_event

EPILOG = """examples:
  cohaptics run --robot sim --mocap sim --device emu: --duration 5
  cohaptics run --robot ur:192.168.1.10 --mocap udp:9870 --calibration calib.json --device ble:RecyGlide
  cohaptics run --robot sim --mocap replay:session.csv --device serial:/dev/ttyUSB0

The loop runs at --rate Hz until --duration seconds pass or Ctrl-C; the robot
is stopped on exit and on any error. Either way the run summary is printed
(Ctrl-C then exits 130). A stale, missing, NaN or jumping hand
sample puts the robot in a protective stop until fresh samples arrive.
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("run", help="live loop: mocap -> APF controller -> robot, and -> haptic device",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="sim", help="sim or ur:HOST (needs the 'ur' extra)")
    p.add_argument("--mocap", default="sim", help="udp:PORT, udp:HOST:PORT, replay:FILE, sim or sim:MODE")
    p.add_argument("--calibration", help="tracker->base calibration JSON from 'cohaptics calibrate'")
    p.add_argument("--device", default="emu:", help="haptic device: emu:, serial:PATH, ble:NAME, or 'none'")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=100.0,
                   help="control rate, Hz (default 100, at most %g)" % MAX_RATE_HZ)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    positive("--rate", args.rate, "Hz", MAX_RATE_HZ)
    positive("--duration", args.duration)
    return asyncio.run(_run(args))


async def _run(args: argparse.Namespace) -> int:
    from cohaptics.device.connect import connect
    from cohaptics.live import ControllerClock, GoalCycler, default_goals, open_robot, open_tracker, run_live

    robot = open_robot(args.robot)
    tracker = None
    device = None
    try:
        points = default_goals(robot)
        # A simulated hand works beside the middle of the robot's path.
        clock = ControllerClock()  # in-process hand sources share the loop's clock
        tracker = open_tracker(args.mocap, args.calibration, sim_center=sum(points) / len(points) + [0.0, 0.0, -0.1],
                               clock=clock)
        if args.device != "none":
            quiet_bumble()
            device = await connect(args.device)
        goals = GoalCycler(points)
        print("running: robot %s, mocap %s, device %s at %.0f Hz%s" % (
            args.robot, args.mocap, args.device, args.rate,
            " for %.1f s" % args.duration if args.duration else " (Ctrl-C to stop)"), file=sys.stderr)
        stop = stop_event()  # Ctrl-C ends the loop like --duration: robot stopped, summary printed
        task = asyncio.ensure_future(run_live(robot, tracker, device, goals=goals, clock=clock.tick,
                                              rate_hz=args.rate, duration=args.duration, stop=stop))
        try:
            stats = await task
        except asyncio.CancelledError:
            stats = None
        if stats is not None:
            print(stats.summary(), flush=True)
        return interrupted(stop, "run")
    finally:
        robot.close()
        if tracker is not None:
            tracker.close()
        if device is not None:
            await device.close()
