"""Talk to a RecyGlide: one API over BLE, USB serial and the emulator.

Asyncio::

    from cohaptics.device import connect

    dev = await connect("serial:/dev/ttyUSB0")   # or "ble:RecyGlide", "emu:"
    await dev.play("pulse")
    dev.set_setpoint(30.0, 2.0, "near")          # streamed, latest wins
    async for status in dev.statuses():
        ...
    await dev.close()

Blocking (scripts, notebooks)::

    from cohaptics.device import BlockingDevice

    with BlockingDevice("emu:") as dev:
        dev.play("double-pulse")

Connection strings: ``emu:`` (in-process emulator, real time), ``emu:virtual``
(virtual clock), ``emu:micropython`` (firmware under the MicroPython unix
port on a pty), ``serial:PATH[@BAUD]``, ``ble:NAME``, ``ble:AA:BB:CC:DD:EE:FF``.
"""

import logging

from .blocking import BlockingDevice, connect_blocking
from .client import Device, DeviceArgumentError
from .connect import BadTargetError, Target, connect, parse_target
from .status import Capabilities, Status

__all__ = [
    "connect",
    "connect_blocking",
    "Device",
    "BlockingDevice",
    "Status",
    "Capabilities",
    "DeviceArgumentError",
    "BadTargetError",
    "Target",
    "parse_target",
    "scan",
]

# A library logs, the application decides where to: no "last resort" output.
logging.getLogger(__name__).addHandler(logging.NullHandler())


async def scan(timeout: float = 5.0, **kwargs):
    """BLE scan for RecyGlides (see :func:`cohaptics.device.ble_transport.scan`)."""
    from .ble_transport import scan as _scan

    return await _scan(timeout, **kwargs)
