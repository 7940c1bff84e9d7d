"""The radio under the BLE emulation: bumble devices on a virtual link or on
a real HCI controller.

* :func:`virtual_link` -- the in-process link (``bumble.link.LocalLink``)
  of the running event loop. Every bumble device attached to it hears the
  others' advertisements and can connect to them; packets are delivered in
  order and never lost. **It has no radio timing**: delivery takes as long
  as the event loop needs, so latency measured over it means nothing.
* :func:`open_device` -- a bumble :class:`~bumble.device.Device` on the
  virtual link (``"virtual"``) or on any bumble HCI transport (``"usb:0"``
  for the first USB dongle, ``"serial:/dev/ttyACM0,1000000"``,
  ``"tcp-client:127.0.0.1:9100"`` ...), already powered on.
* :func:`scan` -- scan with a bumble device (advertisement merged with its
  scan response), optionally until a match.
* :func:`serve_virtual_hci` -- expose a controller of the virtual link as an
  HCI transport (e.g. ``tcp-server:127.0.0.1:9100``) so a program in another process
  reaches the virtual devices with ``bumble:tcp-client:127.0.0.1:9100``.

bumble 0.0.236's virtual controller answers an active scan with the
advertising data again instead of the advertiser's scan response, so a
name sent in the scan response (as the RecyGlide firmware does: the flags and
the 128-bit service UUID leave no room for it in the 31-byte advertisement)
would never be seen. :class:`ScanResponseController` delivers the
advertiser's real scan response data, as a radio does.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import uuid as _uuid
import weakref
from dataclasses import dataclass, field
from typing import Any, List, Optional, Tuple

from bumble import hci, ll
from bumble.controller import Controller
from bumble.device import Device
from bumble.host import Host
from bumble.link import LocalLink
from bumble.transport.common import AsyncPipeSink

from cohaptics.errors import DeviceNotFoundError

__all__ = [
    "BUMBLE_VERSION", "VIRTUAL", "ScanResponseController", "virtual_link", "open_device", "close_device",
    "serve_virtual_hci", "parse_ad", "AdInfo", "uuid_from_ad", "uuid_to_ad", "uuid_str", "new_static_address",
    "Seen", "scan",
]


def _pinned_bumble() -> str:
    from cohaptics.extras import BLE, pins

    for req in pins(BLE):
        name, _, version = req.partition("==")
        if name.strip() == "bumble":
            return version.strip()
    return ""


BUMBLE_VERSION = _pinned_bumble()  # the ble extra's pin (pyproject.toml): the version the BLE tests run with
VIRTUAL = "virtual"

AD_FLAGS = 0x01
AD_UUID16 = (0x02, 0x03)
AD_UUID32 = (0x04, 0x05)
AD_UUID128 = (0x06, 0x07)
AD_NAME_SHORT = 0x08
AD_NAME_COMPLETE = 0x09
AD_MANUFACTURER = 0xFF
_BASE_UUID_TAIL = "-0000-1000-8000-00805f9b34fb"

_links: "weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, LocalLink]" = weakref.WeakKeyDictionary()
_counter = itertools.count(1)


class ScanResponseController(Controller):
    """bumble's virtual controller, but a scanner receives the advertiser's
    own scan response data (see the module docstring)."""

    def on_advertising_pdu(self, pdu: Any) -> None:  # noqa: D102 - bumble hook
        if not self.le_scan_enable or getattr(pdu, "periodic_advertising_data", None):
            super().on_advertising_pdu(pdu)
            return
        found = _advertiser_of(self.link, pdu)
        if found is None:
            super().on_advertising_pdu(pdu)
            return
        props, scan_rsp = found
        self._report(pdu, props, scan_rsp)
        # Let the base class do the rest (pending connection) without reporting twice.
        self.le_scan_enable = False
        try:
            super().on_advertising_pdu(pdu)
        finally:
            self.le_scan_enable = True

    def _report(self, pdu: Any, props: int, scan_rsp: Optional[bytes]) -> None:
        ev = hci.HCI_LE_Extended_Advertising_Report_Event.EventType
        if self.le_features & hci.LeFeatureMask.LE_EXTENDED_ADVERTISING:
            def ext(event_type: int, data: bytes) -> None:
                self.send_hci_packet(hci.HCI_LE_Extended_Advertising_Report_Event([
                    hci.HCI_LE_Extended_Advertising_Report_Event.Report(
                        event_type=event_type, address_type=pdu.advertiser_address.address_type,
                        address=pdu.advertiser_address, primary_phy=hci.Phy.LE_1M,
                        secondary_phy=hci.Phy.LE_1M, advertising_sid=0, tx_power=0, rssi=-50,
                        periodic_advertising_interval=0, direct_address_type=0,
                        direct_address=hci.Address.ANY, data=data)]))

            ext(props, pdu.data)
            if scan_rsp is not None:
                ext(props | ev.SCAN_RESPONSE, scan_rsp)
            return
        legacy = hci.HCI_LE_Advertising_Report_Event

        def leg(event_type: int, data: bytes) -> None:
            self.send_hci_packet(legacy([legacy.Report(
                event_type=event_type, address_type=pdu.advertiser_address.address_type,
                address=pdu.advertiser_address, data=data, rssi=-50)]))

        leg(legacy.EventType.ADV_IND if props & ev.SCANNABLE_ADVERTISING else legacy.EventType.ADV_NONCONN_IND,
            pdu.data)
        if scan_rsp is not None:
            leg(legacy.EventType.SCAN_RSP, scan_rsp)


def _advertiser_of(link: LocalLink, pdu: Any) -> Optional[Tuple[int, Optional[bytes]]]:
    """(report event-type bits, scan response or None) of the advertiser that
    sent ``pdu``, or None if it is not a controller on this link."""
    ev = hci.HCI_LE_Extended_Advertising_Report_Event.EventType
    for c in list(link.controllers):
        if isinstance(pdu, ll.AdvExtInd):
            for adv_set in c.advertising_sets.values():
                if adv_set.enabled and adv_set.address == pdu.advertiser_address and adv_set.parameters:
                    props = int(adv_set.parameters.advertising_event_properties) & 0x17
                    rsp = bytes(adv_set.scan_response_data) if props & ev.SCANNABLE_ADVERTISING else None
                    return props, rsp
        else:
            adv = c.le_legacy_advertiser
            if adv.enabled and adv.address == pdu.advertiser_address:
                # ADV_IND: connectable and scannable, legacy PDUs.
                props = ev.CONNECTABLE_ADVERTISING | ev.SCANNABLE_ADVERTISING | ev.LEGACY_ADVERTISING_PDU_USED
                return int(props), bytes(adv.scan_response_data)
    return None


def virtual_link() -> LocalLink:
    """The virtual link of the running event loop (created on first use)."""
    loop = asyncio.get_running_loop()
    link = _links.get(loop)
    if link is None:
        link = LocalLink()
        _links[loop] = link
    return link


def new_static_address() -> str:
    """A fresh random static address (two top bits set), unique in this process."""
    n = next(_counter)
    tail = os.urandom(3)
    return "%02X:%02X:%02X:%02X:%02X:%02X" % (0xC0 | (os.getpid() & 0x3F), (n >> 8) & 0xFF, n & 0xFF,
                                              tail[0], tail[1], tail[2])


@dataclass
class _Opened:
    transport: Any = None
    controller: Optional[Controller] = None


_opened: "weakref.WeakKeyDictionary[Device, _Opened]" = weakref.WeakKeyDictionary()


async def open_device(spec: str = VIRTUAL, name: str = "cohaptics", address: Optional[str] = None,
                      link: Optional[LocalLink] = None) -> Device:
    """A powered-on bumble Device.

    Args:
        spec: ``"virtual"`` (the event loop's :func:`virtual_link`, or ``link``)
            or a bumble HCI transport (``"usb:0"``, ``"serial:/dev/ttyACM0"``,
            ``"tcp-client:HOST:PORT"``; see bumble's transport documentation).
        name: the GAP name of this device.
        address: its random static address (generated if None).

    Raises DeviceNotFoundError with a one-line message if the transport
    cannot be opened (no such dongle, no permission, port busy).
    """
    addr = hci.Address(address or new_static_address(), hci.Address.RANDOM_DEVICE_ADDRESS)
    if spec == VIRTUAL:
        controller = ScanResponseController(name, link=link or virtual_link())
        device = Device(name=name, address=addr, host=Host(controller, AsyncPipeSink(controller)))
        _opened[device] = _Opened(controller=controller)
    else:
        from bumble.transport import open_transport

        try:
            transport = await open_transport(spec)
        except Exception as e:  # bumble raises many kinds: usb, serial, spec errors
            raise DeviceNotFoundError("cannot open the Bluetooth controller %r: %s (for a USB dongle: is it "
                                      "plugged in, its HCI interface down for the OS (sudo hciconfig hci0 "
                                      "down) and the USB device accessible to you? bumble-usb-probe lists "
                                      "dongles)" % (spec, _one_line(e))) from None
        device = Device.with_hci(name, addr, transport.source, transport.sink)
        _opened[device] = _Opened(transport=transport)
    try:
        await device.power_on()
    except Exception as e:
        await close_device(device)
        raise DeviceNotFoundError("Bluetooth controller %r did not start: %s" % (spec, _one_line(e))) from None
    return device


async def close_device(device: Optional[Device]) -> None:
    """Disconnect everything, detach from the link / close the HCI transport."""
    if device is None:
        return
    info = _opened.pop(device, None)
    for conn in list(getattr(device, "connections", {}).values()):
        try:
            await asyncio.wait_for(conn.disconnect(), 1.0)
        except Exception:
            pass
    try:
        await asyncio.wait_for(device.power_off(), 1.0)
    except Exception:
        pass
    if info is None:
        return
    if info.controller is not None:
        link = info.controller.link
        if info.controller in link.controllers:
            link.remove_controller(info.controller)
    if info.transport is not None:
        try:
            await info.transport.close()
        except Exception:
            pass


async def serve_virtual_hci(spec: str, link: Optional[LocalLink] = None, name: str = "hci-bridge") -> Any:
    """Attach a controller to the virtual link and expose it as the HCI
    transport ``spec`` (e.g. ``"tcp-server:127.0.0.1:9100"``). Returns the bumble
    transport (close it to stop)."""
    from bumble.transport import open_transport

    transport = await open_transport(spec)
    ScanResponseController(name, host_source=transport.source, host_sink=transport.sink,
                           link=link or virtual_link())
    return transport


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


# --- advertising data ----------------------------------------------------------------------
def parse_ad(data: bytes) -> List[Tuple[int, bytes]]:
    """Split advertising / scan response data into (AD type, value) pairs.
    A malformed tail (length running past the end) is ignored."""
    out = []
    i = 0
    n = len(data)
    while i < n:
        ln = data[i]
        if ln == 0 or i + 1 + ln > n:
            break
        out.append((data[i + 1], bytes(data[i + 2:i + 1 + ln])))
        i += 1 + ln
    return out


def uuid_from_ad(raw: bytes) -> str:
    """A 2, 4 or 16-byte little-endian UUID from an AD field -> lower-case string."""
    if len(raw) == 2:
        return "0000%04x%s" % (raw[0] | raw[1] << 8, _BASE_UUID_TAIL)
    if len(raw) == 4:
        return "%08x%s" % (int.from_bytes(raw, "little"), _BASE_UUID_TAIL)
    return str(_uuid.UUID(bytes=bytes(reversed(raw))))


def uuid_to_ad(text: str) -> bytes:
    """128-bit UUID string -> 16 bytes, least significant first (air order)."""
    return bytes(reversed(_uuid.UUID(text).bytes))


@dataclass
class AdInfo:
    """What an advertisement (plus scan response) says."""

    name: Optional[str] = None
    service_uuids: List[str] = field(default_factory=list)
    manufacturer_data: dict = field(default_factory=dict)
    service_data: dict = field(default_factory=dict)
    tx_power: Optional[int] = None
    flags: Optional[int] = None

    @classmethod
    def from_bytes(cls, data: bytes) -> "AdInfo":
        info = cls()
        short = None
        for kind, value in parse_ad(data):
            if kind == AD_FLAGS and value:
                info.flags = value[0]
            elif kind in AD_UUID16:
                info.service_uuids += [uuid_from_ad(value[i:i + 2]) for i in range(0, len(value) - 1, 2)]
            elif kind in AD_UUID32:
                info.service_uuids += [uuid_from_ad(value[i:i + 4]) for i in range(0, len(value) - 3, 4)]
            elif kind in AD_UUID128:
                info.service_uuids += [uuid_from_ad(value[i:i + 16]) for i in range(0, len(value) - 15, 16)]
            elif kind == AD_NAME_COMPLETE:
                info.name = value.decode("utf-8", "replace")
            elif kind == AD_NAME_SHORT:
                short = value.decode("utf-8", "replace")
            elif kind == AD_MANUFACTURER and len(value) >= 2:
                info.manufacturer_data[value[0] | value[1] << 8] = value[2:]
            elif kind == 0x16 and len(value) >= 2:
                info.service_data[uuid_from_ad(value[:2])] = value[2:]
            elif kind == 0x21 and len(value) >= 16:
                info.service_data[uuid_from_ad(value[:16])] = value[16:]
            elif kind == 0x0A and value:
                info.tx_power = value[0] - 256 if value[0] > 127 else value[0]
        if info.name is None:
            info.name = short
        # unique, in order
        seen = []
        for u in info.service_uuids:
            if u not in seen:
                seen.append(u)
        info.service_uuids = seen
        return info


# --- central side --------------------------------------------------------------------------
@dataclass
class Seen:
    """A device heard while scanning (advertisement merged with its scan response)."""

    address: hci.Address
    info: AdInfo
    rssi: int
    connectable: bool

    @property
    def address_str(self) -> str:
        return self.address.to_string(False)


def uuid_str(u: Any) -> str:
    """A bumble ``core.UUID`` as the usual lower-case 128-bit string."""
    return uuid_from_ad(u.uuid_128_bytes)


async def scan(device: Device, timeout: float, match: Optional[Any] = None,
               active: bool = True) -> List[Seen]:
    """Scan with ``device`` for ``timeout`` s, or until ``match(seen)`` is true
    for one (then only that one is returned). Results: strongest first."""
    loop = asyncio.get_running_loop()
    seen: dict = {}
    hit: "asyncio.Future[Seen]" = loop.create_future()

    def on_adv(adv: Any) -> None:
        info = AdInfo.from_bytes(bytes(adv.data))
        key = bytes(adv.address)
        old = seen.get(key)
        if old is not None:  # keep what an earlier packet (name in the scan response) said
            if info.name is None:
                info.name = old.info.name
            info.service_uuids = old.info.service_uuids + [u for u in info.service_uuids
                                                           if u not in old.info.service_uuids]
        s = Seen(adv.address, info, adv.rssi, bool(getattr(adv, "is_connectable", True)))
        seen[key] = s
        if match is not None and not hit.done() and match(s):
            hit.set_result(s)

    device.on("advertisement", on_adv)
    try:
        await device.start_scanning(active=active, filter_duplicates=False)
        try:
            if match is not None:
                try:
                    return [await asyncio.wait_for(asyncio.shield(hit), timeout)]
                except asyncio.TimeoutError:
                    return []
            await asyncio.sleep(timeout)
        finally:
            try:
                await device.stop_scanning()
            except Exception:
                pass
    finally:
        device.remove_listener("advertisement", on_adv)
    return sorted(seen.values(), key=lambda s: -s.rssi)
