"""STAND-IN for MicroPython's low-level ``bluetooth`` module: no radio.

Test double only, written from the MicroPython documentation
(docs/library/bluetooth.rst): ``BLE()`` singleton with active, config, irq,
gatts_register_services, gatts_read/write/notify/indicate, gatts_set_buffer,
gap_advertise, gap_disconnect, plus ``UUID`` and the FLAG_* constants. It is
on MICROPYPATH only for tests (tests/mp/); the unix port has no bluetooth
module of its own, and a real board's built-in module always wins.

Documented behaviour it mimics:
- methods other than active()/irq()/config(param) need the radio active
  (OSError otherwise); deactivating forgets services and connections;
- services can only be registered while not advertising; value handles are
  returned per service, characteristics and descriptors flattened in
  definition order;
- a value buffer holds 20 bytes by default; remote writes are truncated to it
  (or appended, with gatts_set_buffer(..., append=True), and cleared by
  gatts_read); a local gatts_write grows it;
- gatts_notify works on any connected handle, regardless of subscription;
- gap_advertise(None) stops; adv_data/resp_data None reuse the last payload;
  payloads longer than 31 bytes are refused (OSError), as by the stacks;
- a central connecting stops advertising (NimBLE behaviour).

Not real: the ``sim_*`` methods, which a test calls to play the central
(connect, write, read, disconnect), and the recorded lists (``notified``,
``adv_log``). ``in_irq`` is True while the registered IRQ handler runs, so a
test can tell work done in the IRQ from work done later in the main loop.
"""

FLAG_BROADCAST = 0x0001
FLAG_READ = 0x0002
FLAG_WRITE_NO_RESPONSE = 0x0004
FLAG_WRITE = 0x0008
FLAG_NOTIFY = 0x0010
FLAG_INDICATE = 0x0020

_IRQ_CENTRAL_CONNECT = 1
_IRQ_CENTRAL_DISCONNECT = 2
_IRQ_GATTS_WRITE = 3

_DEFAULT_BUF = 20
_ADV_MAX = 31
_EPERM = 1
_EINVAL = 22
_ENOTCONN = 107


class UUID:
    """A 16-bit int or a 128-bit 'xxxxxxxx-xxxx-...' string, as documented."""

    def __init__(self, value):
        if isinstance(value, UUID):
            self.size = value.size
            self.raw = value.raw
        elif isinstance(value, int):
            if not 0 <= value <= 0xFFFF:
                raise ValueError("invalid UUID")
            self.size = 16
            self.raw = bytes(bytearray((value & 0xFF, value >> 8)))
        elif isinstance(value, str):
            h = value.replace("-", "")
            if len(h) != 32:
                raise ValueError("invalid UUID")
            b = bytearray(16)
            for i in range(16):
                b[15 - i] = int(h[2 * i:2 * i + 2], 16)  # little-endian, as on air
            self.size = 128
            self.raw = bytes(b)
        else:
            raise TypeError("UUID needs an int or a str")

    def __eq__(self, other):
        return isinstance(other, UUID) and self.raw == other.raw

    def __hash__(self):
        return hash(self.raw)

    def __str__(self):
        if self.size == 16:
            return "%04x" % (self.raw[0] | (self.raw[1] << 8))
        h = "".join("%02x" % self.raw[15 - i] for i in range(16))
        return "%s-%s-%s-%s-%s" % (h[0:8], h[8:12], h[12:16], h[16:20], h[20:32])

    def __repr__(self):
        return "UUID('%s')" % str(self)


class _Value:
    def __init__(self, uuid, flags):
        self.uuid = uuid
        self.flags = flags
        self.data = b""
        self.cap = _DEFAULT_BUF
        self.append = False


class _Ble:
    def __init__(self):
        self._active = False
        self._handler = None
        self.gap_name = "MPY BTSTACK"
        self.mtu = 23
        self.rxbuf = 1024
        self._reset()

    def _reset(self):
        self.values = {}  # value handle -> _Value
        self.services = []  # [(UUID, [(handle, UUID, flags), ...])]
        self.connections = []
        self.advertising = False
        self.adv_interval_us = None
        self.adv_data = b""
        self.resp_data = b""
        self.connectable = True
        self.adv_log = []  # (interval_us, adv_data, resp_data) per start
        self.notified = []  # (conn, handle, data, in_irq)
        self.in_irq = False
        self.irq_count = 0

    # configuration --------------------------------------------------------
    def active(self, *args):
        if args:
            on = bool(args[0])
            if not on and self._active:
                self._reset()
            self._active = on
        return self._active

    def config(self, *args, **kw):
        if args:
            if kw or len(args) != 1:
                raise TypeError("config: one parameter name, or keywords")
            name = args[0]
            if name == "mac":
                self._need_active()
                return (0, b"\x02\x00\x00\x00\x00\x01")
            if name in ("gap_name", "mtu", "rxbuf"):
                return getattr(self, name)
            raise ValueError("unknown config param")
        for name in kw:
            if name not in ("gap_name", "mtu", "rxbuf"):
                raise ValueError("unknown config param")
            setattr(self, name, kw[name])

    def irq(self, handler):
        self._handler = handler

    def _need_active(self):
        if not self._active:
            raise OSError(_EPERM)

    def _fire(self, event, data):
        if self._handler is None:
            return None
        self.in_irq = True
        self.irq_count += 1
        try:
            return self._handler(event, data)
        finally:
            self.in_irq = False

    # GAP ----------------------------------------------------------------------
    def gap_advertise(self, interval_us, adv_data=None, *, resp_data=None, connectable=True):
        self._need_active()
        if adv_data is not None:
            if len(adv_data) > _ADV_MAX:
                raise OSError(_EINVAL)
            self.adv_data = bytes(adv_data)
        if resp_data is not None:
            if len(resp_data) > _ADV_MAX:
                raise OSError(_EINVAL)
            self.resp_data = bytes(resp_data)
        if interval_us is None:
            self.advertising = False
            self.adv_interval_us = None
            return
        self.advertising = True
        self.adv_interval_us = interval_us
        self.connectable = connectable
        self.adv_log.append((interval_us, self.adv_data, self.resp_data))

    def gap_disconnect(self, conn_handle):
        self._need_active()
        if conn_handle not in self.connections:
            return False
        self.sim_disconnect(conn_handle)
        return True

    # GATT server ----------------------------------------------------------------
    def gatts_register_services(self, services_definition):
        self._need_active()
        if self.advertising:
            raise OSError(_EINVAL)  # documented: stop advertising first
        self.values = {}
        self.services = []
        handle = 1
        result = []
        for service in services_definition:
            suuid, chars = service[0], service[1]
            handle += 1  # service declaration
            handles = []
            listing = []
            for ch in chars:
                cuuid, flags = ch[0], ch[1]
                handle += 1  # characteristic declaration
                vh = handle
                handle += 1
                self.values[vh] = _Value(cuuid, flags)
                handles.append(vh)
                listing.append((vh, cuuid, flags))
                if flags & (FLAG_NOTIFY | FLAG_INDICATE):
                    handle += 1  # CCCD, managed by the stack
                for d in (ch[2] if len(ch) > 2 else ()):
                    dh = handle
                    handle += 1
                    self.values[dh] = _Value(d[0], d[1])
                    handles.append(dh)
                    listing.append((dh, d[0], d[1]))
            self.services.append((suuid, listing))
            result.append(tuple(handles))
        return tuple(result)

    def _value(self, value_handle):
        v = self.values.get(value_handle)
        if v is None:
            raise OSError(_EINVAL)
        return v

    def gatts_read(self, value_handle):
        self._need_active()
        v = self._value(value_handle)
        data = v.data
        if v.append:
            v.data = b""
        return data

    def gatts_write(self, value_handle, data, send_update=False):
        self._need_active()
        v = self._value(value_handle)
        v.data = bytes(data)
        if len(v.data) > v.cap:
            v.cap = len(v.data)
        if send_update:
            for conn in self.connections:
                self.notified.append((conn, value_handle, v.data, self.in_irq))

    def gatts_notify(self, conn_handle, value_handle, data=None):
        self._need_active()
        v = self._value(value_handle)
        if conn_handle not in self.connections:
            raise OSError(_ENOTCONN)
        self.notified.append((conn_handle, value_handle, bytes(v.data if data is None else data), self.in_irq))

    def gatts_indicate(self, conn_handle, value_handle):
        self.gatts_notify(conn_handle, value_handle)

    def gatts_set_buffer(self, value_handle, size, append=False):
        self._need_active()
        v = self._value(value_handle)
        v.cap = size
        v.append = append

    # the central, played by a test (not part of the real module) -----------------------
    def sim_connect(self, conn_handle=0, addr_type=0, addr=b"\x11\x22\x33\x44\x55\x66"):
        self._need_active()
        if not (self.advertising and self.connectable):
            raise OSError(_EPERM)  # nobody to connect to
        self.advertising = False  # the stack stops advertising on connect
        self.connections.append(conn_handle)
        self._fire(_IRQ_CENTRAL_CONNECT, (conn_handle, addr_type, memoryview(addr)))

    def sim_disconnect(self, conn_handle=0, addr_type=0, addr=b"\x11\x22\x33\x44\x55\x66"):
        self._need_active()
        self.connections.remove(conn_handle)
        self._fire(_IRQ_CENTRAL_DISCONNECT, (conn_handle, addr_type, memoryview(addr)))

    def sim_write(self, conn_handle, value_handle, data):
        """A central writes: truncated to the value buffer, then the IRQ."""
        self._need_active()
        if conn_handle not in self.connections:
            raise OSError(_ENOTCONN)
        v = self._value(value_handle)
        if not v.flags & (FLAG_WRITE | FLAG_WRITE_NO_RESPONSE):
            raise OSError(_EPERM)  # ATT: write not permitted
        data = bytes(data)
        if v.append:
            v.data = (v.data + data)[:v.cap]
        else:
            v.data = data[:v.cap]
        return self._fire(_IRQ_GATTS_WRITE, (conn_handle, value_handle))

    def sim_read(self, conn_handle, value_handle):
        """A central reads a value (the stack answers; no IRQ on ESP32)."""
        self._need_active()
        if conn_handle not in self.connections:
            raise OSError(_ENOTCONN)
        v = self._value(value_handle)
        if not v.flags & FLAG_READ:
            raise OSError(_EPERM)  # ATT: read not permitted
        return v.data

    def sim_find(self, uuid):
        """Value handle of the characteristic with this UUID (discovery)."""
        u = UUID(uuid)
        for _, listing in self.services:
            for vh, cu, flags in listing:
                if cu == u:
                    return vh, flags
        raise KeyError(str(u))


_singleton = None


def BLE():
    """The singleton BLE object, as on a board."""
    global _singleton
    if _singleton is None:
        _singleton = _Ble()
    return _singleton
