"""Row 1 (footprint): what the firmware leaves of the heap after boot, and
the bytes ``cohaptics flash`` ships to the board.

Heap: under the MicroPython unix port with a fixed heap, import what
``main.py`` / ``app.main`` import and construct ``Device`` with a provisioned
secret, on the emulated hardware layer, then ``gc.collect(); gc.mem_free()``.
Baseline, in the same run: the same boot with the whole host protocol
module (``cohaptics_protocol``: the device core plus the host extras) also
imported, which is what the board loaded before issue 13 §4.

Bytes: the files of the deployment plan (``cli/flash.firmware_sources``:
the recyglide board files, the protocol core and main.py) as sources and
as .mpy for the ESP32; baseline: the same list plus the host protocol
module. The unix port is 64-bit, so its object sizes are larger than an
ESP32's: the heap figures compare builds, they are not the board's numbers.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

from cohaptics.emu.mp_port import emulator_paths, find_micropython

from .common import Row, speedup

HEAP = "256K"  # fits the boot with room to spare; an ESP32 without PSRAM has ~110-160 KB

# Runs under MicroPython; %(extras)s is "import cohaptics_protocol" for the baseline.
SCRIPT = r"""
import gc
gc.collect()
free0 = gc.mem_free()
%(extras)s
from recyglide import app, auth, config
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.link_serial import SerialLink
dev = Device(EmuHal(trace_capacity=16), MemFS(), secret=(b"\xc0\xff\xee\x01", bytes(range(32))))
gc.collect()
print("free", gc.mem_free())
print("used", free0 - gc.mem_free())
"""


def _boot(extras: bool) -> dict:
    exe = find_micropython()
    env = dict(os.environ, MICROPYPATH=os.pathsep.join(emulator_paths(exe)))
    code = SCRIPT % {"extras": "import cohaptics_protocol" if extras else ""}
    res = subprocess.run([exe, "-X", "heapsize=" + HEAP, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    if res.returncode != 0:
        tail = (res.stdout + res.stderr).strip().splitlines()
        raise RuntimeError("boot benchmark failed under MicroPython: " + (tail[-1] if tail else "no output"))
    return {k: int(v) for k, v in (ln.split() for ln in res.stdout.splitlines() if ln.strip())}


def shipped_files() -> tuple[list[str], list[str]]:
    """(the deployment plan's files, the same plus the host protocol module)."""
    import cohaptics_protocol

    from cohaptics.cli.flash import firmware_sources

    pkg, files, proto, main_py = firmware_sources()
    ours = [os.path.join(pkg, f) for f in files] + [proto, main_py]
    host = os.path.abspath(cohaptics_protocol.__file__)
    return ours, ours + ([] if host in map(os.path.abspath, ours) else [host])


def mpy_bytes(paths: list[str]) -> int:
    """Total size of the files compiled by mpy-cross for the ESP32."""
    from cohaptics.cli.flash import DEFAULT_MARCH

    total = 0
    with tempfile.TemporaryDirectory() as d:
        for k, p in enumerate(paths):
            out = os.path.join(d, "%d.mpy" % k)
            subprocess.run([sys.executable, "-m", "mpy_cross", "-march=" + DEFAULT_MARCH, "-o", out, p],
                           check=True, capture_output=True, timeout=120)
            total += os.path.getsize(out)
    return total


def measure() -> dict:
    ours, base = shipped_files()
    m = {"py_bytes": sum(os.path.getsize(p) for p in ours), "py_bytes_base": sum(os.path.getsize(p) for p in base),
         "mpy_bytes": mpy_bytes(ours), "mpy_bytes_base": mpy_bytes(base)}
    b = _boot(False)
    bb = _boot(True)
    m.update(free=b["free"], used=b["used"], free_base=bb["free"], used_base=bb["used"])
    return m


def rows(quick: bool = False) -> list[Row]:
    """Deterministic figures: quick and full runs measure the same thing."""
    m = measure()
    free_ratio = m["free"] / m["free_base"] if m["free_base"] > 0 else None
    return [
        Row(1, "firmware free heap after boot (MicroPython, %s heap)" % HEAP, m["free"], "B", m["free_base"],
            "same boot with the whole host protocol module loaded", free_ratio, "higher is better",
            None if free_ratio is None else free_ratio >= 1.0,
            "gc.mem_free() after importing app/auth/config/device/link_serial and constructing Device "
            "(secret provisioned) on EmuHal, gc.collect() first; the boot itself used %d B "
            "(baseline %d B); 64-bit unix port" % (m["used"], m["used_base"])),
        Row(1, "bytes shipped to the board (.mpy, ESP32)", m["mpy_bytes"], "B", m["mpy_bytes_base"],
            "same files plus the host protocol module", speedup(m["mpy_bytes_base"], m["mpy_bytes"]),
            "no larger than the baseline", m["mpy_bytes"] <= m["mpy_bytes_base"],
            "cohaptics flash's file list compiled by mpy-cross -march=xtensawin; as sources %d B "
            "(baseline %d B)" % (m["py_bytes"], m["py_bytes_base"])),
    ]
