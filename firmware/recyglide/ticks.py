# Tick arithmetic with MicroPython's time.ticks_* semantics, defined once for
# the firmware and its emulators: time.ticks_ms() wraps at 2**30 on every
# port. Every intermediate stays a small int on a 32-bit port (|x| < 2**30),
# so no bigint is made; both functions are native (the 100 Hz path calls
# ticks_diff) and allocate nothing.

from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in

const = micropython.const

TICKS_PERIOD = const(0x40000000)  # 2**30
TICKS_MASK = const(0x3FFFFFFF)  # TICKS_PERIOD - 1
TICKS_HALF = const(0x20000000)  # 2**29: the largest gap ticks_diff can tell apart


@micropython.native
def ticks_diff(a, b):
    """Signed a - b for ticks that wrap at 2**30, in [-2**29, 2**29)."""
    d = (a - b) & TICKS_MASK  # a - b is in (-2**30, 2**30): a small int
    if d >= TICKS_HALF:
        d = d - TICKS_MASK - 1
    return d


@micropython.native
def ticks_add(a, d):
    """a + d ms (d may be negative), wrapped like time.ticks_add."""
    return (a + d) & TICKS_MASK
