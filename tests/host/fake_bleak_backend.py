"""STAND-IN for a Bluetooth stack: fake bleak *backend* classes.

No Bluetooth stack (BlueZ, an adapter, or a bumble virtual controller) runs
in this test environment, so these classes take the place of the OS layer
underneath bleak. They subclass bleak's own backend interfaces
(``BaseBleakScanner``, ``BaseBleakClient``) and are passed to the real
``bleak.BleakScanner`` / ``bleak.BleakClient`` front ends through their
``backend=`` argument, so bleak's front-end logic (characteristic lookup by
UUID, notification callback wrapping, ``discover(return_adv=True)``) runs for
real; only the radio and GATT server are simulated. Behind the fake GATT
server is the firmware's own device code (the in-process emulator), so the
bytes written and notified are the real protocol.

What this can NOT show: ATT timing, MTU negotiation, connection parameters,
OS-level scan filtering, pairing, or how BlueZ/CoreBluetooth/WinRT behave.
Another issue replaces this stand-in with bumble's virtual controller.

Deliberately, the fake scanner does NOT filter advertisements by service
UUID (real backends only filter on a best-effort basis), so the SDK's own
discovery filter is what the tests exercise.

Configuration for subprocesses (the CLI): ``COHAPTICS_BLE_BACKEND=fake_bleak_backend``
and ``FAKE_BLE_DEVICES`` = JSON list of ``{"name", "address", "rssi",
"uuids", "proto_major", "mtu"}``; default: one RecyGlide plus two unrelated
advertisers.
"""

from __future__ import annotations

import asyncio
import json
import os
from typing import Any, Callable, List, Optional

from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient
from bleak.backends.scanner import AdvertisementData, BaseBleakScanner
from bleak.backends.service import BleakGATTService, BleakGATTServiceCollection
from bleak.exc import BleakError

import cohaptics_protocol as P
from cohaptics.emu import EmulatedRecyGlide, EmuTransport

PROPS = {
    P.COMMAND_UUID: ["write", "write-without-response"],
    P.EVENT_UUID: ["notify"],
    P.CAPS_UUID: ["read"],
}


class FakePeripheral:
    """An advertising device. With the RecyGlide service UUID it serves the
    GATT layout in front of an in-process emulated RecyGlide."""

    def __init__(self, name: Optional[str], address: str, rssi: int = -50, uuids: Optional[List[str]] = None,
                 proto_major: Optional[int] = None, mtu: int = 23, props: Optional[dict] = None) -> None:
        self.name = name
        self.address = address
        self.rssi = rssi
        self.uuids = [P.SERVICE_UUID] if uuids is None else uuids
        self.proto_major = proto_major
        self.mtu = mtu
        self.props = dict(PROPS, **(props or {}))
        self.advertising = True
        self.emulator = EmulatedRecyGlide()
        self.writes: List[tuple] = []  # (uuid, bytes, response)
        self.reads: List[str] = []
        self.client: Optional["FakeClient"] = None
        self._radio: Optional[EmuTransport] = None
        self._notify: Optional[Callable[[bytearray], None]] = None

    @property
    def is_recyglide(self) -> bool:
        return P.SERVICE_UUID in self.uuids

    def _patch(self, frame: bytes) -> bytes:
        if self.proto_major is not None and frame and frame[0] == P.EV_CAPS:
            return frame[:2] + bytes([self.proto_major]) + frame[3:]
        return frame

    async def attach(self, client: "FakeClient") -> None:
        self.client = client
        self._radio = EmuTransport(self.emulator, realtime=True)
        self._radio.on_frame = self._on_device_frame
        await self._radio.open(1.0)

    async def detach(self) -> None:
        self.client = None
        self._notify = None
        radio, self._radio = self._radio, None
        if radio is not None:
            await radio.close()

    def _on_device_frame(self, frame: bytes) -> None:
        if self._notify is not None:
            self._notify(bytearray(self._patch(frame)))

    def caps(self) -> bytes:
        payload = bytes(self.emulator.device.caps)
        if self.proto_major is not None:
            payload = bytes([self.proto_major]) + payload[1:]
        return payload

    async def write(self, uuid: str, data: bytes, response: bool) -> None:
        self.writes.append((uuid, bytes(data), response))
        if uuid != P.COMMAND_UUID or self._radio is None:
            raise BleakError("write not permitted")
        await self._radio.send(bytes(data), response)

    def drop(self) -> None:
        """The radio link goes away (device out of range / reset)."""
        client = self.client
        if client is not None:
            client._connected = False
            asyncio.get_running_loop().create_task(self.detach())
            cb = client._disconnected_callback
            if cb is not None:
                asyncio.get_running_loop().call_soon(cb)


def _from_env() -> List[FakePeripheral]:
    spec = os.environ.get("FAKE_BLE_DEVICES")
    if spec is None:
        return [FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:01", -40),
                FakePeripheral("HeartRate", "AA:BB:CC:DD:EE:02", -30, uuids=["0000180d-0000-1000-8000-00805f9b34fb"]),
                FakePeripheral(None, "AA:BB:CC:DD:EE:03", -20, uuids=[])]
    return [FakePeripheral(d.get("name"), d["address"], d.get("rssi", -50), d.get("uuids"), d.get("proto_major"),
                           d.get("mtu", 23)) for d in json.loads(spec)]


PERIPHERALS: List[FakePeripheral] = _from_env()


def find(address: str) -> Optional[FakePeripheral]:
    for p in PERIPHERALS:
        if p.address.lower() == address.lower():
            return p
    return None


class FakeScanner(BaseBleakScanner):
    """Reports every advertising FakePeripheral, unfiltered (see module doc)."""

    def __init__(self, detection_callback: Any, service_uuids: Any, scanning_mode: str = "active",
                 **kwargs: Any) -> None:
        super().__init__(detection_callback, service_uuids)
        self.scanning = False

    async def start(self) -> None:
        self.seen_devices = {}
        self.scanning = True
        self._task = asyncio.get_running_loop().create_task(self._advertise())

    async def _advertise(self) -> None:
        # Peripherals advertise every 50 ms while the scan runs.
        while self.scanning:
            for p in PERIPHERALS:
                if not p.advertising:
                    continue
                adv = AdvertisementData(local_name=p.name, manufacturer_data={}, service_data={},
                                        service_uuids=list(p.uuids), tx_power=None, rssi=p.rssi, platform_data=())
                dev = self.create_or_update_device(p.address, p.address, p.name, None, adv)
                self.call_detection_callbacks(dev, adv)
            await asyncio.sleep(0.05)

    async def stop(self) -> None:
        self.scanning = False
        self._task.cancel()


class FakeClient(BaseBleakClient):
    """GATT client talking to a FakePeripheral."""

    def __init__(self, address_or_ble_device: Any, **kwargs: Any) -> None:
        super().__init__(address_or_ble_device, disconnected_callback=kwargs.get("disconnected_callback"),
                         timeout=kwargs.get("timeout", 10.0))
        self._connected = False
        self.peripheral: Optional[FakePeripheral] = None

    @property
    def name(self) -> str:
        return self.peripheral.name if self.peripheral and self.peripheral.name else self.address

    @property
    def mtu_size(self) -> int:
        return self.peripheral.mtu if self.peripheral else 23

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        p = find(self.address)
        if p is None or not p.advertising:
            raise BleakError("Device with address %s was not found." % self.address)
        self.peripheral = p
        coll = BleakGATTServiceCollection()
        if p.is_recyglide:
            svc = BleakGATTService(None, 1, P.SERVICE_UUID)
            coll.add_service(svc)
            for i, uuid in enumerate((P.COMMAND_UUID, P.EVENT_UUID, P.CAPS_UUID)):
                coll.add_characteristic(BleakGATTCharacteristic(
                    None, 2 + 2 * i, uuid, list(p.props[uuid]), lambda: self.mtu_size - 3, svc))
        self.services = coll
        await p.attach(self)
        self._connected = True

    async def disconnect(self) -> None:
        if self.peripheral is not None and self.peripheral.client is self:
            await self.peripheral.detach()
        self._connected = False

    async def pair(self, *args: Any, **kwargs: Any) -> None:
        pass

    async def unpair(self) -> None:
        pass

    @property
    def is_connected(self) -> bool:
        return self._connected

    async def read_gatt_char(self, characteristic: BleakGATTCharacteristic, **kwargs: Any) -> bytearray:
        assert self.peripheral is not None
        self.peripheral.reads.append(characteristic.uuid)
        if "read" not in characteristic.properties:
            raise BleakError("read not permitted")
        if characteristic.uuid == P.CAPS_UUID:
            return bytearray(self.peripheral.caps())
        raise BleakError("unknown characteristic")

    async def read_gatt_descriptor(self, descriptor: Any, **kwargs: Any) -> bytearray:
        raise BleakError("no descriptors")

    async def write_gatt_char(self, characteristic: BleakGATTCharacteristic, data: Any, response: bool) -> None:
        if not self._connected or self.peripheral is None:
            raise BleakError("Not connected")
        need = "write" if response else "write-without-response"
        if need not in characteristic.properties:
            raise BleakError("%s not permitted" % need)
        await self.peripheral.write(characteristic.uuid, bytes(data), response)

    async def write_gatt_descriptor(self, descriptor: Any, data: Any) -> None:
        raise BleakError("no descriptors")

    async def start_notify(self, characteristic: BleakGATTCharacteristic, callback: Any, **kwargs: Any) -> None:
        assert self.peripheral is not None
        if characteristic.uuid != P.EVENT_UUID or "notify" not in characteristic.properties:
            raise BleakError("notify not permitted")
        self.peripheral._notify = callback

    async def stop_notify(self, characteristic: BleakGATTCharacteristic) -> None:
        if self.peripheral is not None:
            self.peripheral._notify = None


CLIENT_BACKEND = FakeClient
SCANNER_BACKEND = FakeScanner
