"""BLE without Bluetooth hardware, on Google's userspace stack bumble.

* :mod:`cohaptics.ble.radio` -- bumble devices on the event loop's virtual
  link (no radio timing: never report latency from it) or on a real HCI
  controller (``usb:0``...).
* the RecyGlide GATT peripheral with the firmware's logic behind it is
  emulation: :mod:`cohaptics.emu.peripheral` (:class:`VirtualPeripheral`,
  :class:`MicroPythonPeripheral`), which builds on this package.
* :mod:`cohaptics.ble.central` -- the one bumble central core (connect with
  the MTU exchange, disconnect, drop watch) under both clients:
* :mod:`cohaptics.ble.bleak_bumble_backend` -- bleak backend classes on
  bumble, so the SDK's bleak transport runs end to end without an OS stack;
* the SDK's ``bumble:`` transport, :mod:`cohaptics.device.bumble_transport`
  (it imports this package lazily: bumble is the optional ``ble`` extra).
  This package imports neither ``cohaptics.device`` nor ``cohaptics.emu``.

Tested with the bumble the ``ble`` extra pins (:data:`cohaptics.ble.radio.BUMBLE_VERSION`)
and bleak 3.1; bumble is the ``ble`` extra (also in ``test``).
"""

from .radio import BUMBLE_VERSION, VIRTUAL, open_device, close_device, virtual_link

__all__ = ["BUMBLE_VERSION", "VIRTUAL", "open_device", "close_device", "virtual_link"]
