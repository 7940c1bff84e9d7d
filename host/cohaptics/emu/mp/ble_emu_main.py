# Emulated RecyGlide over BLE for the MicroPython unix port: the firmware's
# own device core and BLE link (recyglide.link_ble) on the stand-in
# `bluetooth` module of this directory, which forwards to a bumble GATT
# peripheral in the CPython parent (MicroPythonPeripheral). Run by it as
#
#   micropython ble_emu_main.py [--lockstep] [--proto-major N] [--trace N]
#                               [--mac HEX] [--set KEY=VALUE ...]
#
# with MICROPYPATH = this directory, firmware/, protocol/.
#
# --lockstep: the emulated clock also advances one 10 ms tick for every
#   accepted SETPOINT, so each setpoint reaches the actuator trace (the real
#   device at 100 Hz applies only the newest setpoint of a tick). The virtual
#   link has no radio timing, so emulated time is not wall time.
# 'ctl' lines from the parent query the emulator (trace, state, reboot-free
# checks); they are not part of the bluetooth API.

import sys

import bluetooth
import cohaptics_protocol as P
from recyglide import app
from recyglide.device import FW_VERSION, Device
from recyglide.hal_emu import WallClockHal
from recyglide.link_ble import BleLink

from binascii import hexlify, unhexlify


class EmuDevice(Device):
    lockstep = False

    def handle(self, buf, n):
        reply = Device.handle(self, buf, n)
        if reply is None and self.lockstep:
            hal = self.hal
            hal.skew += app.PERIOD_MS
            self.tick(hal.ticks_ms())
        return reply


def _args(argv):
    opts = {"lockstep": False, "proto": None, "trace": 16384, "mac": None, "set": []}
    i = 1
    while i < len(argv):
        a = argv[i]
        if a == "--lockstep":
            opts["lockstep"] = True
        elif a == "--proto-major":
            i += 1
            opts["proto"] = int(argv[i])
        elif a == "--trace":
            i += 1
            opts["trace"] = int(argv[i])
        elif a == "--mac":
            i += 1
            opts["mac"] = unhexlify(argv[i])
        elif a == "--set":
            i += 1
            k, v = argv[i].split("=")
            opts["set"].append((int(k), int(v)))
        i += 1
    return opts


def main(argv):
    bluetooth._bridge.forward()  # the stand-in talks to MicroPythonPeripheral over stdin/stdout
    opts = _args(argv)
    hal = WallClockHal(opts["trace"])  # actuator writes traced, timestamped on this clock
    device = EmuDevice(hal, None)
    device.lockstep = opts["lockstep"]
    for key, value in opts["set"]:
        frame = bytearray(P.encode_command(P.OP_SET_CONFIG, 0, key, value))
        if P.decode_event(device.handle(frame, len(frame)))["event"] != "ack":
            raise ValueError("config key %d=%d refused" % (key, value))
    if opts["proto"] is not None:
        flags = P.decode_caps_payload(device.caps)["flags"]
        device.caps = P.encode_caps_payload(FW_VERSION, flags, (opts["proto"], P.PROTO_MINOR))
    if opts["mac"] is not None:
        bluetooth.configure(opts["mac"])
    link = BleLink(device)

    def control(ident, words):
        cmd = words[0] if words else ""
        if cmd == "trace":
            # Actuator writes since the last 'trace' (then cleared): hex of
            # int32 (t, kind, index, value) records, then the dropped count.
            n = hal.n
            raw = bytes(hal.trace)[:16 * n]
            hal.n = 0
            dropped = hal.dropped
            hal.dropped = 0
            return "%s %d" % (hexlify(raw).decode() if n else "-", dropped)
        if cmd == "state":
            d = device
            return " ".join(str(v) for v in (
                d.state, d.seq, d.position, d.depth, d.flags, d.slot, d.mix[0], d.mix[1], d.out[0],
                d.out[1], d.pulse[0], d.pulse[1], d.target[0], d.target[1], d.frame_errors,
                d.envelope_errors, link.overruns, link.conn, hal.ticks_ms()))
        if cmd == "echo":
            return " ".join(words[1:]) or "-"
        return "unknown"

    bluetooth._bridge.control = control
    link.start()
    try:
        app.loop(device, [link], hal, until=lambda now: bluetooth._bridge.closed)
    finally:
        link.stop()


main(sys.argv)
