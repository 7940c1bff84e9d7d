"""A stand-in for an ESP32 RecyGlide on USB serial, for testing `cohaptics flash`.

The "board" is a directory (its flash) and a pseudo-terminal (its USB
serial port). At power-up it runs the MicroPython unix port's REPL in that
directory, which mpremote can drive (raw REPL, `resume` mode). A
``machine.reset()`` (what `mpremote reset` calls) ends the REPL; the board
then "boots" the firmware files deployed into its flash: the deployed
``recyglide`` package and ``cohaptics_protocol_core`` run under the unix port with
the emulated HAL (``emu_main.py`` and ``hal_emu.py``, copied in at boot)
standing in for the ESP32 HAL, and speak the protocol on the same pty if the
``serial_link`` flag file was deployed. What this does NOT exercise: esptool,
a real USB-serial chip, the ESP32 HAL and BLE.
"""

import os
import shutil
import subprocess
import threading
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MACHINE_STUB = "def reset():\n    raise SystemExit(77)\n"


class VirtualBoard:
    def __init__(self, flash_dir, micropython):
        self.flash = Path(flash_dir)
        self.flash.mkdir(parents=True, exist_ok=True)
        self.stub = self.flash.parent / (self.flash.name + "-stub")
        self.stub.mkdir(exist_ok=True)
        (self.stub / "machine.py").write_text(MACHINE_STUB)
        self.exe = micropython
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.phase = "repl"
        self.boots = 0
        self._stop = False
        self.proc = self._spawn_repl()
        self._thread = threading.Thread(target=self._supervise, daemon=True)
        self._thread.start()

    def _spawn_repl(self):
        env = dict(os.environ, MICROPYPATH=str(self.stub))
        return subprocess.Popen([self.exe, "-i"], stdin=self.master, stdout=self.master, stderr=self.master,
                                cwd=str(self.flash), env=env, start_new_session=True)

    def _boot_firmware(self):
        pkg = self.flash / "recyglide"
        for f in ("emu_main.py", "hal_emu.py"):
            shutil.copy(ROOT / "firmware" / "recyglide" / f, pkg / f)
        env = dict(os.environ, MICROPYPATH=str(self.flash))
        self.boots += 1
        if not (self.flash / "serial_link").exists():
            # No serial link flag: the firmware would speak BLE only; stay silent.
            self.phase = "firmware-no-serial"
            return None
        self.phase = "firmware"
        return subprocess.Popen([self.exe, "-X", "heapsize=4M", "-m", "recyglide.emu_main", str(self.flash)],
                                stdin=self.master, stdout=self.master, stderr=subprocess.DEVNULL,
                                cwd=str(self.flash), env=env, start_new_session=True)

    def _supervise(self):
        while not self._stop:
            time.sleep(0.05)
            p = self.proc
            if self.phase == "repl" and p is not None and p.poll() is not None:
                self.proc = self._boot_firmware()

    def close(self):
        self._stop = True
        self._thread.join(2)
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for fd in (self.master, self.slave):
            os.close(fd)
