"""Deprecated path, kept for one release: use :mod:`cohaptics.emu`."""

from cohaptics.emu.inprocess import EmuTransport
from cohaptics.emu.runner import KIND_MOTOR, KIND_SERVO, TICK_MS, EmulatedRecyGlide, Rendered

__all__ = ["EmulatedRecyGlide", "EmuTransport", "Rendered", "TICK_MS", "KIND_SERVO", "KIND_MOTOR"]
