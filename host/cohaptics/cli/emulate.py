"""``cohaptics emulate``: an emulated RecyGlide on a pseudo-terminal.

The firmware's own code runs behind its emulated hardware layer and speaks
the serial protocol on a pty, so any client drives it exactly like a board
on USB serial. Runs until Ctrl-C. If the firmware stops (it crashed, or a
client asked for the REPL) it is booted again, like a board resetting.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any

from cohaptics.errors import CohapticsError

EPILOG = """examples:
  cohaptics emulate                      # firmware in-process (CPython), prints the pty path
  cohaptics emulate --micropython        # firmware under the MicroPython unix port
  cohaptics emulate --link /tmp/recyglide --config-dir ./emu-flash

then, in another terminal (with the path printed):
  cohaptics info -d serial:/dev/pts/3
  cohaptics pattern play double-pulse -d serial:/dev/pts/3
  cohaptics render -d serial:/dev/pts/3 --sweep 0.45:0.15:0.05

--link gives a stable path that always points at the current pty.
--config-dir keeps the emulated flash (saved config) in a directory.

over BLE instead of a pty (bumble; no Bluetooth hardware needed):
  cohaptics emulate --ble                # virtual link, bridged on tcp-server:127.0.0.1:9100
  cohaptics info -d bumble:tcp-client:127.0.0.1:9100
  cohaptics emulate --ble --micropython  # the firmware's own BLE module (link_ble)
  cohaptics emulate --ble usb:0          # advertise a virtual RecyGlide over a USB dongle

an emulated UR controller instead (RTDE, script ports, dashboard; docs/ur-emulator.md):
  cohaptics emulate --ur                 # UR10 e-Series on 127.0.0.1, RTDE at 500 Hz
  cohaptics emulate --ur --ur-host 127.0.0.2 --series cb3
  cohaptics run --robot ur:127.0.0.1 --mocap sim --device emu: --duration 5
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("emulate", help="run an emulated RecyGlide on a pseudo-terminal until Ctrl-C",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--micropython", action="store_true",
                   help="run the firmware under the MicroPython unix port (default: in-process CPython)")
    p.add_argument("--link", metavar="PATH", help="also create a symlink PATH -> the pty")
    p.add_argument("--config-dir", metavar="DIR", help="directory for the emulated flash (default: temporary)")
    p.add_argument("--no-restart", action="store_true", help="exit instead of rebooting a firmware that stopped")
    p.add_argument("--ble", nargs="?", const="virtual", metavar="HCI",
                   help="be a BLE peripheral (bumble) instead of a pty: 'virtual' (the default when no HCI "
                        "is given; other programs reach it through --hci-bridge) or a controller such as usb:0")
    # 127.0.0.1, not "_" (every interface): the virtual link must not be
    # reachable from the network.
    p.add_argument("--hci-bridge", default="tcp-server:127.0.0.1:9100", metavar="SPEC",
                   help="with --ble virtual: bumble HCI transport that exposes the virtual link to other "
                        "programs (default: %(default)s; connect with -d bumble:tcp-client:127.0.0.1:9100)")
    p.add_argument("--ur", action="store_true",
                   help="be a UR controller instead (a UR10 behind RTDE, the script ports and the dashboard) for "
                        "the real ur_rtde library; what it does and does not reproduce: docs/ur-emulator.md")
    p.add_argument("--ur-host", default="127.0.0.1", metavar="ADDR",
                   help="with --ur: the loopback address to serve on (ur_rtde fixes the ports, so controllers "
                        "side by side take 127.0.0.2, 127.0.0.3, ...; default: %(default)s)")
    p.add_argument("--series", choices=("e-series", "cb3"), default="e-series",
                   help="with --ur: controller generation (RTDE at 500 or 125 Hz; default: %(default)s)")
    p.add_argument("--rtde-hz", type=float, default=None, metavar="HZ",
                   help="with --ur: controller frequency instead of the series' own")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "ur", False):
        return run_ur(args)
    _require_extras(args)
    if getattr(args, "ble", None):
        return run_ble(args)
    from cohaptics.emu.pty import PtyEmulator

    backend = "micropython" if args.micropython else "cpython"
    emu = PtyEmulator(backend, config_dir=args.config_dir, link=args.link)

    signal.signal(signal.SIGTERM, _on_term)
    try:
        emu.start()
        where = emu.path
        print("emulated RecyGlide (firmware %s) listening on:" % (
            "under the MicroPython unix port" if args.micropython else "in-process under CPython"))
        print(where)
        print("try:  cohaptics info -d serial:%s" % where)
        print("      cohaptics pattern play double-pulse -d serial:%s" % where)
        print("      cohaptics render -d serial:%s --sweep 0.45:0.15:0.05" % where)
        print("Ctrl-C to stop.", flush=True)
        while True:
            time.sleep(0.2)
            if not emu.alive:
                tail = emu.stderr_tail()
                if args.no_restart:
                    print("firmware stopped%s" % (": " + tail if tail else ""), file=sys.stderr)
                    return 1
                print("firmware stopped%s; booting it again" % (": " + tail if tail else ""), file=sys.stderr,
                      flush=True)
                emu.restart()
    except KeyboardInterrupt as e:
        return _stopped(e)
    finally:
        emu.close()


def _require_extras(args: argparse.Namespace) -> None:
    """One-line error naming the missing extra, before anything starts."""
    from cohaptics.extras import BLE, require

    if getattr(args, "ble", None):
        require("bumble", BLE, "cohaptics emulate --ble")
    if args.micropython:
        from cohaptics.emu.mp_port import find_micropython

        find_micropython()


def run_ble(args: argparse.Namespace) -> int:
    """--ble: a virtual RecyGlide GATT peripheral on bumble until Ctrl-C."""
    import asyncio

    from cohaptics.emu.peripheral import serve

    signal.signal(signal.SIGTERM, _on_term)
    try:
        asyncio.run(serve(args.ble, micropython=args.micropython, hci_bridge=args.hci_bridge,
                          out=lambda line: print(line + "\nCtrl-C to stop.", flush=True)))
    except KeyboardInterrupt as e:
        return _stopped(e)
    except OSError as e:  # the bridge's TCP port (or the HCI device) is taken
        raise CohapticsError("cannot open the BLE HCI transport (%s): %s; another 'cohaptics emulate --ble' "
                             "running? pick another port with --hci-bridge tcp-server:127.0.0.1:PORT"
                             % (args.hci_bridge if args.ble == "virtual" else args.ble,
                                e.strerror or e)) from None
    return 0


def run_ur(args: argparse.Namespace) -> int:
    """--ur: an emulated UR controller until Ctrl-C; its events as they come."""
    from cohaptics.uremu import ControllerConfig, URController

    other = [flag for flag, on in (("--ble", args.ble), ("--micropython", args.micropython), ("--link", args.link),
                                   ("--config-dir", args.config_dir)) if on]
    if other:
        raise CohapticsError("%s: options of the RecyGlide emulator, not of --ur (a UR controller); drop them or "
                             "run two emulators" % ", ".join(other))
    if not args.ur_host.startswith("127."):
        raise CohapticsError("--ur-host %s: the emulated controller serves loopback only (127.x.y.z), as it has "
                             "no authentication of its own" % args.ur_host)
    try:
        config = ControllerConfig(series=args.series, frequency=args.rtde_hz)
    except ValueError as e:
        raise CohapticsError("--rtde-hz: %s" % e) from None
    from cohaptics.uremu.process import raise_priority

    raise_priority()  # a controller's loop runs ahead of ordinary work
    ctl = URController(args.ur_host, config)
    signal.signal(signal.SIGTERM, _on_term)
    ctl.start()
    try:
        print("emulated UR controller (%s %s, %g Hz) on %s: RTDE 30004, dashboard 29999, script 30001-30003"
              % (config.model.name, args.series, config.rate_hz, args.ur_host))
        print("try:  cohaptics run --robot ur:%s --mocap sim --device emu: --duration 5" % args.ur_host)
        print("Ctrl-C to stop.", flush=True)
        seen = 0
        while ctl.alive:
            time.sleep(0.2)
            for ev in ctl.robot.events_since(seen):
                print("%9.3f s  %s: %s" % (ev.t, ev.kind, ev.text), flush=True)
                seen += 1
        raise CohapticsError("the emulated controller stopped (%s): please report it with the lines above"
                             % (ctl.error or "unknown"))
    except KeyboardInterrupt as e:
        print("controller time %.1f s, %d late periods, %d data packages sent"
              % (ctl.robot.time, ctl.late_ticks, ctl.packages_sent), file=sys.stderr)
        return _stopped(e)
    finally:
        ctl.close()


class _Terminated(KeyboardInterrupt):
    """SIGTERM, turned into the same clean stop as Ctrl-C."""


def _on_term(*_: Any) -> None:
    raise _Terminated


def _stopped(e: KeyboardInterrupt) -> int:
    """Stopped by a signal: say so, exit 128 + signal (130 for Ctrl-C) as
    every other command does."""
    print("stopped", file=sys.stderr)
    return 128 + (signal.SIGTERM if isinstance(e, _Terminated) else signal.SIGINT)
