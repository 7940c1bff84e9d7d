"""Installing the firmware the MicroPython way: ``package.json`` (mip) and
``firmware/manifest.py`` (freezing).

What is real: ``mpremote mip install`` (mpremote's own installer, as a
subprocess) drives a stand-in board over a real pty in raw-REPL mode: the
MicroPython unix port's REPL running in a directory that is the board's
flash (``tests/host/virtual_board.py``, the same stand-in ``cohaptics flash``
is tested on). The installed files are then imported and run under the unix
port. What is not: an ESP32, its flash filesystem and USB-serial chip; and
for the manifest, MicroPython's own build tool (``tools/manifestfile.py``
is not on PyPI): the manifest is executed with recording stand-ins for
``include``/``package``/``module``, and each frozen file is compiled with
mpy-cross for the ESP32, as freezing would.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from manifest_recorder import ManifestRecorder
from conftest import ROOT
from cohaptics.cli.flash import EMULATOR_ONLY, firmware_sources
from cohaptics.emu.mp_port import find_micropython, has_native_emitter, strip_native
from recyglide.device import FW_VERSION

PACKAGE_JSON = ROOT / "package.json"
MANIFEST = ROOT / "firmware" / "manifest.py"


def board_files():
    """{path on the board relative to the install root: source file} as
    `cohaptics flash` deploys them (main.py and the secret aside)."""
    pkg, files, proto, _ = firmware_sources()
    out = {"recyglide/" + f: Path(pkg) / f for f in files}
    out["cohaptics_protocol_core.py"] = Path(proto)
    return out


def test_package_json_lists_exactly_the_board_files_and_the_firmware_version():
    doc = json.loads(PACKAGE_JSON.read_text())
    assert set(doc) == {"urls", "deps", "version"}
    urls = dict(doc["urls"])
    assert len(urls) == len(doc["urls"])  # no target listed twice
    want = board_files()
    assert set(urls) == set(want), "package.json is stale: list every board file of cohaptics flash"
    for target, url in urls.items():
        assert (ROOT / url).resolve() == want[target].resolve()
    assert doc["deps"] == []  # the firmware needs nothing from micropython-lib
    assert doc["version"] == ".".join(str(v) for v in FW_VERSION)


def _mpremote(port, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mpremote", "connect", port, "resume", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_mpremote_mip_install_onto_a_stand_in_board_then_run_it(tmp_path):
    sys.path.insert(0, str(ROOT / "tests" / "host"))
    from virtual_board import VirtualBoard

    exe = find_micropython()
    board = VirtualBoard(tmp_path / "flash", exe)
    try:
        # --target: the unix port's default lib dir is the user's ~/.micropython/lib
        # (an ESP32's is /lib, where it goes without --target).
        proc = _mpremote(board.path, "mip", "install", "--target", "lib", str(PACKAGE_JSON))
    finally:
        board.close()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lib = tmp_path / "flash" / "lib"
    installed = {str(p.relative_to(lib)) for p in lib.rglob("*") if p.is_file()}
    assert installed == set(board_files())
    for rel, src in board_files().items():
        assert (lib / rel).read_bytes() == src.read_bytes(), rel
    _run_installed(exe, lib, tmp_path)


def _run_installed(exe, lib, tmp_path):
    """Import the installed firmware under the unix port (only the install
    on its path) and answer GET_CAPS with it, behind the emulated HAL."""
    if not has_native_emitter(exe):  # e.g. arm64: no @micropython.native, as mp_port stages it
        for p in lib.rglob("*.py"):
            p.write_text(strip_native(p.read_text()))
    hal_dir = tmp_path / "hal"
    hal_dir.mkdir()
    hal_dir.joinpath("emu_hal.py").write_text((ROOT / "firmware" / "recyglide" / "hal_emu.py").read_text())
    # The host side of the script (encoder, event decoder): the protocol's
    # host extras, which the board does not get; the firmware finds only lib.
    hal_dir.joinpath("cohaptics_protocol.py").write_text((ROOT / "protocol" / "cohaptics_protocol.py").read_text())
    script = (
        "import cohaptics_protocol as P\n"
        "from recyglide import app, auth, config, fivebar, link_serial, patterns\n"
        "from recyglide.device import Device\n"
        "import recyglide, emu_hal\n"
        "print(recyglide.__file__)\n"
        "dev = Device(emu_hal.EmuHal(), None)\n"
        "f = P.encode_command(P.OP_GET_CAPS, 5)\n"
        "ev = P.decode_event(bytes(dev.handle(f, len(f))))\n"
        "print(ev['event'], ev['fw_major'], ev['fw_minor'], ev['fw_patch'])\n"
    )
    env = dict(os.environ, MICROPYPATH=os.pathsep.join([str(lib), str(hal_dir)]))
    out = subprocess.run([exe, "-X", "heapsize=4M", "-c", script], capture_output=True, text=True, timeout=60,
                         env=env, cwd=str(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    where, caps = out.stdout.split("\n")[:2]
    assert where.startswith(str(lib))  # the installed copy ran, not the source tree
    assert caps == "caps %d %d %d" % tuple(FW_VERSION)


def test_manifest_freezes_the_board_files_but_not_main_or_the_secret(tmp_path):
    rec = ManifestRecorder().execute(MANIFEST)
    assert rec.includes == ["$(PORT_DIR)/boards/manifest.py"]  # the port's own modules stay in
    want = board_files()
    assert set(rec.frozen) == set(want)
    assert not any(n.endswith(EMULATOR_ONLY) or n in ("main.py", "secret.key") for n in rec.frozen)
    for name, src in rec.frozen.items():
        assert src.resolve() == want[name].resolve()
        out = subprocess.run([sys.executable, "-m", "mpy_cross", "-march=xtensawin", "-o",
                              str(tmp_path / "x.mpy"), str(src)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, name + ": " + out.stderr


def test_package_json_parses_under_micropython():
    # mip on a board parses it with MicroPython's json: no comments, no trailing commas.
    exe = find_micropython()
    out = subprocess.run([exe, "-c", "import json; d = json.load(open('package.json')); print(len(d['urls']))"],
                         capture_output=True, text=True, timeout=30, cwd=str(ROOT))
    assert out.returncode == 0 and int(out.stdout) == len(board_files()), out.stderr
