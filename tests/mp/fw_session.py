# A scripted device session (frames + clock ticks) shared by the CPython and
# MicroPython tests: both must produce the identical actuator trace.
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS


def session():
    hal = EmuHal(start_ms=(1 << 30) - 2000)  # crosses the tick wrap mid-run
    dev = Device(hal, MemFS())
    lines = []
    replies = []

    def send(frame):
        r = dev.handle(frame, len(frame))
        if r is not None:
            replies.append(bytes(r).hex())

    def run(ms):
        for _ in range(ms // 10):
            hal.advance(10)
            dev.tick(hal.ticks_ms())
        for rec in hal.drain():
            lines.append("%d %d %d %d" % rec)

    seq = 0
    for k in range(60):
        seq = (seq + 1) & 0xFF
        send(P.encode_setpoint(seq, (k * 125) % (P.POS_MAX + 1), k % 41, P.SLOT_NEAR if k < 30 else P.SLOT_CRITICAL))
        run(10)
    send(P.encode_command(P.OP_DEFINE, 100, 8, 3, 0, 2, ((50, 0, 100, 0, 0), (30, 100, 100, 20, 80))))
    send(P.encode_command(P.OP_DEFINE, 101, 8, 3, 2, 2, ((40, 10, 0, 90, 0),)))
    send(P.encode_command(P.OP_PLAY, 102, 8, 150, 2))
    run(300)
    send(bytes.fromhex("01054d1d0000"))  # out of range: no actuator change
    send(b"\x42\x01")
    send(P.encode_command(P.OP_VIBRATE, 103, 33, 66, 120))
    run(200)
    send(P.encode_command(P.OP_SET_CONFIG, 104, P.CFG_SLEW_DEG_S, 200))
    send(P.encode_setpoint(105, 7500, 40, P.VIB_OFF))
    run(400)
    send(P.encode_command(P.OP_STOP, 106))
    run(100)
    send(P.encode_setpoint(107, 1000, 10, P.SLOT_PULSE))
    run(1500)  # link watchdog trips: safe state
    state = dev.state
    send(P.encode_command(P.OP_GET_STATUS, 108))
    return lines, replies, state
