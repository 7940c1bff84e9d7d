"""BLE without Bluetooth hardware, on Google's userspace stack bumble.

* :mod:`cohaptics.ble.radio` -- bumble devices on the event loop's virtual
  link (no radio timing: never report latency from it) or on a real HCI
  controller (``usb:0``...).
* :mod:`cohaptics.ble.virtual_peripheral` -- a RecyGlide GATT peripheral
  with the firmware's logic behind it: :class:`VirtualPeripheral` (device
  core under CPython) and :class:`MicroPythonPeripheral` (the firmware's own
  ``recyglide.link_ble`` under the MicroPython unix port, through the
  stand-in ``bluetooth`` module in ``cohaptics/ble/mp_bluetooth``).
* :mod:`cohaptics.ble.bleak_bumble_backend` -- bleak backend classes on
  bumble, so the SDK's bleak transport runs end to end without an OS stack.
* the SDK's ``bumble:`` transport is :mod:`cohaptics.device.bumble_transport`.

Tested with the bumble the ``ble`` extra pins (:data:`cohaptics.ble.radio.BUMBLE_VERSION`)
and bleak 3.1; bumble is the ``ble`` extra (also in ``test``).
"""

from .radio import BUMBLE_VERSION, VIRTUAL, open_device, close_device, virtual_link
from .virtual_peripheral import (
    SPEC_GATT, AttWrite, BumblePeripheral, MicroPythonPeripheral, VirtualPeripheral, serve, spec_advertising,
)

__all__ = [
    "BUMBLE_VERSION", "VIRTUAL", "open_device", "close_device", "virtual_link", "SPEC_GATT", "AttWrite",
    "BumblePeripheral", "VirtualPeripheral", "MicroPythonPeripheral", "serve", "spec_advertising",
]
