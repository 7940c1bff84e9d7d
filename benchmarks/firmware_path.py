"""Row 1: the firmware's 100 Hz path under the MicroPython unix port.

Ours: one SETPOINT frame through ``Device.handle`` plus one ``Device.tick``
(decode, servo lookup table, patterns, slew, actuator writes). Baseline, in
the same interpreter and run: the same frames through the same device, but
with the servo pulses computed by straightforward float inverse kinematics
of the five-bar on every frame (``ServoMap.solve`` with the same workspace
clamping the table was built with), which is what the table replaces.

Heap bytes per frame come from ``micropython.mem_total()`` (every byte the
heap hands out, also blocks freed at once) with the collector off;
our path is also run under ``micropython.heap_lock()``, where any allocation
raises MemoryError.
"""

from __future__ import annotations

import os
import subprocess

from cohaptics.emu.mp_port import emulator_paths, find_micropython

from .common import Row, speedup

# Runs under MicroPython. %(n)d frames per timed repeat, %(alloc)d for the
# allocation count. Prints "key value" lines.
SCRIPT = r"""
import gc
import time
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.fivebar import ServoMap, stroke_to_xy
from recyglide.hal_emu import EmuHal, MemFS

N = %(n)d
NA = %(alloc)d
REPEATS = %(repeats)d
COUNT_ALLOC = %(count_alloc)d


class FloatIKServoMap(ServoMap):
    # The baseline: exact float IK per frame instead of the table; native
    # like the method it replaces, so only the kinematics differ.
    @micropython.native
    def pulses(self, pos, depth, out):
        flag = 0
        if pos < 0 or pos > P.POS_MAX or depth < 0 or depth > P.DEPTH_MAX:
            flag = P.FLAG_CLAMPED
            pos = min(max(pos, 0), P.POS_MAX)
            depth = min(max(depth, 0), P.DEPTH_MAX)
        x, y = stroke_to_xy(pos / 100.0, depth / 10.0, self.geom)
        p1, p2, c = self._solve_clamped(x, y)[:3]
        out[0] = p1
        out[1] = p2
        return P.FLAG_CLAMPED if c else flag


frames = [bytearray(P.encode_setpoint(i & 0xFF, (i * 37) %% (P.POS_MAX + 1), i %% (P.DEPTH_MAX + 1),
                                      (P.SLOT_NEAR, P.SLOT_CRITICAL, P.VIB_KEEP)[i %% 3])) for i in range(256)]


def make(float_ik):
    hal = EmuHal(trace_capacity=16)
    dev = Device(hal, MemFS())
    if float_ik:
        dev.servos = FloatIKServoMap(dev.cfg)
    return hal, dev


def run(hal, dev, n):
    for i in range(n):
        dev.handle(frames[i & 0xFF], 6)
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0


def best_us(hal, dev):
    run(hal, dev, 200)
    best = None
    for rep in range(REPEATS):
        t0 = time.ticks_us()
        run(hal, dev, N)
        dt = time.ticks_diff(time.ticks_us(), t0)
        best = dt if best is None or dt < best else best
    return best / N


def alloc_bytes(hal, dev):
    # mem_total counts every byte the heap hands out, also blocks freed
    # again at once (the per-call frames of big bytecode functions).
    gc.collect()
    gc.disable()
    a0 = micropython.mem_total()
    run(hal, dev, NA)
    a1 = micropython.mem_total()
    gc.enable()
    gc.collect()
    return (a1 - a0) / NA


def max_pulse_diff():
    # Both paths must command the same servos (table vs exact IK).
    ha, da = make(False)
    hb, db = make(True)
    worst = 0
    for f in frames:
        da.handle(f, 6)
        db.handle(f, 6)
        for s in (0, 1):
            d = abs(da.target[s] - db.target[s])
            worst = d if d > worst else worst
    return worst


def kin_us(servos):
    # The servo kinematics alone, over the same setpoints.
    out = [0, 0]
    args = [(f[2] | (f[3] << 8), f[4]) for f in frames]
    best = None
    for rep in range(REPEATS):
        t0 = time.ticks_us()
        for i in range(N):
            a = args[i & 0xFF]
            servos.pulses(a[0], a[1], out)
        dt = time.ticks_diff(time.ticks_us(), t0)
        best = dt if best is None or dt < best else best
    return best / N


def locked(hal, dev):
    micropython.heap_lock()
    try:
        run(hal, dev, NA)
        ok = 1
    except MemoryError:
        ok = 0
    micropython.heap_unlock()
    return ok


hal, dev = make(False)
if COUNT_ALLOC:
    fhal, fdev = make(True)
    gc.collect()
    print("ours_alloc", alloc_bytes(hal, dev))
    print("float_alloc", alloc_bytes(fhal, fdev))
    print("heap_lock_ok", locked(hal, dev))
    print("heap_lock_float_ok", locked(fhal, fdev))
    print("max_pulse_diff_ns", max_pulse_diff())
else:
    gc.collect()
    print("ours_us", best_us(hal, dev))
    fhal, fdev = make(True)  # its table build leaves the heap full of garbage
    print("ours_fragmented_us", best_us(hal, dev))
    gc.collect()
    print("float_us", best_us(fhal, fdev))
    print("kin_lut_us", kin_us(dev.servos))
    print("kin_float_us", kin_us(fdev.servos))
"""


def _run(code: str, heap: list[str]) -> dict:
    exe = find_micropython()
    env = dict(os.environ, MICROPYPATH=os.pathsep.join(emulator_paths(exe)))
    res = subprocess.run([exe] + heap + ["-c", code], capture_output=True, text=True,
                         env=env, timeout=600)
    if res.returncode != 0:
        tail = (res.stdout + res.stderr).strip().splitlines()
        raise RuntimeError("firmware benchmark failed under MicroPython: " + (tail[-1] if tail else "no output"))
    return {k: float(v) for k, v in (ln.split() for ln in res.stdout.splitlines() if ln.strip())}


def measure(frames: int = 20000, alloc_frames: int = 2000, repeats: int = 5) -> dict:
    """Timing runs in the port's default heap; counting allocations with the
    collector off needs room for the float path's garbage, so that runs in
    a second process with a bigger heap."""
    args = {"n": frames, "alloc": alloc_frames, "repeats": repeats}
    out = _run(SCRIPT % dict(args, count_alloc=0), [])
    out.update(_run(SCRIPT % dict(args, count_alloc=1), ["-X", "heapsize=64M"]))
    return out


def rows(quick: bool = False) -> list[Row]:
    m = measure(frames=500, alloc_frames=200, repeats=2) if quick else measure()
    ratio = speedup(m["float_us"], m["ours_us"])
    zero = m["ours_alloc"] == 0 and m["heap_lock_ok"] == 1
    return [
        Row(1, "firmware 100 Hz path (MicroPython)", m["ours_us"], "us/frame", m["float_us"],
            "same frames with float five-bar IK per frame", ratio, ">= 10x faster",
            ratio is not None and ratio >= 10.0,
            "handle(SETPOINT) + tick, best of repeats; servo targets of the two paths differ by at most "
            "%d ns of pulse (table interpolation). Both timed after gc.collect(); right after a table build "
            "left the heap full of garbage our path took %.2f us/frame (its functions are native code, so no "
            "per-call frame comes from the heap)" % (m["max_pulse_diff_ns"], m["ours_fragmented_us"])),
        Row(1, "servo kinematics alone (MicroPython)", m["kin_lut_us"], "us/frame", m["kin_float_us"],
            "float five-bar IK with workspace checks", speedup(m["kin_float_us"], m["kin_lut_us"]), "-", None,
            "ServoMap.pulses (integer table) vs the same call doing exact IK: the part of row 1 the table replaces"),
        Row(1, "firmware heap per frame (MicroPython)", m["ours_alloc"], "B/frame", m["float_alloc"],
            "float IK path", None, "0 B/frame", zero,
            "micropython.mem_total() delta (every byte handed out, also frames freed at return); our path also "
            "ran %s under micropython.heap_lock() "
            "(the float path %s)" % ("clean" if m["heap_lock_ok"] else "into MemoryError",
                                     "raised MemoryError there" if not m["heap_lock_float_ok"] else "did not allocate")),
    ]
