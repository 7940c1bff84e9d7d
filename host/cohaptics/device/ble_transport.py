"""Bluetooth Low Energy transport (bleak).

GATT layout (``cohaptics_protocol``): one primary service ``SERVICE_UUID``
with a command characteristic (write / write-without-response), an event
characteristic (notify) and a capabilities characteristic (read).

* discovery: advertisements listing ``SERVICE_UUID``, optionally narrowed by
  local name or address; the strongest signal wins;
* setpoints and heartbeats: write-without-response; config, uploads and
  other commands: write-with-response;
* events: notifications on the event characteristic, one frame each;
* frames never exceed 20 bytes, the payload of the default 23-byte ATT MTU;
  the negotiated MTU is checked anyway (:attr:`BleTransport.mtu`);
* a link drop reported by bleak's ``disconnected_callback`` goes to the
  Device, which reconnects by address;
* found by name, a device the Device refuses for its identity (open while
  the host holds keys, or an id without a key) is passed over
  (:meth:`BleTransport.pass_over`) and the next advertiser is tried.

``client_backend`` / ``scanner_backend`` are passed to bleak's
``BleakClient(backend=...)`` / ``BleakScanner(backend=...)``, so the same
code runs against another backend (a test double, a bumble virtual
controller). The environment variable ``COHAPTICS_BLE_BACKEND=module``
names a module exposing ``CLIENT_BACKEND`` and ``SCANNER_BACKEND`` to use
when none is given (how the CLI is pointed at a stand-in in tests).

Example::

    devices = await scan(timeout=5)
    dev = await connect("ble:" + devices[0].address)
"""

from __future__ import annotations

import asyncio
import importlib
import os
from dataclasses import dataclass
from typing import Any, List, Optional

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceNotFoundError, DeviceTimeoutError
from .transport import Transport

__all__ = ["BleTransport", "Found", "scan", "advertises_service", "BLE_BACKEND_ENV"]

BLE_BACKEND_ENV = "COHAPTICS_BLE_BACKEND"
ATT_HEADER = 3  # opcode + handle in every ATT write/notification
_REQUIRED = (
    (P.COMMAND_UUID, ("write", "write-without-response")),
    (P.EVENT_UUID, ("notify",)),
    (P.CAPS_UUID, ("read",)),
)


@dataclass(frozen=True)
class Found:
    """A RecyGlide seen advertising."""

    name: Optional[str]
    address: str
    rssi: Optional[int]

    def __str__(self) -> str:
        return "%-20s %-18s %s dBm" % (self.name or "(no name)", self.address,
                                       self.rssi if self.rssi is not None else "?")


def _env_backends() -> tuple:
    mod = os.environ.get(BLE_BACKEND_ENV)
    if not mod:
        return None, None
    try:
        m = importlib.import_module(mod)
    except ImportError as e:
        from cohaptics.extras import extra_hint_for

        hint = extra_hint_for(e)  # e.g. the bumble backend without the ble extra
        raise CohapticsError("%s=%s cannot be imported: %s%s" % (BLE_BACKEND_ENV, mod, e,
                                                                 ": " + hint if hint else "")) from None
    return getattr(m, "CLIENT_BACKEND", None), getattr(m, "SCANNER_BACKEND", None)


def advertises_service(adv: Any) -> bool:
    """True if an AdvertisementData lists the RecyGlide service."""
    uuids = getattr(adv, "service_uuids", None) or []
    return P.SERVICE_UUID in (str(u).lower() for u in uuids)


def _bluetooth_error(e: BaseException) -> CohapticsError:
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    return DeviceNotFoundError("Bluetooth is not available here (%s): check that an adapter is present and "
                               "powered, or use serial: / emu:" % text)


async def scan(timeout: float = 5.0, *, name: Optional[str] = None, address: Optional[str] = None,
               backend: Any = None) -> List[Found]:
    """Scan for ``timeout`` seconds; RecyGlides advertising the service
    (optionally with this name / address), strongest first."""
    if backend is None:
        backend = _env_backends()[1]
    from bleak import BleakScanner

    kwargs: dict = {"service_uuids": [P.SERVICE_UUID]}
    if backend is not None:
        kwargs["backend"] = backend
    try:
        seen = await BleakScanner.discover(timeout=timeout, return_adv=True, **kwargs)
    except Exception as e:  # BleakError, D-Bus / OS errors when there is no stack
        raise _bluetooth_error(e) from None
    out = []
    for dev, adv in seen.values():
        # Backends may pass advertisements the OS did not filter: check again.
        if not advertises_service(adv):
            continue
        local = adv.local_name or dev.name
        if name is not None and local != name:
            continue
        if address is not None and dev.address.lower() != address.lower():
            continue
        out.append(Found(local, dev.address, adv.rssi))
    out.sort(key=lambda f: -(f.rssi if f.rssi is not None else -999))
    return out


class BleTransport(Transport):
    """BLE link to the RecyGlide with ``name`` (default any) or ``address``."""

    def __init__(self, *, name: Optional[str] = None, address: Optional[str] = None,
                 client_backend: Any = None, scanner_backend: Any = None, scan_timeout: float = 10.0) -> None:
        super().__init__("ble:%s" % (address or name or ""))
        env_client, env_scanner = _env_backends()
        self.name = name
        self.address = address
        self.client_backend = client_backend if client_backend is not None else env_client
        self.scanner_backend = scanner_backend if scanner_backend is not None else env_scanner
        self.scan_timeout = scan_timeout
        self.client: Any = None
        self._by_name = address is None
        self._passed: set = set()  # addresses refused for their identity
        self._mtu = P.MAX_FRAME + ATT_HEADER

    @property
    def mtu(self) -> int:
        return self._mtu - ATT_HEADER

    async def open(self, timeout: float) -> None:
        if self._open:
            return
        from bleak import BleakClient

        device = await self._find(min(timeout, self.scan_timeout))
        target = device.address
        self.address = target  # reconnect to this one, not to any other of the same name
        kwargs: dict = {"disconnected_callback": self._on_bleak_disconnect, "timeout": timeout}
        if self.client_backend is not None:
            kwargs["backend"] = self.client_backend
        client = BleakClient(device, **kwargs)
        try:
            await client.connect()
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("BLE connection to %s timed out after %.0f s" % (target, timeout)) from None
        except Exception as e:
            raise _connect_error(target, e) from None
        try:
            if client.services.get_service(P.SERVICE_UUID) is None:
                raise DeviceNotFoundError("%s has no RecyGlide service (%s): wrong device?" % (target, P.SERVICE_UUID))
            for uuid, props in _REQUIRED:
                ch = client.services.get_characteristic(uuid)
                missing = [p for p in props if ch is None or p not in ch.properties]
                if missing:
                    raise DeviceNotFoundError("%s: characteristic %s missing or lacks %s: firmware too old?"
                                              % (target, uuid, "/".join(missing)))
            self._mtu = int(getattr(client, "mtu_size", P.MAX_FRAME + ATT_HEADER) or (P.MAX_FRAME + ATT_HEADER))
            if self.mtu < P.MAX_FRAME:
                raise DeviceNotFoundError("%s negotiated an ATT MTU of %d, below the 23 bytes BLE guarantees"
                                          % (target, self._mtu))
            self.client = client
            self._open = True
            await client.start_notify(P.EVENT_UUID, self._on_notify)
        except CohapticsError:
            self._open = False
            await _quiet_disconnect(client)
            raise
        except Exception as e:
            self._open = False
            await _quiet_disconnect(client)
            raise _connect_error(target, e) from None

    def pass_over(self) -> bool:
        """Never pick the device just opened again; look for another with
        the name. False when the target is an address (nothing else to try)."""
        if not self._by_name or self.address is None:
            return False
        self._passed.add(self.address.lower())
        self.address = None
        return True

    async def _find(self, timeout: float) -> Any:
        """First advertiser of our service matching the address or name."""
        from bleak import BleakScanner

        address = self.address.lower() if self.address else None
        name = self.name
        passed = self._passed

        def match(dev: Any, adv: Any) -> bool:
            if not advertises_service(adv) or dev.address.lower() in passed:
                return False
            if address is not None:
                return dev.address.lower() == address
            return name is None or adv.local_name == name or dev.name == name

        kwargs: dict = {"service_uuids": [P.SERVICE_UUID]}
        if self.scanner_backend is not None:
            kwargs["backend"] = self.scanner_backend
        try:
            device = await BleakScanner.find_device_by_filter(match, timeout=timeout, **kwargs)
        except Exception as e:
            raise _bluetooth_error(e) from None
        if device is None:
            what = self.address or ("named %r" % name if name else "")
            raise DeviceNotFoundError(
                "no RecyGlide %sfound advertising over BLE within %g s: is it powered, in range and not "
                "connected to another host? (cohaptics scan lists what is seen)"
                % (what + " " if what else "", timeout))
        return device

    async def close(self) -> None:
        self._open = False
        client, self.client = self.client, None
        if client is not None:
            await _quiet_disconnect(client)

    async def read_caps(self, timeout: float) -> Optional[bytes]:
        if self.client is None:
            return None
        try:
            return bytes(await asyncio.wait_for(self.client.read_gatt_char(P.CAPS_UUID), timeout))
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("reading capabilities from %s timed out" % self.description) from None
        except Exception as e:
            raise DeviceDisconnectedError("reading capabilities from %s failed: %s" % (self.description, e)) from None

    async def send(self, frame: bytes, response: bool) -> None:
        client = self.client
        if not self._open or client is None:
            raise DeviceDisconnectedError("%s is not connected" % self.description)
        if len(frame) > self.mtu:
            raise DeviceDisconnectedError("frame of %d bytes does not fit the MTU of %s" % (len(frame), self.description))
        try:
            await client.write_gatt_char(P.COMMAND_UUID, frame, response=response)
        except Exception as e:
            raise DeviceDisconnectedError("write to %s failed: %s" % (self.description, e)) from None

    def _on_notify(self, _char: Any, data: bytearray) -> None:
        self._deliver(bytes(data))

    def _on_bleak_disconnect(self, _client: Any) -> None:
        self.client = None
        self._lost("BLE link to %s dropped" % (self.address or self.description))


def _connect_error(target: str, e: BaseException) -> CohapticsError:
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    low = text.lower()
    if "adapter" in low or "bluez" in low or "dbus" in low or isinstance(e, (FileNotFoundError, PermissionError)):
        return _bluetooth_error(e)
    if "not found" in low:
        return DeviceNotFoundError("BLE device %s not found: is it powered and in range?" % target)
    return DeviceNotFoundError("could not connect to %s over BLE: %s" % (target, text))


async def _quiet_disconnect(client: Any) -> None:
    try:
        await asyncio.wait_for(client.disconnect(), 5.0)
    except Exception:
        pass
