"""Connection strings -> transports, and :func:`connect`.

=============================  ==================================================
``emu:``                       in-process emulator, real-time clock
``emu:virtual``                in-process emulator, virtual clock (you advance it)
``emu:micropython``            the firmware under the MicroPython unix port on a
                               pseudo-terminal, reached through the serial transport
``serial:PATH[@BAUD]``         USB serial (``serial:/dev/ttyUSB0``, ``serial:COM3@115200``)
``ble:NAME``                   BLE, first device advertising our service with this name
``ble:AA:BB:CC:DD:EE:FF``      BLE by address (or a macOS UUID)
``ble:``                       BLE, any device advertising our service
``bumble:usb:0``               BLE through bumble (no OS Bluetooth stack) on the
                               first USB dongle; any bumble HCI transport works
                               (``bumble:serial:/dev/ttyACM0,1000000``,
                               ``bumble:tcp-client:127.0.0.1:9100``); prefix
                               ``NAME@`` or ``AA:BB:CC:DD:EE:FF@`` to pick one
                               (``bumble:RecyGlide@usb:0``)
``bumble:virtual``             the event loop's in-process virtual BLE link (tests)
=============================  ==================================================

The ``emu:`` kinds are the emulation package's (:mod:`cohaptics.emu.transports`),
reached through :data:`TRANSPORT_PROVIDERS`, not imported by the SDK.

Any of them may end in ``#ID`` (8 hex digits, ``ble:RecyGlide#c0ffee01``): the
device must then present that id in its authentication challenge, and an
open device is refused (PROTOCOL.md, Security: device identity).

``ble:NAME`` prefers devices this host holds keys for: a device that turns
out to be open while keys are held, or to present an id without a key, is
passed over and the next advertiser of that name is tried.
"""

from __future__ import annotations

import importlib
import logging
import re
from dataclasses import dataclass, replace
from typing import Any, List, Optional

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceNotFoundError
from .client import Device, IdentityError
from .transport import Transport

__all__ = ["Target", "parse_target", "make_transport", "connect", "BadTargetError", "TRANSPORT_PROVIDERS"]

# Connection-string kinds another package provides, by the module that does
# (imported on first use, as the mocap vendor table does its clients): the SDK
# never imports them, and they build on the SDK's transport base. A provider
# module has parse(text, rest) -> value and make(value, options) -> Transport.
TRANSPORT_PROVIDERS = {"emu": "cohaptics.emu.transports"}

_MAC = re.compile(r"^[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){5}$")
_UUID = re.compile(r"^[0-9A-Fa-f]{8}-([0-9A-Fa-f]{4}-){3}[0-9A-Fa-f]{12}$")
_DEVICE_ID = re.compile(r"^[0-9A-Fa-f]{%d}$" % (2 * P.DEVICE_ID_LEN))
log = logging.getLogger("cohaptics.device")
_BAUD_MIN, _BAUD_MAX = 300, 12_000_000
EXAMPLES = "emu:, emu:micropython, serial:/dev/ttyUSB0, ble:RecyGlide, ble:AA:BB:CC:DD:EE:FF, bumble:usb:0"


class BadTargetError(CohapticsError):
    """A connection string that names no transport."""


@dataclass(frozen=True)
class Target:
    """A parsed connection string."""

    kind: str  # "emu", "serial", "ble", "bumble"
    value: str = ""  # emu: "", "virtual", "micropython"; serial: path; ble: name or address
    baudrate: Optional[int] = None
    is_address: bool = False
    device_id: Optional[str] = None  # 8 hex digits the device must present (``#ID``)

    def __str__(self) -> str:
        pin = "#" + self.device_id if self.device_id else ""
        if self.kind == "serial" and self.baudrate:
            return "serial:%s@%d%s" % (self.value, self.baudrate, pin)
        return "%s:%s%s" % (self.kind, self.value, pin)


def parse_target(text: str) -> Target:
    """Parse a connection string; BadTargetError (one line) if it is not one."""
    if not isinstance(text, str) or ":" not in text:
        raise BadTargetError("bad device %r: expected one of %s" % (text, EXAMPLES))
    if "#" in text:
        body, _, pin = text.rpartition("#")
        if not _DEVICE_ID.match(pin):
            raise BadTargetError("bad device %r: after # give the device id, %d hex digits (e.g. %s#c0ffee01)"
                                 % (text, 2 * P.DEVICE_ID_LEN, body))
        return replace(parse_target(body), device_id=pin.lower())
    kind, _, rest = text.partition(":")
    kind = kind.strip().lower()
    rest = rest.strip()
    if kind in TRANSPORT_PROVIDERS:
        try:
            return Target(kind, _provider(kind).parse(text, rest))
        except CohapticsError as e:
            raise BadTargetError(str(e)) from None
    if kind == "serial":
        if not rest:
            raise BadTargetError("bad device %r: give the port, e.g. serial:/dev/ttyUSB0 or serial:COM3" % text)
        baud = None
        if "@" in rest:
            rest, _, b = rest.rpartition("@")
            try:
                number = int(b)
            except ValueError:
                number = None
            if number is None or not rest:
                raise BadTargetError("bad device %r: baud rate after @ must be a number, e.g. "
                                     "serial:/dev/ttyUSB0@115200" % text)
            if not _BAUD_MIN <= number <= _BAUD_MAX:
                raise BadTargetError("bad device %r: baud rate %s is out of range %d..%d; the board's USB serial "
                                     "normally runs at 115200 (serial:%s@115200)"
                                     % (text, b, _BAUD_MIN, _BAUD_MAX, rest))
            baud = int(b)
        return Target("serial", rest, baud)
    if kind == "ble":
        if _MAC.match(rest) or _UUID.match(rest):
            return Target("ble", rest.upper() if _MAC.match(rest) else rest, is_address=True)
        if len(rest) > 29 or any(ord(c) < 32 for c in rest):
            raise BadTargetError("bad device %r: a BLE name has at most 29 printable characters" % text)
        return Target("ble", rest)
    if kind == "bumble":
        from .bumble_transport import parse_bumble_target

        try:
            parse_bumble_target(rest)
        except CohapticsError as e:
            raise BadTargetError(str(e)) from None
        return Target("bumble", rest or "virtual")
    raise BadTargetError("bad device %r: unknown transport %r; expected one of %s" % (text, kind, EXAMPLES))


def make_transport(target: Target, **options: Any) -> Transport:
    """Build (not open) the transport for a parsed target.

    Options: ``emulator=`` (an EmulatedRecyGlide for ``emu:``), ``ble_backend=``
    / ``scanner_backend=`` (bleak backend classes), ``scan_timeout=``.
    """
    if target.kind in TRANSPORT_PROVIDERS:
        return _provider(target.kind).make(target.value, options)
    if target.kind == "serial":
        from .serial_transport import DEFAULT_BAUD, SerialTransport

        return SerialTransport(target.value, target.baudrate or DEFAULT_BAUD)
    if target.kind == "bumble":
        from cohaptics.extras import BLE, require

        require("bumble", BLE, "the bumble: transport")  # one line naming the extra, not a traceback at open
        from .bumble_transport import BumbleTransport

        return BumbleTransport.from_target(target.value, link=options.get("bumble_link"),
                                           scan_timeout=options.get("scan_timeout", 10.0))
    from .ble_transport import BleTransport

    return BleTransport(
        address=target.value if target.is_address else None,
        name=None if target.is_address else (target.value or None),
        client_backend=options.get("ble_backend"),
        scanner_backend=options.get("scanner_backend"),
        scan_timeout=options.get("scan_timeout", 10.0),
    )


def _provider(kind: str) -> Any:
    return importlib.import_module(TRANSPORT_PROVIDERS[kind])


_TRANSPORT_OPTIONS = ("emulator", "ble_backend", "scanner_backend", "scan_timeout", "bumble_link")


async def connect(target: str = "ble:" + P.DEVICE_NAME, **kwargs: Any) -> Device:
    """Connect to a RecyGlide and return an open :class:`Device`.

    Args:
        target: connection string, see the table in this module
            (``"emu:"``, ``"serial:/dev/ttyUSB0"``, ``"ble:RecyGlide"``...).
        **kwargs: transport options (``emulator``, ``ble_backend``,
            ``scanner_backend``, ``scan_timeout``) and :class:`Device` options
            (``timeout``, ``connect_timeout``, ``rate_hz``, ``reconnect``,
            ``backoff``, ``heartbeat``, ``require_auth``, ``device_id``,
            ``allow_open``...).

    Raises:
        BadTargetError, DeviceNotFoundError, DeviceTimeoutError,
        ProtocolMismatchError, all with one-line messages.

    Example::

        dev = await connect("emu:")
        await dev.play("double-pulse")
        await dev.close()
    """
    t = parse_target(target)
    topts = {k: kwargs.pop(k) for k in _TRANSPORT_OPTIONS if k in kwargs}
    transport = make_transport(t, **topts)
    if t.kind in ("ble", "bumble"):
        kwargs.setdefault("connect_timeout", 20.0)
    if t.device_id is not None:
        kwargs.setdefault("device_id", t.device_id)
    dev = Device(transport, **kwargs)
    skipped: List[str] = []
    while True:
        try:
            await dev.open()
            return dev
        except IdentityError as e:
            # ble:NAME: pass over a device we may not drive, try the next one.
            if t.kind == "ble" and not t.is_address and transport.pass_over():  # type: ignore[attr-defined]
                log.warning("%s", e)
                skipped.append(str(e))
                continue
            await _give_up(transport)
            raise
        except DeviceNotFoundError:
            await _give_up(transport)
            if skipped:
                raise IdentityError("no RecyGlide named %r that this host may drive: %s"
                                    % (t.value, "; ".join(skipped))) from None
            raise
        except BaseException:
            await _give_up(transport)
            raise


async def _give_up(transport: Transport) -> None:
    await transport.close()
    await transport.release()
