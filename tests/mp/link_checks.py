# Serial-link checks shared by the CPython and MicroPython tests: line noise
# between envelopes, a flood that must not starve the tick, the REPL escape.
import cohaptics_protocol as P
from recyglide import app
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.link_serial import BREAK_IDLE_MS, ReplRequested, SerialLink


class MemStream:
    def __init__(self, data=b""):
        self.data = bytearray(data)
        self.pos = 0
        self.out = bytearray()

    def any(self):
        return len(self.data) - self.pos

    def readinto(self, buf):
        buf[0] = self.data[self.pos]
        self.pos += 1
        return 1

    def write(self, b):
        self.out.extend(b)


class Rng:
    def __init__(self, seed):
        self.s = seed

    def next(self):
        x = self.s
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        self.s = x
        return x


def noise(seed=1, frames=300):
    """Valid setpoint envelopes with random bytes injected between them.
    Noise that ends in a 0x00 is one bad envelope on its own; noise without
    one corrupts the envelope it runs into. Returns (applied positions ==
    expected clean ones, envelopes dropped, clean frames, frames sent)."""
    r = Rng(seed)
    stream = bytearray()
    expect = []
    clean = True
    for i in range(frames):
        stream.extend(P.wrap(P.encode_setpoint(i & 0xFF, i * 25, i % 41, P.SLOT_NEAR)))
        if clean:
            expect.append(i * 25)
        n = r.next() % 12
        for _ in range(n):
            b = r.next() & 0xFF
            stream.append(b if b else 1)
        clean = n == 0
        if n and r.next() % 2 == 0:
            stream.append(0)
            clean = True
    hal = EmuHal()
    dev = Device(hal, MemFS())
    rx = MemStream(stream)
    link = SerialLink(dev, rx, rx)
    seen = []
    while rx.any():
        link.service(1)
        if dev.seq != (seen[-1][0] if seen else -1):
            seen.append((dev.seq, dev.position))
        hal.advance(1)
        dev.tick(hal.ticks_ms())
    return [p for _, p in seen] == expect, dev.envelope_errors, len(expect), frames


class FloodHal(EmuHal):
    def ticks_ms(self):
        self.now += 1  # every clock read costs 1 ms of virtual time
        return self.now


class Flood:
    """An rx stream that never runs dry: valid setpoints forever."""

    def __init__(self):
        self.env = P.wrap(P.encode_setpoint(7, 3750, 10, P.SLOT_NEAR))
        self.i = 0

    def any(self):
        return 1

    def readinto(self, buf):
        buf[0] = self.env[self.i]
        self.i = (self.i + 1) % len(self.env)
        return 1

    def write(self, b):
        pass


def flood(ms=2000):
    hal = FloodHal()
    dev = Device(hal, MemFS())
    link = SerialLink(dev, Flood(), Flood())
    start = hal.feeds
    app.loop(dev, [link], hal, until=lambda now: now >= ms)
    return hal.feeds - start, dev.state


def _drain(link, rx, hal, idle_ms=0):
    # Service until the input is consumed, then let the line stay idle.
    while rx.any():
        link.service()
    hal.advance(idle_ms)
    link.service()


def repl_escape():
    """mpremote's CR, Ctrl-C after a frame, then silence: the link raises
    once the line has been idle BREAK_IDLE_MS, not before."""
    hal = EmuHal()
    dev = Device(hal, MemFS())
    rx = MemStream(P.wrap(P.encode_command(P.OP_HEARTBEAT, 1)) + b"\r\x03\r\x01")
    link = SerialLink(dev, rx, rx)
    try:
        _drain(link, rx, hal, BREAK_IDLE_MS - 1)
    except ReplRequested:
        return "escaped too early"
    try:
        _drain(link, rx, hal, 1)
    except ReplRequested:
        return P.decode_event(P.unwrap(bytes(rx.out[:-1])))["event"]
    return "no escape"


REPRO_PLAY = bytes.fromhex("03010464011111111111")  # 10-byte PLAY: envelope starts 0x0D 0x03


def malformed_play_is_an_envelope():
    """The 10-byte PLAY is answered TOO_LONG and the link stays up, even
    idle afterwards; a corrupted copy is dropped and counted."""
    hal = EmuHal()
    dev = Device(hal, MemFS())
    env = P.wrap(REPRO_PLAY)
    bad = bytearray(env)
    bad[5] ^= 0x40
    rx = MemStream(env + bytes(bad) + P.wrap(P.encode_command(P.OP_HEARTBEAT, 2)))
    link = SerialLink(dev, rx, rx)
    try:
        _drain(link, rx, hal, 10 * BREAK_IDLE_MS)
    except ReplRequested:
        return "escaped"
    got = [P.decode_event(f) for f in P.EnvelopeReader().feed(bytes(rx.out))]
    return ([(e["event"], e.get("code"), e["seq"]) for e in got], dev.envelope_errors, env[:2].hex())


def golden_envelopes():
    """Each invalid envelope of the golden vectors, fed to the firmware link
    after a valid one: [(error in the vector, replies sent, envelope errors
    counted)]. The spec: dropped and counted, never answered."""
    import json

    with open("protocol/golden_vectors.json") as f:
        vecs = json.load(f)["invalid_envelopes"]
    out = []
    for v in vecs:
        hal = EmuHal()
        dev = Device(hal, MemFS())
        rx = MemStream(bytes.fromhex(v["hex"]))
        link = SerialLink(dev, rx, rx)
        _drain(link, rx, hal)
        out.append((v["error"], len(rx.out), dev.envelope_errors))
    return out
