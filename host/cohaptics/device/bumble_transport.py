"""BLE through Google's userspace Bluetooth stack, bumble (central role).

No OS Bluetooth stack is involved: bumble drives an HCI controller itself --
a cheap USB dongle (``bumble:usb:0``), a serial HCI board
(``bumble:serial:/dev/ttyACM0,1000000``), a controller exposed over TCP
(``bumble:tcp-client:127.0.0.1:9100``, e.g. ``cohaptics emulate --ble``) or
the in-process virtual link of the event loop (``bumble:virtual``, tests).

Connection string: ``bumble:[NAME@ | ADDRESS@]TRANSPORT``

* ``TRANSPORT``: any bumble HCI transport spec (``usb:0``, ``usb:0b05:17cb#1``,
  ``serial:/dev/ttyACM0,1000000``, ``tcp-client:HOST:PORT``...), or ``virtual``;
* ``NAME@``: connect to the RecyGlide advertising this local name (default:
  any device advertising the RecyGlide service UUID), e.g.
  ``bumble:RecyGlide@usb:0``;
* ``AA:BB:CC:DD:EE:FF@``: connect to this address (``/P`` suffix for a
  public address), e.g. ``bumble:C0:FF:EE:00:00:01@usb:0``.

(``@`` rather than ``#`` because bumble's own USB specs use ``#``.)

What it does:

* discovery by the service UUID in the advertisement, the name from the
  scan response (active scan);
* on connect: ATT MTU exchange (asks for 247; frames never exceed 20 bytes
  so any MTU works), service and characteristic discovery, a check of the
  spec's properties, subscription to the event characteristic;
* setpoints and heartbeats: ATT Write Command (write without response);
  config, uploads and other commands: ATT Write Request (with response);
* events: notifications, one frame each;
* a dropped connection is reported to the Device, which reconnects with
  back-off (same address; the HCI controller stays open across attempts
  and is released by :meth:`release`).

For a USB dongle the OS must not own it. On Linux bring its HCI interface
down (``sudo hciconfig hci0 down``; bluetoothd may claim it back, so stop it
if needed) and give your user access to the USB device (a udev rule on its
vendor/product id); ``bumble-usb-probe`` lists the dongles bumble can open.
On Windows install the WinUSB driver for the dongle (Zadig). See bumble's
documentation, "USB transport" and "Linux platform".
"""

from __future__ import annotations

import asyncio
import re
from typing import Any, Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceNotFoundError, DeviceTimeoutError
from .transport import Transport

__all__ = ["BumbleTransport", "parse_bumble_target", "REQUEST_MTU"]

REQUEST_MTU = 247  # asked for at connect; 23 (the minimum) is enough for every frame (= ble.central's)
ATT_HEADER = 3
_MAC = re.compile(r"^[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){5}(/P)?$")
_REQUIRED = (
    (P.COMMAND_UUID, 0x08 | 0x04, "write and write without response"),
    (P.EVENT_UUID, 0x10, "notify"),
    (P.CAPS_UUID, 0x02, "read"),
)


def parse_bumble_target(rest: str) -> Tuple[str, Optional[str], Optional[str]]:
    """``"RecyGlide@usb:0"`` -> (transport spec, name, address). The spec
    ``""`` means ``"virtual"``. Raises CohapticsError (one line) if malformed."""
    who, sep, spec = rest.partition("@")
    if not sep:
        who, spec = "", rest
    spec = spec.strip() or "virtual"
    who = who.strip()
    if sep and not who:
        raise CohapticsError("bad device 'bumble:%s': nothing before '@'; give a name or an address, "
                             "e.g. bumble:RecyGlide@usb:0" % rest)
    if who and _MAC.match(who):
        return spec, None, who.upper()
    if who and (len(who) > 29 or any(ord(c) < 32 for c in who)):
        raise CohapticsError("bad device 'bumble:%s': a BLE name has at most 29 printable characters" % rest)
    return spec, (who or None), None


class BumbleTransport(Transport):
    """Central-role BLE link on bumble.

    Args:
        spec: bumble HCI transport (``"usb:0"``...) or ``"virtual"``.
        name: local name to look for (None: any RecyGlide).
        address: peer address (skips the name match; still checks the service).
        link: the virtual link to use with ``spec="virtual"`` (default: the
            event loop's, :func:`cohaptics.ble.radio.virtual_link`).
        scan_timeout: longest scan per connection attempt, s.
    """

    def __init__(self, spec: str = "virtual", *, name: Optional[str] = None, address: Optional[str] = None,
                 link: Any = None, scan_timeout: float = 10.0, request_mtu: int = REQUEST_MTU) -> None:
        who = ((address or name) + "@") if (address or name) else ""
        super().__init__("bumble:%s%s" % (who, spec))
        self.spec = spec
        self.name = name
        self.address = address
        self.link = link
        self.scan_timeout = scan_timeout
        self.request_mtu = request_mtu
        self.device: Any = None  # the bumble Device (our controller), kept across reconnects
        self.connection: Any = None
        self.peer: Any = None
        self.att_mtu = 23
        self.attempts = 0
        self._target: Any = None  # hci.Address found by the first scan
        self._cmd: Any = None
        self._event: Any = None
        self._caps: Any = None
        self._closing = False

    @classmethod
    def from_target(cls, rest: str, **options: Any) -> "BumbleTransport":
        spec, name, address = parse_bumble_target(rest)
        return cls(spec, name=name, address=address, **options)

    @property
    def mtu(self) -> int:
        return self.att_mtu - ATT_HEADER

    # --- open / close ------------------------------------------------------------------
    async def _radio(self) -> Any:
        if self.device is None:
            from cohaptics.ble import radio

            self.device = await radio.open_device(self.spec, "cohaptics", link=self.link)
        return self.device

    async def open(self, timeout: float) -> None:
        if self._open:
            return
        # bumble is the optional ble extra: the bumble core is imported on use.
        from cohaptics.ble import central, radio

        self.attempts += 1
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        dev = await self._radio()
        want = self.address.upper().replace("/P", "") if self.address else None
        again = self._target.to_string(False) if self._target is not None else None

        def match(s: Any) -> bool:
            if again is not None:  # reconnecting: the same device, nothing else of the same name
                return s.address_str == again
            if want is not None:
                return s.address_str == want
            return P.SERVICE_UUID in s.info.service_uuids and (self.name is None or s.info.name == self.name)

        # Scan even for a known address: it tells us the device is back in range
        # (a pending connection request would block the controller meanwhile)
        # and what address type it uses.
        found = await radio.scan(dev, max(0.05, min(self.scan_timeout, deadline - loop.time())), match)
        if not found:
            who = again or want
            raise DeviceNotFoundError(
                "no RecyGlide%s advertising on %s: is it powered, in range and not connected to another "
                "host?" % (" at %s" % who if who else (" named %r" % self.name if self.name else ""), self.spec))
        target = found[0].address
        self._target = target
        try:
            conn = await central.connect(dev, target, max(0.05, deadline - loop.time()))
        except central.ConnectTimeout:
            raise DeviceTimeoutError("BLE connection to %s on %s timed out: is it advertising?"
                                     % (target.to_string(False), self.spec)) from None
        except central.ConnectFailed as e:
            raise DeviceNotFoundError("could not connect to %s on %s: %s"
                                      % (target.to_string(False), self.spec, e)) from None
        self.connection = conn
        self._closing = False
        central.on_drop(conn, self._on_disconnection)
        try:
            await asyncio.wait_for(self._setup(conn), max(0.05, deadline - loop.time()))
        except BaseException as e:
            await self._drop_connection()
            if isinstance(e, asyncio.TimeoutError):
                raise DeviceTimeoutError("GATT setup with %s timed out" % target.to_string(False)) from None
            if isinstance(e, CohapticsError) or not isinstance(e, Exception):
                raise
            raise DeviceNotFoundError("GATT setup with %s failed: %s" % (target.to_string(False), _one_line(e))) from None
        self._open = True

    async def _setup(self, conn: Any) -> None:
        from cohaptics.ble import central, radio

        peer = self.peer = await central.open_peer(conn, self.request_mtu)
        self.att_mtu = int(conn.att_mtu)
        if self.mtu < P.MAX_FRAME:
            raise DeviceNotFoundError("ATT MTU %d is below the 23 bytes BLE guarantees" % self.att_mtu)
        services = await peer.discover_service(P.SERVICE_UUID)
        if not services:
            raise DeviceNotFoundError("%s has no RecyGlide service (%s): wrong device?"
                                      % (self.connection.peer_address.to_string(False), P.SERVICE_UUID))
        chars = await peer.discover_characteristics(service=services[0])
        by_uuid = {radio.uuid_str(c.uuid): c for c in chars}
        for uuid, props, text in _REQUIRED:
            c = by_uuid.get(uuid)
            if c is None or (int(c.properties) & props) != props:
                raise DeviceNotFoundError("characteristic %s missing or not %s: firmware too old?" % (uuid, text))
        self._cmd = by_uuid[P.COMMAND_UUID]
        self._event = by_uuid[P.EVENT_UUID]
        self._caps = by_uuid[P.CAPS_UUID]
        await peer.subscribe(self._event, self._on_notify)

    async def close(self) -> None:
        self._open = False
        await self._drop_connection()

    async def release(self) -> None:
        await self.close()
        dev, self.device = self.device, None
        if dev is not None:
            from cohaptics.ble import radio

            await radio.close_device(dev)

    async def _drop_connection(self) -> None:
        conn, self.connection = self.connection, None
        self._cmd = self._event = self._caps = None
        self.peer = None
        if conn is not None:
            from cohaptics.ble import central

            self._closing = True
            await central.disconnect(conn, 2.0)

    def _on_disconnection(self, conn: Any, reason: int) -> None:
        if conn is not self.connection and self.connection is not None:
            return
        self.connection = None
        self._cmd = self._event = self._caps = None
        from cohaptics.ble import central

        self._lost("BLE link to %s dropped (%s)" % (conn.peer_address.to_string(False), central.reason_name(reason)))

    # --- data ---------------------------------------------------------------------------------
    async def read_caps(self, timeout: float) -> Optional[bytes]:
        caps = self._caps
        if caps is None:
            return None
        try:
            return bytes(await asyncio.wait_for(caps.read_value(), timeout))
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("reading capabilities from %s timed out" % self.description) from None
        except Exception as e:
            raise DeviceDisconnectedError("reading capabilities from %s failed: %s"
                                          % (self.description, _one_line(e))) from None

    async def send(self, frame: bytes, response: bool) -> None:
        cmd = self._cmd
        if not self._open or cmd is None:
            raise DeviceDisconnectedError("%s is not connected" % self.description)
        if len(frame) > self.mtu:
            raise DeviceDisconnectedError("frame of %d bytes does not fit the MTU of %s"
                                          % (len(frame), self.description))
        try:
            await cmd.write_value(bytes(frame), with_response=response)
        except Exception as e:
            raise DeviceDisconnectedError("write to %s failed: %s" % (self.description, _one_line(e))) from None

    def _on_notify(self, value: bytes) -> None:
        self._deliver(bytes(value))


def _one_line(e: BaseException) -> str:
    from cohaptics.ble.central import one_line

    return one_line(e)
