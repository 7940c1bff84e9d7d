"""Deprecated path, kept for one release: use :mod:`cohaptics.emu.peripheral`."""

from cohaptics.emu.peripheral import (MP_STANDIN_DIR, SPEC_GATT, AttWrite, BumblePeripheral,
                                      MicroPythonPeripheral, VirtualPeripheral, serve, spec_advertising)

__all__ = ["SPEC_GATT", "spec_advertising", "BumblePeripheral", "VirtualPeripheral", "MicroPythonPeripheral",
           "AttWrite", "serve", "MP_STANDIN_DIR"]
