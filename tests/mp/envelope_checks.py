# Factory envelope checks shared by the CPython and MicroPython tests.
import json

import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from fw_helpers import finish_rebuild


def _set(dev, key, value):
    dev.hal.advance(1000)  # refill the heavy-command bucket
    r = P.decode_event(bytes(dev.handle(P.encode_command(P.OP_SET_CONFIG, 1, key, value), 7)))
    finish_rebuild(dev, dev.hal)  # the new table takes over once built
    return r["code"] if r["event"] == "error" else 0


def _deepest(dev):
    # Deepest commanded point below the servo axes (um): contact line + depth.
    dev.handle(P.encode_setpoint(2, 3750, P.DEPTH_MAX, P.VIB_OFF), 6)
    pos, depth = dev.servos.contact_from_pulses(dev.target[0], dev.target[1])
    return int(dev.cfg[P.CFG_CONTACT_Y] + depth * 1000 + 0.5)


def refusals():
    """[(what, result)] for the issue's cases on a board without factory.json."""
    fs = MemFS()
    dev = Device(EmuHal(), fs)
    out = [("deepest", _deepest(dev))]
    before = (dict(dev.cfg), dev.servos)
    for key, value in ((P.CFG_CONTACT_Y, 60000), (P.CFG_S1_TRIM, 300), (P.CFG_S1_PULSE_MIN, 400),
                       (P.CFG_S2_PULSE_MAX, 2600), (P.CFG_DISTAL, 60000), (P.CFG_S1_DIR, -1)):
        out.append((key, _set(dev, key, value)))
    out.append(("unchanged", before == (dict(dev.cfg), dev.servos)))
    out.append(("min above max", _set(dev, P.CFG_S1_PULSE_MIN, 2500)))
    out.append(("unchanged", before == (dict(dev.cfg), dev.servos)))
    dev.handle(P.encode_command(P.OP_SAVE_CONFIG, 3), 2)
    out.append(("after reboot", Device(EmuHal(), fs).cfg[P.CFG_CONTACT_Y]))
    out.append(("inside", _set(dev, P.CFG_CONTACT_Y, 43000), _set(dev, P.CFG_S1_TRIM, 50),
                _set(dev, P.CFG_S1_PULSE_MIN, 550)))
    out.append(("deepest", _deepest(dev)))
    return out


def factory(limits, depth_max=P.DEPTH_MAX, stroke=P.POS_MAX):
    return json.dumps({"v": 1, "depth_max": depth_max, "stroke": stroke, "limits": limits}).encode()


def factory_file():
    """A factory.json that widens the linkage limits and narrows depth and
    stroke: a linkage that cannot close is refused, depth/stroke capped."""
    fs = MemFS({P.ENVELOPE_FILE: factory({"distal_um": [5000, 150000]}, depth_max=20, stroke=6000)})
    hal = EmuHal()
    dev = Device(hal, fs)
    caps = P.decode_caps_payload(dev.caps)
    out = [("caps", caps["depth_max"], caps["stroke"]), ("fault", dev.flags & P.FLAG_ENVELOPE_FAULT)]
    out.append(("distal 52 mm", _set(dev, P.CFG_DISTAL, 52000)))
    out.append(("distal 10 mm", _set(dev, P.CFG_DISTAL, 10000), dev.cfg[P.CFG_DISTAL]))
    dev.handle(P.encode_setpoint(2, 7500, 40, P.VIB_OFF), 6)
    s = P.decode_event(bytes(dev.status_frame(hal.ticks_ms())))
    out.append(("capped", s["position"], s["depth"], s["flags"] & P.FLAG_CLAMPED))
    return out


def broken_factory_file():
    """A factory.json that exists but cannot be parsed fails closed: depth 0."""
    dev = Device(EmuHal(), MemFS({P.ENVELOPE_FILE: b"{not json"}))
    caps = P.decode_caps_payload(dev.caps)
    dev.handle(P.encode_setpoint(2, 3750, 40, P.VIB_OFF), 6)
    return [dev.flags & P.FLAG_ENVELOPE_FAULT, caps["depth_max"], dev.depth]


def stored_outside():
    """A saved config outside the envelope (saved before a narrower factory
    envelope, or written by hand) is not loaded: defaults and the flag."""
    from recyglide import config

    cfg = config.defaults()
    cfg[P.CFG_S1_TRIM] = 200
    fs = MemFS({config.CONFIG_FILE: config.encode(cfg, [])})
    dev = Device(EmuHal(), fs)
    return [dev.cfg[P.CFG_S1_TRIM], dev.flags & P.FLAG_CONFIG_DEFAULTED]
