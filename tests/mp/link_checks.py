# Serial-link checks shared by the CPython and MicroPython tests: line noise
# between envelopes, a flood that must not starve the tick, the REPL escape.
import cohaptics_protocol as P
from recyglide import app
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.link_serial import ReplRequested, SerialLink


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


def repl_escape():
    hal = EmuHal()
    dev = Device(hal, MemFS())
    rx = MemStream(P.wrap(P.encode_command(P.OP_HEARTBEAT, 1)) + b"\r\x03\x03")
    link = SerialLink(dev, rx, rx)
    try:
        while rx.any():
            link.service()
    except ReplRequested:
        return P.decode_event(P.unwrap(bytes(rx.out[:-1])))["event"]
    return "no escape"
