"""recyglide.app.step: the body of the board's 100 Hz loop, which every
emulator (cohaptics.emu) also runs. Under the real MicroPython unix port it
must tick the device and push a due status to every link without taking
anything from the heap (micropython.heap_lock())."""

import cohaptics_protocol as P
from conftest import run_micropython

STEP = r"""
import micropython
import cohaptics_protocol as P
from recyglide import app
from recyglide.device import Device
from recyglide.hal_emu import EmuHal


class Link:
    def __init__(self):
        self.n = 0
        self.last = 0

    def send(self, frame):
        self.n += 1
        self.last = frame[0]


hal = EmuHal(trace_capacity=64)
dev = Device(hal)
for frame in (P.encode_command(P.OP_SET_CONFIG, 1, P.CONFIG_BY_NAME["status_period_ms"][0], 20),
              P.encode_setpoint(2, 3000, 20, P.VIB_OFF)):
    buf = bytearray(frame)
    dev.handle(buf, len(buf))
a, b = Link(), Link()
links = [a, b]


def run(ticks):
    for _ in range(ticks):
        hal.now = (hal.now + app.PERIOD_MS) & 0x3FFFFFFF
        app.step(dev, links, hal.now)
        hal.n = 0


run(4)
micropython.heap_lock()
try:
    run(40)
finally:
    micropython.heap_unlock()
print(a.n, b.n, a.last, dev.state, dev.position)
"""


def test_step_pushes_due_status_to_every_link_without_allocating():
    n_a, n_b, ev, state, pos = run_micropython(STEP).split()
    assert (int(n_a), int(n_b)) == (22, 22)  # 44 ticks, status every 20 ms, to both links
    assert int(ev) == P.EV_STATUS and int(state) == P.STATE_ACTIVE and int(pos) == 3000
