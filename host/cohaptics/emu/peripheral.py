"""A RecyGlide BLE peripheral on bumble, with the firmware's logic behind it.

Two back ends, one GATT layout (``protocol/PROTOCOL.md``, "GATT layout")::

    service  c0a70001-...  primary
      command       c0a70002-...  write, write without response
      event         c0a70003-...  notify
      capabilities  c0a70004-...  read (the capabilities record)
    advertisement: flags + the complete 128-bit service UUID;
    scan response: the complete local name "RecyGlide"

* :class:`VirtualPeripheral` -- the GATT table above, written here from the
  spec, in front of :class:`~cohaptics.emu.runner.EmulatedRecyGlide`
  (the firmware's device core under CPython, on an emulated clock kept on
  the wall clock).
* :class:`MicroPythonPeripheral` -- the firmware's own BLE module
  (``recyglide.link_ble``) and device core running under the MicroPython
  unix port, on a stand-in ``bluetooth`` module
  (``cohaptics/emu/mp/bluetooth.py``) that forwards the documented
  API over stdin/stdout; this process mirrors the GATT table the firmware
  registered, its advertising and its notifications on a bumble device.

Both sit on the event loop's virtual link (``spec="virtual"``) or on a real
controller (``spec="usb:0"``: a USB dongle then advertises a virtual
RecyGlide to phones and PCs nearby). Use from a test::

    async with VirtualPeripheral(tick_per_setpoint=True) as per:
        dev = await connect("bumble:RecyGlide@virtual")
        ...
        per.trace()          # actuator writes of the emulated device

or from the command line: ``cohaptics emulate --ble [--micropython]`` (see
:func:`serve`).

``tick_per_setpoint=True`` advances the emulated clock one 10 ms tick after
every accepted SETPOINT, so every setpoint reaches the actuator trace (the
real device applies only the newest setpoint of each 10 ms tick). The
virtual link has **no radio timing**: never read latency off it.

``drop_link()`` simulates the radio going out of range: the connection is
terminated and the peripheral stays silent (no advertising) until
``resume()``; the device's own link watchdog then takes it to its safe
state, exactly as after a real link loss.
"""

from __future__ import annotations

import asyncio
import logging
import os
import shutil
import sys
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

import cohaptics_protocol as P
from bumble import att, gatt, hci
from bumble.core import UUID
from recyglide.device import FW_VERSION

from cohaptics.ble import radio
from cohaptics.errors import CohapticsError
from .mp_port import emulator_paths, find_micropython
from .clock import WallClock, run_on_wall_clock
from .runner import TICK_MS, EmulatedRecyGlide

__all__ = [
    "SPEC_GATT", "spec_advertising", "BumblePeripheral", "VirtualPeripheral", "MicroPythonPeripheral",
    "AttWrite", "serve", "MP_STANDIN_DIR",
]

log = logging.getLogger("cohaptics.ble")

# GATT characteristic property bits: MicroPython's bluetooth.FLAG_* are the spec's, as are bumble's.
_PROPS = gatt.Characteristic.Properties
FLAG_READ = int(_PROPS.READ)
FLAG_WRITE_NO_RESPONSE = int(_PROPS.WRITE_WITHOUT_RESPONSE)
FLAG_WRITE = int(_PROPS.WRITE)
FLAG_NOTIFY = int(_PROPS.NOTIFY)
FLAG_INDICATE = int(_PROPS.INDICATE)

#: The spec's GATT table: (service UUID, ((characteristic UUID, property flags), ...)).
SPEC_GATT = (
    (P.SERVICE_UUID, (
        (P.COMMAND_UUID, FLAG_WRITE | FLAG_WRITE_NO_RESPONSE),
        (P.EVENT_UUID, FLAG_NOTIFY),
        (P.CAPS_UUID, FLAG_READ),
    )),
)
ADV_INTERVAL_MS = 20.0  # the virtual link has no airtime: advertise often, discover fast
MP_STANDIN_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "mp")
_DROP_REASON = hci.HCI_REMOTE_USER_TERMINATED_CONNECTION_ERROR


def _ad(kind: int, data: bytes) -> bytes:
    return bytes((len(data) + 1, kind)) + data


def spec_advertising(name: str = P.DEVICE_NAME) -> Tuple[bytes, bytes]:
    """(advertising data, scan response) as the spec asks: flags and the
    complete 128-bit service UUID (21 of the 31 bytes), the complete name in
    the scan response."""
    adv = _ad(radio.AD_FLAGS, b"\x06") + _ad(0x07, radio.uuid_to_ad(P.SERVICE_UUID))
    return adv, _ad(radio.AD_NAME_COMPLETE, name.encode())


@dataclass(frozen=True)
class AttWrite:
    """One ATT write the peripheral received on a characteristic value."""

    kind: str  # "request" (write with response) or "command" (without)
    handle: int
    value: bytes


class _Char:
    __slots__ = ("key", "uuid", "flags", "value", "cap", "append", "attr")

    def __init__(self, key: int, uuid: str, flags: int) -> None:
        self.key = key
        self.uuid = uuid
        self.flags = flags
        self.value = b""
        self.cap = 512
        self.append = False
        self.attr: Any = None


class BumblePeripheral:
    """A bumble GATT server and advertiser; subclasses put logic behind it.

    Subclass hooks (all called in the event loop): :meth:`on_write`,
    :meth:`on_connect`, :meth:`on_disconnect`, :meth:`on_mtu`.
    """

    def __init__(self, spec: str = radio.VIRTUAL, *, link: Any = None, name: str = P.DEVICE_NAME,
                 address: Optional[str] = None) -> None:
        self.spec = spec
        self.link = link
        self.name = name
        self.address = address or radio.new_static_address()
        self.device: Any = None
        self.connection: Any = None
        self.att_log: List[AttWrite] = []
        self.connections = 0
        self.disconnections: List[int] = []
        self.chars: Dict[int, _Char] = {}
        self._by_handle: Dict[int, _Char] = {}
        self._want_adv: Optional[Tuple[float, bytes, bytes, bool]] = None
        self._adv_on = False
        self.paused = False
        self._notify_q: "asyncio.Queue[Optional[Tuple[Any, int, bytes, bool]]]" = asyncio.Queue()
        self._tasks: List["asyncio.Task[Any]"] = []
        self._bg: set = set()  # short-lived tasks (advertising changes, disconnects)
        self._adv_lock = asyncio.Lock()

    # --- lifecycle ------------------------------------------------------------------------
    async def start(self) -> "BumblePeripheral":
        self.device = await radio.open_device(self.spec, self.name, self.address, link=self.link)
        self.device.on("connection", self._on_connection)
        srv = self.device.gatt_server
        orig_req, orig_cmd = srv.on_att_write_request, srv.on_att_write_command

        def req(bearer: Any, pdu: Any) -> Any:
            self._log_write("request", pdu)
            return orig_req(bearer, pdu)

        def cmd(bearer: Any, pdu: Any) -> Any:
            self._log_write("command", pdu)
            return orig_cmd(bearer, pdu)

        # Instrumentation only: which ATT operation carried each write.
        srv.on_att_write_request = req
        srv.on_att_write_command = cmd
        self._tasks.append(asyncio.get_running_loop().create_task(self._notifier()))
        return self

    def _spawn(self, coro: Any) -> None:
        t = asyncio.get_running_loop().create_task(coro)
        self._bg.add(t)
        t.add_done_callback(self._bg.discard)

    async def close(self) -> None:
        if self._bg:
            # Let advertising changes finish: a cancelled HCI command whose
            # answer arrives later upsets bumble's host.
            await asyncio.wait(list(self._bg), timeout=2.0)
        for t in list(self._bg) + self._tasks:
            t.cancel()
        for t in list(self._bg) + self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks = []
        dev, self.device = self.device, None
        await radio.close_device(dev)

    async def __aenter__(self) -> "BumblePeripheral":
        await self.start()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    # --- GATT table -------------------------------------------------------------------------
    def register(self, table: Sequence[Tuple[str, Sequence[Tuple[Any, ...]]]]) -> List[List[int]]:
        """Add services ``[(uuid, [(char_uuid, flags[, key]), ...]), ...]``.
        Returns the keys of the characteristics (their own index, or the
        key given: the MicroPython value handle)."""
        out: List[List[int]] = []
        services = []
        for suuid, chars in table:
            keys = []
            gchars = []
            for item in chars:
                cuuid, flags = item[0], int(item[1])
                key = int(item[2]) if len(item) > 2 else len(self.chars) + 1
                c = _Char(key, str(cuuid).lower(), flags)
                perms = (gatt.Characteristic.READABLE if flags & FLAG_READ else 0) | (
                    gatt.Characteristic.WRITEABLE if flags & (FLAG_WRITE | FLAG_WRITE_NO_RESPONSE) else 0)
                value = gatt.CharacteristicValue(read=lambda conn, c=c: self._remote_read(c),
                                                 write=lambda conn, v, c=c: self._remote_write(c, conn, v))
                c.attr = gatt.Characteristic(UUID(c.uuid), gatt.Characteristic.Properties(flags & 0xFF),
                                             gatt.Characteristic.Permissions(perms), value)
                self.chars[key] = c
                keys.append(key)
                gchars.append(c.attr)
            services.append(gatt.Service(UUID(str(suuid).lower()), gchars))
            out.append(keys)
        self.device.add_services(services)
        for c in self.chars.values():
            self._by_handle[c.attr.handle] = c
        return out

    def char(self, uuid: str) -> _Char:
        for c in self.chars.values():
            if c.uuid == uuid.lower():
                return c
        raise KeyError(uuid)

    def set_value(self, key: int, value: bytes) -> None:
        """The local value a client reads (no notification)."""
        self.chars[key].value = bytes(value)

    def _remote_read(self, c: _Char) -> bytes:
        if not c.flags & FLAG_READ:  # as a real stack answers (bumble leaves it to the value)
            raise att.ATT_Error(att.ATT_READ_NOT_PERMITTED_ERROR)
        return c.value

    def _remote_write(self, c: _Char, conn: Any, value: bytes) -> None:
        # Synchronous on purpose: bumble runs each ATT write in its own task,
        # in arrival order, and this keeps that order for the logic.
        if not c.flags & (FLAG_WRITE | FLAG_WRITE_NO_RESPONSE):
            raise att.ATT_Error(att.ATT_WRITE_NOT_PERMITTED_ERROR)
        value = bytes(value)
        if c.append:
            c.value = (c.value + value)[:c.cap]
        else:
            c.value = value[:c.cap]
        try:
            self.on_write(c.key, conn, value)
        except Exception:
            log.exception("peripheral write handler failed")

    def _log_write(self, kind: str, pdu: Any) -> None:
        c = self._by_handle.get(pdu.attribute_handle)
        if c is not None and c.flags & (FLAG_WRITE | FLAG_WRITE_NO_RESPONSE):
            self.att_log.append(AttWrite(kind, c.key, bytes(pdu.attribute_value)))

    # --- notifications ------------------------------------------------------------------------
    def notify(self, key: int, data: bytes, conn: Any = None, indicate: bool = False) -> None:
        """Queue a notification (sent in order; dropped if nobody is connected).
        Sent whether or not the client subscribed, as MicroPython does."""
        self._notify_q.put_nowait((conn, key, bytes(data), indicate))

    async def _notifier(self) -> None:
        while True:
            item = await self._notify_q.get()
            if item is None:
                return
            conn, key, data, indicate = item
            conn = conn or self.connection
            c = self.chars.get(key)
            if conn is None or c is None or self.device is None:
                continue
            try:
                if indicate:
                    await self.device.indicate_subscriber(conn, c.attr, data, force=True)
                    self.on_indicate_done(conn, key, 0)
                else:
                    await self.device.notify_subscriber(conn, c.attr, data, force=True)
            except Exception as e:  # link went down under us
                log.debug("notification dropped: %s", e)
                if indicate:
                    self.on_indicate_done(conn, key, 1)

    # --- advertising and connections ------------------------------------------------------------
    def want_advertising(self, interval_ms: Optional[float], adv: bytes = b"", resp: bytes = b"",
                         connectable: bool = True) -> None:
        """What the device asks for (None: stop). Applied unless paused."""
        self._want_adv = None if interval_ms is None else (max(float(interval_ms), 20.0), adv, resp, connectable)
        self._spawn(self._apply_advertising())

    async def _apply_advertising(self) -> None:
        async with self._adv_lock:
            dev = self.device
            if dev is None:
                return
            want = None if self.paused else self._want_adv
            try:
                if self._adv_on:
                    await dev.stop_advertising()
                    self._adv_on = False
                if want is not None:
                    interval, adv, resp, connectable = want
                    from bumble.device import AdvertisingType

                    kind = (AdvertisingType.UNDIRECTED_CONNECTABLE_SCANNABLE if connectable
                            else AdvertisingType.UNDIRECTED_SCANNABLE)
                    await dev.start_advertising(advertising_type=kind, advertising_data=adv,
                                                scan_response_data=resp, advertising_interval_min=interval,
                                                advertising_interval_max=interval)
                    self._adv_on = True
            except Exception as e:
                log.warning("advertising change failed: %s", e)

    def _on_connection(self, connection: Any) -> None:
        self.connection = connection
        self.connections += 1
        self._adv_on = False  # the controller stopped advertising when the central connected
        connection.on("disconnection", lambda reason, c=connection: self._on_disconnection(c, reason))
        connection.on("connection_att_mtu_update", lambda c=connection: self.on_mtu(c, c.att_mtu))
        self.on_connect(connection)

    def _on_disconnection(self, connection: Any, reason: int) -> None:
        if self.connection is connection:
            self.connection = None
        self.disconnections.append(int(reason))
        self.on_disconnect(connection, int(reason))

    async def drop_link(self) -> None:
        """The radio goes out of range: drop the connection, stop advertising
        until :meth:`resume`."""
        self.paused = True
        await self._apply_advertising()
        conn = self.connection
        if conn is not None:
            try:
                await conn.disconnect(_DROP_REASON)
            except Exception as e:
                log.debug("disconnect failed: %s", e)

    async def resume(self) -> None:
        """Back in range: advertise again if the device wants to."""
        self.paused = False
        await self._apply_advertising()

    async def wait_connected(self, timeout: float = 10.0) -> Any:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while self.connection is None:
            if loop.time() > end:
                raise TimeoutError("no central connected within %.1f s" % timeout)
            await asyncio.sleep(0.01)
        return self.connection

    # --- hooks ----------------------------------------------------------------------------------
    def on_write(self, key: int, conn: Any, value: bytes) -> None:
        pass

    def on_connect(self, conn: Any) -> None:
        pass

    def on_disconnect(self, conn: Any, reason: int) -> None:
        pass

    def on_mtu(self, conn: Any, mtu: int) -> None:
        pass

    def on_indicate_done(self, conn: Any, key: int, status: int) -> None:
        pass


class VirtualPeripheral(BumblePeripheral):
    """The spec's GATT layout in front of the firmware's device core under
    CPython (:class:`~cohaptics.emu.runner.EmulatedRecyGlide`).

    Args:
        spec: ``"virtual"`` (the event loop's virtual link) or a bumble HCI
            transport for a real controller (``"usb:0"``).
        emulator: the emulated device (a new one by default).
        config: config values by name applied at boot (see EmulatedRecyGlide).
        tick_per_setpoint: one emulated 10 ms tick after every accepted
            setpoint (see the module docstring).
        proto: (major, minor) to report instead of the SDK's own, to test a
            protocol mismatch.
    """

    def __init__(self, spec: str = radio.VIRTUAL, *, link: Any = None, emulator: Any = None,
                 config: Optional[dict] = None, tick_per_setpoint: bool = False,
                 proto: Optional[Tuple[int, int]] = None, name: str = P.DEVICE_NAME,
                 address: Optional[str] = None, adv_interval_ms: float = ADV_INTERVAL_MS) -> None:
        super().__init__(spec, link=link, name=name, address=address)

        self.emulator = emulator if emulator is not None else EmulatedRecyGlide(config)
        if proto is not None:
            flags = P.decode_caps_payload(self.emulator.device.caps)["flags"]
            self.emulator.device.caps = P.encode_caps_payload(FW_VERSION, flags, tuple(proto))
        self.tick_per_setpoint = tick_per_setpoint
        self.adv_interval_ms = adv_interval_ms
        self._clock: Optional[WallClock] = None

    async def start(self) -> "VirtualPeripheral":
        await super().start()
        ((self.k_cmd, self.k_event, self.k_caps),) = self.register(SPEC_GATT)
        self.set_value(self.k_caps, self.emulator.device.caps)
        loop = asyncio.get_running_loop()
        self._clock = WallClock(loop, self.emulator.now_ms)
        self.emulator.on_event = self._push
        self._tasks.append(loop.create_task(run_on_wall_clock(self.emulator, self._clock)))
        adv, resp = spec_advertising(self.name)
        self.want_advertising(self.adv_interval_ms, adv, resp)
        await self._apply_advertising()
        return self

    # firmware logic -------------------------------------------------------------------------
    @property
    def device_state(self) -> int:
        """The emulated device's state (``P.STATE_*``)."""
        return self.emulator.device.state

    def trace(self, kind: Optional[int] = None) -> np.ndarray:
        """Actuator writes, (N, 4) rows (t_ms, kind, index, value)."""
        return self.emulator.trace(kind)

    def clear_trace(self) -> None:
        self.emulator.clear_trace()

    def _target_ms(self) -> int:
        assert self._clock is not None
        return self._clock.now_ms()

    def _push(self, frame: bytes) -> None:
        self.notify(self.k_event, frame)  # status every status_period_ms, like BleLink.send

    def on_write(self, key: int, conn: Any, value: bytes) -> None:
        if key != self.k_cmd:
            return
        emu = self.emulator
        emu.advance_to(self._target_ms())
        # Like link_ble's 21-byte slots: an over-long write reaches the device as too long.
        reply = emu.handle(value[:P.MAX_FRAME + 1])
        if reply is not None:
            self.notify(self.k_event, reply, conn)
        elif self.tick_per_setpoint:
            assert self._clock is not None
            self._clock.skew_ms += TICK_MS
            emu.advance_to(self._target_ms())

    def on_connect(self, conn: Any) -> None:
        self.emulator.device.link_reset()  # a session belongs to one connection (as BleLink)

    def on_disconnect(self, conn: Any, reason: int) -> None:
        self.emulator.device.link_reset()
        # The firmware only re-advertises; its watchdog handles the rest.
        adv, resp = spec_advertising(self.name)
        self.want_advertising(self.adv_interval_ms, adv, resp)


class MicroPythonPeripheral(BumblePeripheral):
    """The firmware's ``recyglide.link_ble`` under the MicroPython unix port,
    mirrored on a bumble peripheral (see the module docstring).

    Args:
        tick_per_setpoint: pass ``--lockstep`` to the emulator.
        proto_major: report this protocol major instead (mismatch tests).
        config: ``{key number: value}`` set at boot.
        micropython: the ``micropython`` executable (found next to Python or on PATH).
    """

    def __init__(self, spec: str = radio.VIRTUAL, *, link: Any = None, tick_per_setpoint: bool = False,
                 proto_major: Optional[int] = None, config: Optional[Dict[int, int]] = None,
                 micropython: Optional[str] = None, heap: str = "8M", trace_capacity: int = 16384,
                 address: Optional[str] = None) -> None:
        super().__init__(spec, link=link, name=P.DEVICE_NAME, address=address)
        self.tick_per_setpoint = tick_per_setpoint
        self.proto_major = proto_major
        self.config = dict(config or {})
        self.micropython = micropython
        self.heap = heap
        self.trace_capacity = trace_capacity
        self.proc: Optional[asyncio.subprocess.Process] = None
        self.registered: List[Tuple[str, Any]] = []  # what the firmware registered, for checks
        self.adv_requests: List[Optional[Tuple[int, bytes, bytes, bool]]] = []
        self.gap_name: Optional[bytes] = None
        self.buffers: Dict[int, Tuple[int, bool]] = {}
        self.stderr_tail: List[str] = []
        self._ctl_seq = 0
        self._ctl: Dict[int, "asyncio.Future[str]"] = {}
        self._ready: Optional["asyncio.Future[None]"] = None
        self._trace_chunks: List[np.ndarray] = []

    # --- process -----------------------------------------------------------------------------
    def _exe(self) -> str:
        exe = self.micropython or shutil.which(
            "micropython", path=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
        if exe is None:
            return find_micropython()  # one-line error naming the emu-mp extra
        return exe

    async def start(self) -> "MicroPythonPeripheral":
        await super().start()
        exe = self._exe()
        env = dict(os.environ)
        env["MICROPYPATH"] = os.pathsep.join([MP_STANDIN_DIR, *emulator_paths(exe), ".frozen"])
        args = [exe, "-X", "heapsize=" + self.heap, os.path.join(MP_STANDIN_DIR, "ble_emu_main.py"),
                "--trace", str(self.trace_capacity), "--mac", _mac_hex(self.address)]
        if self.tick_per_setpoint:
            args.append("--lockstep")
        if self.proto_major is not None:
            args += ["--proto-major", str(self.proto_major)]
        for k, v in self.config.items():
            args += ["--set", "%d=%d" % (int(k), int(v))]
        loop = asyncio.get_running_loop()
        self._ready = loop.create_future()
        self.proc = await asyncio.create_subprocess_exec(
            *args, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE, env=env, limit=1 << 24)
        self._tasks.append(loop.create_task(self._reader()))
        self._tasks.append(loop.create_task(self._stderr()))
        try:
            await asyncio.wait_for(asyncio.shield(self._ready), 20.0)
        except asyncio.TimeoutError:
            await self.close()
            raise CohapticsError("the firmware under MicroPython did not start advertising within 20 s: %s"
                                 % (" | ".join(self.stderr_tail[-5:]) or "no output")) from None
        return self

    async def close(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None:
            try:
                if proc.stdin is not None and not proc.stdin.is_closing():
                    proc.stdin.write(b"quit\n")
                    proc.stdin.close()
                await asyncio.wait_for(proc.wait(), 3.0)
            except Exception:
                pass
            if proc.returncode is None:
                proc.kill()
                try:
                    await proc.wait()
                except Exception:
                    pass
        for f in self._ctl.values():
            if not f.done():
                f.set_exception(CohapticsError("the MicroPython emulator stopped"))
        await super().close()

    def _send(self, *parts: Any) -> None:
        proc = self.proc
        if proc is None or proc.stdin is None or proc.stdin.is_closing():
            return
        proc.stdin.write((" ".join(str(p) for p in parts) + "\n").encode())

    async def _stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        while True:
            line = await self.proc.stderr.readline()
            if not line:
                return
            text = line.decode("utf-8", "replace").rstrip()
            self.stderr_tail = (self.stderr_tail + [text])[-50:]
            log.warning("micropython: %s", text)

    async def _reader(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        out = self.proc.stdout
        while True:
            line = await out.readline()
            if not line:
                break
            try:
                self._line(line.decode().split())
            except Exception:
                log.exception("bad line from the MicroPython emulator: %r", line[:200])
        # End of output: the process is gone.
        why = " | ".join(self.stderr_tail[-5:]) or "no output"
        if self._ready is not None and not self._ready.done():
            self._ready.set_exception(CohapticsError("the MicroPython emulator exited: %s" % why))
            self._ready.exception()
        elif self.proc is not None:
            # The firmware died under us: like a board losing power, go silent.
            log.error("the MicroPython emulator exited: %s", why)
            self.want_advertising(None)
            conn = self.connection
            if conn is not None:
                self._spawn(_quiet_disconnect(conn))

    def _line(self, w: List[str]) -> None:
        if not w:
            return
        op = w[0]
        if op == "reg":
            self._register(w[1:])
        elif op == "wr":
            key = int(w[1])
            data = _unhex(w[2])
            if key in self.chars:
                self.chars[key].value = data
                if len(w) > 3 and w[3] == "1":
                    c = self.chars[key]
                    self.notify(key, data, indicate=not (c.flags & FLAG_NOTIFY) and bool(c.flags & FLAG_INDICATE))
        elif op == "buf":
            key, cap, append = int(w[1]), int(w[2]), w[3] == "1"
            self.buffers[key] = (cap, append)
            if key in self.chars:
                self.chars[key].cap = cap
                self.chars[key].append = append
        elif op == "adv":
            if w[1] == "-":
                self.adv_requests.append(None)
                self.want_advertising(None)
            else:
                interval_us, adv, resp, conn = int(w[1]), _unhex(w[2]), _unhex(w[3]), w[4] == "1"
                self.adv_requests.append((interval_us, adv, resp, conn))
                self.want_advertising(interval_us / 1000.0, adv, resp, conn)
                if self._ready is not None and not self._ready.done():
                    self._spawn(self._mark_ready())
        elif op == "ntf" or op == "ind":
            conn = self._conn_by_handle(int(w[1]))
            if conn is not None:
                self.notify(int(w[2]), _unhex(w[3]), conn, indicate=op == "ind")
        elif op == "disc":
            conn = self._conn_by_handle(int(w[1]))
            if conn is not None:
                self._spawn(_quiet_disconnect(conn))
        elif op == "cfg":
            if w[1] == "gap_name":
                self.gap_name = _unhex(w[2])
        elif op == "ctlr":
            f = self._ctl.pop(int(w[1]), None)
            if f is not None and not f.done():
                f.set_result(" ".join(w[2:]))
        elif op == "act":
            pass

    async def _mark_ready(self) -> None:
        await self._apply_advertising()
        if self._ready is not None and not self._ready.done():
            self._ready.set_result(None)

    def _register(self, items: List[str]) -> None:
        if self.chars:
            log.warning("the firmware registered services again; the bumble mirror keeps the first table")
            return
        table: List[Tuple[str, List[Tuple[str, int, int]]]] = []
        for it in items:
            if it == "-":
                continue
            parts = it.split(":")
            if parts[0] == "S":
                table.append((parts[1], []))
                self.registered.append(("service", parts[1]))
            elif parts[0] == "C":
                table[-1][1].append((parts[1], int(parts[2]), int(parts[3])))
                self.registered.append(("characteristic", (parts[1], int(parts[2]), int(parts[3]))))
            elif parts[0] == "D":
                self.registered.append(("descriptor", (parts[1], int(parts[2]), int(parts[3]))))
        self.register([(s, chars) for s, chars in table])
        for key in self.chars:
            c = self.chars[key]
            c.cap = 20  # MicroPython's default value buffer, until gatts_set_buffer
        for key, (cap, append) in self.buffers.items():
            if key in self.chars:
                self.chars[key].cap, self.chars[key].append = cap, append

    def _conn_by_handle(self, h: int) -> Any:
        conn = self.connection
        return conn if conn is not None and conn.handle == h else None

    # --- bumble -> firmware ------------------------------------------------------------------
    def on_connect(self, conn: Any) -> None:
        a = conn.peer_address
        self._send("conn", conn.handle, 0 if a.is_public else 1, bytes(reversed(bytes(a))).hex())

    def on_disconnect(self, conn: Any, reason: int) -> None:
        a = conn.peer_address
        self._send("dconn", conn.handle, 0 if a.is_public else 1, bytes(reversed(bytes(a))).hex())

    def on_write(self, key: int, conn: Any, value: bytes) -> None:
        self._send("write", conn.handle, key, value.hex() or "-")

    def on_mtu(self, conn: Any, mtu: int) -> None:
        self._send("mtu", conn.handle, mtu)

    def on_indicate_done(self, conn: Any, key: int, status: int) -> None:
        self._send("idone", conn.handle, key, status)

    # --- emulator queries ------------------------------------------------------------------------
    async def query(self, *words: Any, timeout: float = 10.0) -> str:
        """Ask the MicroPython side (``trace``, ``state``, ``echo``)."""
        self._ctl_seq += 1
        ident = self._ctl_seq
        fut: "asyncio.Future[str]" = asyncio.get_running_loop().create_future()
        self._ctl[ident] = fut
        self._send("ctl", ident, *words)
        return await asyncio.wait_for(fut, timeout)

    async def state(self) -> Dict[str, int]:
        names = ("state", "seq", "position", "depth", "flags", "slot", "m1", "m2", "out1", "out2",
                 "pulse1", "pulse2", "target1", "target2", "frame_errors", "envelope_errors",
                 "overruns", "conn", "now")
        vals = [int(x) for x in (await self.query("state")).split()]
        return dict(zip(names, vals))

    async def fetch_trace(self) -> np.ndarray:
        """Collect the actuator writes recorded since the last call into
        :meth:`trace`; returns the new rows."""
        reply = (await self.query("trace")).split()
        raw = _unhex(reply[0])
        dropped = int(reply[1])
        if dropped:
            log.warning("MicroPython trace overflowed: %d records lost (raise trace_capacity)", dropped)
        rows = np.frombuffer(raw, dtype="<i4").reshape(-1, 4).astype(np.int64) if raw else np.zeros((0, 4), np.int64)
        self._trace_chunks.append(rows)
        return rows

    def trace(self, kind: Optional[int] = None) -> np.ndarray:
        rec = np.concatenate(self._trace_chunks) if self._trace_chunks else np.zeros((0, 4), np.int64)
        return rec if kind is None else rec[rec[:, 1] == kind]

    async def clear_trace(self) -> None:
        await self.fetch_trace()
        self._trace_chunks = []


def _mac_hex(address: str) -> str:
    return address.replace(":", "").lower()


def _unhex(text: str) -> bytes:
    return b"" if text == "-" else bytes.fromhex(text)


async def _quiet_disconnect(conn: Any) -> None:
    try:
        await conn.disconnect()
    except Exception:
        pass


# --- command line ------------------------------------------------------------------------------------
async def serve(spec: str = radio.VIRTUAL, *, micropython: bool = False, hci_bridge: Optional[str] = None,
                config: Optional[dict] = None, until: Optional[Callable[[], bool]] = None,
                out: Callable[[str], None] = print) -> None:
    """Run a virtual RecyGlide until cancelled (``cohaptics emulate --ble``).

    Args:
        spec: ``"virtual"`` or a bumble HCI transport (``"usb:0"``: advertise
            over a real dongle).
        micropython: run the firmware's own BLE module under the unix port
            instead of the CPython device core.
        hci_bridge: with ``spec="virtual"``, also expose the virtual link as
            this HCI transport (default ``tcp-server:127.0.0.1:9100``) so another
            process connects with ``bumble:tcp-client:127.0.0.1:9100``.
    """
    transport = None
    if spec == radio.VIRTUAL:
        bridge = hci_bridge or "tcp-server:127.0.0.1:9100"  # loopback: not reachable from the network
        transport = await radio.serve_virtual_hci(bridge)
        port = bridge.rsplit(":", 1)[-1]
        hint = "bumble:tcp-client:127.0.0.1:%s" % port
    else:
        hint = "ble:%s (through the OS Bluetooth stack of another computer)" % P.DEVICE_NAME
    per: BumblePeripheral
    if micropython:
        per = MicroPythonPeripheral(spec)
    else:
        per = VirtualPeripheral(spec, config=config)
    await per.start()
    out("virtual RecyGlide (%s firmware logic) advertising on %s as %s; connect with: %s"
        % ("MicroPython" if micropython else "CPython", spec, per.address, hint))
    try:
        while until is None or not until():
            await asyncio.sleep(0.2)
    finally:
        await per.close()
        if transport is not None:
            await transport.close()
