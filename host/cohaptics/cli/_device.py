"""Shared pieces of the device subcommands: the --device option, opening the
device for one command, and Ctrl-C as a clean stop."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
from typing import Any

DEVICE_ENV = "COHAPTICS_DEVICE"
DEVICE_HELP = ("connection string: serial:PATH[@BAUD], ble:NAME, ble:AA:BB:CC:DD:EE:FF, emu: or emu:micropython "
               "(default: $%s or ble:RecyGlide)" % DEVICE_ENV)


def add_device_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("-d", "--device", default=os.environ.get(DEVICE_ENV, "ble:RecyGlide"), metavar="DEVICE",
                   help=DEVICE_HELP)
    p.add_argument("--timeout", type=float, default=2.0, metavar="S",
                   help="seconds to wait for each reply (default: %(default)s)")


async def open_device(args: argparse.Namespace, **kwargs: Any) -> Any:
    """Connect for one CLI command: no reconnection, so a device that goes
    away mid-command is reported at once instead of waited for."""
    from cohaptics.device import connect

    kwargs.setdefault("reconnect", False)
    return await connect(args.device, timeout=args.timeout, **kwargs)


def stop_event() -> asyncio.Event:
    """An event set by Ctrl-C (SIGINT) or SIGTERM, for loops that should end
    cleanly (stop the device) instead of dying with a traceback."""
    ev = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, ev.set)
        except (NotImplementedError, RuntimeError, ValueError):  # pragma: no cover - Windows
            pass
    return ev


async def sleep_or_stop(stop: asyncio.Event, seconds: float) -> bool:
    """Sleep; True if stop was set meanwhile."""
    try:
        await asyncio.wait_for(stop.wait(), seconds)
        return True
    except asyncio.TimeoutError:
        return False


def bar(pct: int, width: int = 10) -> str:
    n = max(0, min(width, int(round(pct * width / 100.0))))
    return "[" + "#" * n + "." * (width - n) + "]"
