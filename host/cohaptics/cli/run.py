"""``cohaptics run``: the live loop (tracker, controller, robot, haptics)."""

from __future__ import annotations

import argparse
import asyncio
import sys

from cohaptics.timing import RATE_HZ

from ._args import MAX_RATE_HZ, positive
from ._device import add_identity_options, identity_kwargs, interrupted, quiet_bumble, stop_event
from ._telemetry import add_view_options, check_view_options, open_view_sinks

EPILOG = """examples:
  cohaptics run --robot sim --mocap sim --device emu: --duration 5
  cohaptics run --robot ur:192.168.1.10 --mocap udp:0.0.0.0:9870 --tracker hand --calibration calib.json \
      --device ble:RecyGlide
  cohaptics run --robot sim --mocap replay:session.csv --device serial:/dev/ttyUSB0
  cohaptics run --robot sim --mocap sim --device emu: --duration 60 --record with.mcap
      # then: cohaptics analyze with.mcap without.mcap --baseline no_worker.mcap

The loop runs at --rate Hz until --duration seconds pass or Ctrl-C; the robot
is stopped on exit and on any error. Either way the run summary is printed
(Ctrl-C then exits 130). A stale, missing, NaN or jumping hand
sample puts the robot in a protective stop until fresh samples arrive, and so
does a pose packet with a bad MAC, from a second sender, with a counter that
jumps, or a flood on the pose port. udp:PORT binds 127.0.0.1; to take poses
from another machine, give the bridge a key ('cohaptics keys tracker new NAME')
and pass --tracker NAME.

While the haptic device does not confirm it is cueing the worker (link or
authenticated session lost, no status, safe state, setpoints rejected) the
robot follows --haptics-lost: slow (default: joint speeds scaled to
--slow-fraction), stop (protective stop) or ignore-unsafe (drive on; bench
only). Changes are shown as they happen and totalled in the summary.
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("run", help="live loop: mocap -> APF controller -> robot, and -> haptic device",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="sim", help="sim or ur:HOST (needs the 'ur' extra)")
    p.add_argument("--mocap", default="sim", help="udp:PORT, udp:HOST:PORT, replay:FILE, sim or sim:MODE; a "
                   "vendor client (one tracked point per body): natnet:HOST[:PORT]?bodies=wrist,elbow, "
                   "qtm:HOST[:PORT]?bodies=..., motioncapture:TYPE:HOST?bodies=... (docs/mocap.md)")
    p.add_argument("--tracker", metavar="NAME",
                   help="accept only UDP poses signed with this tracker key ('cohaptics keys tracker new NAME'); "
                        "needed to bind anything but 127.0.0.1")
    p.add_argument("--insecure-unauthenticated-poses", action="store_true",
                   help="DANGEROUS: accept unsigned (CHP1) UDP poses from the network; anyone who can reach "
                        "the port can then move the robot")
    p.add_argument("--calibration", help="tracker->base calibration JSON from 'cohaptics calibrate'")
    p.add_argument("--device", default="emu:", help="haptic device: emu:, serial:PATH, ble:NAME, or 'none'")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=RATE_HZ,
                   help="control rate, Hz (default %g, at most %g)" % (RATE_HZ, MAX_RATE_HZ))
    p.add_argument("--haptics-lost", default="slow", choices=("slow", "stop", "ignore-unsafe"),
                   help="robot policy while the device does not confirm cues (default: slow)")
    p.add_argument("--slow-fraction", type=float, default=0.25, metavar="F",
                   help="share of the controller's speed under --haptics-lost slow, 0..1 (default 0.25)")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the run (tracker, robot, controller, setpoints, device status, stops, deadline "
                        "misses, haptics lost) into this MCAP file; 'cohaptics analyze' computes the paper's table")
    p.add_argument("--condition", choices=("with", "without", "none"), default=None,
                   help="the run's condition in the recording: with / without haptic feedback, or none (no worker: "
                        "the baseline for the extra path) (default: with if a device is used, else without)")
    add_view_options(p)
    add_identity_options(p)
    p.set_defaults(func=run)


def _tracker_key(name):
    """The key store's tracker key called ``name`` (None for None)."""
    if name is None:
        return None
    from cohaptics.device import KeyStore
    from cohaptics.mocap.pose_auth import TrackerKey

    return TrackerKey(*KeyStore().tracker(name))


def _print_pose_stream(tracker) -> str | None:
    """What the pose source saw (UDP and vendor sources have a summary): faults stopped the robot, so show them.
    Returns the line naming a followed body that never appeared, if any (vendor sources)."""
    summary = getattr(tracker.source, "summary", None)
    if summary is None:
        return None
    print(summary())
    never_seen = getattr(tracker.source, "never_seen", None)
    return never_seen() if never_seen is not None else None



def _haptics_line(args: argparse.Namespace):
    """The live status line for haptics changes."""
    action = {"slow": "robot slowed to %d %%" % round(args.slow_fraction * 100), "stop": "robot stopped",
              "ignore-unsafe": "robot NOT slowed (ignore-unsafe)"}[args.haptics_lost]

    def show(lost: bool, reason: str) -> None:
        if lost:
            print("haptics LOST (%s): %s until the device confirms cues" % (reason, action), file=sys.stderr)
        else:
            print("haptics confirmed again: robot back to normal", file=sys.stderr)
    return show


def run(args: argparse.Namespace) -> int:
    positive("--rate", args.rate, "Hz", MAX_RATE_HZ)
    positive("--duration", args.duration)
    check_view_options(args)
    recorder = _open_recorder(args)  # a bad path fails before anything moves
    try:
        return asyncio.run(_run(args, recorder))
    finally:
        if recorder is not None:
            recorder.close()
            print("recording: %s" % args.record, file=sys.stderr)


def _open_recorder(args: argparse.Namespace):
    """The McapRecorder of --record (None without it)."""
    if not args.record:
        return None
    from cohaptics.record import McapRecorder

    from ._args import record_file

    return McapRecorder(record_file(args.record))


def _run_fields(args: argparse.Namespace) -> dict:
    """What the recording says the run is."""
    cond = args.condition or ("with" if args.device != "none" else "without")
    return {"experiment": "live", "condition": cond, "seed": 0, "robot": args.robot, "mocap": args.mocap,
            "device": args.device, "rate_hz": args.rate, "haptics_lost": args.haptics_lost}


async def _run(args: argparse.Namespace, recorder=None) -> int:
    from cohaptics.device import connect
    from cohaptics.live import (ControllerClock, GoalCycler, LiveHooks, LiveSpec, check_slow_fraction, default_goals,
                                run_live)
    from cohaptics.mocap import open_tracker
    from cohaptics.robot import open_robot

    check_slow_fraction(args.slow_fraction)  # before anything is opened
    if args.insecure_unauthenticated_poses:
        print("WARNING: --insecure-unauthenticated-poses: anyone who can reach the pose port can steer the robot",
              file=sys.stderr)
    robot = open_robot(args.robot)
    tracker = None
    device = None
    telemetry = None
    try:
        from cohaptics.control import APFConfig

        telemetry = open_view_sinks(args, robot.kinematics, APFConfig(), args.rate)
        if recorder is not None:
            telemetry.add(recorder)  # closed with the others; run() closes it again (a no-op) if opening failed
        points = default_goals(robot)
        # A simulated hand works beside the middle of the robot's path.
        clock = ControllerClock()  # in-process hand sources share the loop's clock
        tracker = open_tracker(args.mocap, args.calibration, sim_center=sum(points) / len(points) + [0.0, 0.0, -0.1],
                               tracker_key=_tracker_key(args.tracker),
                               insecure_unauthenticated=args.insecure_unauthenticated_poses, clock=clock,
                               period=1.0 / args.rate)
        if args.device != "none":
            quiet_bumble()
            device = await connect(args.device, **identity_kwargs(args))
        goals = GoalCycler(points)
        print("running: robot %s, mocap %s, device %s at %.0f Hz%s" % (
            args.robot, args.mocap, args.device, args.rate,
            " for %.1f s" % args.duration if args.duration else " (Ctrl-C to stop)"), file=sys.stderr)
        if args.haptics_lost == "ignore-unsafe":
            print("WARNING: --haptics-lost ignore-unsafe: the robot keeps full speed while the worker "
                  "is not being cued", file=sys.stderr)
        stop = stop_event()  # Ctrl-C ends the loop like --duration: robot stopped, summary printed
        spec = LiveSpec(rate_hz=args.rate, duration=args.duration, haptics_lost=args.haptics_lost,
                        slow_fraction=args.slow_fraction, run_fields=_run_fields(args))
        hooks = LiveHooks(on_haptics=_haptics_line(args), telemetry=telemetry or None)
        task = asyncio.ensure_future(run_live(robot, tracker, device, goals=goals, spec=spec, clock=clock.tick,
                                              stop=stop, hooks=hooks))
        try:
            stats = await task
        except asyncio.CancelledError:
            stats = None
        missing = None
        if stats is not None:
            print(stats.summary(), flush=True)
            missing = _print_pose_stream(tracker)
        code = interrupted(stop, "run")
        if missing and not code:
            print("cohaptics run: error: %s" % missing, file=sys.stderr)
            return 1
        return code
    finally:
        if telemetry is not None:
            telemetry.close()
        robot.close()
        if tracker is not None:
            tracker.close()
        if device is not None:
            await device.close()
