"""``cohaptics flash``: deploy the RecyGlide firmware with mpremote, then
verify it by reading the capabilities back.

Steps: (1) send CR Ctrl-C on the port, which makes a running RecyGlide
reboot into maintenance mode (REPL, no watchdog); (2) optionally precompile
the firmware with mpy-cross; (3) one mpremote session: remove the old
firmware files, copy ``recyglide/*``, ``cohaptics_protocol_core`` (the
protocol's device core) and ``main.py``,
set or clear the ``serial_link`` flag, provision a fresh per-device secret
(``secret.key``; the host keeps it in its key store, mode 0600) and the
factory envelope (``factory.json``: the hard limits no SET_CONFIG can leave),
hard reset;
(4) reconnect, authenticate and read the capabilities. MicroPython must
already be on the board (esptool).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from typing import List, Optional

import cohaptics_protocol as P

from cohaptics.device import KeyStore, new_identity, secret_file
from cohaptics.errors import CohapticsError, ConfigError
from ._args import non_negative

EPILOG = """examples:
  cohaptics flash --port /dev/ttyUSB0 --dry-run            # print what would run
  cohaptics flash --port /dev/ttyUSB0                      # copy .py, reset, verify over BLE
  cohaptics flash --port /dev/ttyUSB0 --compile --serial-link   # .mpy, USB-serial link, verify over serial
  cohaptics flash --port /dev/ttyACM0 --compile --march rv32imc  # .mpy for an ESP32-C3 board
  cohaptics flash --port COM5 --verify ble:AA:BB:CC:DD:EE:FF
  cohaptics flash --port /dev/ttyUSB0 --no-verify
  cohaptics flash --port /dev/ttyUSB0 --envelope cell3-envelope.json

--serial-link writes the flag file 'serial_link' so the firmware also speaks
the protocol on USB serial; without it the flag is removed (BLE only).
Every flash provisions a new device id and secret: from then on the board
obeys only hosts whose key store holds it (copy ~/.config/cohaptics/keys.json,
or set COHAPTICS_KEYS). --no-auth removes the secret: the board then obeys
anyone in radio range (bench use only).
--compile precompiles with mpy-cross (its bytecode version must match the
board's MicroPython: mpy v6 for MicroPython 1.22 and later). main.py is always
copied as source. The firmware's 100 Hz functions are @micropython.native, so
the .mpy files also hold machine code for one CPU: --march names it
(default xtensawin: ESP32, ESP32-S2, ESP32-S3; rv32imc: ESP32-C3, ESP32-C6;
host: this computer, e.g. a unix-port board). A board of another architecture
refuses the files ("incompatible .mpy arch"). Without --compile the board
compiles the sources itself and --march is not used.
Every flash also writes factory.json, the factory envelope: hard limits on
contact depth, stroke, servo pulse range, trim, linkage and contact line that
no SET_CONFIG can leave (only flashing changes them). Without --envelope it
holds the conservative defaults; --envelope FILE gives a JSON object such as
{"v": 1, "depth_max": 30, "stroke": 7500, "limits": {"s1_trim_ddeg": [-80, 80]}}
(depth_max in 0.1 mm, stroke in 0.01 mm, limits by config key name; keys not
named keep the defaults). --dry-run prints the envelope it would write.
"""

EMULATOR_ONLY = ("emu_main.py", "hal_emu.py")  # not needed on the board
# The protocol module the board gets: the device core, not the host extras
# (cohaptics_protocol). A stale cohaptics_protocol.py/.mpy from an older
# deployment is removed before copying.
BOARD_PROTOCOL = "cohaptics_protocol_core"
DEFAULT_MARCH = "xtensawin"  # ESP32 / -S2 / -S3 native code for mpy-cross
# What mpy-cross -march takes (mpy-cross --help); host = this computer.
MARCHES = ("x86", "x64", "armv6", "armv6m", "armv7m", "armv7em", "armv7emsp", "armv7emdp", "xtensa", "xtensawin",
           "rv32imc", "rv64imc", "host", "debug")
SECRET_FILE = "secret.key"
ENVELOPE_FILE = P.ENVELOPE_FILE
REBOOT_WAIT_S = 2.0


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("flash", help="deploy the firmware with mpremote and verify it",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", required=True, help="the board's serial port (/dev/ttyUSB0, COM5)")
    p.add_argument("--compile", action="store_true", help="precompile to .mpy with mpy-cross")
    p.add_argument("--march", default=None, choices=MARCHES, metavar="ARCH",
                   help="with --compile: the board's CPU for the native-code functions, passed to "
                        "mpy-cross -march (default %s = ESP32/-S2/-S3; rv32imc = ESP32-C3/-C6; "
                        "host = this computer; one of %s)" % (DEFAULT_MARCH, ", ".join(MARCHES)))
    p.add_argument("--serial-link", action="store_true", help="enable the protocol on USB serial too")
    p.add_argument("--verify", metavar="DEVICE",
                   help="connection string to verify with (default: serial:PORT with --serial-link, "
                        "else ble:RecyGlide)")
    p.add_argument("--no-verify", action="store_true", help="skip reading the capabilities back")
    p.add_argument("--boot-wait", type=float, default=3.0, metavar="S",
                   help="seconds to let the board boot before verifying (default %(default)s)")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    p.add_argument("--no-auth", action="store_true",
                   help="do not provision a secret (and remove an old one): anyone may control the board")
    p.add_argument("--label", default="", help="a note stored with the key (e.g. 'bench A')")
    p.add_argument("--envelope", metavar="FILE",
                   help="factory envelope JSON to write as factory.json (default: the conservative defaults)")
    p.set_defaults(func=run)


def firmware_sources() -> tuple[str, List[str], str, str]:
    """(recyglide package dir, its board files, protocol module path, main.py path).

    All four come from the installed package: ``recyglide`` and
    ``cohaptics_protocol_core`` are importable modules, main.py is the
    ``cohaptics.firmware`` package's (``firmware/main.py`` in a source tree,
    ``cohaptics/firmware/main.py`` in a wheel)."""
    from importlib.util import find_spec

    from cohaptics.firmware_files import firmware_paths

    fw_root, proto_dir = firmware_paths()
    pkg = os.path.join(fw_root, "recyglide")
    files = sorted(f for f in os.listdir(pkg) if f.endswith(".py") and f not in EMULATOR_ONLY)
    spec = find_spec("cohaptics.firmware")
    places = list(spec.submodule_search_locations or ()) if spec else []
    for place in places:
        main_py = os.path.join(place, "main.py")
        if os.path.isfile(main_py):
            return pkg, files, os.path.join(proto_dir, BOARD_PROTOCOL + ".py"), main_py
    raise CohapticsError("the firmware's main.py is missing from this cohaptics install (looked in %s): "
                         "the package is incomplete; reinstall it (pip install --force-reinstall cohaptics)"
                         % (", ".join(places) or "cohaptics/firmware"))


def cleanup_code(serial_link: bool, auth: bool = True) -> str:
    """One line of MicroPython run on the board before copying: remove the
    old firmware files (a stale .py would shadow a new .mpy), make sure the
    package directory exists and, unless the serial link is wanted, remove
    its flag file."""
    singles = ([m + e for m in ("cohaptics_protocol", BOARD_PROTOCOL) for e in (".py", ".mpy")]
               + ([] if serial_link else ["serial_link"]) + ([] if auth else ["secret.key"]))
    return ("import os; L = os.listdir(); "
            "[os.remove(\"recyglide/\" + f) for f in (os.listdir(\"recyglide\") if \"recyglide\" in L else ())]; "
            "\"recyglide\" in L or os.mkdir(\"recyglide\"); "
            "[os.remove(f) for f in (%s) if f in L]" % ", ".join('"%s"' % f for f in singles))


def plan(port: str, stage: str, compile_: bool, serial_link: bool,
         auth: bool = True, march: str = DEFAULT_MARCH) -> tuple[List[List[str]], List[List[str]]]:
    """(mpy-cross commands, [the mpremote command]) for a deployment staged in ``stage``.
    ``march``: mpy-cross -march for the @micropython.native functions (with ``compile_``)."""
    pkg, files, proto, main_py = firmware_sources()
    ext = ".mpy" if compile_ else ".py"
    compile_cmds: List[List[str]] = []
    if compile_:
        mpy_cross = [sys.executable, "-m", "mpy_cross", "-march=" + march]
        for f in files:
            compile_cmds.append(mpy_cross + ["-o", os.path.join(stage, "recyglide", f[:-3] + ".mpy"),
                                             os.path.join(pkg, f)])
        compile_cmds.append(mpy_cross + ["-o", os.path.join(stage, BOARD_PROTOCOL + ".mpy"), proto])
    # resume: no soft reset first (the board sits at the maintenance REPL).
    mp = [sys.executable, "-m", "mpremote", "connect", port, "resume",
          "exec", cleanup_code(serial_link, auth),
          "+", "fs", "cp"] + [os.path.join(stage, "recyglide", f[:-3] + ext) for f in files] + [":recyglide/",
          "+", "fs", "cp", os.path.join(stage, BOARD_PROTOCOL + ext), ":" + BOARD_PROTOCOL + ext,
          "+", "fs", "cp", main_py, ":main.py"]
    if serial_link:
        mp += ["+", "fs", "touch", ":serial_link"]
    if auth:
        mp += ["+", "fs", "cp", os.path.join(stage, SECRET_FILE), ":" + SECRET_FILE]
    mp += ["+", "fs", "cp", os.path.join(stage, ENVELOPE_FILE), ":" + ENVELOPE_FILE]
    mp += ["+", "reset"]
    return compile_cmds, [mp]


def _stage_sources(stage: str, compile_: bool) -> None:
    pkg, files, proto, _ = firmware_sources()
    os.makedirs(os.path.join(stage, "recyglide"), exist_ok=True)
    if not compile_:
        for f in files:
            shutil.copy(os.path.join(pkg, f), os.path.join(stage, "recyglide", f))
        shutil.copy(proto, os.path.join(stage, BOARD_PROTOCOL + ".py"))


def load_envelope(path: Optional[str]) -> dict:
    """The factory envelope to provision: the file's (checked by the codec
    the firmware uses; ConfigError names the problem), or the defaults."""
    if path is None:
        return P.default_envelope()
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except OSError as e:
        raise ConfigError("cannot read the envelope file %s: %s" % (path, e.strerror)) from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError("envelope file %s is not JSON: %s" % (path, e)) from None
    try:
        return P.parse_envelope(obj)
    except ValueError as e:
        raise ConfigError("envelope file %s: %s" % (path, e)) from None


def envelope_text(env: dict) -> str:
    """factory.json as written to the board: one JSON object, keys sorted."""
    return json.dumps(P.envelope_json(env), sort_keys=True)


def _run_cmd(cmd: List[str], what: str) -> None:
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except FileNotFoundError as e:
        raise CohapticsError("%s: cannot run %s (%s)" % (what, cmd[0], e.strerror)) from None
    except subprocess.TimeoutExpired:
        raise CohapticsError("%s did not finish within 300 s" % what) from None
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        raise CohapticsError("%s failed (exit %d): %s" % (what, proc.returncode, lines[-1] if lines else "no output"))


def interrupt_firmware(port: str) -> None:
    """CR Ctrl-C: a running RecyGlide reboots into maintenance mode (REPL)."""
    from cohaptics.device import open_port

    ser = open_port(port)
    try:
        ser.write(b"\r\x03")
        ser.flush()
    finally:
        ser.close()


def _check(args: argparse.Namespace) -> None:
    """One-line errors before anything touches the board."""
    if args.march is not None and not args.compile:
        raise ConfigError("--march applies to --compile only (the board compiles plain .py itself): add "
                          "--compile or drop --march")
    args.march = args.march or DEFAULT_MARCH
    non_negative("--boot-wait", args.boot_wait)


def _print_plan(args: argparse.Namespace, compile_cmds: List[List[str]], mp_cmds: List[List[str]],
                verify: Optional[str], envelope: str) -> None:
    """--dry-run: the steps in order, numbered as they would run."""
    steps = iter(range(1, 10))
    print("# %d. stop the running firmware (it reboots into maintenance mode):" % next(steps))
    print("#    send CR Ctrl-C to %s, wait %.0f s" % (args.port, REBOOT_WAIT_S))
    if compile_cmds:
        print("# %d. precompile:" % next(steps))
        for c in compile_cmds:
            print(shlex.join(c))
    print("# %d. copy and reset:" % next(steps))
    for c in mp_cmds:
        print(shlex.join(c))
    if not args.no_auth:
        print("#    %s: a new device id and secret, also recorded in %s" % (SECRET_FILE, KeyStore().path))
    print("#    %s (factory envelope%s):" % (ENVELOPE_FILE, "" if args.envelope else ", defaults"))
    print("#    " + envelope)
    print("# %d. verify: %s" % (next(steps), "read capabilities from %s" % verify if verify else "skipped"))


def run(args: argparse.Namespace) -> int:
    _check(args)
    stage = tempfile.mkdtemp(prefix="recyglide-flash-") if not args.dry_run else os.path.join(
        tempfile.gettempdir(), "recyglide-flash-STAGE")
    try:
        auth = not args.no_auth
        envelope = envelope_text(load_envelope(args.envelope))  # before touching the board
        compile_cmds, mp_cmds = plan(args.port, stage, args.compile, args.serial_link, auth, args.march)
        verify = None if args.no_verify else (args.verify or ("serial:" + args.port if args.serial_link
                                                              else "ble:RecyGlide"))
        if args.dry_run:
            _print_plan(args, compile_cmds, mp_cmds, verify, envelope)
            return 0
        interrupt_firmware(args.port)  # one-line error here if the port is missing or busy
        time.sleep(REBOOT_WAIT_S)
        _stage_sources(stage, args.compile)
        with open(os.path.join(stage, ENVELOPE_FILE), "w", encoding="utf-8") as f:
            f.write(envelope)
        if auth:
            # Record the key before the board gets it: a failed copy then
            # leaves an unused key, never a board nobody can authenticate to.
            dev_id, secret = new_identity()
            KeyStore().put(dev_id, secret, args.label)
            with open(os.path.join(stage, SECRET_FILE), "wb") as f:
                f.write(secret_file(dev_id, secret))
            print("provisioned device id %s (key in %s)" % (dev_id.hex(), KeyStore().path))
        for c in compile_cmds:
            _run_cmd(c, "mpy-cross on %s" % os.path.basename(c[-1]))
        print("copying firmware to %s%s ..." % (args.port, " (precompiled)" if args.compile else ""), flush=True)
        for c in mp_cmds:
            _run_cmd(c, "mpremote")
        print("copied; board reset")
        if verify is None:
            return 0
        time.sleep(args.boot_wait)
        return asyncio.run(_verify(verify))
    finally:
        if not args.dry_run:
            shutil.rmtree(stage, ignore_errors=True)


async def _verify(target: str) -> int:
    from cohaptics.device import connect

    dev = await connect(target, reconnect=False, connect_timeout=15.0)
    try:
        caps = dev.caps
        print("verified on %s: firmware %s, protocol %s" % (target, caps.firmware_version, caps.protocol))
    finally:
        await dev.close()
    return 0
