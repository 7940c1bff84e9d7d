"""BLE peripheral link (firmware/recyglide/link_ble.py) against the one
stand-in ``bluetooth`` module, host/cohaptics/emu/mp/bluetooth.py, in its
local mode (no radio, nothing leaves the process: the test plays the
central with its sim_* methods; written from the MicroPython docs). The same session runs under the
MicroPython unix port and CPython and must print the same trace; the
100 Hz part of service() runs under heap_lock in MicroPython.

What this cannot show: real radio timing, the ESP32 NimBLE stack's own
behaviour, or a real central. bumble-based GATT tests cover the host side.
"""

import os
import subprocess
import sys
import uuid

import pytest

import cohaptics_protocol as P
from conftest import FIRMWARE, PROTOCOL, ROOT, STANDIN_DIR, run_micropython

MP_DIR = STANDIN_DIR
if str(MP_DIR) not in sys.path:
    sys.path.insert(0, str(MP_DIR))

from recyglide import link_ble  # noqa: E402  (needs the stand-in on the path)

SESSION = r"""
import bluetooth
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal
from recyglide.link_ble import BleLink, SLOT_SIZE


def hexs(b):
    return "".join("%02x" % x for x in b)


ble = bluetooth.BLE()
calls = []


class Spy(Device):
    # records every frame the link hands over, and whether it came from the IRQ
    def handle(self, buf, n):
        calls.append((hexs(buf[:n]), ble.in_irq))
        return Device.handle(self, buf, n)


def notes():
    out = []
    for conn, h, data, in_irq in ble.notified:
        out.append("%d %d %s %s" % (conn, h, hexs(data), in_irq))
    del ble.notified[:]
    return out


def write(frame):
    ble.sim_write(5, link.cmd, frame)


hal = EmuHal(trace_capacity=64)
dev = Spy(hal)
link = BleLink(dev)
print("closed", link.closed, "active", ble.active())
link.start()
print("active", ble.active(), "name", ble.config("gap_name"))
for suuid, listing in ble.services:
    print("service", suuid)
    for vh, cu, flags in listing:
        print("char", vh, cu, flags)
print("handles", link.cmd, link.event, link.caps)
print("adv", ble.advertising, ble.adv_interval_us, hexs(ble.adv_data), hexs(ble.resp_data))
print("caps_local", hexs(ble.gatts_read(link.caps)) == hexs(dev.caps))

ble.sim_connect(5)
print("connected", link.conn, "advertising", ble.advertising)
print("caps_read", hexs(ble.sim_read(5, link.caps)))

write(P.encode_setpoint(1, 3000, 10, P.SLOT_NEAR))
print("after_irq", len(calls), dev.state, dev.position)
link.service()
print("after_service", calls, dev.state, dev.position, dev.slot, notes())
del calls[:]

write(bytes(bytearray((P.OP_SETPOINT, 2, 0xFF, 0xFF, 0, 0))))  # position out of range
write(bytes(bytearray((0x7E, 3))))  # unknown opcode
write(P.encode_command(P.OP_GET_CAPS, 4))
write(bytes(bytearray((P.OP_HEARTBEAT, 5))) + bytes(23))  # 25 bytes: too long
write(b"")
print("queued", len(calls))
link.service()
print("handled", calls)
print("replies", notes())
del calls[:]

try:
    ble.sim_write(5, link.caps, b"x")
    print("caps_write", "accepted")
except OSError:
    print("caps_write", "refused")

for i in range(10):  # more than the ring holds before service() runs
    write(P.encode_command(P.OP_HEARTBEAT, 100 + i))
print("burst", link.overruns, dev.envelope_errors)
link.service()
print("burst_handled", len(calls), dev.envelope_errors, len(notes()))
del calls[:]

link.send(dev.status_frame(hal.ticks_ms()))
print("status", notes())

ble.sim_disconnect(5)
print("disconnected", link.conn, "advertising", ble.advertising)
link.service()
print("readvertised", ble.advertising, len(ble.adv_log), ble.adv_log[-1] == ble.adv_log[0])
link.send(dev.status_frame(hal.ticks_ms()))
print("send_unconnected", notes(), link.notify_errors)
for _ in range(60):  # nobody talks: the device's own watchdog makes it safe
    hal.advance(10)
    dev.tick(hal.ticks_ms())
    link.service()
print("watchdog", dev.state, dev.out[0], dev.out[1])
for _ in range(80):
    hal.advance(10)
    dev.tick(hal.ticks_ms())
print("after_cue", dev.state, dev.out[0], dev.out[1], dev.flags & P.FLAG_LINK_LOST)

ble.sim_connect(6)
ble.sim_write(6, link.cmd, P.encode_setpoint(9, 100, 0, P.VIB_OFF))
link.service()
print("reconnected", link.conn, dev.state, dev.seq, calls[-1][1])
link.stop()
print("stopped", ble.active(), ble.advertising, link.conn, link.closed)
"""


def _cpython(script):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(FIRMWARE), str(PROTOCOL), str(MP_DIR)])
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                          cwd=str(ROOT), timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def session():
    out = run_micropython(SESSION)
    lines = dict(line.split(" ", 1) for line in out.strip().splitlines())
    return out, lines


def test_same_trace_on_micropython_and_cpython(session):
    assert session[0] == _cpython(SESSION)


def test_gatt_layout_and_capabilities(session):
    _, s = session
    assert s["closed"] == "False active False"
    assert s["active"] == "True name b'RecyGlide'"  # config('gap_name') gives bytes, as on a board
    assert s["service"] == P.SERVICE_UUID
    # value handles in definition order: command, event (then its CCCD), capabilities,
    # after the stack's own GAP and GATT services (handle 10 on, as on NimBLE)
    assert s["handles"] == "12 14 17"
    assert s["char"] == "17 %s %d" % (P.CAPS_UUID, 0x0002)  # last char line: caps, read only
    out = session[0]
    assert "char 12 %s %d" % (P.COMMAND_UUID, 0x0008 | 0x0004) in out
    assert "char 14 %s %d" % (P.EVENT_UUID, 0x0010) in out
    assert s["caps_local"] == "True"
    caps = bytes.fromhex(s["caps_read"])
    assert P.decode_caps_payload(caps)["proto_major"] == P.PROTO_MAJOR
    assert P.decode_caps_payload(caps)["max_segments"] == P.MAX_SEGMENTS
    assert s["caps_write"] == "refused"


def test_advertising(session):
    _, s = session
    on, interval, adv, resp = s["adv"].split(" ")
    assert on == "True" and int(interval) == 100000
    adv, resp = bytes.fromhex(adv), bytes.fromhex(resp)
    assert parse_ad(adv) == [(0x01, b"\x06"), (0x07, uuid.UUID(P.SERVICE_UUID).bytes[::-1])]
    assert parse_ad(resp) == [(0x09, b"RecyGlide")]  # 3 + 18 + 11 > 31: name in the scan response
    assert s["connected"] == "5 advertising False"


def test_setpoint_reaches_device_in_service_not_in_irq(session):
    _, s = session
    assert s["after_irq"] == "0 %d 0" % P.STATE_IDLE  # the IRQ only queued it
    sp = P.encode_setpoint(1, 3000, 10, P.SLOT_NEAR).hex()
    assert s["after_service"] == "[('%s', False)] %d 3000 %d []" % (sp, P.STATE_ACTIVE, P.SLOT_NEAR)


def test_error_replies_are_notified(session):
    _, s = session
    assert s["queued"] == "0"
    replies = [r.split(" ") for r in eval(s["replies"])]
    event_handle = s["handles"].split(" ")[1]
    assert all(conn == "5" and h == event_handle and in_irq == "False" for conn, h, _, in_irq in replies)
    events = [P.decode_event(bytes.fromhex(r[2])) for r in replies]
    assert [(e["event"], e["seq"]) for e in events] == [("error", 2), ("error", 3), ("caps", 4), ("error", 5),
                                                        ("error", 0)]
    assert events[0]["code"] == P.ERR_OUT_OF_RANGE and events[0]["op"] == P.OP_SETPOINT
    assert events[1]["code"] == P.ERR_UNKNOWN_OPCODE
    assert events[3]["code"] == P.ERR_TOO_LONG  # not cut into a valid 20-byte frame
    assert events[4]["code"] == P.ERR_TOO_SHORT
    handled = eval(s["handled"])
    assert [len(f) // 2 for f, _ in handled] == [6, 2, 2, link_ble.SLOT_SIZE, 0]
    assert not any(in_irq for _, in_irq in handled)


def test_ring_overflow_is_counted(session):
    _, s = session
    assert s["burst"] == "2 0"  # 8 queued, 2 dropped; counted on the next service()
    assert s["burst_handled"] == "8 2 8"  # 8 handled and ACKed, 2 envelope errors


def test_status_and_disconnect(session):
    _, s = session
    status = eval(s["status"])
    assert len(status) == 1 and P.decode_event(bytes.fromhex(status[0].split(" ")[2]))["event"] == "status"
    assert s["disconnected"] == "-1 advertising False"  # the IRQ only flags it
    assert s["readvertised"] == "True 2 True"
    assert s["send_unconnected"] == "[] 0"


def test_link_loss_is_made_safe_by_the_device_watchdog(session):
    _, s = session
    assert s["watchdog"].split(" ")[0] == str(P.STATE_SAFE)
    assert s["after_cue"] == "%d 0 0 %d" % (P.STATE_SAFE, P.FLAG_LINK_LOST)  # cue over, motors off
    assert s["reconnected"] == "6 %d 9 False" % P.STATE_ACTIVE
    assert s["stopped"] == "False False -1 False"


HEAP = r"""
import bluetooth
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal
from recyglide.link_ble import BleLink

ble = bluetooth.BLE()
hal = EmuHal(trace_capacity=64)
dev = Device(hal)
link = BleLink(dev, ble)
link.start()
ble.sim_connect(1)
frames = [P.encode_setpoint(i, 100 * i, i % 41, P.SLOT_NEAR) for i in range(8)]


def hot(rounds):
    for r in range(rounds):
        link.service()  # one queued SETPOINT per round
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0
        link.service()  # and an idle call


for i in range(8):
    ble.sim_write(1, link.cmd, frames[i])
hot(8)
ok = 0
for k in range(50):
    ble.sim_write(1, link.cmd, frames[k & 7])  # allocates (the stand-in), outside the lock
    micropython.heap_lock()
    try:
        hot(1)
        ok += 1
    finally:
        micropython.heap_unlock()
ble.sim_disconnect(1)
link.service()  # re-advertise (allowed to allocate: not the 100 Hz path)
status = dev.status_frame(hal.now)
micropython.heap_lock()
try:
    link.send(status)  # nobody connected: dropped without allocating
    link.service()
finally:
    micropython.heap_unlock()
print("ok", ok, dev.state, dev.position, len(ble.notified))
"""


def test_service_allocates_nothing_under_heap_lock():
    assert run_micropython(HEAP).split() == ["ok", "50", str(P.STATE_ACTIVE), str(100 * (49 & 7)), "0"]


def parse_ad(data):
    out = []
    i = 0
    while i < len(data):
        n = data[i]
        assert n >= 1 and i + 1 + n <= len(data)
        out.append((data[i + 1], bytes(data[i + 2:i + 1 + n])))
        i += 1 + n
    return out


@pytest.mark.parametrize("name, in_adv, in_resp", [
    ("R", [(0x09, b"R")], []),
    ("RecyGlide", [], [(0x09, b"RecyGlide")]),
    ("N" * 29, [], [(0x09, b"N" * 29)]),
    ("N" * 40, [], [(0x08, b"N" * 29)]),
])
def test_advertising_payloads_fit_31_bytes(name, in_adv, in_resp):
    adv, resp = link_ble.advertising_payloads(name, P.SERVICE_UUID)
    assert len(adv) <= 31 and len(resp) <= 31
    head = [(0x01, b"\x06"), (0x07, uuid.UUID(P.SERVICE_UUID).bytes[::-1])]
    assert parse_ad(adv) == head + in_adv
    assert parse_ad(resp) == in_resp


def test_link_ble_compiles_with_mpy_cross(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "mpy-cross")
    for src in (FIRMWARE / "recyglide" / "link_ble.py", MP_DIR / "bluetooth.py"):
        for march in ("xtensawin", "x64"):  # native receive path: ESP32 and the unix port
            proc = subprocess.run([exe, "-march=" + march, "-o", str(tmp_path / "out.mpy"), str(src)],
                                  capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr
