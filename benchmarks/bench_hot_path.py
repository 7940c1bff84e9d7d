"""Per-frame time of the firmware's 100 Hz path (SETPOINT handled + one tick)
under the MicroPython unix port, against a baseline measured in the same run
(the bare setpoint decode). Prints microseconds and the ratio.

    python benchmarks/bench_hot_path.py [frames]
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = r"""
import time
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
N = %d
hal = EmuHal(trace_capacity=16)
dev = Device(hal, MemFS())
frames = [bytearray(P.encode_setpoint(i & 0xFF, (i * 37) %% 7501, i %% 41, (P.SLOT_NEAR, P.SLOT_CRITICAL, P.VIB_KEEP)[i %% 3])) for i in range(256)]
out = [0, 0, 0, 0]
def baseline(n):
    for i in range(n):
        P.decode_setpoint_into(frames[i & 0xFF], 6, out)
def hot(n):
    for i in range(n):
        dev.handle(frames[i & 0xFF], 6)
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0
for fn in (baseline, hot):
    fn(200)
    best = None
    for rep in range(5):
        t0 = time.ticks_us()
        fn(N)
        dt = time.ticks_diff(time.ticks_us(), t0)
        best = dt if best is None or dt < best else best
    print(fn.__name__, best / N)
"""


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    exe = str(Path(sys.executable).parent / "micropython")
    env = dict(os.environ, MICROPYPATH=os.pathsep.join([str(ROOT / "firmware"), str(ROOT / "protocol")]))
    out = subprocess.run([exe, "-c", SCRIPT % n], capture_output=True, text=True, env=env, check=True).stdout
    res = dict((line.split()[0], float(line.split()[1])) for line in out.split("\n") if line.strip())
    print("MicroPython unix port, %d frames, best of 5" % n)
    print("baseline (setpoint decode only): %.2f us/frame" % res["baseline"])
    print("100 Hz path (handle SETPOINT + tick): %.2f us/frame" % res["hot"])
    print("ratio hot/baseline: %.1fx; budget at 100 Hz is 10000 us/frame" % (res["hot"] / res["baseline"]))


if __name__ == "__main__":
    main()
