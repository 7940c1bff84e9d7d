"""A bleak backend on bumble: bleak's public API (BleakScanner, BleakClient)
over a bumble central instead of the OS Bluetooth stack.

bleak lets a caller pass its own backend classes
(``BleakScanner(backend=...)``, ``BleakClient(backend=...)``; subclasses of
``bleak.backends.scanner.BaseBleakScanner`` and
``bleak.backends.client.BaseBleakClient``). This module provides them, so
the SDK's bleak transport (:class:`cohaptics.device.ble_transport.BleTransport`)
runs unchanged -- scanning, connection, service discovery, writes with and
without response, notifications and disconnection all pass through bleak --
against the virtual RecyGlide on the in-process link, or over a USB dongle
driven by bumble::

    client_cls, scanner_cls = make_backends("virtual")      # or "usb:0"
    dev = await connect("ble:RecyGlide", ble_backend=client_cls, scanner_backend=scanner_cls)

For the CLI, ``COHAPTICS_BLE_BACKEND=cohaptics.ble.bleak_bumble_backend``
selects :data:`CLIENT_BACKEND` / :data:`SCANNER_BACKEND`, bound to the bumble
HCI transport named by ``COHAPTICS_BUMBLE_HCI`` (default ``virtual``).

One bumble device (one controller) is shared by the scanner and the clients
of a pair of classes, as an OS adapter is.
"""

from __future__ import annotations

import asyncio
import logging
import os
from typing import Any, Callable, Dict, Optional, Tuple, Type

from bleak.assigned_numbers import gatt_char_props_to_strs
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient, NotifyCallback
from bleak.backends.descriptor import BleakGATTDescriptor
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import AdvertisementData, AdvertisementDataCallback, BaseBleakScanner
from bleak.backends.service import BleakGATTService, BleakGATTServiceCollection
from bleak.exc import BleakDeviceNotFoundError, BleakError, BleakGATTProtocolError

from . import central, radio
from .central import REQUEST_MTU

__all__ = ["BumbleRadio", "make_backends", "CLIENT_BACKEND", "SCANNER_BACKEND", "HCI_ENV"]

log = logging.getLogger("cohaptics.ble.bleak")
HCI_ENV = "COHAPTICS_BUMBLE_HCI"


class BumbleRadio:
    """The bumble central shared by a scanner class and a client class
    (like an OS adapter): opened on first use in the running event loop."""

    def __init__(self, spec: Optional[str] = None, link: Any = None) -> None:
        self.spec = spec
        self.link = link
        self.device: Any = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._lock: Optional[asyncio.Lock] = None
        self.addresses: Dict[str, Any] = {}  # address text -> bumble hci.Address (with its type)
        self._scanners = 0

    async def get(self) -> Any:
        loop = asyncio.get_running_loop()
        if self._loop is not loop:  # a new event loop (e.g. the next asyncio.run): a new device
            self.device = None
            self._loop = loop
            self._lock = asyncio.Lock()
            self._scanners = 0
        assert self._lock is not None
        async with self._lock:
            if self.device is None:
                spec = self.spec or os.environ.get(HCI_ENV, radio.VIRTUAL)
                self.device = await radio.open_device(spec, "bleak-bumble", link=self.link)
        return self.device

    async def close(self) -> None:
        dev, self.device = self.device, None
        await radio.close_device(dev)

    async def scanning(self, on: bool) -> None:
        dev = await self.get()
        if on:
            self._scanners += 1
            if self._scanners == 1:
                await dev.start_scanning(active=True, filter_duplicates=False)
        else:
            self._scanners = max(0, self._scanners - 1)
            if self._scanners == 0:
                try:
                    await dev.stop_scanning()
                except Exception:
                    pass

    def lookup(self, address: str) -> Any:
        from bumble import hci

        key = address.upper()
        if key in self.addresses:
            return self.addresses[key]
        public = key.endswith("/P")
        return hci.Address(key.replace("/P", ""),
                           hci.Address.PUBLIC_DEVICE_ADDRESS if public else hci.Address.RANDOM_DEVICE_ADDRESS)


class BumbleScannerBase(BaseBleakScanner):
    """bleak scanner backend on a :class:`BumbleRadio` (set by make_backends)."""

    radio: BumbleRadio

    def __init__(self, detection_callback: Optional[AdvertisementDataCallback], service_uuids: Optional[list],
                 scanning_mode: str = "active", **kwargs: Any) -> None:
        super().__init__(detection_callback, service_uuids)
        self._mode = scanning_mode
        self._device: Any = None
        self._merged: Dict[bytes, radio.AdInfo] = {}

    async def start(self) -> None:
        self.seen_devices = {}
        self._merged = {}
        self._device = await self.radio.get()
        self._device.on("advertisement", self._on_advertisement)
        await self.radio.scanning(True)

    async def stop(self) -> None:
        if self._device is None:
            return
        self._device.remove_listener("advertisement", self._on_advertisement)
        self._device = None
        await self.radio.scanning(False)

    def _on_advertisement(self, adv: Any) -> None:
        info = radio.AdInfo.from_bytes(bytes(adv.data))
        key = bytes(adv.address)
        old = self._merged.get(key)
        if old is not None:  # the scan response adds the name to what the advertisement said
            if info.name is None:
                info.name = old.name
            info.service_uuids = old.service_uuids + [u for u in info.service_uuids if u not in old.service_uuids]
        self._merged[key] = info
        if not self.is_allowed_uuid(info.service_uuids):
            return
        text = adv.address.to_string(False)
        self.radio.addresses[text.upper()] = adv.address
        data = AdvertisementData(
            local_name=info.name, manufacturer_data=dict(info.manufacturer_data),
            service_data=dict(info.service_data), service_uuids=list(info.service_uuids),
            tx_power=info.tx_power, rssi=int(adv.rssi), platform_data=(adv,))
        device = self.create_or_update_device(text, text, info.name, adv.address, data)
        self.call_detection_callbacks(device, data)


class BumbleClientBase(BaseBleakClient):
    """bleak client backend on a :class:`BumbleRadio` (set by make_backends)."""

    radio: BumbleRadio

    def __init__(self, address_or_ble_device: Any, services: Optional[set] = None, *,
                 disconnected_callback: Optional[Callable[[], None]] = None, timeout: float = 10.0,
                 **kwargs: Any) -> None:
        super().__init__(address_or_ble_device, disconnected_callback=disconnected_callback, timeout=timeout)
        self._details = address_or_ble_device.details if isinstance(address_or_ble_device, BLEDevice) else None
        self._name = address_or_ble_device.name if isinstance(address_or_ble_device, BLEDevice) else None
        self._wanted = services
        self._conn: Any = None
        self._peer: Any = None
        self._subscribers: Dict[int, Callable[[bytes], None]] = {}
        self._leaving = False

    @property
    def name(self) -> str:
        return self._name or self.address.replace(":", "-")

    @property
    def mtu_size(self) -> int:
        return int(self._conn.att_mtu) if self._conn is not None else 23

    @property
    def is_connected(self) -> bool:
        return self._conn is not None

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        if pair:
            log.info("pairing is not used by this backend (RecyGlide security is at the application layer)")
        dev = await self.radio.get()
        target = self._details if self._details is not None else self.radio.lookup(self.address)
        timeout = kwargs.get("timeout", self._timeout)
        try:
            conn = await central.connect(dev, target, timeout)
        except central.ConnectTimeout:
            raise asyncio.TimeoutError() from None
        except central.ConnectFailed as e:
            raise BleakDeviceNotFoundError(self.address, "could not connect: %s" % e) from None
        self._conn = conn
        self._leaving = False
        central.on_drop(conn, self._on_disconnection)
        try:
            peer = await central.open_peer(conn, REQUEST_MTU)  # like the OS stacks: the MTU on connect
            self.services = await self._discover(peer)
            self._peer = peer
        except BaseException:
            await self.disconnect()
            raise

    async def _discover(self, peer: Any) -> BleakGATTServiceCollection:
        coll = BleakGATTServiceCollection()
        for svc in await peer.discover_services():
            suuid = radio.uuid_str(svc.uuid)
            if self._wanted and suuid not in self._wanted:
                continue
            bs = BleakGATTService(svc, svc.handle, suuid)
            coll.add_service(bs)
            for ch in await peer.discover_characteristics(service=svc):
                bc = BleakGATTCharacteristic(ch, ch.handle, radio.uuid_str(ch.uuid),
                                             sorted(gatt_char_props_to_strs(int(ch.properties))),
                                             lambda: self.mtu_size - 3, bs)
                coll.add_characteristic(bc)
                for d in await peer.discover_descriptors(characteristic=ch):
                    coll.add_descriptor(BleakGATTDescriptor(d, d.handle, radio.uuid_str(d.type), bc))
        return coll

    def _on_disconnection(self, conn: Any, reason: int) -> None:
        if conn is not self._conn:
            return
        self._conn = None
        self._peer = None
        self._subscribers = {}
        if not self._leaving and self._disconnected_callback is not None:
            self._disconnected_callback()  # only for a disconnect we did not ask for

    async def disconnect(self) -> None:
        conn = self._conn
        if conn is None:
            return
        self._leaving = True
        await central.disconnect(conn, 5.0)
        self._conn = None
        self._peer = None
        self._subscribers = {}

    async def pair(self, *args: Any, **kwargs: Any) -> None:
        raise NotImplementedError("pairing is not implemented by the bumble backend")

    async def unpair(self) -> None:
        raise NotImplementedError("unpairing is not implemented by the bumble backend")

    def _need(self) -> Any:
        if self._peer is None:
            raise BleakError("Not connected")
        return self._peer

    async def read_gatt_char(self, characteristic: BleakGATTCharacteristic, *, use_cached: bool = False,
                             **kwargs: Any) -> bytearray:
        self._need()
        return bytearray(await _att(characteristic.obj.read_value()))

    async def read_gatt_descriptor(self, descriptor: BleakGATTDescriptor, *, use_cached: bool = False,
                                   **kwargs: Any) -> bytearray:
        self._need()
        return bytearray(await _att(descriptor.obj.read_value()))

    async def write_gatt_char(self, characteristic: BleakGATTCharacteristic, data: Any, response: bool) -> None:
        self._need()
        await _att(characteristic.obj.write_value(bytes(data), with_response=response))

    async def write_gatt_descriptor(self, descriptor: BleakGATTDescriptor, data: Any) -> None:
        self._need()
        await _att(descriptor.obj.write_value(bytes(data), with_response=True))

    async def start_notify(self, characteristic: BleakGATTCharacteristic, callback: NotifyCallback,
                           **kwargs: Any) -> None:
        peer = self._need()

        def sub(value: bytes) -> None:
            callback(bytearray(value))

        self._subscribers[characteristic.handle] = sub
        await _att(peer.subscribe(characteristic.obj, sub, prefer_notify=True))

    async def stop_notify(self, characteristic: BleakGATTCharacteristic) -> None:
        peer = self._need()
        sub = self._subscribers.pop(characteristic.handle, None)
        await _att(peer.unsubscribe(characteristic.obj, sub))


async def _att(aw: Any) -> Any:
    """Await a bumble GATT operation; ATT errors become bleak's protocol error."""
    from bumble.att import ATT_Error

    try:
        return await aw
    except ATT_Error as e:
        raise BleakGATTProtocolError(e.error_code) from None


def make_backends(spec: Optional[str] = None, link: Any = None) -> Tuple[Type[BaseBleakClient], Type[BaseBleakScanner]]:
    """(client backend class, scanner backend class) sharing one bumble
    central on ``spec`` (``"virtual"``, ``"usb:0"``...; None: the
    ``COHAPTICS_BUMBLE_HCI`` environment variable, else ``virtual``)."""
    r = BumbleRadio(spec, link)
    client = type("BumbleBleakClient", (BumbleClientBase,), {"radio": r})
    scanner = type("BumbleBleakScanner", (BumbleScannerBase,), {"radio": r})
    return client, scanner


#: Defaults for ``COHAPTICS_BLE_BACKEND=cohaptics.ble.bleak_bumble_backend``.
CLIENT_BACKEND, SCANNER_BACKEND = make_backends(None)
