"""The emulator's connection strings, registered in the device package's
transport table (:data:`cohaptics.device.connect.TRANSPORT_PROVIDERS`):

==================  ============================================================
``emu:``            in-process emulator, real-time clock
``emu:virtual``     in-process emulator, virtual clock (you advance it)
``emu:micropython`` the firmware under the MicroPython unix port on a
                    pseudo-terminal, reached through the serial transport
==================  ============================================================

The table names this module and :func:`cohaptics.device.connect` imports it
on first use, as the mocap vendor table does its clients: the SDK never
imports the emulator, and the emulator sits above the SDK it plugs into.
A provider module offers ``parse(text, rest) -> value`` and
``make(value, options) -> Transport``.
"""

from __future__ import annotations

from typing import Any, Dict

from cohaptics.device.transport import Transport
from cohaptics.errors import CohapticsError
from .inprocess import EmuTransport
from .pty import PtyEmulatorTransport

__all__ = ["USAGE", "parse", "make"]

USAGE = "emu:, emu:virtual or emu:micropython"
_VALUES = {"": "", "cpython": "", "virtual": "virtual", "micropython": "micropython"}


def parse(text: str, rest: str) -> str:
    """The target's value for ``emu:REST``; a one-line error otherwise."""
    if rest not in _VALUES:
        raise CohapticsError("bad device %r: emulator is %s" % (text, USAGE))
    return _VALUES[rest]


def make(value: str, options: Dict[str, Any]) -> Transport:
    """The transport for a parsed ``emu:`` target (``emulator=`` an
    :class:`~cohaptics.emu.EmulatedRecyGlide` to put behind ``emu:``)."""
    if value == "micropython":
        return PtyEmulatorTransport()
    return EmuTransport(options.get("emulator"), realtime=value != "virtual")
