"""Row 1: the firmware's 100 Hz path under the MicroPython unix port.

Ours: one SETPOINT frame through ``Device.handle`` plus one ``Device.tick``
(decode, servo lookup table, patterns, slew, actuator writes). Baseline, in
the same interpreter and run: the same frames through the same device with
the servo pulses from a single-pass native float inverse kinematics of the
five-bar on every frame (``FastFloatIK`` below: the linkage pose once, the
transmission-angle cosines compared directly, each servo's pulse computed
once). Before timing, the script checks that it commands bit-identical
pulses to the firmware's own float IK (``ServoMap._solve_clamped``) at
every workspace point of the frames' grid. The older, two-pass float IK
(``ServoMap._solve_clamped`` per frame) stays as an extra, labelled row.

Heap bytes per frame come from ``micropython.mem_total()`` (every byte the
heap hands out, also blocks freed at once) with the collector off;
our path is also run under ``micropython.heap_lock()``, where any allocation
raises MemoryError.
"""

from __future__ import annotations

import os
import subprocess

from cohaptics.emu.mp_port import emulator_paths, find_micropython

from .common import Row, median, speedup

# Shared by the timing and the instruction-count scripts: the frames, the
# three servo paths, the device factory and the frame loop.
PRELUDE = r"""
import gc
import math
import time
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.fivebar import ServoMap, stroke_to_xy
from recyglide.grid import DEPTH_BOTTOM, DEPTH_TOP
from recyglide.hal_emu import EmuHal, MemFS

POS_STEP = 37  # the frames' stroke grid: 203 x 41 = 8,323 workspace points


class FloatIKServoMap(ServoMap):
    # The old baseline: the firmware's own float IK per lookup (pose twice,
    # acos then cos of the same values, bisection clamp). The table's
    # units: position and depth in 0.01 mm, depth < 0 lifted.
    @micropython.native
    def pulses(self, pos, depth, out):
        flag = 0
        if pos < 0 or pos > P.POS_MAX or depth < DEPTH_TOP or depth > DEPTH_BOTTOM:
            flag = P.FLAG_CLAMPED
            pos = min(max(pos, 0), P.POS_MAX)
            depth = min(max(depth, DEPTH_TOP), DEPTH_BOTTOM)
        return self.exact(stroke_to_xy(pos / 100.0, depth / 100.0, self.geom), out, flag)

    @micropython.native
    def exact(self, xy, out, flag):
        p1, p2, c = self._solve_clamped(xy[0], xy[1])[:3]
        out[0] = p1
        out[1] = p2
        return P.FLAG_CLAMPED if c else flag


class FastFloatIK(FloatIKServoMap):
    # The baseline: one pass of float IK, the same arithmetic as the
    # firmware's (bit-identical, checked), without recomputing the pose or
    # taking acos then cos; outside the workspace it clamps as the table did.
    def __init__(self, cfg=None):
        self.e = [0.0, 0.0, 0.0, 0.0]  # the two elbows (the build's last step already looks up home)
        super().__init__(cfg)

    @micropython.native
    def leg(self, bx, x, y, side, e, k):
        # Elbow of the leg on axis (bx, 0) into e[k], e[k + 1]; 0 if out of
        # reach. The arithmetic of fivebar._elbow, operation for operation.
        g = self.geom
        l1 = g.l1
        l2 = g.l2
        dx = x - bx
        r2 = dx * dx + y * y
        if not (r2 > 0.0):
            return 0
        r = math.sqrt(r2)
        if r > l1 + l2 or r < abs(l1 - l2):
            return 0
        a = (l1 * l1 - l2 * l2 + r2) / (2.0 * r)
        h2 = l1 * l1 - a * a
        h = math.sqrt(h2) if h2 > 0.0 else 0.0
        ux = dx / r
        uy = y / r
        e[k] = bx + a * ux - side * h * uy
        e[k + 1] = a * uy + side * h * ux
        return 1

    @micropython.native
    def direct(self, x, y, out):
        g = self.geom
        b = 0.5 * g.sep
        l1 = g.l1
        l2 = g.l2
        e = self.e
        if not (self.leg(-b, x, y, 1.0, e, 0) and self.leg(b, x, y, -1.0, e, 2)):
            return 0
        e1x = e[0]
        e1y = e[1]
        e2x = e[2]
        e2y = e[3]
        ex = e2x - e1x
        ey = e2y - e1y
        if not (ex * ex + ey * ey > 1e-12):
            return 0
        if not (ex * (y - e1y) - ey * (x - e1x) > 0.0):
            return 0
        cm = self._cos_mu
        c = ((e1x + b) * (x - e1x) + e1y * (y - e1y)) / (l1 * l2)
        c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
        if not (-cm <= c <= cm):
            return 0
        c = ((e2x - b) * (x - e2x) + e2y * (y - e2y)) / (l1 * l2)
        c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
        if not (-cm <= c <= cm):
            return 0
        cgm = self._cos_gamma
        c = ((e1x - x) * (e2x - x) + (e1y - y) * (e2y - y)) / (l2 * l2)
        c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
        if not (-cgm <= c <= cgm):
            return 0
        th1 = math.atan2(e1y, e1x + b)
        if th1 < 0.0:
            th1 += 2.0 * math.pi
        s1 = self.s1
        s2 = self.s2
        r1 = s1.raw_ns(th1)
        r2 = s2.raw_ns(math.atan2(e2y, e2x - b))
        if not (s1.lo_ns <= r1 <= s1.hi_ns and s2.lo_ns <= r2 <= s2.hi_ns):
            return 0
        out[0] = int(math.floor(r1 + 0.5))
        out[1] = int(math.floor(r2 + 0.5))
        return 1

    @micropython.native
    def exact(self, xy, out, flag):
        if self.direct(xy[0], xy[1], out):
            return flag
        return FloatIKServoMap.exact(self, xy, out, flag)


KINDS = {"ours": None, "fast": FastFloatIK, "float": FloatIKServoMap}
frames = [bytearray(P.encode_setpoint(i & 0xFF, (i * POS_STEP) %% (P.POS_MAX + 1), i %% (P.DEPTH_MAX + 1),
                                      (P.SLOT_NEAR, P.SLOT_CRITICAL, P.VIB_KEEP)[i %% 3])) for i in range(256)]


def make(kind):
    hal = EmuHal(trace_capacity=16)
    dev = Device(hal, MemFS())
    if KINDS[kind] is not None:
        dev.servos = KINDS[kind](dev.cfg)
    return hal, dev


def run(hal, dev, n):
    for i in range(n):
        dev.handle(frames[i & 0xFF], 6)
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0


def locked(hal, dev, n):
    # 1 if n frames ran under heap_lock without allocating. handle() answers
    # a MemoryError inside it with INTERNAL instead of raising (a full heap
    # must not kill the link), so its count is checked as well as the raise.
    before = dev.internal_errors
    micropython.heap_lock()
    try:
        run(hal, dev, n)
        ok = 1
    except MemoryError:
        ok = 0
    micropython.heap_unlock()
    return ok if dev.internal_errors == before else 0


def writes(hal, n):
    # The four actuator writes of a tick alone (the frame's floor).
    for i in range(n):
        hal.motor(0, i & 63)
        hal.motor(1, i & 31)
        hal.servo(0, 1500000 + i)
        hal.servo(1, 1400000 + i)
        hal.n = 0
"""

# Wall time and heap. %(n)d frames per timed repeat, %(alloc)d for the
# allocation count. Prints "key value ..." lines.
SCRIPT = PRELUDE + r"""
N = %(n)d
NA = %(alloc)d
REPEATS = %(repeats)d
COUNT_ALLOC = %(count_alloc)d


def reps_us(fns):
    # name -> us per call of every repeat; one repeat of each in turn, so a
    # burst of load elsewhere falls on all of them alike.
    out = {}
    for k in fns:
        fns[k](200)
        out[k] = []
    for rep in range(REPEATS):
        for k in fns:
            t0 = time.ticks_us()
            fns[k](N)
            out[k].append(time.ticks_diff(time.ticks_us(), t0) / N)
    return out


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


def identical():
    # The fast baseline must command exactly the firmware's float IK at
    # every point of the grid: (points, points that differ, points clamped).
    sm = FastFloatIK({})
    out = [0, 0]
    bad = clamped = n = 0
    for pos in range(0, P.POS_MAX + 1, POS_STEP):
        for depth in range(P.DEPTH_MAX + 1):
            n += 1
            x, y = stroke_to_xy(pos / 100.0, depth / 10.0, sm.geom)
            p1, p2, c = sm._solve_clamped(x, y)[:3]
            clamped += 1 if c else 0
            sm.pulses(pos, depth * 10, out)  # the table's depth unit: 0.01 mm
            bad += 0 if (out[0] == p1 and out[1] == p2) else 1
    return n, bad, clamped


def max_pulse_diff(kind):
    # Table vs exact IK: how far the table's interpolation is off.
    ha, da = make("ours")
    hb, db = make(kind)
    worst = 0
    for f in frames:
        da.handle(f, 6)
        db.handle(f, 6)
        for s in (0, 1):
            d = abs(da.target[s] - db.target[s])
            worst = d if d > worst else worst
    return worst


def kin_loop(servos):
    # The servo kinematics alone, over the same setpoints.
    out = [0, 0]
    args = [(f[2] | (f[3] << 8), f[4] * 10) for f in frames]

    def go(n):
        for i in range(n):
            a = args[i & 0xFF]
            servos.pulses(a[0], a[1], out)

    return go




def show(key, xs):
    print(key, " ".join(str(x) for x in xs))


devs = {}
if COUNT_ALLOC:
    for k in KINDS:
        devs[k] = make(k)
    gc.collect()
    for k in KINDS:
        show(k + "_alloc", [alloc_bytes(*devs[k])])
    show("ours_heap_lock_ok", [locked(devs["ours"][0], devs["ours"][1], NA)])
    show("identical", identical())
    show("max_pulse_diff_ns", [max_pulse_diff("fast")])
else:
    gc.collect()
    hal, dev = make("ours")
    for k in ("fast", "float"):
        devs[k] = make(k)  # their table builds leave the heap full of garbage
    show("ours_fragmented_us", reps_us({"x": lambda n: run(hal, dev, n)})["x"])
    gc.collect()
    fns = {"ours": lambda n: run(hal, dev, n), "writes": lambda n: writes(hal, n), "kin_ours": kin_loop(dev.servos)}
    for k in ("fast", "float"):
        fns[k] = lambda n, hd=devs[k]: run(hd[0], hd[1], n)
        fns["kin_" + k] = kin_loop(devs[k][1].servos)
    for k, xs in reps_us(fns).items():
        show(k + "_us", xs)
"""

# Instruction counts: one path, %(n)d frames after its start-up (device
# built, 50 frames of warm-up); run again with 0 frames, the difference is
# the frames' own.
IR_SCRIPT = PRELUDE + r"""
WHAT = "%(what)s"
hal, dev = make("ours" if WHAT == "writes" else WHAT)
run(hal, dev, 50)
writes(hal, 50)
gc.collect()
if WHAT == "writes":
    writes(hal, %(n)d)
else:
    run(hal, dev, %(n)d)
"""


def _env(exe: str) -> dict:
    return dict(os.environ, MICROPYPATH=os.pathsep.join(emulator_paths(exe)))


def _run(code: str, heap: list[str]) -> dict:
    exe = find_micropython()
    res = subprocess.run([exe] + heap + ["-c", code], capture_output=True, text=True, env=_env(exe), timeout=900)
    if res.returncode != 0:
        tail = (res.stdout + res.stderr).strip().splitlines()
        raise RuntimeError("firmware benchmark failed under MicroPython: " + (tail[-1] if tail else "no output"))
    out = {}
    for ln in res.stdout.splitlines():
        if ln.strip():
            k, *vs = ln.split()
            out[k] = [float(v) for v in vs]
    return out


def measure(frames: int = 20000, alloc_frames: int = 2000, repeats: int = 7) -> dict:
    """Timing runs in the port's default heap; counting allocations with the
    collector off needs room for the float paths' garbage, so that runs in
    a second process with a bigger heap. Timings are lists (one per repeat)."""
    args = {"n": frames, "alloc": alloc_frames, "repeats": repeats}
    out = _run(SCRIPT % dict(args, count_alloc=0), [])
    out.update(_run(SCRIPT % dict(args, count_alloc=1), ["-X", "heapsize=64M"]))
    n, bad, _clamped = out["identical"]
    if bad:
        raise RuntimeError("the fast float IK baseline differs from the firmware's float IK at %d of %d points"
                           % (bad, n))
    return out


def _wall(what: str, ours: list, base: list, base_what: str, target: str, need: float | None,
          note: str) -> Row:
    ratio = speedup(median(base), median(ours))
    met = None if need is None or ratio is None else ratio >= need
    return Row(1, what, median(ours), "us/frame", median(base), base_what, ratio, target, met, note,
               ours_min=min(ours), baseline_min=min(base))


def rows(quick: bool = False) -> list[Row]:
    m = measure(frames=500, alloc_frames=200, repeats=3) if quick else measure()
    n, _, clamped = m["identical"]
    zero = m["ours_alloc"][0] == 0 and m["ours_heap_lock_ok"][0] == 1
    fast_what = "single-pass native float IK per frame (bit-identical to the firmware's float IK)"
    ours = m["ours_us"]
    writes_share = median(m["writes_us"]) / median(ours) * 100
    return [
        _wall("firmware 100 Hz path (MicroPython)", ours, m["fast_us"], fast_what, ">= 3x the fast float IK", 3.0,
              "handle(SETPOINT) + tick, median (min) of %d repeats, every path's repeat in turn; the baseline commanded bit-identical pulses to "
              "the firmware's float IK at all %d grid points (%d clamped); the table's interpolation is off by at "
              "most %d ns of pulse; right after a table build left the heap full of garbage our path took %.2f "
              "us/frame; floor: the four actuator writes alone take %.2f us, %.0f %% of our frame"
              % (len(ours), n, clamped, m["max_pulse_diff_ns"][0], median(m["ours_fragmented_us"]),
                 median(m["writes_us"]), writes_share)),
        _wall("firmware 100 Hz path vs old float IK (MicroPython)", ours, m["float_us"],
              "the firmware's own two-pass float IK per frame (ServoMap._solve_clamped)", "-", None,
              "the baseline before issue 15: pose computed twice, acos then cos of the same values"),
        _wall("servo kinematics alone (MicroPython)", m["kin_ours_us"], m["kin_fast_us"], fast_what, "-", None,
              "ServoMap.pulses (integer table) vs the fast float IK call: the part of row 1 the table replaces "
              "(old float IK: %.2f us)" % median(m["kin_float_us"])),
        Row(1, "firmware heap per frame (MicroPython)", m["ours_alloc"][0], "B/frame", m["fast_alloc"][0],
            "fast float IK path", None, "0 B/frame", zero,
            "micropython.mem_total() delta (every byte handed out, also frames freed at return); old float IK "
            "%.0f B/frame; our path ran %s under micropython.heap_lock()"
            % (m["float_alloc"][0], "clean" if m["ours_heap_lock_ok"][0] else "into MemoryError")),
    ]


def ir_cmd(what: str, frames: int) -> tuple[list[str], dict]:
    """The MicroPython command (and environment) that runs ``frames``
    frames of one path after the common start-up, for callgrind."""
    exe = find_micropython()
    return [exe, "-X", "heapsize=64M", "-c", IR_SCRIPT % {"what": what, "n": frames}], _env(exe)
