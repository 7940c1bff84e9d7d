# STATUS reports what the device commands (CPython and MicroPython tests).
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from fw_helpers import finish_rebuild


def _status(dev, hal):
    s = P.decode_event(bytes(dev.status_frame(hal.ticks_ms())))
    return (s["state"], s["position"], s["depth"], s["flags"] & P.FLAG_CLAMPED)


def _run(hal, dev, ms):
    for _ in range(ms // 10):
        hal.advance(10)
        dev.tick(hal.ticks_ms())


def applied():
    """[(state, position, depth, clamped)] after: a clamped setpoint, STOP,
    a setpoint, link loss."""
    hal = EmuHal()
    dev = Device(hal, MemFS())
    out = []
    # servo 2 cannot swing far enough for the deepest point at position 0
    r = dev.handle(P.encode_command(P.OP_SET_CONFIG, 1, P.CFG_S2_PULSE_MAX, 2150), 7)
    out.append(P.decode_event(bytes(r))["event"])
    finish_rebuild(dev, hal)  # the new table takes over once built
    dev.handle(P.encode_setpoint(2, 0, 40, P.VIB_OFF), 6)
    out.append(_status(dev, hal))
    dev.handle(P.encode_command(P.OP_STOP, 3), 2)
    out.append(_status(dev, hal))
    dev.handle(P.encode_setpoint(4, 5000, 20, P.VIB_OFF), 6)
    out.append(_status(dev, hal))
    _run(hal, dev, 600)  # past the 500 ms link timeout
    out.append(_status(dev, hal))
    return out
