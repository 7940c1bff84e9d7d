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
    add_identity_options(p)


def add_identity_options(p: argparse.ArgumentParser) -> None:
    """--require-auth / --allow-open: which devices may be driven at all
    (PROTOCOL.md, Security: device identity)."""
    p.add_argument("--require-auth", action="store_true",
                   help="refuse a device that does not require authentication (an impostor or a bench "
                        "board); pin its id with DEVICE#ID, e.g. ble:RecyGlide#c0ffee01")
    p.add_argument("--allow-open", action="store_true",
                   help="accept an open (unauthenticated) bench board although the key store holds keys")


def identity_kwargs(args: argparse.Namespace) -> dict:
    return dict(require_auth=getattr(args, "require_auth", False), allow_open=getattr(args, "allow_open", False))


async def open_device(args: argparse.Namespace, **kwargs: Any) -> Any:
    """Connect for one CLI command: no reconnection, so a device that goes
    away mid-command is reported at once instead of waited for."""
    from cohaptics.device import connect

    kwargs.setdefault("reconnect", False)
    for k, v in identity_kwargs(args).items():
        kwargs.setdefault(k, v)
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
