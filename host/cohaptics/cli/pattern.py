"""``cohaptics pattern``: the haptic pattern tester.

Play a built-in slot, an example pattern or a pattern file (CoHaptics JSON or
Apple AHAP) with intensity scaling and loops, stop it, and watch live what
the device reports: contact position and depth, motor intensities, state.
A file pattern is uploaded into a user slot first (default: the first one).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from typing import Any, Optional

import cohaptics_protocol as P

from cohaptics.errors import DeviceDisconnectedError, DeviceRejectedError, PatternFileError
from ._args import non_negative, positive
from ._device import add_device_options, bar, interrupted, open_device, sleep_or_stop, stop_event

EPILOG = """examples:
  cohaptics pattern list
  cohaptics pattern play pulse -d serial:/dev/ttyUSB0
  cohaptics pattern play double-pulse --scale 60 --loops 3 -d ble:RecyGlide
  cohaptics pattern play heartbeat -d emu:                # an example pattern
  cohaptics pattern play mine.json --slot 9 --loops 0 --duration 10
  cohaptics pattern play alert.ahap -d serial:/dev/pts/3  # a shipped Apple AHAP example
  cohaptics pattern play mine.ahap -d emu:                 # your own AHAP file
  cohaptics pattern watch -d serial:/dev/pts/3            # live view only
  cohaptics pattern stop -d serial:/dev/ttyUSB0

The live view shows state, contact position/depth, motor intensities (m1, m2,
% before the motor start threshold) and the playing slot. It ends after
--duration seconds (default: the pattern's length, 3 s for built-ins) or on
Ctrl-C; the pattern is then stopped.
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("pattern", help="play, stop and watch vibration patterns (the pattern tester)",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    fmt = argparse.RawDescriptionHelpFormatter
    pl = acts.add_parser("play", help="play a built-in, example or file pattern and watch it", epilog=EPILOG,
                         formatter_class=fmt)
    add_device_options(pl)
    pl.add_argument("pattern", help="built-in name (%s), slot number, example name (see 'pattern list', e.g. "
                    "heartbeat, alert.ahap) or a .json/.ahap file (an existing file wins over an example)"
                    % ", ".join(P.SLOT_NAMES[s] for s in sorted(P.SLOT_NAMES)))
    pl.add_argument("--scale", type=int, default=100, metavar="PCT",
                    help="intensity scale 1..%d %%%% (default: 100)" % P.SCALE_MAX)
    pl.add_argument("--loops", type=int, default=None, metavar="N",
                    help="passes, 0 = forever (default: the pattern's own)")
    pl.add_argument("--slot", type=int, default=P.USER_SLOT_FIRST,
                    help="user slot a file pattern is uploaded into (default: %(default)s)")
    _view_options(pl)
    pl.add_argument("--no-view", action="store_true", help="no live view (just play)")
    w = acts.add_parser("watch", help="live view of what the device reports", epilog=EPILOG, formatter_class=fmt)
    add_device_options(w)
    _view_options(w)
    s = acts.add_parser("stop", help="stop patterns and vibration, contact home", epilog=EPILOG, formatter_class=fmt)
    add_device_options(s)
    acts.add_parser("list", help="list built-in and example patterns (no device needed)", epilog=EPILOG,
                    formatter_class=fmt)
    p.set_defaults(func=run, _parser=p)


def _view_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds to watch")
    p.add_argument("--rate", type=int, default=20, metavar="HZ",
                   help="status rate asked of the device during the view (default: %(default)s; 0: leave as is)")


def run(args: argparse.Namespace) -> int:
    if args.action is None:
        args._parser.print_help()
        return 2
    if args.action == "list":
        return _list()
    if args.action in ("play", "watch"):
        positive("--duration", args.duration)
        non_negative("--rate", args.rate, "Hz")
    if args.action == "play":
        _check_play_args(args)
        args.loaded = _resolve(args.pattern)  # bad file: one-line error before connecting
        for line in getattr(args.loaded, "warnings", ()):
            print("cohaptics pattern: warning: %s" % line, file=sys.stderr)
    return asyncio.run(_run(args))


def _list() -> int:
    from cohaptics.patterns import example_names, load_example

    print("built-in slots (play by name or number):")
    for slot in sorted(P.SLOT_NAMES):
        print("  %2d  %s" % (slot, P.SLOT_NAMES[slot]))
    print("example patterns shipped with cohaptics (uploaded into a user slot when played):")
    for name in example_names():
        pat = load_example(name)
        print("  %-16s %2d segments, %5d ms, loops %d  %s" % (name, len(pat.segments), pat.duration_ms,
                                                               pat.loops, pat.description))
    return 0


def _check_play_args(args: argparse.Namespace) -> None:
    from cohaptics.device import check_scale, check_user_slot, loops_byte

    # The wire takes scale 0, but from the command line it can only be a slip:
    # it plays nothing and looks like a dead motor.
    check_scale(args.scale, "--scale", low=1)
    loops_byte(args.loops, "--loops")
    check_user_slot(args.slot, "--slot")


def _resolve(text: str) -> Optional[Any]:
    """None for a slot already on the device (name / number), else the loaded Pattern."""
    from cohaptics.device import DeviceArgumentError, slot_number
    from cohaptics.patterns import example_names, load_example, load_pattern

    if text in P.SLOT_NAMES.values() or text.isdigit() or text.startswith("user-"):
        n = slot_number(text)  # range check
        if text.startswith("user-") and not P.USER_SLOT_FIRST <= n <= P.USER_SLOT_LAST:
            raise DeviceArgumentError("%s: user slots are user-%d..user-%d" % (text, P.USER_SLOT_FIRST,
                                                                             P.USER_SLOT_LAST))
        return None
    if text in example_names() and not os.path.isfile(text):  # the user's own file of that name wins
        return load_example(text)
    if not os.path.lexists(text):
        raise PatternFileError("%s: no such file, and no built-in or example pattern has that name: "
                               "see 'cohaptics pattern list'" % text)
    return load_pattern(text)


async def _run(args: argparse.Namespace) -> int:
    from cohaptics.device import slot_number

    dev = await open_device(args)
    stop = stop_event()
    try:
        if args.action == "stop":
            await dev.stop()
            print("stopped")
            return 0
        if args.action == "watch":
            await _view(dev, args, stop, args.duration, "watching")
            return interrupted(stop, "pattern")
        pat = args.loaded
        if pat is None:
            target: Any = args.pattern
            label = args.pattern
            length = 3.0
        else:
            await dev.upload_pattern(args.slot, pat)
            target = args.slot
            label = "%s (%d segments, %d ms, in slot %d)" % (pat.name, len(pat.segments), pat.duration_ms, args.slot)
            loops = pat.loops if args.loops is None else args.loops
            length = None if loops == 0 else pat.duration_ms * loops / 1000.0 + 0.5
        if pat is None and args.pattern.isdigit():
            target = int(args.pattern)
        try:
            await dev.play(target, args.scale, args.loops)
        except DeviceRejectedError as e:
            slot = args.slot if pat is not None else slot_number(args.pattern)
            if e.code == P.ERR_BAD_SLOT and slot >= P.USER_SLOT_FIRST:  # a user slot nothing was uploaded to
                raise DeviceRejectedError("slot %d on %s is empty: upload a pattern into it first, e.g. "
                                          "'cohaptics pattern play FILE.json --slot %d'" % (slot, dev.name, slot),
                                          e.code) from None
            raise
        print("playing %s at %d %%%s" % (label, args.scale,
                                         "" if args.loops is None else ", loops %d" % args.loops), flush=True)
        duration = args.duration if args.duration is not None else length
        if not args.no_view:
            await _view(dev, args, stop, duration, "playing")
        elif duration:
            await sleep_or_stop(stop, duration)
        await dev.stop()
        return interrupted(stop, "pattern")
    finally:
        await dev.close()


async def _view(dev: Any, args: argparse.Namespace, stop: asyncio.Event, duration: Optional[float],
                what: str) -> None:
    """Print what the device reports until duration passes or Ctrl-C."""
    old_period = None
    no_view = getattr(args, "no_view", False)
    if args.rate and not no_view:
        old_period = await dev.get_config("status_period_ms")
        await dev.set_config("status_period_ms", max(5, int(1000 / args.rate)))
    tty = sys.stdout.isatty()
    t0 = time.monotonic()
    end = None if duration is None else t0 + duration
    if end is None:
        print("%s: Ctrl-C to stop" % what, flush=True)
    last = None
    peak = [0, 0]
    n = 0
    q: "asyncio.Queue[Any]" = asyncio.Queue()
    off = dev.on_status(q.put_nowait)
    try:
        while not stop.is_set():
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                break
            try:
                st = await asyncio.wait_for(q.get(), 0.1 if left is None else min(0.1, left))
            except asyncio.TimeoutError:
                if not dev.connected:
                    raise DeviceDisconnectedError(str(dev.failure) if dev.failure else
                                                  "%s went away during the live view" % dev.name) from None
                continue
            n += 1
            peak[0] = max(peak[0], st.m1)
            peak[1] = max(peak[1], st.m2)
            line = "%6.2fs  %-6s  pos %5.2f mm  depth %3.1f mm  m1 %s %3d%%  m2 %s %3d%%  %s" % (
                time.monotonic() - t0, st.state, st.position_mm, st.depth_mm, bar(st.m1), st.m1,
                bar(st.m2), st.m2, st.slot_name) + ("  clamped" if st.clamped and st.state == "active" else "")
            if tty:
                sys.stdout.write("\r\x1b[K" + line)
                sys.stdout.flush()
            else:
                key = (st.state, st.position_mm, st.depth_mm, st.m1, st.m2, st.slot)
                if key != last:
                    print(line, flush=True)
                last = key
    finally:
        off()
        if tty:
            sys.stdout.write("\n")
        if old_period is not None and dev.connected:
            await dev.set_config("status_period_ms", old_period)
    print("%d status events; peak m1 %d %%, m2 %d %%" % (n, peak[0], peak[1]), flush=True)
