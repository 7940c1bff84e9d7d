"""Shared pieces of the device subcommands: the --device option, opening the
device for one command, and Ctrl-C as a clean stop."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys
from typing import Any

from ._args import positive

DEVICE_ENV = "COHAPTICS_DEVICE"
DEVICE_HELP = ("connection string: serial:PATH[@BAUD], ble:NAME, ble:AA:BB:CC:DD:EE:FF, bumble:HCI, emu:, "
               "emu:micropython; all of them in 'cohaptics info --help' (default: $%s or ble:RecyGlide)"
               % DEVICE_ENV)


def connect_timeout_default() -> float:
    """The Device's own connect timeout, so the help states the real one."""
    from cohaptics.device import DeviceOptions

    return DeviceOptions().connect_timeout


def connection_strings() -> str:
    """The table of connection strings from cohaptics.device.connect's
    docstring (the one place they are listed), for help texts."""
    from cohaptics.device import connection_strings_doc

    doc = connection_strings_doc()
    lines = doc.splitlines()
    rules = [i for i, line in enumerate(lines) if line.startswith("====")]
    if len(rules) < 2:
        return ""
    width = len(lines[rules[0]].split()[0])  # the first column's rule
    out = []
    for line in lines[rules[0] + 1:rules[-1]]:
        if line.strip():
            key, text = line[:width].replace("``", "").strip(), line[width:].replace("``", "").strip()
            out.append("  %-24s %s" % (key, text))
    return "\n".join(out)


def add_device_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("-d", "--device", default=os.environ.get(DEVICE_ENV, "ble:RecyGlide"), metavar="DEVICE",
                   help=DEVICE_HELP)
    p.add_argument("--timeout", type=float, default=2.0, metavar="S",
                   help="seconds to wait for each reply (default: %%(default)s); connecting waits up to "
                        "%g s (longer over BLE, which scans first)" % connect_timeout_default())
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


class _NoSubscriberFilter(logging.Filter):
    """bumble logs a WARNING for a notification that arrives while nobody is
    subscribed (a status event in flight while the SDK unsubscribes or closes).
    It is harmless and would reach the user's stderr through logging's
    last-resort handler; drop exactly that record, nothing else."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "with no subscriber" not in record.getMessage()


_QUIET = _NoSubscriberFilter()


def quiet_bumble() -> None:
    """Install the filter on bumble's GATT client logger (idempotent)."""
    log = logging.getLogger("bumble.gatt_client")
    if _QUIET not in log.filters:
        log.addFilter(_QUIET)


async def open_device(args: argparse.Namespace, **kwargs: Any) -> Any:
    """Connect for one CLI command: no reconnection, so a device that goes
    away mid-command is reported at once instead of waited for."""
    from cohaptics.device import connect

    positive("--timeout", args.timeout)
    quiet_bumble()
    kwargs.setdefault("reconnect", False)
    for k, v in identity_kwargs(args).items():
        kwargs.setdefault(k, v)
    return await connect(args.device, timeout=args.timeout, **kwargs)


class StopEvent(asyncio.Event):
    """An asyncio.Event that remembers which signal set it (``signum``)."""

    signum: int = 0

    def set_by(self, signum: int) -> None:
        self.signum = self.signum or signum
        self.set()


def stop_event() -> StopEvent:
    """An event set by Ctrl-C (SIGINT) or SIGTERM, for loops that should end
    cleanly (stop the device) instead of dying with a traceback."""
    ev = StopEvent()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, ev.set_by, int(sig))
        except (NotImplementedError, RuntimeError, ValueError):  # pragma: no cover - Windows
            pass
    return ev


def interrupted(stop: asyncio.Event, command: str) -> int:
    """Exit code after a loop that ``stop`` may have ended: 0, or 128 + the
    signal (130 for Ctrl-C) with one "interrupted" line, as the shell expects."""
    signum = getattr(stop, "signum", 0)
    if not signum:
        return 0
    print("cohaptics %s: interrupted" % command, file=sys.stderr, flush=True)
    return 128 + signum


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
