"""Every `cohaptics` device subcommand, run as a subprocess
(``python -m cohaptics ...``) against the emulated RecyGlide on a real
pseudo-terminal (firmware under the MicroPython unix port), plus the error
paths that must end in one line without a traceback.

`scan` (and `info` over BLE) use the fake bleak backend from
``fake_bleak_backend`` -- a stand-in, because no Bluetooth stack runs here.
`flash` runs end to end against ``virtual_board`` (the unix port's REPL on a
pty, then the deployed files booted with the emulated HAL).
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import cohaptics_protocol as P
from cohaptics.emu.pty import PtyEmulator, find_micropython
from cohaptics.device.serial_transport import open_port

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
HERE = Path(__file__).resolve().parent
SUBCOMMANDS = ("scan", "info", "pattern", "render", "emulate", "flash", "config")
FAKE_BLE = {"COHAPTICS_BLE_BACKEND": "fake_bleak_backend",
            "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}


def cli(*args, env=None, timeout=60):
    e = dict(os.environ)
    e.pop("COHAPTICS_DEVICE", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "cohaptics", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=e, cwd=str(ROOT))


def ok(proc):
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "Traceback" not in proc.stderr
    return proc.stdout


def one_line_error(proc, *words):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith("cohaptics ")
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def emu():
    with PtyEmulator("micropython") as e:
        yield e


@pytest.fixture
def dev(emu):
    return "serial:" + emu.path


@pytest.mark.parametrize("sub", SUBCOMMANDS)
def test_help_has_examples(sub):
    out = ok(cli(sub, "--help"))
    assert "examples:" in out and "cohaptics %s" % sub in out


@pytest.mark.parametrize("argv", [("pattern", "play"), ("pattern", "watch"), ("config", "set"), ("config", "get")])
def test_nested_help_has_examples(argv):
    assert "examples:" in ok(cli(*argv, "--help"))


def test_info_text_and_json(dev):
    out = ok(cli("info", "-d", dev))
    assert "firmware" in out and ("protocol    %d." % P.PROTO_MAJOR) in out and "link_timeout_ms" in out
    data = json.loads(ok(cli("info", "-d", dev, "--json")))
    assert data["capabilities"]["protocol"].startswith("%d." % P.PROTO_MAJOR)
    assert set(data["config"]) == {r[1] for r in P.CONFIG_KEYS}


def test_config_list_get_set_save(dev):
    assert "us_per_90deg" in ok(cli("config", "list"))
    assert ok(cli("config", "get", "-d", dev, "slew_deg_s")).strip() == "slew_deg_s=600"
    out = ok(cli("config", "set", "-d", dev, "slew_deg_s=450", "m1_threshold_pct=25", "--save"))
    assert "slew_deg_s=450" in out and "saved" in out
    assert "slew_deg_s=450" in ok(cli("config", "get", "-d", dev))
    assert "saved" in ok(cli("config", "save", "-d", dev))
    ok(cli("config", "set", "-d", dev, "slew_deg_s=600", "m1_threshold_pct=20", "--save"))


def test_pattern_list_play_watch_stop(dev):
    out = ok(cli("pattern", "list"))
    assert "double-pulse" in out and "heartbeat" in out
    out = ok(cli("pattern", "play", "pulse", "-d", dev, "--duration", "0.6"))
    assert "playing pulse" in out and "peak m1 100 %, m2 100 %" in out
    out = ok(cli("pattern", "play", "double-pulse", "-d", dev, "--scale", "50", "--duration", "0.8"))
    assert "peak m1 50 %, m2 50 %" in out
    # A file pattern: uploaded into a user slot, then played.
    out = ok(cli("pattern", "play", DATA / "pattern_ok.json", "-d", dev, "--slot", "12", "--loops", "1"))
    assert "sample (5 segments, 770 ms, in slot 12)" in out and "user-12" in out
    peak = int(re.search(r"peak m1 (\d+) %", out).group(1))
    assert peak >= 50  # the 0->100 ramp was felt (sampled at 20 Hz)
    out = ok(cli("pattern", "play", DATA / "ahap_transient.ahap", "-d", dev, "--duration", "0.5"))
    assert "playing ahap_transient" in out
    assert "status events" in ok(cli("pattern", "watch", "-d", dev, "--duration", "0.4"))
    assert "stopped" in ok(cli("pattern", "stop", "-d", dev))


def test_render_distance_and_sweep(dev):
    out = ok(cli("render", "-d", dev, "--distance", "0.25", "--hold", "0.2"))
    row = out.splitlines()[-1]
    assert "pos 56.25" in row and "near" in row and "active" in row and "m1  40%" in row
    out = ok(cli("render", "-d", dev, "--sweep", "0.45:0.05:0.1", "--step-time", "0.1"))
    rows = out.splitlines()[1:]
    assert len(rows) == 5
    assert "slide" in rows[0] and "critical" in rows[-1] and "m1  70% m2  70%" in rows[-1]
    out = ok(cli("render", "-d", dev, "--distance", "0.1", "--experiment1", "4", "--hold", "0.1"))
    assert "pos 37.50" in out and "slide" in out.splitlines()[-1]


@pytest.mark.parametrize("flag", [[], ["--micropython"]], ids=["cpython", "micropython"])
def test_emulate_serves_a_pty_until_ctrl_c(flag):
    e = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "cohaptics", "emulate", *flag], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=e, cwd=str(ROOT))
    try:
        path = None
        end = time.monotonic() + 30
        while time.monotonic() < end and path is None:
            line = proc.stdout.readline()
            if line.startswith("/dev/"):
                path = line.strip()
        assert path, proc.stderr.read() if proc.poll() is not None else "no path printed"
        # A second terminal drives it.
        out = ok(cli("pattern", "play", "pulse", "-d", "serial:" + path, "--duration", "0.5"))
        assert "peak m1 100 %" in out
        assert "pos 18.75" in ok(cli("render", "-d", "serial:" + path, "--distance", "0.35", "--hold", "0.1"))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 130  # 128 + SIGINT, as every command exits on Ctrl-C
        assert not os.path.exists(path) or path not in os.listdir("/dev/pts")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_flash_dry_run_prints_the_mpremote_commands():
    out = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--compile", "--serial-link"))
    assert "-m mpremote connect /dev/ttyUSB7 resume exec" in out
    assert "fs cp" in out and ":recyglide/" in out and ":main.py" in out and "touch :serial_link" in out
    assert out.count("-m mpy_cross") >= 5 and "device.mpy" in out and "+ reset" in out
    assert out.count("-m mpy_cross -march=xtensawin ") == out.count("-m mpy_cross")  # ESP32 native code
    out_c3 = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--compile", "--march", "rv32imc"))
    assert out_c3.count("-march=rv32imc") == out_c3.count("-m mpy_cross") >= 5
    assert "emu_main" not in out and "hal_emu" not in out  # emulator-only files stay home
    out = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run"))
    assert "mpy_cross" not in out and "device.py" in out and '"serial_link"' in out  # flag removed
    assert "verify: read capabilities from ble:RecyGlide" in out
    assert ":secret.key" in out and "new device id and secret" in out
    out = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--no-auth"))
    assert ":secret.key" not in out and '"secret.key"' in out  # removed from the board


def test_flash_missing_port_is_one_line():
    one_line_error(cli("flash", "--port", "/dev/ttyNOPE9"), "/dev/ttyNOPE9", "not found")


# sys.implementation._mpy >> 10 of a MicroPython build -> its mpy-cross -march name.
MPY_ARCHS = (None, "x86", "x64", "armv6", "armv6m", "armv7m", "armv7em", "armv7emsp", "armv7emdp", "xtensa",
             "xtensawin", "rv32imc", "rv64imc")


def native_arch(micropython):
    """The native-code architecture of a MicroPython executable (for flash --march)."""
    out = subprocess.run([micropython, "-c", "import sys; print(sys.implementation._mpy >> 10)"],
                         capture_output=True, text=True, timeout=30, check=True).stdout
    arch = MPY_ARCHS[int(out)]
    if arch is None:
        pytest.skip("this MicroPython build has no native emitter")
    return arch


def test_flash_end_to_end_on_a_virtual_board(tmp_path):
    from virtual_board import VirtualBoard

    board = VirtualBoard(tmp_path / "flash", find_micropython())
    try:
        keys = tmp_path / "keys.json"
        # The virtual board is the unix port: native code for this machine, not the ESP32 default.
        out = ok(cli("flash", "--port", board.path, "--compile", "--march", native_arch(find_micropython()),
                     "--serial-link", "--boot-wait", "0.5", env={"COHAPTICS_KEYS": str(keys)}, timeout=180))
        assert "verified on serial:%s: firmware" % board.path in out
        # provisioned: the board holds the secret, the host's key store the same one, mode 0600
        board_secret = json.loads((tmp_path / "flash" / "secret.key").read_text())
        store = json.loads(keys.read_text())["devices"]
        assert store[board_secret["id"]]["key"] == board_secret["key"]
        assert oct(keys.stat().st_mode & 0o777) == "0o600"
        assert "provisioned device id %s" % board_secret["id"] in out
        files = set(os.listdir(tmp_path / "flash" / "recyglide"))
        assert {"device.mpy", "fivebar.mpy", "link_serial.mpy"} <= files and "device.py" not in files
        # the board gets the protocol's device core only, not the host extras
        assert (tmp_path / "flash" / "cohaptics_protocol_core.mpy").exists()
        assert not {"cohaptics_protocol.mpy", "cohaptics_protocol.py"} & set(os.listdir(tmp_path / "flash"))
        assert (tmp_path / "flash" / "serial_link").exists() and board.phase == "firmware"
    finally:
        board.close()


def test_scan_lists_only_recyglides_on_the_ble_stand_in():
    out = ok(cli("scan", "--timeout", "0.3", env=FAKE_BLE))
    assert "AA:BB:CC:DD:EE:01" in out and "HeartRate" not in out and "EE:03" not in out
    assert json.loads(ok(cli("scan", "--timeout", "0.3", "--json", env=FAKE_BLE)))[0]["name"] == "RecyGlide"
    assert "firmware" in ok(cli("info", "-d", "ble:RecyGlide", env=FAKE_BLE))


# --- faults: one line each, no traceback --------------------------------------------------
def test_no_device_found():
    env = dict(FAKE_BLE, FAKE_BLE_DEVICES="[]")
    one_line_error(cli("scan", "--timeout", "0.2", env=env), "no RecyGlide found")
    one_line_error(cli("info", "-d", "ble:RecyGlide", env=env, timeout=60), "no RecyGlide")


def test_protocol_major_mismatch():
    env = dict(FAKE_BLE, FAKE_BLE_DEVICES=json.dumps([{"name": "RecyGlide", "address": "AA:BB:CC:DD:EE:0A",
                                                       "proto_major": P.PROTO_MAJOR + 1}]))
    one_line_error(cli("info", "-d", "ble:RecyGlide", env=env),
                   "speaks protocol %d.%d" % (P.PROTO_MAJOR + 1, P.PROTO_MINOR))


def test_port_busy_and_missing(emu, dev):
    holder = open_port(emu.path)
    try:
        one_line_error(cli("info", "-d", dev), "busy")
    finally:
        holder.close()
    one_line_error(cli("info", "-d", "serial:/dev/ttyNOPE3"), "not found")
    one_line_error(cli("info", "-d", "usb:thing"), "bad device")


def test_device_gone_mid_command():
    e = PtyEmulator("micropython").start()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "cohaptics", "pattern", "watch", "-d", "serial:" + e.path,
                                 "--duration", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=str(ROOT))
        assert "pos" in proc.stdout.readline()  # the live view is running
        e.kill()  # the firmware dies; the pty stays: only silence tells
        rc = proc.wait(20)
        err = proc.stderr.read().strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    finally:
        e.close()


@pytest.mark.parametrize("name,words", [
    ("ahap_broken.ahap", ["ahap_broken.ahap"]),
    ("pattern_unknown_key.json", ["pattern_unknown_key.json"]),
    ("does_not_exist.json", ["does_not_exist.json"]),
])
def test_bad_pattern_file(dev, name, words):
    one_line_error(cli("pattern", "play", DATA / name, "-d", dev), *words)


def test_pattern_too_large_for_the_device(dev):
    one_line_error(cli("pattern", "play", DATA / "pattern_too_many.json", "-d", dev), "at most 16")


def test_bad_arguments(dev):
    one_line_error(cli("pattern", "play", "pulse", "-d", dev, "--scale", "300"), "--scale")
    one_line_error(cli("config", "set", "-d", dev, "slew_deg_s=5"), "out of range")
    one_line_error(cli("config", "set", "-d", dev, "nonsense=5"), "unknown config key")
    one_line_error(cli("render", "-d", dev, "--sweep", "a:b:c"), "--sweep")
