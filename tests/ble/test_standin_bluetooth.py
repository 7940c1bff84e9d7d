"""The one stand-in `bluetooth` module (cohaptics/emu/mp/bluetooth.py)
checked against MicroPython's documentation (docs/library/bluetooth.rst),
under the real MicroPython unix port. The bridge is put in capture mode:
lines it would send to the bumble side are recorded, lines from the bumble
side are fed in by the test."""

from __future__ import annotations

from ble_helpers import run_standin

REFUSED = r"""
def fail(what):
    raise AssertionError(what)
def refused(what, call, exc=OSError, errno=None):
    try:
        call()
    except exc as e:
        assert errno is None or e.args[0] == errno, (what, e.args)
        return
    fail(what)
"""
PRELUDE = REFUSED + r"""
import bluetooth, time, _thread
from binascii import hexlify
br = bluetooth._bridge
br.capture = []
ble = bluetooth.BLE()
events = []
def irq(event, data):
    events.append((event, tuple(bytes(x) if isinstance(x, memoryview) else x for x in data)))
def sent(prefix):
    return [l for l in br.capture if l.startswith(prefix)]
"""


def mp(body: str) -> str:
    return run_standin(PRELUDE + body)


def test_singleton_and_radio_must_be_active():
    out = mp(r"""
assert bluetooth.BLE() is ble
assert ble.active() is False
for call in (lambda: ble.gatts_register_services(()), lambda: ble.gap_advertise(100000, b''),
             lambda: ble.gatts_write(10, b'x'), lambda: ble.config('mac')):
    refused('worked while inactive', call, errno=19)  # ENODEV, as the ports' ERRNO_BLUETOOTH_NOT_ACTIVE
ble.config(gap_name='RecyGlide')  # configuration works at any time
assert ble.config('gap_name') == b'RecyGlide'
assert ble.active(True) is True and sent('act') == ['act 1']
refused('unknown param accepted', lambda: ble.config('nonsense'), ValueError)
print('ok')
""")
    assert out.strip() == "ok"


def test_value_handles_in_definition_order_flattened_with_descriptors():
    out = mp(r"""
ble.active(True)
HR = (bluetooth.UUID(0x180D), ((bluetooth.UUID(0x2A37), bluetooth.FLAG_READ | bluetooth.FLAG_NOTIFY),))
UART = (bluetooth.UUID('6E400001-B5A3-F393-E0A9-E50E24DCCA9E'), (
    (bluetooth.UUID('6E400003-B5A3-F393-E0A9-E50E24DCCA9E'), bluetooth.FLAG_READ | bluetooth.FLAG_NOTIFY,
     ((bluetooth.UUID(0x2901), bluetooth.FLAG_READ), (bluetooth.UUID(0x2904), bluetooth.FLAG_READ))),
    (bluetooth.UUID('6E400002-B5A3-F393-E0A9-E50E24DCCA9E'), bluetooth.FLAG_WRITE),))
((hr,), (tx, d1, d2, rx)) = ble.gatts_register_services((HR, UART))
hs = [hr, tx, d1, d2, rx]
assert hs == sorted(hs) and len(set(hs)) == 5, hs
line = sent('reg')[0]
order = [it.split(':')[1] for it in line.split()[1:] if it[0] in 'CD']
assert order == ['2a37', '6e400003-b5a3-f393-e0a9-e50e24dcca9e', '2901', '2904',
                 '6e400002-b5a3-f393-e0a9-e50e24dcca9e'], order
assert [int(it.split(':')[3]) for it in line.split()[1:] if it[0] in 'CD'] == hs
print('ok')
""")
    assert out.strip() == "ok"


def test_services_only_registered_while_not_advertising():
    out = mp(r"""
ble.active(True)
ble.gap_advertise(100000, b'\x02\x01\x06')
refused('registered while advertising', lambda: ble.gatts_register_services(
    ((bluetooth.UUID(0x180F), ((bluetooth.UUID(0x2A19), bluetooth.FLAG_READ),)),)))
ble.gap_advertise(None)
((h,),) = ble.gatts_register_services(((bluetooth.UUID(0x180F), ((bluetooth.UUID(0x2A19), bluetooth.FLAG_READ),)),))
print('ok')
""")
    assert out.strip() == "ok"


def test_remote_writes_truncated_to_20_bytes_unless_gatts_set_buffer():
    out = mp(r"""
ble.active(True)
ble.irq(irq)
((a, b, c),) = ble.gatts_register_services(((bluetooth.UUID(0x1234), (
    (bluetooth.UUID(0x1235), bluetooth.FLAG_WRITE), (bluetooth.UUID(0x1236), bluetooth.FLAG_WRITE),
    (bluetooth.UUID(0x1237), bluetooth.FLAG_WRITE))),))
br.feed('conn 1 1 c0ffee000001'); br.pump()
data = bytes(range(30))
br.feed('write 1 %d %s' % (a, hexlify(data).decode())); br.pump()
assert events[-1] == (3, (1, a)), events[-1]          # _IRQ_GATTS_WRITE: (conn_handle, attr_handle)
assert ble.gatts_read(a) == data[:20]                 # the default buffer is 20 bytes
ble.gatts_set_buffer(b, 64)
br.feed('write 1 %d %s' % (b, hexlify(data).decode())); br.pump()
assert ble.gatts_read(b) == data
ble.gatts_set_buffer(c, 8, True)                      # append mode, at most 8 bytes buffered
br.feed('write 1 %d 010203' % c); br.feed('write 1 %d 0405060708090a' % c); br.pump()
assert ble.gatts_read(c) == bytes(range(1, 9)), ble.gatts_read(c)
assert ble.gatts_read(c) == b''                       # gatts_read cleared it
ble.gatts_write(a, bytes(100))                        # a local write grows the buffer
br.feed('write 1 %d %s' % (a, hexlify(bytes(range(60))).decode())); br.pump()
assert ble.gatts_read(a) == bytes(range(60))
print('ok')
""")
    assert out.strip() == "ok"


def test_addr_memoryview_is_only_valid_inside_the_irq():
    out = mp(r"""
ble.active(True)
kept = []
def keep(event, data):
    conn, addr_type, addr = data
    assert isinstance(addr, memoryview)
    kept.append((event, conn, addr_type, addr, bytes(addr)))
ble.irq(keep)
br.feed('conn 7 1 c1c2c3c4c5c6'); br.pump()
br.feed('dconn 7 1 c1c2c3c4c5c6'); br.pump()
(e1, c1, t1, view1, copy1), (e2, c2, t2, view2, copy2) = kept
assert (e1, c1, t1) == (1, 7, 1) and (e2, c2, t2) == (2, 7, 1)   # _IRQ_CENTRAL_(DIS)CONNECT
assert copy1 == bytes.fromhex('c1c2c3c4c5c6') == copy2             # valid inside the handler
assert bytes(view1) != copy1                                       # stale once it returned
print('ok')
""")
    assert out.strip() == "ok"


def test_notify_sends_regardless_of_subscription_and_local_value_when_no_data():
    out = mp(r"""
ble.active(True)
((n,),) = ble.gatts_register_services(((bluetooth.UUID(0x1234), ((bluetooth.UUID(0x1235), bluetooth.FLAG_NOTIFY),)),))
refused('notified a handle that is not connected', lambda: ble.gatts_notify(3, n, b'x'))
br.feed('conn 3 0 000000000001'); br.pump()   # nobody subscribed (no CCCD write)
ble.gatts_notify(3, n, b'\x81\x02')
ble.gatts_write(n, b'\x05\x06')
ble.gatts_notify(3, n)
assert sent('ntf') == ['ntf 3 %d 8102' % n, 'ntf 3 %d 0506' % n], sent('ntf')
assert ble.gatts_read(n) == b'\x05\x06'       # notify with data did not store it
assert ble.gap_disconnect(4) is False and ble.gap_disconnect(3) is True and sent('disc') == ['disc 3']
print('ok')
""")
    assert out.strip() == "ok"


def test_gap_advertise_reuses_previous_payload_and_refuses_over_31_bytes():
    out = mp(r"""
ble.active(True)
ble.gap_advertise(100000, b'\x02\x01\x06', resp_data=b'\x03\x09ab')
ble.gap_advertise(250000)
ble.gap_advertise(100000, b'')
ble.gap_advertise(None)
assert sent('adv') == ['adv 100000 020106 03096162 1', 'adv 250000 020106 03096162 1',
                       'adv 100000 - 03096162 1', 'adv -'], sent('adv')
refused('32-byte advertisement accepted', lambda: ble.gap_advertise(100000, bytes(32)))
print('ok')
""")
    assert out.strip() == "ok"


def test_gap_advertise_resp_data_and_connectable_are_keyword_only():
    # docs: gap_advertise(interval_us, adv_data=None, *, resp_data=None, connectable=True)
    out = mp(r"""
ble.active(True)
refused('resp_data accepted by position', lambda: ble.gap_advertise(100000, b'\x02\x01\x06', b'\x03\x09ab'),
        TypeError)
assert sent('adv') == [], sent('adv')
ble.gap_advertise(100000, b'\x02\x01\x06', resp_data=b'\x03\x09ab', connectable=False)
assert sent('adv') == ['adv 100000 020106 03096162 0'], sent('adv')
print('ok')
""")
    assert out.strip() == "ok"


def test_local_mode_central_needs_connectable_advertising_and_permissions():
    # The default (local) mode: a test plays the central; nothing is written to stdout.
    out = run_standin(REFUSED + r"""
import bluetooth
ble = bluetooth.BLE()
assert bluetooth._bridge.capture == []  # local mode by default: nothing is written to stdout
ble.active(True)
seen = []
ble.irq(lambda event, data: seen.append((event, ble.in_irq)))
((r, w),) = ble.gatts_register_services(((bluetooth.UUID(0x1234), (
    (bluetooth.UUID(0x1235), bluetooth.FLAG_READ), (bluetooth.UUID(0x1236), bluetooth.FLAG_WRITE))),))
for call in (lambda: ble.sim_connect(1), lambda: (ble.gap_advertise(100000, b'', connectable=False),
                                                   ble.sim_connect(1))):
    refused('connected without connectable advertising', call, errno=1)  # EPERM: nobody to connect to
ble.gap_advertise(100000, b'')
ble.sim_connect(1)
assert not ble.advertising and ble.sim_find(0x1236) == (w, bluetooth.FLAG_WRITE)
ble.gatts_write(r, b'hi')
assert ble.sim_read(1, r) == b'hi'
for bad in (lambda: ble.sim_write(1, r, b'x'), lambda: ble.sim_read(1, w)):
    refused('ATT permission ignored', bad, errno=1)
ble.sim_write(1, w, b'ok')
ble.gatts_notify(1, r)
assert seen == [(1, True), (3, True)], seen
assert ble.notified == [(1, r, b'hi', False)], ble.notified
print('ok')
""")
    assert out.strip() == "ok"


def test_uuid_forms():
    out = mp(r"""
U = bluetooth.UUID
assert U(0x2A37) == U('2A37') and U('6e400001-b5a3-f393-e0a9-e50e24dcca9e') == U('6E400001-B5A3-F393-E0A9-E50E24DCCA9E')
assert U(U(0x180D)) == U(0x180D) and U(0x180D) != U(0x180F)
for bad in (0x10000, 'xyz', -1):
    refused('accepted %r' % (bad,), lambda: U(bad), ValueError)
print('ok')
""")
    assert out.strip() == "ok"


def test_irq_from_the_ble_thread_runs_on_the_main_thread_between_bytecodes():
    out = mp(r"""
ble.active(True)
((w,),) = ble.gatts_register_services(((bluetooth.UUID(0x1234), ((bluetooth.UUID(0x1235), bluetooth.FLAG_WRITE),)),))
main = _thread.get_ident()
seen = []
def handler(event, data):
    if event == 3:
        seen.append((_thread.get_ident() == main, ble.gatts_read(w)))
ble.irq(handler)
def radio():
    br.feed('conn 1 1 000000000001')
    for i in range(50):
        br.feed('write 1 %d %02x' % (w, i))
_thread.start_new_thread(radio, ())
t0 = time.ticks_ms()
while len(seen) < 50 and time.ticks_diff(time.ticks_ms(), t0) < 5000:
    pass                               # a busy main loop: handlers interrupt it
assert len(seen) == 50, len(seen)
assert all(s[0] for s in seen)
assert [s[1] for s in seen] == [bytes((i,)) for i in range(50)]  # each write seen with its own value
print('ok')
""")
    assert out.strip() == "ok"


def test_standin_and_emulator_entry_compile_with_mpy_cross(tmp_path):
    import os
    import shutil
    import subprocess
    import sys

    from cohaptics.emu.peripheral import MP_STANDIN_DIR

    exe = shutil.which("mpy-cross", path=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    assert exe, "mpy-cross is missing: pip install -e '.[test]'"
    for name in ("bluetooth.py", "ble_emu_main.py"):
        proc = subprocess.run([exe, "-o", str(tmp_path / (name + ".mpy")), os.path.join(MP_STANDIN_DIR, name)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
