"""Deprecated path, kept for one release: use :mod:`cohaptics.emu.pty`."""

from cohaptics.emu.pty import DRAIN_ABOVE, PtyEmulator, PtyEmulatorTransport, find_micropython, firmware_paths

__all__ = ["PtyEmulator", "PtyEmulatorTransport", "find_micropython", "firmware_paths", "DRAIN_ABOVE"]
