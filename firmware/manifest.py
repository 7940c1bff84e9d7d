# Freeze the RecyGlide firmware into a MicroPython firmware image (ESP32):
#
#   make -C micropython/ports/esp32 BOARD=ESP32_GENERIC \
#        FROZEN_MANIFEST=/path/to/cohaptics/firmware/manifest.py
#
# Frozen: the recyglide package (minus the emulator-only files) and the
# protocol's device core (not the host extras), as bytecode plus the @micropython.native machine code
# (the port's build passes its own -march to mpy-cross). Not frozen, by
# design: main.py and secret.key stay on the board's filesystem, so
# `cohaptics flash` (or `mpremote cp firmware/main.py :main.py`) still
# decides what boots and provisions the per-device key; a frozen secret
# would be one key for every board built from the image.
# A .py copy of a module on the filesystem shadows the frozen one; remove
# stale copies (`cohaptics flash` does) when switching to a frozen image.
# tests/firmware/test_mip.py checks this file list against `cohaptics flash`'s.

import os

include("$(PORT_DIR)/boards/manifest.py")  # the port's own frozen modules

# MicroPython's build runs this file from its own folder. In a source tree
# (firmware/manifest.py) the package sits beside it and the protocol core in
# ../protocol; in an installed cohaptics wheel (cohaptics/firmware/manifest.py)
# both are in site-packages, two folders up.
if os.path.isdir("recyglide"):
    _package_base, _core_base = ".", "../protocol"
else:
    _package_base = _core_base = "../.."

package(
    "recyglide",
    files=(
        "__init__.py",
        "app.py",
        "auth.py",
        "config.py",
        "device.py",
        "fast.py",
        "fivebar.py",
        "grid.py",
        "hal_esp32.py",
        "link_ble.py",
        "link_serial.py",
        "patterns.py",
        "ticks.py",
    ),
    base_path=_package_base,
)
module("cohaptics_protocol_core.py", base_path=_core_base)
