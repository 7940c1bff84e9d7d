# LUT build time and ServoMap.pulses() cost. Runs under CPython and the
# MicroPython unix port:
#   .venv/bin/python benchmarks/bench_fivebar.py
#   MICROPYPATH=firmware:protocol .venv/bin/micropython benchmarks/bench_fivebar.py
import time
from array import array

import cohaptics_protocol as P
from recyglide.fivebar import ServoMap

try:
    _now = time.ticks_us
    _diff = time.ticks_diff
except AttributeError:  # CPython

    def _now():
        return time.perf_counter_ns() // 1000

    def _diff(a, b):
        return a - b


def bench_build(cfg, name):
    t = _now()
    sm = ServoMap(cfg)
    print("build %-22s %8d us  (clamped nodes %d)" % (name, _diff(_now(), t), sm.clamped_nodes))
    return sm


def bench_pulses(sm, n):
    out = array("i", [0, 0])
    t = _now()
    for k in range(n):
        sm.pulses(k % 7501, k % 41, out)
    us = _diff(_now(), t)
    print("pulses() x %d: %d us total, %.2f us/call" % (n, us, us / n))


def main():
    sm = bench_build({}, "default")
    bench_build({P.CFG_S1_PULSE_MIN: 1200, P.CFG_S1_PULSE_MAX: 1700}, "narrow servo 1")
    bench_build({P.CFG_CONTACT_Y: 200000}, "stroke out of reach")
    bench_pulses(sm, 20000)


main()
