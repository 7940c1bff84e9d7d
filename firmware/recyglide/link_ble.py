# BLE GATT peripheral link (MicroPython low-level `bluetooth` API).
#
# One primary service: command (write, write without response), event
# (notify) and capabilities (read, device.caps). Same interface as
# SerialLink: start(), stop(), service(), send(frame), closed.
#
# The BLE IRQ handler runs in soft-IRQ context and can interrupt the main
# loop between bytecodes, so it only copies a written value into a
# preallocated ring of frame buffers; service(), called from the main loop,
# hands them to device.handle() and notifies the replies. The ring is
# single-producer (IRQ advances head) single-consumer (service advances
# tail), so neither side needs a lock.
#
# A disconnect only restarts advertising. Nothing here stops the actuators:
# the device's link watchdog (link_timeout_ms without a valid frame) puts it
# into STATE_SAFE, as for any other link loss.

import bluetooth

import cohaptics_protocol_core as P
from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in

const = micropython.const


_IRQ_CENTRAL_CONNECT = const(1)
_IRQ_CENTRAL_DISCONNECT = const(2)
_IRQ_GATTS_WRITE = const(3)

_FLAG_READ = const(0x0002)
_FLAG_WRITE_NO_RESPONSE = const(0x0004)
_FLAG_WRITE = const(0x0008)
_FLAG_NOTIFY = const(0x0010)

_ADV_FLAGS = const(0x01)
_ADV_UUID128_COMPLETE = const(0x07)
_ADV_NAME_SHORT = const(0x08)
_ADV_NAME_COMPLETE = const(0x09)
_ADV_MAX = const(31)  # legacy advertising and scan response payloads
_ADV_INTERVAL_US = const(100000)

_RING = const(8)  # frames queued between two service() calls
_RING_MASK = const(7)
_SEQ_MASK = const(0xFF)  # head/tail counters wrap here; _RING divides it

# One byte over MAX_FRAME: an over-long write then reaches the device as too
# long (ERR_TOO_LONG) instead of being cut into a different, valid frame.
SLOT_SIZE = P.MAX_FRAME + 1


def _uuid_le(text):
    # 128-bit UUID string -> 16 bytes, least significant first (air order).
    h = text.replace("-", "")
    out = bytearray(16)
    for i in range(16):
        out[15 - i] = int(h[2 * i:2 * i + 2], 16)
    return bytes(out)


def _field(kind, data):
    return bytes(bytearray((len(data) + 1, kind))) + data


def advertising_payloads(name, service_uuid):
    """(adv_data, resp_data): flags + complete 128-bit service UUID, and the
    name in the advertisement if it fits in 31 bytes, else in the scan
    response (shortened there if even that is too small)."""
    adv = _field(_ADV_FLAGS, b"\x06") + _field(_ADV_UUID128_COMPLETE, _uuid_le(service_uuid))
    raw = name.encode()
    whole = _field(_ADV_NAME_COMPLETE, raw)
    if len(adv) + len(whole) <= _ADV_MAX:
        return adv + whole, b""
    if len(whole) <= _ADV_MAX:
        return adv, whole
    return adv, _field(_ADV_NAME_SHORT, raw[:_ADV_MAX - 2])


def _services():
    return (
        (
            bluetooth.UUID(P.SERVICE_UUID),
            (
                (bluetooth.UUID(P.COMMAND_UUID), _FLAG_WRITE | _FLAG_WRITE_NO_RESPONSE),
                (bluetooth.UUID(P.EVENT_UUID), _FLAG_NOTIFY),
                (bluetooth.UUID(P.CAPS_UUID), _FLAG_READ),
            ),
        ),
    )


class BleLink:
    def __init__(self, device, ble=None, name=P.DEVICE_NAME, interval_us=_ADV_INTERVAL_US):
        self.device = device
        self.ble = ble if ble is not None else bluetooth.BLE()
        self.name = name
        self.interval_us = interval_us
        self.adv, self.resp = advertising_payloads(name, P.SERVICE_UUID)
        self.ring = [bytearray(SLOT_SIZE) for _ in range(_RING)]
        self.lens = bytearray(_RING)
        self.head = 0  # written by the IRQ only
        self.tail = 0  # written by service() only
        self.overruns = 0  # IRQ only; frames lost to a full ring
        self.reported = 0  # service() only; overruns already counted
        self.conn = -1
        self.readvertise = False
        self.new_link = False  # set by the IRQ on connect/disconnect
        self.notify_errors = 0
        self.cmd = self.event = self.caps = 0
        self.closed = False  # never set: a dropped central means re-advertise

    def start(self):
        ble = self.ble
        ble.active(True)
        try:
            ble.config(gap_name=self.name)
        except (ValueError, OSError):
            pass  # older firmware: the advertised name still identifies us
        ble.irq(self._irq)
        ble.gap_advertise(None)  # services can only be registered while not advertising
        ((self.cmd, self.event, self.caps),) = ble.gatts_register_services(_services())
        # The default ATT MTU (23) is enough: every frame fits in 20 bytes.
        ble.gatts_set_buffer(self.cmd, SLOT_SIZE)
        ble.gatts_write(self.caps, self.device.caps)
        self._advertise()

    def stop(self):
        ble = self.ble
        try:
            ble.gap_advertise(None)
            if self.conn >= 0:
                ble.gap_disconnect(self.conn)
        except OSError:
            pass
        self.conn = -1
        ble.active(False)

    def _advertise(self):
        try:
            self.ble.gap_advertise(self.interval_us, self.adv, resp_data=self.resp)
            self.readvertise = False
        except OSError:
            self.readvertise = True  # stack busy: try again on the next service()

    @micropython.native
    def _irq(self, event, data):
        # Soft IRQ: copy and count, nothing else.
        if event == _IRQ_GATTS_WRITE:
            if data[1] == self.cmd:
                value = self.ble.gatts_read(self.cmd)
                h = self.head
                if ((h - self.tail) & _SEQ_MASK) >= _RING:
                    self.overruns += 1
                    return
                i = h & _RING_MASK
                buf = self.ring[i]
                n = len(value)
                if n > SLOT_SIZE:
                    n = SLOT_SIZE
                for k in range(n):
                    buf[k] = value[k]
                self.lens[i] = n
                self.head = (h + 1) & _SEQ_MASK
        elif event == _IRQ_CENTRAL_CONNECT:
            self.conn = data[0]
            self.new_link = True
        elif event == _IRQ_CENTRAL_DISCONNECT:
            if data[0] == self.conn:
                self.conn = -1
            self.readvertise = True
            self.new_link = True

    @micropython.native
    def service(self):
        """Hand queued frames to the device and notify its replies. No
        allocation on the way for SETPOINT frames (100 Hz path)."""
        if self.readvertise:
            self._advertise()
        if self.new_link:
            # An authenticated session belongs to one connection.
            self.new_link = False
            self.device.link_reset()
        o = self.overruns
        if o != self.reported:
            d = self.device
            e = d.envelope_errors + o - self.reported
            d.envelope_errors = e if e < 0xFFFF else 0xFFFF
            self.reported = o
        while self.tail != self.head:
            i = self.tail & _RING_MASK
            reply = self.device.handle(self.ring[i], self.lens[i])
            self.tail = (self.tail + 1) & _SEQ_MASK  # frees the slot
            if reply is not None:
                self.send(reply)

    def send(self, frame):
        """Notify a frame on the event characteristic (dropped if nobody is
        connected or the stack is out of buffers)."""
        if self.conn < 0:
            return
        try:
            self.ble.gatts_notify(self.conn, self.event, frame)
        except OSError:
            self.notify_errors += 1
