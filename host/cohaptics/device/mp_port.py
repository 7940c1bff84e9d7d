"""Deprecated path, kept for one release: use :mod:`cohaptics.emu.mp_port`."""

from cohaptics.emu.mp_port import (NATIVE_DECORATOR, emulator_paths, find_micropython, firmware_paths,
                                   has_native_emitter, strip_native)

__all__ = ["find_micropython", "firmware_paths", "has_native_emitter", "emulator_paths", "strip_native",
           "NATIVE_DECORATOR"]
