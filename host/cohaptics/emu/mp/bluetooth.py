# STAND-IN for MicroPython's low-level `bluetooth` module on the unix port
# (and CPython): the one stand-in of the project. Two bridge modes:
# - local (the default): nothing leaves the process; the bridge lines are
#   recorded in _bridge.capture and a test plays the central with the sim_*
#   methods (tests/firmware/test_link_ble.py, the heap checks), or feeds
#   bridge lines itself (tests/ble/test_standin_bluetooth.py);
# - forward(): the lines go over stdin/stdout to a bumble GATT peripheral in
#   a CPython process (cohaptics.emu.peripheral.MicroPythonPeripheral, via
#   ble_emu_main.py).
# A real board's built-in module always wins (this file is never deployed).
#
# Written from MicroPython's documentation (docs/library/bluetooth.rst):
# the peripheral subset the RecyGlide firmware uses -- BLE() singleton,
# active, config, irq, gatts_register_services, gatts_read / gatts_write /
# gatts_notify / gatts_indicate / gatts_set_buffer, gap_advertise,
# gap_disconnect -- plus UUID and the FLAG_* constants. Documented rules it
# keeps:
# - the radio must be active before any other method (OSError ENODEV, the
#   errno the ports use); services can only be registered while not
#   advertising; registering replaces earlier services;
# - value handles come back per service, characteristics and descriptors
#   flattened in definition order;
# - a value holds 20 bytes unless gatts_set_buffer() says otherwise; remote
#   writes are truncated to it, or appended with append=True (gatts_read
#   then clears the value); a local gatts_write grows it;
# - gatts_notify sends whether or not the client subscribed; with data=None
#   it sends the local value, else the data without storing it;
# - gap_advertise(interval_us, adv_data=None, *, resp_data=None,
#   connectable=True): None stops; adv_data / resp_data None reuse the
#   previous payload, b'' clears it; a payload over 31 bytes is refused;
# - a central connecting ends connectable advertising (NimBLE behaviour);
# - IRQ data tuples: the addr memoryview points into this module's own
#   buffer and is only valid while the handler runs (it is overwritten
#   afterwards: copy it with bytes(addr) to keep it).
# Timing model: like the ESP32 port (NimBLE, synchronous events) each remote
# event is stored and its IRQ handler run before the next event is looked
# at; handlers run on the main thread, scheduled with micropython.schedule,
# so they interrupt the main loop between bytecodes (soft IRQ context).
#
# Bridge lines (ASCII, one per line, bytes as hex, '-' for empty):
#   to the host:   act B | cfg KEY HEX | reg ITEMS | buf VH LEN APPEND |
#                  wr VH HEX UPDATE | adv INTERVAL_US ADV RESP CONN | adv - |
#                  ntf CONN VH HEX | ind CONN VH HEX | disc CONN | ctlr ID TEXT
#   from the host: conn H TYPE ADDR | dconn H TYPE ADDR | write H VH HEX |
#                  mtu H MTU | idone H VH STATUS | ctl ID WORDS | quit

import sys

try:
    import micropython
except ImportError:  # CPython (unit tests of the line protocol only)
    micropython = None

try:
    import _thread
except ImportError:
    _thread = None

from binascii import hexlify, unhexlify

FLAG_BROADCAST = 0x0001
FLAG_READ = 0x0002
FLAG_WRITE_NO_RESPONSE = 0x0004
FLAG_WRITE = 0x0008
FLAG_NOTIFY = 0x0010
FLAG_INDICATE = 0x0020
FLAG_AUTHENTICATED_SIGNED_WRITE = 0x0040
FLAG_AUX_WRITE = 0x0100
FLAG_READ_ENCRYPTED = 0x0200
FLAG_READ_AUTHENTICATED = 0x0400
FLAG_READ_AUTHORIZED = 0x0800
FLAG_WRITE_ENCRYPTED = 0x1000
FLAG_WRITE_AUTHENTICATED = 0x2000
FLAG_WRITE_AUTHORIZED = 0x4000

_IRQ_CENTRAL_CONNECT = 1
_IRQ_CENTRAL_DISCONNECT = 2
_IRQ_GATTS_WRITE = 3
_IRQ_GATTS_INDICATE_DONE = 20
_IRQ_MTU_EXCHANGED = 21

_EPERM = 1
_ENODEV = 19  # radio not active (ERRNO_BLUETOOTH_NOT_ACTIVE in the ports)
_EBUSY = 16
_EINVAL = 22
_EOPNOTSUPP = 95
_ENOTCONN = 107

DEFAULT_BUFFER = 20
ADV_MAX = 31  # legacy advertising / scan response payload
FIRST_HANDLE = 10  # after the stack's own GAP and GATT services, as on NimBLE
_STALE = 0xEE  # what an old addr memoryview shows after its IRQ returned
_CONFIG_KEYS = ("mac", "addr_mode", "gap_name", "rxbuf", "mtu", "bond", "mitm", "io", "le_secure")


def _hex(data):
    if data is None or len(data) == 0:
        return "-"
    return hexlify(bytes(data)).decode()


def _unhex(text):
    # text: bytes from a bridge line
    if text == b"-":
        return b""
    return unhexlify(text)


class UUID:
    """A 16-bit integer or a 128-bit string (as documented), or a copy of a
    UUID / 2- or 16-byte buffer (little-endian, as in IRQ data)."""

    def __init__(self, value):
        if isinstance(value, UUID):
            self._le = value._le
        elif isinstance(value, int):
            if value < 0 or value > 0xFFFF:
                raise ValueError("invalid UUID")
            self._le = bytes((value & 0xFF, value >> 8))
        elif isinstance(value, str):
            h = value.replace("-", "")
            if len(h) == 4:
                v = int(h, 16)
                self._le = bytes((v & 0xFF, v >> 8))
            elif len(h) == 32:
                self._le = bytes(reversed(unhexlify(h)))
            else:
                raise ValueError("invalid UUID")
        else:
            raw = bytes(value)
            if len(raw) not in (2, 4, 16):
                raise ValueError("invalid UUID")
            self._le = raw

    def __eq__(self, other):
        return isinstance(other, UUID) and other._le == self._le

    def __hash__(self):
        return hash(self._le)

    def __str__(self):
        return self.text()

    def __repr__(self):
        if len(self._le) == 2:
            return "UUID(0x%04x)" % (self._le[0] | self._le[1] << 8)
        return "UUID('%s')" % self.text()

    def text(self):
        """Bridge form: 4 hex digits, or the dashed 128-bit string (lower case)."""
        h = hexlify(bytes(reversed(self._le))).decode()
        if len(h) != 32:
            return h
        return "%s-%s-%s-%s-%s" % (h[0:8], h[8:12], h[12:16], h[16:20], h[20:32])


class _Value:
    # The stack's copy of one attribute value.
    def __init__(self, uuid, flags):
        self.uuid = uuid
        self.flags = flags
        self.data = bytearray()
        self.cap = DEFAULT_BUFFER
        self.append = False


class _Bridge:
    """The pipe to the host. capture=list records lines instead of writing
    them (unit tests), and then no reader thread is started."""

    def __init__(self):
        self.capture = []  # local mode until forward()
        self.tx = None
        self.queue = []
        self.lock = _thread.allocate_lock() if _thread else None
        self.pending = False
        self.reader = False
        self.closed = False
        self.control = None  # main script's handler for 'ctl' lines: (id, words) -> str
        self.ble = None

    def send(self, *parts):
        line = " ".join(str(p) for p in parts)
        if self.capture is not None:
            self.capture.append(line)
            return
        if self.tx is None:
            self.tx = sys.stdout.buffer if hasattr(sys.stdout, "buffer") else sys.stdout
        self.tx.write((line + "\n").encode())
        if hasattr(self.tx, "flush"):
            self.tx.flush()

    def forward(self):
        """Send the lines over stdout and read the host's from stdin."""
        self.capture = None

    def start_reader(self):
        if self.reader or self.capture is not None or _thread is None:
            return
        self.reader = True
        _thread.start_new_thread(self._read_loop, ())

    def _read_loop(self):
        rx = sys.stdin.buffer if hasattr(sys.stdin, "buffer") else sys.stdin
        while True:
            line = rx.readline()
            if not line:
                self.feed(b"quit")
                return
            line = line.strip()
            if line:
                self.feed(line)

    def feed(self, line):
        """Queue one line from the host (any thread) and schedule its handling."""
        if isinstance(line, str):
            line = line.encode()
        if self.lock:
            self.lock.acquire()
        self.queue.append(line)
        arm = not self.pending
        self.pending = True
        if self.lock:
            self.lock.release()
        if arm:
            self._schedule()

    def _schedule(self):
        if micropython is None:
            self._dispatch(None)
            return
        try:
            micropython.schedule(self._dispatch, None)
        except RuntimeError:  # scheduler queue full: pump() or the next feed() retries
            if self.lock:
                self.lock.acquire()
            self.pending = False
            if self.lock:
                self.lock.release()

    def _dispatch(self, _arg):
        # One event per scheduled call, so the main loop can run in between.
        if self.lock:
            self.lock.acquire()
        line = self.queue.pop(0) if self.queue else None
        more = len(self.queue) > 0
        if not more:
            self.pending = False
        if self.lock:
            self.lock.release()
        if line is not None:
            self._handle(line)
        if more:
            self._schedule()

    def pump(self):
        """Handle everything queued now, on the calling thread (tests)."""
        while True:
            if self.lock:
                self.lock.acquire()
            line = self.queue.pop(0) if self.queue else None
            if not self.queue:
                self.pending = False
            if self.lock:
                self.lock.release()
            if line is None:
                return
            self._handle(line)

    def _handle(self, line):
        w = line.split()
        op = w[0]
        ble = self.ble
        if op == b"quit":
            self.closed = True
        elif op == b"ctl":
            reply = self.control(int(w[1]), [x.decode() for x in w[2:]]) if self.control else "no-control"
            self.send("ctlr", int(w[1]), reply)
        elif ble is None or not ble._active:
            pass  # radio off: the stack drops events
        elif op == b"write":
            ble._remote_write(int(w[1]), int(w[2]), _unhex(w[3]) if len(w) > 3 else b"")
        elif op == b"conn":
            ble._remote_connect(int(w[1]), int(w[2]), _unhex(w[3]))
        elif op == b"dconn":
            ble._remote_disconnect(int(w[1]), int(w[2]), _unhex(w[3]))
        elif op == b"mtu":
            ble._irq_call(_IRQ_MTU_EXCHANGED, (int(w[1]), int(w[2])))
        elif op == b"idone":
            ble._irq_call(_IRQ_GATTS_INDICATE_DONE, (int(w[1]), int(w[2]), int(w[3])))


_bridge = _Bridge()
_instance = None


class BLE:
    """Returns the singleton BLE object (as documented)."""

    def __new__(cls):
        global _instance
        if _instance is None:
            _instance = object.__new__(cls)
            _instance._init()
        return _instance

    def __init__(self):
        pass

    def _init(self):
        self._active = False
        self._handler = None
        self._values = {}
        self._next = FIRST_HANDLE
        self.advertising = False
        self.adv_data = b""
        self.resp_data = b""
        self.adv_interval_us = None
        self.connectable = True
        self.adv_log = []  # (interval_us, adv_data, resp_data) per start
        self.services = []  # [(UUID, [(value handle, UUID, flags), ...])]
        self.notified = []  # local mode: (conn, handle, data, in_irq) per notify
        self.in_irq = False  # True while the IRQ handler runs
        self.irq_count = 0
        self._conns = {}  # conn_handle -> (addr_type, addr bytes)
        self._addr = bytearray(6)  # the 'ringbuffer' addr memoryviews point into
        self._config = {"gap_name": b"MPY BLE", "mtu": 256, "rxbuf": 1024, "addr_mode": 1,
                        "bond": False, "mitm": False, "io": 3, "le_secure": False}
        self._mac = (1, bytes(6))
        _bridge.ble = self

    # --- configuration ---------------------------------------------------------
    def active(self, *args):
        if len(args) > 1:
            raise TypeError("active([active])")
        if args:
            on = bool(args[0])
            if on != self._active:
                self._active = on
                if not on:
                    # The stack forgets services, advertising and connections.
                    self._values = {}
                    self.services = []
                    self._next = FIRST_HANDLE
                    self.advertising = False
                    self._conns = {}
                _bridge.send("act", 1 if on else 0)
                if on:
                    _bridge.start_reader()
        return self._active

    def config(self, *args, **kwargs):
        if args and kwargs or len(args) > 1:
            raise TypeError("config('param') or config(param=value, ...)")
        if args:
            key = args[0]
            if key not in _CONFIG_KEYS:
                raise ValueError("unknown config param")
            if key == "mac":
                self._need_active()
                return self._mac
            return self._config[key]
        for key, value in kwargs.items():
            if key not in _CONFIG_KEYS or key == "mac":
                raise ValueError("unknown config param")
            if key == "gap_name":
                value = value.encode() if isinstance(value, str) else bytes(value)
                _bridge.send("cfg", "gap_name", _hex(value))
            elif key == "mtu":
                value = int(value)
                if value < 23 or value > 517:
                    raise ValueError("mtu out of range")
                _bridge.send("cfg", "mtu", value)
            self._config[key] = value

    def irq(self, handler):
        self._handler = handler

    def _need_active(self):
        if not self._active:
            raise OSError(_ENODEV)

    # --- GATT server ------------------------------------------------------------
    def gatts_register_services(self, services_definition):
        self._need_active()
        if self.advertising:
            raise OSError(_EBUSY)  # advertising must be stopped first
        self._values = {}
        self.services = []
        h = FIRST_HANDLE
        result = []
        items = []
        for service in services_definition:
            suuid, chars = service[0], service[1]
            items.append("S:%s:%d" % (UUID(suuid).text(), h))
            h += 1
            handles = []
            listing = []
            for ch in chars:
                cuuid, flags = UUID(ch[0]), ch[1]
                # declaration, then the value
                vh = h + 1
                h += 2
                self._values[vh] = _Value(cuuid, flags)
                handles.append(vh)
                listing.append((vh, cuuid, flags))
                items.append("C:%s:%d:%d" % (cuuid.text(), flags, vh))
                if flags & (FLAG_NOTIFY | FLAG_INDICATE):
                    h += 1  # the stack adds the CCCD
                descs = ch[2] if len(ch) > 2 else ()
                for d in descs:
                    self._values[h] = _Value(UUID(d[0]), d[1])
                    handles.append(h)
                    listing.append((h, UUID(d[0]), d[1]))
                    items.append("D:%s:%d:%d" % (UUID(d[0]).text(), d[1], h))
                    h += 1
            self.services.append((UUID(suuid), listing))
            result.append(tuple(handles))
        self._next = h
        _bridge.send("reg", " ".join(items) if items else "-")
        return tuple(result)

    def _value(self, value_handle):
        v = self._values.get(value_handle)
        if v is None:
            raise ValueError("invalid handle")
        return v

    def gatts_read(self, value_handle):
        self._need_active()
        v = self._value(value_handle)
        out = bytes(v.data)
        if v.append:
            v.data = bytearray()
            _bridge.send("wr", value_handle, "-", 0)
        return out

    def gatts_write(self, value_handle, data, send_update=False):
        self._need_active()
        v = self._value(value_handle)
        v.data = bytearray(data)
        if len(v.data) > v.cap:
            v.cap = len(v.data)  # a local write grows the buffer
        _bridge.send("wr", value_handle, _hex(v.data), 1 if send_update else 0)
        if send_update:
            for conn in self._conns:
                self._local_note(conn, value_handle, v.data)

    def gatts_set_buffer(self, value_handle, length, append=False):
        self._need_active()
        v = self._value(value_handle)
        v.cap = int(length)
        v.append = bool(append)
        if len(v.data) > v.cap:
            v.data = v.data[:v.cap]
        _bridge.send("buf", value_handle, v.cap, 1 if v.append else 0)

    def gatts_notify(self, conn_handle, value_handle, data=None):
        self._push("ntf", conn_handle, value_handle, data)

    def gatts_indicate(self, conn_handle, value_handle, data=None):
        self._push("ind", conn_handle, value_handle, data)

    def _push(self, kind, conn_handle, value_handle, data):
        # A notification or an indication: the given data, else the local value.
        self._need_active()
        if conn_handle not in self._conns:
            raise OSError(_ENOTCONN)
        v = self._value(value_handle)
        out = v.data if data is None else data
        _bridge.send(kind, conn_handle, value_handle, _hex(out))
        self._local_note(conn_handle, value_handle, out)

    def _local_note(self, conn_handle, value_handle, data):
        if _bridge.capture is not None:  # local mode: the test's central receives it
            self.notified.append((conn_handle, value_handle, bytes(data), self.in_irq))

    # --- GAP -----------------------------------------------------------------------
    def gap_advertise(self, interval_us, adv_data=None, *, resp_data=None, connectable=True):
        self._need_active()
        if interval_us is None:
            self.advertising = False
            self.adv_interval_us = None
            _bridge.send("adv", "-")
            return
        if adv_data is not None:
            if len(adv_data) > ADV_MAX:
                raise OSError(_EINVAL)
            self.adv_data = bytes(adv_data)
        if resp_data is not None:
            if len(resp_data) > ADV_MAX:
                raise OSError(_EINVAL)
            self.resp_data = bytes(resp_data)
        self.advertising = True
        self.adv_interval_us = int(interval_us)
        self.connectable = bool(connectable)
        self.adv_log.append((self.adv_interval_us, self.adv_data, self.resp_data))
        _bridge.send("adv", int(interval_us), _hex(self.adv_data), _hex(self.resp_data), 1 if connectable else 0)

    def gap_disconnect(self, conn_handle):
        self._need_active()
        if conn_handle not in self._conns:
            return False
        _bridge.send("disc", conn_handle)
        return True

    def gap_scan(self, *args):
        raise OSError(_EOPNOTSUPP)  # peripheral-only stand-in

    def gap_connect(self, *args):
        raise OSError(_EOPNOTSUPP)

    # --- events from the host (main thread, scheduled) -------------------------------
    def _irq_call(self, event, data):
        h = self._handler
        if h is None:
            return None
        self.in_irq = True
        self.irq_count += 1
        try:
            return h(event, data)
        finally:
            self.in_irq = False

    def _with_addr(self, event, conn_handle, addr_type, addr):
        buf = self._addr
        for i in range(6):
            buf[i] = addr[i] if i < len(addr) else 0
        try:
            return self._irq_call(event, (conn_handle, addr_type, memoryview(buf)))
        finally:
            for i in range(6):
                buf[i] = _STALE  # the view is only valid inside the handler

    def _remote_connect(self, conn_handle, addr_type, addr):
        self._conns[conn_handle] = (addr_type, bytes(addr))
        self.advertising = False  # a connection ends connectable advertising
        return self._with_addr(_IRQ_CENTRAL_CONNECT, conn_handle, addr_type, addr)

    def _remote_disconnect(self, conn_handle, addr_type, addr):
        self._conns.pop(conn_handle, None)
        return self._with_addr(_IRQ_CENTRAL_DISCONNECT, conn_handle, addr_type, addr)

    def _remote_write(self, conn_handle, value_handle, data):
        v = self._values.get(value_handle)
        if v is None:
            return
        if v.append:
            room = v.cap - len(v.data)
            if room > 0:
                v.data.extend(data[:room])
        else:
            v.data = bytearray(data[:v.cap])  # truncated to the buffer
        return self._irq_call(_IRQ_GATTS_WRITE, (conn_handle, value_handle))

    # --- the central, played by a test in local mode (not in the real module) ---------
    # Each runs the IRQ handler at once, as a stack with synchronous events does.
    def sim_connect(self, conn_handle=0, addr_type=0, addr=b"\x11\x22\x33\x44\x55\x66"):
        self._need_active()
        if not (self.advertising and self.connectable):
            raise OSError(_EPERM)  # nobody to connect to
        return self._remote_connect(conn_handle, addr_type, addr)

    def sim_disconnect(self, conn_handle=0, addr_type=0, addr=b"\x11\x22\x33\x44\x55\x66"):
        self._need_active()
        if conn_handle not in self._conns:
            raise OSError(_ENOTCONN)
        return self._remote_disconnect(conn_handle, addr_type, addr)

    def sim_write(self, conn_handle, value_handle, data):
        """A central writes (truncated to the value buffer), then the IRQ."""
        v = self._remote_value(conn_handle, value_handle, FLAG_WRITE | FLAG_WRITE_NO_RESPONSE)
        return self._remote_write(conn_handle, value_handle, bytes(data)) if v else None

    def sim_read(self, conn_handle, value_handle):
        """A central reads a value (the stack answers; no IRQ on ESP32)."""
        return bytes(self._remote_value(conn_handle, value_handle, FLAG_READ).data)

    def sim_find(self, uuid):
        """(value handle, flags) of the characteristic with this UUID."""
        u = UUID(uuid)
        for _, listing in self.services:
            for vh, cu, flags in listing:
                if cu == u:
                    return vh, flags
        raise KeyError(str(u))

    def _remote_value(self, conn_handle, value_handle, need):
        self._need_active()
        if conn_handle not in self._conns:
            raise OSError(_ENOTCONN)
        v = self._value(value_handle)
        if not v.flags & need:
            raise OSError(_EPERM)  # ATT: not permitted
        return v


def configure(mac=None, addr_type=1):
    """Bridge extension (not in MicroPython): the address config('mac') reports."""
    if mac is not None:
        BLE()._mac = (addr_type, bytes(mac))
