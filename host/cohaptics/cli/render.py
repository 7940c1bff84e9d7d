"""``cohaptics render``: render a robot-hand distance and controller mode,
send the setpoint, and show what the device does with it.

The haptic renderer maps the distance d_RO through the rendering window
(default 0.40 m -> no cue, 0.20 m -> full 75 mm stroke) onto the contact
position and picks the vibration slot from the controller mode (position:
slide only; collision_I/II: one motor 40 %; fdcm: both motors 70 %;
auto: from d with d_AT = 0.30 m, d_ACT = 0.10 m).
"""

from __future__ import annotations

import argparse
import asyncio
import math
from typing import Any, List

from cohaptics.control.apf import Branch
from cohaptics.errors import ConfigError
from ._args import non_negative, positive
from ._device import add_device_options, interrupted, open_device, sleep_or_stop, stop_event

EPILOG = """examples:
  cohaptics render -d serial:/dev/pts/3 --distance 0.25
  cohaptics render -d serial:/dev/pts/3 --distance 0.08 --mode fdcm --hold 1
  cohaptics render -d ble:RecyGlide --sweep 0.45:0.05:0.05 --step-time 0.5
  cohaptics render -d emu: --sweep 0.25:0:0.05 --experiment1 4   # experiment 1, d_SR = 20 cm
  cohaptics render -d serial:/dev/ttyUSB0 --distance 0.3 --window 0.5:0.1

Each row: distance, mode, the setpoint sent (position mm, depth mm, slot) and
the device's status afterwards (state, position, depth, m1 %, m2 %, slot).
"""

MODES = ("auto",) + tuple(b.value for b in Branch)  # the controller's branches, from the one list


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("render", help="render a distance/mode to a setpoint and show the device's response",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_options(p)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--distance", type=float, metavar="M", help="robot-hand distance d_RO in metres")
    what.add_argument("--sweep", metavar="FROM:TO:STEP", help="sweep d_RO from FROM to TO (m) in steps of STEP")
    p.add_argument("--mode", choices=MODES, default="auto", help="controller branch (default: auto, from d)")
    p.add_argument("--window", metavar="FAR:NEAR", help="rendering window in m (default 0.40:0.20)")
    p.add_argument("--experiment1", type=int, choices=(1, 2, 3, 4), metavar="CASE",
                   help="experiment-1 rendering, case 1..4 = d_SR 5/10/15/20 cm, slide only")
    p.add_argument("--hold", type=float, default=0.5, metavar="S",
                   help="seconds to hold a single --distance before reading the status (default %(default)s)")
    p.add_argument("--step-time", type=float, default=0.2, metavar="S",
                   help="seconds per sweep step (default %(default)s)")
    p.set_defaults(func=run)


def parse_sweep(text: str) -> List[float]:
    """'0.45:0.15:0.05' -> [0.45, 0.40, ..., 0.15]; ConfigError if malformed."""
    try:
        a, b, s = (float(x) for x in text.split(":"))
    except ValueError:
        raise ConfigError("--sweep needs FROM:TO:STEP in metres, e.g. 0.45:0.15:0.05, got %r" % text) from None
    for label, v in (("FROM", a), ("TO", b)):
        if not math.isfinite(v) or v < 0:
            raise ConfigError("--sweep %s must be a distance >= 0 in metres, got %r" % (label, text))
    if not math.isfinite(s) or s <= 0:
        raise ConfigError("--sweep STEP must be a positive number of metres, got %r" % text)
    n = int(math.floor(abs(b - a) / s + 1e-9)) + 1
    if n > 10000:
        raise ConfigError("--sweep would take %d steps; use a larger STEP" % n)
    sign = 1.0 if b >= a else -1.0
    return [round(a + sign * i * s, 9) for i in range(n)]


def make_renderer(args: argparse.Namespace) -> Any:
    from cohaptics.control.renderer import HapticRenderer, RenderConfig

    if args.experiment1:
        cfg = RenderConfig.experiment1_case(args.experiment1)
    elif args.window:
        try:
            far, near = (float(x) for x in args.window.split(":"))
        except ValueError:
            raise ConfigError("--window needs FAR:NEAR in metres, e.g. 0.40:0.20, got %r" % args.window) from None
        cfg = RenderConfig(window_far=far, window_near=near)
    else:
        cfg = RenderConfig()
    return HapticRenderer(cfg)


def run(args: argparse.Namespace) -> int:
    non_negative("--hold", args.hold)
    positive("--step-time", args.step_time)
    distances = parse_sweep(args.sweep) if args.sweep else [args.distance]
    for d in distances:
        if not math.isfinite(d) or d < 0:
            raise ConfigError("distance must be a finite number of metres >= 0, got %r" % d)
    renderer = make_renderer(args)
    return asyncio.run(_run(args, renderer, distances))


async def _run(args: argparse.Namespace, renderer: Any, distances: List[float]) -> int:
    from cohaptics.device import slot_name

    mode = None if args.mode == "auto" else args.mode
    dev = await open_device(args)
    stop = stop_event()
    hold = args.hold if len(distances) == 1 else args.step_time
    print("%7s %-15s | %-27s | %s" % ("d_RO m", "mode", "setpoint sent", "device status"))
    try:
        for d in distances:
            sp = renderer.render(d, mode)
            dev.set_frame_setpoint(sp)
            stopped = await sleep_or_stop(stop, hold)
            st = await dev.get_status()
            print("%7.3f %-15s | pos %5.2f depth %3.1f %-9s | %-6s pos %5.2f depth %3.1f m1 %3d%% m2 %3d%% %s%s"
                  % (d, mode or _auto_mode(renderer, d), sp.position_mm, sp.depth_mm, slot_name(sp.slot),
                     st.state, st.position_mm, st.depth_mm, st.m1, st.m2, st.slot_name,
                     " (clamped)" if st.clamped else ""), flush=True)
            if stopped:
                break
    finally:
        await dev.close()
    return interrupted(stop, "render")


def _auto_mode(renderer: Any, d: float) -> str:
    c = renderer.config
    if d >= c.window_far:
        return "auto:no-cue"
    from cohaptics.control.renderer import mode_of_distance

    mode = mode_of_distance(c, d)  # the renderer's own rule
    return "auto:" + ("collision" if mode is Branch.COLLISION_I else mode.value)
