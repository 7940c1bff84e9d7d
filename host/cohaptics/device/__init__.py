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

import importlib
import logging

from .blocking import BlockingDevice, connect_blocking
from .client import Device
from .link import DeviceOptions
from .connect import BadTargetError, Target, connect, parse_target
from .cue_health import CueHealth
from .keystore import KeyStore, KeyStoreWarning, new_identity, secret_file
from .serial_transport import open_port
from .session import IdentityError
from .status import Capabilities, Status, slot_name
from .validate import (DeviceArgumentError, VibSpec, check_config_value, check_loops, check_scale, check_segments,
                       check_user_slot, config_key, loops_byte, slot_number, vib_byte)

__all__ = [
    "connect",
    "connect_blocking",
    "connection_strings_doc",
    "Device",
    "DeviceOptions",
    "BlockingDevice",
    "Status",
    "Capabilities",
    "CueHealth",
    "DeviceArgumentError",
    "IdentityError",
    "BadTargetError",
    "Target",
    "parse_target",
    "scan",
    "KeyStore",
    "KeyStoreWarning",
    "new_identity",
    "secret_file",
    "open_port",
    "slot_name",
    "slot_number",
    "vib_byte",
    "config_key",
    "check_config_value",
    "check_loops",
    "check_scale",
    "check_segments",
    "check_user_slot",
    "loops_byte",
    "VibSpec",
]

# A library logs, the application decides where to: no "last resort" output.
logging.getLogger(__name__).addHandler(logging.NullHandler())


def connection_strings_doc() -> str:
    """The documentation of the connection strings (the table in
    :mod:`cohaptics.device.connect`, the one place they are listed)."""
    # By import_module: the package attribute ``connect`` is the function.
    return importlib.import_module(__name__ + ".connect").__doc__ or ""


async def scan(timeout: float = 5.0, **kwargs):
    """BLE scan for RecyGlides (see :func:`cohaptics.device.ble_transport.scan`)."""
    from .ble_transport import scan as _scan

    return await _scan(timeout, **kwargs)
