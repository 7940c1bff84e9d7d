"""Emulation: the RecyGlide firmware's own code on this machine.

One firmware runner and thin front-ends:

* :mod:`cohaptics.emu.runner` -- :class:`EmulatedRecyGlide`, the firmware's
  device core on the emulated hardware layer (``recyglide.hal_emu``),
  stepped by the board loop's own ``recyglide.app.step``; virtual clock.
* :mod:`cohaptics.emu.clock` -- the wall-clock policy (:class:`WallClock`).
* :mod:`cohaptics.emu.inprocess` -- :class:`EmuTransport` (``emu:`` on the
  wall clock, ``emu:virtual`` on the virtual one).
* :mod:`cohaptics.emu.pty` -- :class:`PtyEmulator`: the firmware's serial
  link on a pseudo-terminal (MicroPython unix port or a CPython thread).
* :mod:`cohaptics.emu.peripheral` -- a BLE peripheral on bumble (needs the
  ``ble`` extra): :class:`VirtualPeripheral`, :class:`MicroPythonPeripheral`.
* :mod:`cohaptics.emu.mp_port` -- finding and staging the MicroPython port;
  ``cohaptics/emu/mp/`` holds the one stand-in ``bluetooth`` module and the
  BLE emulator's MicroPython main.

Layering: emu uses the device package's transport base and the firmware;
``cohaptics.device`` never imports emu: :mod:`cohaptics.emu.transports`
provides the ``emu:`` kinds of its transport table, and ``cohaptics.ble``
(bumble plumbing, below both) never imports either.
"""

from .runner import KIND_MOTOR, KIND_SERVO, TICK_MS, EmulatedRecyGlide, Rendered
from .clock import WallClock, run_on_wall_clock
from .inprocess import EmuTransport

__all__ = ["EmulatedRecyGlide", "Rendered", "EmuTransport", "WallClock", "run_on_wall_clock", "TICK_MS",
           "KIND_SERVO", "KIND_MOTOR"]
