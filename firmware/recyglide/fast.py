# Viper kernels of the 100 Hz path: ServoMap.pulses and the SETPOINT
# decoder, on machine integers (no boxed-int arithmetic, no method-call
# subscripts). MicroPython with a native emitter only: on CPython, and on a
# port without one (where this module does not even compile), importing it
# fails and the callers keep their plain twins (fivebar.ServoMap.pulses,
# cohaptics_protocol_core.decode_setpoint_into), which define the behaviour.
# tests/firmware/test_fast.py checks both give the same result over the whole
# input range under MicroPython.
#
# Viper notes: ptr32 loads zero-extend on a 64-bit port, so only arrays of
# non-negative values are read through it (servo pulses in ns, the contact
# in protocol units); `//` on viper ints floors like Python's, and every
# product here stays below 2**30 (fivebar's hot-path bound).

import sys

if sys.implementation.name != "micropython":
    raise ImportError("recyglide.fast is MicroPython viper code")

import micropython

from cohaptics_protocol_core import (
    DEPTH_MAX,
    ERR_BAD_SLOT,
    ERR_OUT_OF_RANGE,
    ERR_TOO_LONG,
    ERR_TOO_SHORT,
    ERR_UNKNOWN_OPCODE,
    FLAG_CLAMPED,
    MAX_FRAME,
    N_SLOTS,
    OP_SETPOINT,
    POS_MAX,
    VIB_KEEP,
    VIB_OFF,
)
from recyglide.grid import DEPTH_BOTTOM, DEPTH_STEP, DEPTH_TOP, N_DEPTH, N_POS, POS_STEP


@micropython.viper
def decode_setpoint_into(buf, n: int, out) -> int:
    """cohaptics_protocol_core.decode_setpoint_into on machine ints."""
    if n > int(MAX_FRAME):
        return int(ERR_TOO_LONG)
    if n < 6:
        return int(ERR_TOO_SHORT)
    if n > 6:
        return int(ERR_TOO_LONG)
    b = ptr8(buf)  # type: ignore[name-defined]  # viper's casts are compiler builtins
    if b[0] != int(OP_SETPOINT):
        return int(ERR_UNKNOWN_OPCODE)
    pos = b[2] | (b[3] << 8)
    if pos > int(POS_MAX) or b[4] > int(DEPTH_MAX):
        return int(ERR_OUT_OF_RANGE)
    vib = b[5]
    if not (vib == int(VIB_OFF) or vib == int(VIB_KEEP) or (1 <= vib and vib < int(N_SLOTS))):
        return int(ERR_BAD_SLOT)
    out[0] = b[1]
    out[1] = pos
    out[2] = b[4]
    out[3] = vib
    return 0


@micropython.viper
def pulses(self, pos: int, depth: int, out) -> int:
    """fivebar.ServoMap.pulses on machine ints (bound as the method)."""
    pos_max = int(POS_MAX)
    depth_top = int(DEPTH_TOP)
    depth_span = int(DEPTH_BOTTOM) - depth_top
    ps = int(POS_STEP)
    ds = int(DEPTH_STEP)
    nd = int(N_DEPTH)
    flag = 0
    if pos < 0:
        pos = 0
        flag = int(FLAG_CLAMPED)
    elif pos > pos_max:
        pos = pos_max
        flag = int(FLAG_CLAMPED)
    depth -= depth_top  # the grid's rows count from the top
    if depth < 0:
        depth = 0
        flag = int(FLAG_CLAMPED)
    elif depth > depth_span:
        depth = depth_span
        flag = int(FLAG_CLAMPED)
    i = pos // ps
    if i > int(N_POS) - 2:
        i = int(N_POS) - 2
    fp = pos - i * ps
    j = depth // ds
    if j > nd - 2:
        j = nd - 2
    fd = depth - j * ds
    cc = ptr8(self._cell_clamped)  # type: ignore[name-defined]
    if cc[i * (nd - 1) + j]:
        flag = int(FLAG_CLAMPED)
    lut = ptr32(self._lut)  # type: ignore[name-defined]
    k = (i * nd + j) << 1
    k2 = k + (nd << 1)  # next position node
    self._k = k
    self._fp = fp
    self._fd = fd
    a = int(lut[k])
    a = a + (int(lut[k2]) - a) * fp // ps
    b = int(lut[k + 2])
    b = b + (int(lut[k2 + 2]) - b) * fp // ps
    out[0] = a + (b - a) * fd // ds  # a subscript, not ptr32: out may be a list
    a = int(lut[k + 1])
    a = a + (int(lut[k2 + 1]) - a) * fp // ps
    b = int(lut[k + 3])
    b = b + (int(lut[k2 + 3]) - b) * fp // ps
    out[1] = a + (b - a) * fd // ds
    return flag
