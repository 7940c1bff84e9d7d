"""The benchmark's allocation check of the firmware's 100 Hz path can fail.

``Device.handle`` turns a MemoryError into an INTERNAL reply (a full heap
must not kill the link), so a check that only waits for MemoryError to
escape under ``heap_lock()`` is blind to an allocation inside ``handle()``.
The benchmark's ``locked()`` also counts the device's internal errors: here
it passes on the real device and fails on one whose setpoint path
allocates, under the real MicroPython unix port."""

from benchmarks.firmware_path import PRELUDE
from conftest import run_micropython

PROBE = PRELUDE % {} + r"""

class AllocatingDevice(Device):
    # The real device with one allocation on the setpoint path.
    def _apply_setpoint(self):
        self.junk = [self.sp[1]]
        return Device._apply_setpoint(self)


hal, dev = make("ours")
print("real", locked(hal, dev, 200))
hal = EmuHal(trace_capacity=16)
bad = AllocatingDevice(hal, MemFS())
print("allocating", locked(hal, bad, 200), bad.internal_errors > 0)
"""


def test_heap_lock_check_sees_an_allocation_inside_handle():
    out = run_micropython(PROBE, heap="64M").split()
    assert out == ["real", "1", "allocating", "0", "True"], out
