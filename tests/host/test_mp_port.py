"""The bytecode fallback for MicroPython ports without a native emitter
(cohaptics.device.mp_port): the staged copy has no native decorator left,
keeps every line number, and runs the firmware's hot path under the port."""

import os
import subprocess
import sys
from pathlib import Path

import cohaptics_protocol as P
from cohaptics.device.mp_port import (NATIVE_DECORATOR, emulator_paths, find_micropython, firmware_paths,
                                      has_native_emitter, strip_native)


def test_strip_native_keeps_line_numbers_and_indentation():
    src = "import micropython\n\n@micropython.native\ndef f():\n    return 1\n\nclass A:\n    @micropython.native\n    def g(self):\n        pass\n"
    out = strip_native(src)
    assert NATIVE_DECORATOR not in out
    assert out.count("\n") == src.count("\n")
    assert "    # micropython.native (no native emitter)" in out.split("\n")
    compile(out, "x.py", "exec")


def test_sources_are_used_when_the_port_has_the_emitter():
    exe = find_micropython()
    if has_native_emitter(exe):
        assert emulator_paths(exe) == firmware_paths()


def test_bytecode_copy_has_no_native_code_and_runs_the_hot_path(tmp_path):
    exe = find_micropython()
    fw, proto = emulator_paths(exe, force_bytecode=True)
    assert (fw, proto) != firmware_paths()
    staged = sorted(Path(fw).rglob("*.py"))
    src_fw, src_proto = firmware_paths()
    assert {p.name for p in staged} == ({p.name for p in (Path(src_fw) / "recyglide").glob("*.py")}
                                        | {"cohaptics_protocol.py"})
    for p in staged:
        assert NATIVE_DECORATOR not in [ln.strip() for ln in p.read_text().split("\n")]
        # mpy-cross without -march refuses native code: these compile.
        out = subprocess.run([sys.executable, "-m", "mpy_cross", "-o", str(tmp_path / "x.mpy"), str(p)],
                             capture_output=True, text=True)
        assert out.returncode == 0, (p, out.stderr)
    frame = list(P.encode_setpoint(3, 2500, 10, P.SLOT_NEAR))
    script = (
        "from recyglide.device import Device\n"
        "from recyglide.hal_emu import EmuHal, MemFS\n"
        "hal = EmuHal(trace_capacity=64)\n"
        "dev = Device(hal, MemFS())\n"
        "print(dev.handle(bytearray(%r), 6))\n"
        "hal.now += 10\n"
        "dev.tick(hal.now)\n"
        "print(dev.position, dev.state)\n" % frame
    )
    env = dict(os.environ, MICROPYPATH=os.pathsep.join([fw, proto]))
    out = subprocess.run([exe, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.split() == ["None", "2500", str(P.STATE_ACTIVE)]
