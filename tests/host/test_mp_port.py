"""The bytecode fallback for MicroPython ports without a native emitter
(cohaptics.emu.mp_port): the staged copy has no native decorator left,
keeps every line number, and runs the firmware's hot path under the port."""

import os
import subprocess
import sys
from pathlib import Path

import cohaptics_protocol as P
from cohaptics.emu.mp_port import (NATIVE_DECORATOR, emulator_paths, find_micropython, firmware_paths,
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


def test_bytecode_copy_has_no_native_code_and_runs_the_hot_path(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # not the user's cache
    exe = find_micropython()
    fw, proto = emulator_paths(exe, force_bytecode=True)
    assert (fw, proto) != firmware_paths()
    staged = sorted(Path(fw).rglob("*.py"))
    src_fw, src_proto = firmware_paths()
    assert {p.name for p in staged} == ({p.name for p in (Path(src_fw) / "recyglide").glob("*.py")}
                                        | {"cohaptics_protocol_core.py", "cohaptics_protocol.py"})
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


def test_stage_lives_in_a_private_per_user_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    fw, _ = emulator_paths(find_micropython(), force_bytecode=True)
    stage = Path(fw)
    assert stage.parent == tmp_path / "cache" / "cohaptics"
    assert not stage.stat().st_mode & 0o077 and not stage.parent.stat().st_mode & 0o077
    assert emulator_paths(find_micropython(), force_bytecode=True)[0] == fw  # reused


def test_a_stage_others_could_write_is_never_run(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    fw, _ = emulator_paths(find_micropython(), force_bytecode=True)
    stage = Path(fw)
    planted = stage / "recyglide" / "device.py"
    planted.write_text("raise SystemExit('planted code ran')\n")
    stage.chmod(0o777)  # as if someone else could have written it
    fw2, _ = emulator_paths(find_micropython(), force_bytecode=True)
    assert "planted" not in (Path(fw2) / "recyglide" / "device.py").read_text()
    assert not Path(fw2).stat().st_mode & 0o022


def test_a_source_change_gives_a_new_stage(tmp_path, monkeypatch):
    import cohaptics.emu.mp_port as mp

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    src = tmp_path / "src.py"
    src.write_text("@micropython.native\ndef f():\n    return 1\n")
    real = mp._sources
    monkeypatch.setattr(mp, "_sources", lambda: real() + [("extra.py", src)])
    first = mp.emulator_paths(find_micropython(), force_bytecode=True)[0]
    src.write_text("@micropython.native\ndef f():\n    return 2\n")
    second = mp.emulator_paths(find_micropython(), force_bytecode=True)[0]
    assert first != second and "return 2" in (Path(second) / "extra.py").read_text()
