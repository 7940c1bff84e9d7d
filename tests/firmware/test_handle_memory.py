"""Device.handle() never raises, even with the heap exhausted: under the
real MicroPython unix port with micropython.heap_lock(), every command that
needs the heap is answered INTERNAL (18) from a preallocated frame, counted,
and changes nothing; the setpoint hot path still runs."""

import cohaptics_protocol_core as P  # the module the firmware calls (the test patches it)
from conftest import run_micropython
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS

HEAP_LOCKED = r"""
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
hal = EmuHal(trace_capacity=64)
dev = Device(hal, MemFS())
frames = [bytearray(P.encode_command(P.OP_GET_CONFIG, 7, P.CFG_SLEW_DEG_S)),
          bytearray(P.encode_command(P.OP_PLAY, 8, P.SLOT_PULSE, 100, 1)),
          bytearray(P.encode_command(P.OP_SET_CONFIG, 9, P.CFG_S1_TRIM, 10)),
          bytearray(P.encode_command(P.OP_GET_STATUS, 10))]
sp = bytearray(P.encode_setpoint(11, 3000, 10, P.VIB_OFF))
got = bytearray(16)  # replies copied here: the test itself must not allocate
raised = bytearray(1)
def run():
    for i in range(4):
        f = frames[i]
        try:
            r = dev.handle(f, len(f))
            for j in range(4):
                got[4 * i + j] = r[j]
        except BaseException:
            raised[0] += 1
    return dev.handle(sp, 6)
micropython.heap_lock()
try:
    sp_reply = run()
finally:
    micropython.heap_unlock()
replies = [tuple(got[4 * i:4 * i + 4]) for i in range(4)]
raised = raised[0]
print([(hex(a), b, c, d) for a, b, c, d in replies], raised, sp_reply, dev.internal_errors,
      dev.cfg[P.CFG_S1_TRIM], dev.position)
r = P.decode_event(bytes(dev.handle(frames[0], len(frames[0]))))
print(r['event'], r['value'])
"""


def test_handle_under_heap_lock_answers_internal_never_raises():
    out = run_micropython(HEAP_LOCKED).strip().splitlines()
    errors = "[('0x81', 7, 18, 6), ('0x81', 8, 18, 3), ('0x81', 9, 18, 7), ('0x81', 10, 18, 11)]"
    assert out[0] == errors + " 0 None 4 0 3000", out  # 4 INTERNAL replies, none raised, nothing changed
    assert out[1] == "config 600"


def test_handle_memory_error_cpython(monkeypatch):
    # CPython cannot exhaust its heap on demand: MemoryError is injected
    # into the command decoder and the reply encoder (the MicroPython test
    # above does it for real).
    dev = Device(EmuHal(), MemFS())

    def no_heap(*a, **k):
        raise MemoryError()

    monkeypatch.setattr(P, "decode_command", no_heap)
    monkeypatch.setattr(P, "encode_error", no_heap)
    frame = bytes((P.OP_STOP, 5))
    r = dev.handle(frame, 2)
    assert bytes(r) == bytes((P.EV_ERROR, 5, P.ERR_INTERNAL, P.OP_STOP))
    assert dev.internal_errors == 1 and dev.frame_errors == 1
