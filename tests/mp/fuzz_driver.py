# Deterministic mutation fuzzer for the RecyGlide frame handler.
#
# Runs unchanged under the MicroPython unix port and CPython: a seeded
# xorshift32 drives every choice, so a seed gives the same frames, replies
# and actuator digest on both interpreters. Inputs: valid frames of every
# opcode built with the protocol encoders, mutated (bit flips, interesting
# values, truncation, extension, splices, random opcode/length), serial
# envelopes fed through recyglide.link_serial.SerialLink, chunked DEFINE
# uploads (duplicated, reordered, dropped chunks), and rare SET_CONFIG
# frames with extreme values (each accepted one rebuilds the servo LUT,
# 10-200 ms under MicroPython, so they stay rare).
#
# Invariants checked after every frame and tick (Harness):
#   no exception escapes handle()/tick()/the link (an ERR_INTERNAL reply,
#   i.e. a fault the handler caught, counts as a crash too); the reply is
#   None only for an accepted SETPOINT, else one event that decodes and
#   echoes the seq; an ERROR reply changes nothing else; an accepted frame
#   is one the codec accepts; state is IDLE/ACTIVE/SAFE; servo pulses and
#   targets stay within ServoMap.pulse_limits_ns(i); motor duties 0..100;
#   the servo LUT is not rebuilt faster than the device's heavy-command
#   token bucket allows; envelopes are handled exactly as
#   cohaptics_protocol.unwrap says. Every probe_every frames a known-good
#   SETPOINT, PLAY and GET_STATUS must be obeyed.
#
# run(mode="auth" | "legit") drives a provisioned, auth-required device
# instead: tests/mp/fuzz_auth.py (AuthHarness adds a session model and
# runs every check above on the inner frame of each validly sealed frame).
#
# Bugs this fuzzer found are named in KNOWN_BUGS (all fixed; their repros
# are regression vectors). Passing ids in `known` tolerates a bug's exact
# signature while a fix is in progress: hits count as known_hits instead.

import struct
from array import array

import cohaptics_protocol as P
from recyglide import device as D
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.link_serial import ReplRequested, SerialLink

try:
    import time

    _ticks_us = time.ticks_us
    _ticks_diff = time.ticks_diff

    def now_us():
        return _ticks_us()

    def elapsed_us(t0):
        return _ticks_diff(_ticks_us(), t0)

except AttributeError:  # CPython

    def now_us():
        return int(time.perf_counter() * 1000000)

    def elapsed_us(t0):
        return now_us() - t0


MASK32 = 0xFFFFFFFF
MAX_RECORDS = 20
HISTORY = 16
START_MS = (1 << 30) - 3000  # the run crosses the ticks wrap early
# Commands the device routes through its heavy-command token bucket.
_HEAVY_KEYS = getattr(D, "_GEOMETRY_KEYS", ())

# id -> what the firmware did wrong (fixed; see tests/data/fuzz_regressions.json)
KNOWN_BUGS = {
    "slew-past-limits": "after SET_CONFIG narrows a servo's pulse range the slew keeps writing "
                        "pulses outside it until it reaches the new target",
    "define-error-commits": "a 2-segment DEFINE chunk whose first segment completes the upload is "
                            "answered PATTERN_ORDER but has committed the slot",
    "define-loops-default": "DEFINE with loops 0xFF (slot default) passes the codec but the "
                            "device answers OUT_OF_RANGE",
    "config-rebuild-unthrottled": "SET_CONFIG of link_timeout/status_period/thresholds rebuilds the "
                                  "servo LUT without going through the heavy-command token bucket",
    "define-total-mismatch": "a DEFINE chunk whose total differs from the upload in progress is "
                             "accepted, so chunks of two uploads merge into one committed pattern",
}

INT8 = (0, 1, 2, 7, 8, 15, 16, 17, 40, 41, 99, 100, 101, 127, 128, 199, 200, 201, 254, 255)
INT16 = (0, 1, 40, 41, 100, 101, 255, 256, 7499, 7500, 7501, 0x7FFF, 0x8000, 0xFFFE, 0xFFFF)
INT32 = (0, 1, -1, 2, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x10000,
         0x7FFFFFFF, -0x80000000, -0x7FFFFFFF, 0x40000000)
OPCODES = (0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C,
           0x0F, 0x10, 0x11, 0x1F, 0x20, 0x7F, 0x80, 0x81, 0x82, 0x83, 0x84, 0xFF)
DTS = (10, 10, 10, 10, 10, 10, 10, 10, 10, 10, 0, 0, 1, 3, 7, 13, 20, 37, 50, 99, 100, 101, 150, 260, 600, 1100)
POSITIONS = (0, 1, 124, 125, 126, 3750, 7374, 7375, 7376, 7499, 7500)
DEPTHS = (0, 1, 9, 10, 11, 20, 39, 40)
VIBS = (0, 0xFF, 1, 2, 3, 4, 5, 6, 7, 8, 9, 15)
SLOTS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 14, 15)
DURS = (1, 2, 50, 80, 100, 120, 250, 1000, 65535)
INTENS = (0, 0, 1, 50, 99, 100, 100)


def mix32(a, b):
    """Seed for stream b of seed a (splitmix-style finaliser, 32-bit)."""
    x = (a * 0x9E3779B1 + b * 0x85EBCA77 + 0x632BE5AB) & MASK32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & MASK32
    x ^= x >> 16
    return x if x else 0x9E3779B9


class Rng:
    """xorshift32: small, fast and identical on both interpreters."""

    def __init__(self, seed):
        s = seed & MASK32
        self.s = s if s else 0x9E3779B9

    def next(self):
        x = self.s
        x ^= (x << 13) & MASK32
        x ^= x >> 17
        x ^= (x << 5) & MASK32
        self.s = x
        return x

    def below(self, n):
        return self.next() % n

    def pick(self, seq):
        return seq[self.next() % len(seq)]

    def bytes(self, n):
        out = bytearray(n)
        for i in range(n):
            out[i] = self.next() & 0xFF
        return out


# --- in-memory serial streams for SerialLink ------------------------------------
class MemRx:
    """Receive side: SerialLink uses any() + readinto() of in-memory streams."""

    def __init__(self):
        self.buf = b""
        self.pos = 0

    def load(self, data):
        self.buf = data
        self.pos = 0

    def any(self):
        return len(self.buf) - self.pos

    def readinto(self, b):
        k = len(self.buf) - self.pos
        if k <= 0:
            return 0
        if k > len(b):
            k = len(b)
        for i in range(k):
            b[i] = self.buf[self.pos + i]
        self.pos += k
        return k


class MemTx:
    def __init__(self):
        self.buf = bytearray()

    def write(self, data):
        self.buf.extend(data)
        return len(data)


def split_replies(data):
    """Serial output -> list of frames (ProtocolError on a bad envelope)."""
    out = []
    start = 0
    for i in range(len(data)):
        if data[i] == 0:
            if i > start:
                out.append(P.unwrap(bytes(data[start:i])))
            start = i + 1
    if start != len(data):
        raise P.ProtocolError(P.ERR_BAD_ENVELOPE, "reply without delimiter")
    return out


# --- frame builders ------------------------------------------------------------------
def define_raw(seq, slot, total, first, loops, segs):
    """DEFINE frame without any validation (for slots/totals the codec refuses)."""
    out = bytearray(struct.pack("<BBBBBB", P.OP_DEFINE, seq & 0xFF, slot & 0xFF, total & 0xFF,
                                first & 0xFF, loops & 0xFF))
    for s in segs:
        out.extend(struct.pack("<HBBBB", s[0], s[1], s[2], s[3], s[4]))
    return out


_ENVELOPE = P.default_envelope()  # the emulated board has no factory.json


def set_config_raw(seq, key, value):
    return bytearray(struct.pack("<BBBi", P.OP_SET_CONFIG, seq & 0xFF, key & 0xFF, value))


def _rand_segment(rng):
    if rng.below(3):
        dur = rng.pick(DURS)
    else:
        dur = 1 + rng.below(3000)
    return (dur, rng.pick(INTENS), rng.pick(INTENS), rng.pick(INTENS), rng.below(101))


def build_corpus(rng):
    """Valid frames of every opcode (except SET_CONFIG, kept rare elsewhere)."""
    c = []
    for i in range(120):
        pos = rng.pick(POSITIONS) if i & 1 else rng.below(P.POS_MAX + 1)
        depth = rng.pick(DEPTHS) if i & 2 else rng.below(P.DEPTH_MAX + 1)
        c.append(P.encode_setpoint(rng.below(256), pos, depth, rng.pick(VIBS)))
    for i in range(40):
        dur = rng.pick((0, 0, 1, 10, 100, 1000, 65535)) if i & 1 else rng.below(0x10000)
        c.append(P.encode_command(P.OP_VIBRATE, rng.below(256), rng.pick(INTENS), rng.below(101), dur))
    for i in range(40):
        c.append(P.encode_command(P.OP_PLAY, rng.below(256), rng.pick(SLOTS),
                                  rng.pick((0, 1, 100, 150, 199, 200)) if i & 1 else rng.below(201),
                                  rng.pick((0, 1, 2, 254, 255)) if i & 2 else rng.below(256)))
    for i in range(60):
        slot = P.USER_SLOT_FIRST + rng.below(P.USER_SLOT_LAST - P.USER_SLOT_FIRST + 1)
        total = 1 + rng.below(P.MAX_SEGMENTS)
        first = 0 if i & 1 else rng.below(total)
        k = 1 if first + 1 == total or rng.below(2) else 2
        segs = tuple(_rand_segment(rng) for _ in range(k))
        c.append(P.encode_command(P.OP_DEFINE, rng.below(256), slot, total, first, rng.below(255), segs))
    for row in P.CONFIG_KEYS:
        c.append(P.encode_command(P.OP_GET_CONFIG, rng.below(256), row[0]))
    for op, k in ((P.OP_STOP, 6), (P.OP_SAVE_CONFIG, 1), (P.OP_HEARTBEAT, 8), (P.OP_GET_CAPS, 3),
                  (P.OP_GET_STATUS, 4)):
        for _ in range(k):
            c.append(P.encode_command(op, rng.below(256)))
    return [bytearray(f) for f in c]


def mutate(rng, f, corpus):
    """One mutation of frame f (a new bytearray; f is not modified)."""
    f = bytearray(f)
    n = len(f)
    m = rng.below(13)
    if m == 0 and n:  # bit flips
        for _ in range(1 + rng.below(3)):
            i = rng.below(n)
            f[i] ^= 1 << rng.below(8)
    elif m == 1 and n:  # interesting byte
        f[rng.below(n)] = rng.pick(INT8)
    elif m == 2 and n >= 2:  # interesting u16 (positions, durations)
        i = rng.below(n - 1)
        v = rng.pick(INT16)
        f[i] = v & 0xFF
        f[i + 1] = v >> 8
    elif m == 3 and n:  # truncation
        f = f[:rng.below(n)]
    elif m == 4:  # extension
        for _ in range(1 + rng.below(6)):
            f.append(rng.pick(INT8) if rng.below(2) else rng.next() & 0xFF)
    elif m == 5:  # splice two frames
        o = rng.pick(corpus)
        f = f[:rng.below(n + 1)] + o[rng.below(len(o) + 1):]
    elif m == 6 and n:  # random opcode
        f[0] = rng.pick(OPCODES) if rng.below(4) else rng.next() & 0xFF
    elif m == 7:  # random length 0..24, random bytes
        f = rng.bytes(rng.below(25))
        if f and rng.below(2):
            f[0] = rng.pick(OPCODES)
    elif m == 8 and n:  # delete a byte
        i = rng.below(n)
        f = f[:i] + f[i + 1:]
    elif m == 9:  # insert a byte
        i = rng.below(n + 1)
        f = f[:i] + bytearray((rng.pick(INT8),)) + f[i:]
    elif m == 10 and n >= 2:  # swap two bytes
        i = rng.below(n)
        j = rng.below(n)
        t = f[i]
        f[i] = f[j]
        f[j] = t
    elif m == 11 and n >= 3:  # field boundaries of the frame's opcode
        _boundary(rng, f)
    elif n:  # random byte anywhere
        f[rng.below(n)] = rng.next() & 0xFF
    return f


def _boundary(rng, f):
    op = f[0]
    n = len(f)
    if op == P.OP_SETPOINT and n >= 6:
        k = rng.below(3)
        if k == 0:
            v = rng.pick((0, 7500, 7501, 0xFFFF, 7375))
            f[2] = v & 0xFF
            f[3] = v >> 8
        elif k == 1:
            f[4] = rng.pick((0, 40, 41, 255))
        else:
            f[5] = rng.pick((0, 7, 8, 15, 16, 0xFE, 0xFF))
    elif op == P.OP_PLAY and n >= 5:
        f[2 + rng.below(3)] = rng.pick((0, 1, 7, 8, 15, 16, 200, 201, 254, 255))
    elif op == P.OP_DEFINE and n >= 6:
        k = rng.below(4)
        if k == 0:
            f[2] = rng.pick((0, 7, 8, 15, 16, 255))
        elif k == 1:
            f[3] = rng.pick((0, 1, 15, 16, 17, 255))
        elif k == 2:
            f[4] = rng.pick((0, 1, 14, 15, 16, 255))
        elif n >= 12:
            i = 6 + 6 * rng.below((n - 6) // 6)
            if rng.below(2):
                v = rng.pick((0, 1, 65535))
                f[i] = v & 0xFF
                f[i + 1] = v >> 8
            else:
                f[i + 2 + rng.below(4)] = rng.pick((100, 101, 255))
        else:
            f[5] = rng.pick((0, 254, 255))
    elif op == P.OP_VIBRATE and n >= 6:
        if rng.below(2):
            f[2 + rng.below(2)] = rng.pick((0, 100, 101, 255))
        else:
            f[4] = 0xFF
            f[5] = 0xFF
    else:
        f[2] = rng.pick((0, 1, 22, 23, 255))


# --- the checking harness ----------------------------------------------------------------
class Harness:
    """One emulated device (EmuHal + MemFS + Device + SerialLink) with the
    invariant checks. Feed it frames, envelope bytes and ticks."""

    def __init__(self, known=(), start_ms=START_MS, fs=None, history=HISTORY):
        self.known = tuple(known)
        self.hal = EmuHal(start_ms=start_ms, trace_capacity=4)
        self.fs = MemFS() if fs is None else fs
        self.frames = 0  # frames that reached Device.handle (probes excluded)
        self.envelopes = 0  # delimited envelopes fed to the link
        self.bad_envelopes = 0
        self.repl_requests = 0
        self.probes = 0
        self.violations = 0
        self.crashes = 0
        self.kinds = {}
        self.known_hits = {}
        self.records = []
        self.rebuilds = 0
        self.reboots = 0
        self.uploads = 0
        self.uploads_committed = 0
        self.mismatches = 0
        self.saves = 0
        self.state_ticks = [0, 0, 0]
        self.replies = [0, 0, 0, 0, 0, 0]  # none, status, error, ack, config, caps
        self.digest = 0x811C9DC5
        self.hist = [None] * history
        self.hpos = 0
        self.exp = array("i", [0, 0])
        self.tag = None  # (seed, epoch) for records, set by the fuzzer
        self.saved = None  # (cfg, patterns) of the last ACKed SAVE_CONFIG
        self._boot()

    # device life cycle -------------------------------------------------------------
    def _boot(self):
        try:
            self.dev = self._make_device()
        except Exception as e:
            self._crash("boot_raised", e)
            self.fs = self._fresh_fs()
            self.dev = self._make_device()
        self.rx = MemRx()
        self.tx = MemTx()
        self.link = SerialLink(self.dev, self.rx, self.tx)
        self.pend = bytearray()  # mirror of the link's partial envelope
        self.pend_over = False
        self.lim = [None, None]
        self.stale = [False, False]
        self.prevd = [-1, -1]
        self.servos = self.dev.servos
        self.pending = self.dev.pending  # the table rebuild in progress (one per throttled command)
        self.up = None  # model of the DEFINE upload in progress: [slot, total, next]
        self.up_known = True
        self.rb_tokens = D.HEAVY_BURST  # mirror of the heavy-command bucket
        self.rb_refill = self.hal.ticks_ms()
        self._check_outputs(0)

    def _make_device(self):
        return Device(self.hal, self.fs)

    def _fresh_fs(self):
        return MemFS()

    def reboot(self):
        """Power cycle: a new Device on the same filesystem. What the last
        ACKed SAVE_CONFIG stored must come back."""
        self.reboots += 1
        self._hist("r", b"", 0)
        self._boot()
        saved = self.saved
        if saved is not None:
            d = self.dev
            if d.cfg != saved[0] or d.bank.to_list() != saved[1]:
                self.flag("persist_mismatch", "flags %d" % d.flags)

    # findings ---------------------------------------------------------------------
    def _hist(self, kind, data, dt, extra=None):
        self.hist[self.hpos % len(self.hist)] = [kind, data, dt] if extra is None else [kind, data, dt, extra]
        self.hpos += 1

    def _step(self, step, kind, data, dt, extra=None):
        # step None: record [kind, data, dt(, extra)]; a list: record it
        # instead (a replayable higher-level step); False: record nothing.
        if step is None:
            self._hist(kind, data, dt, extra)
        elif step:
            self._hist(step[0], step[1], step[2], step[3] if len(step) > 3 else None)

    def history(self):
        out = []
        hl = len(self.hist)
        for k in range(self.hpos - hl, self.hpos):
            if k >= 0:
                e = self.hist[k % hl]
                out.append([e[0], bytes(e[1]).hex(), e[2]] + e[3:])
        return out

    def _record(self, cls, kind, detail):
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if len(self.records) < MAX_RECORDS:
            r = {"class": cls, "kind": kind, "detail": detail, "index": self.frames,
                 "steps": self.history()}
            if self.tag is not None:
                r["seed"] = self.tag[0]
                r["epoch"] = self.tag[1]
            self.records.append(r)

    def flag(self, kind, detail="", bug=None):
        """An invariant failed; a known bug's signature counts separately."""
        if bug is not None and bug in self.known:
            self.known_hits[bug] = self.known_hits.get(bug, 0) + 1
            return
        self.violations += 1
        self._record("violation", kind if bug is None else kind + ":" + bug, detail)

    def _crash(self, kind, exc):
        self.crashes += 1
        self._record("crash", kind, repr(exc))

    # fingerprint of everything an ERROR reply must leave alone ------------------------
    def _fp(self, op):
        d = self.dev
        pl = d.player
        return (d.state, d.target[0], d.target[1], pl.playing_slot, pl.active, pl.scale,
                bytes(d.bank.gen), d.bank.pending(), d.direct_on, d.direct[0], d.direct[1],
                d.seq, d.position, d.depth, d.slot, d.last_rx, d.servos, d.flags,
                dict(d.cfg) if op == P.OP_SET_CONFIG else None)

    def _snap(self, op):
        # What after() compares against (the auth harness adds to it).
        return self._fp(op)

    # direct frames ------------------------------------------------------------------
    def feed(self, f, dt=10, extra=None, step=None):
        """Hand frame f to Device.handle (optionally with junk after n bytes
        in the buffer), check the reply, then tick after dt ms. Returns the
        reply (bytes) or None. step: the history entry if not ["f", f, dt]."""
        self._step(step, "f", f, dt)
        n = len(f)
        buf = f if extra is None else f + extra
        op = f[0] if n else 0
        fp = self._snap(op)
        self.frames += 1
        try:
            reply = self.dev.handle(buf, n)
        except Exception as e:
            self._crash("handle_raised", e)
            reply = None
        else:
            self.after(buf, n, reply, fp)
        self._tick(dt)
        return reply

    def after(self, buf, n, reply, fp):
        """Checks on one handled frame buf[0:n] and its reply."""
        d = self.dev
        op = buf[0] if n else 0
        seq = buf[1] if n > 1 else 0
        if reply is None:
            self.replies[0] += 1
            ok = False
            if op == P.OP_SETPOINT:
                try:
                    P.decode_command(bytes(buf[:n]))
                    ok = True
                except P.ProtocolError:
                    pass
            if not ok:
                self.flag("no_reply", bytes(buf[:n]).hex())
            else:
                exp = self._goal_pulses(buf[2] | (buf[3] << 8), buf[4])
                if d.state != P.STATE_ACTIVE or d.target[0] != exp[0] or d.target[1] != exp[1]:
                    self.flag("setpoint_not_applied", bytes(buf[:n]).hex())
        else:
            r = bytes(reply)
            h = len(r) + (r[0] << 8) + ((r[1] << 16) if len(r) > 1 else 0) + (r[-1] << 24)
            self.digest = ((self.digest ^ h) * 16777619) & MASK32
            try:
                ev = P.decode_event(r)
            except Exception as e:
                self.flag("bad_reply", r.hex() + " " + repr(e))
                return
            e = ev["event"]
            if e == "error":
                self.replies[2] += 1
                self._error_checks(buf, n, op, seq, ev, fp)
            else:
                self._accept_checks(buf, n, op, seq, ev, r, fp[0])
        if d.state != P.STATE_IDLE and d.state != P.STATE_ACTIVE and d.state != P.STATE_SAFE:
            self.flag("bad_state", str(d.state))
        if d.pending is not None and d.pending is not self.pending:
            self._rebuilt(op, n, buf)  # a rebuild began (the swap comes ticks later)
        if op == P.OP_DEFINE and n >= P.DEFINE_HEADER:
            self._define_model(buf, n, reply is not None and reply[0] == P.EV_ACK)

    def _define_model(self, buf, n, acked):
        # Track the upload in progress from the ACKed chunks and compare
        # with the bank's staging after every DEFINE.
        up = self.up
        if acked:
            slot = buf[2]
            total = buf[3]
            first = buf[4]
            k = (n - P.DEFINE_HEADER) // P.SEG_SIZE
            if first == 0:
                up = [slot, total, k]
                self.up_known = True
            elif not self.up_known:
                return
            elif up is None or up[0] != slot or up[2] != first:
                self.flag("define_out_of_order_acked", bytes(buf[:n]).hex())
                up = None
            else:
                if up[1] != total:
                    self.mismatches += 1
                    self.flag("define_total_mismatch", bytes(buf[:n]).hex() + " staged total %d" % up[1],
                              "define-total-mismatch")
                up[2] += k
            if up is not None and up[2] >= up[1]:
                up = None
        elif not self.up_known:
            return
        want = (-1, 0) if up is None else (up[0], up[1] - up[2])
        got = self.dev.bank.pending()
        self.up = up
        if got != want:
            self.up = None
            if got[0] >= 0:
                self.up_known = False  # cannot resynchronise without the total
            if acked or got[0] >= 0:
                self.flag("define_staging", "%s pending %r model %r" % (bytes(buf[:n]).hex(), got, want))

    def _error_checks(self, buf, n, op, seq, ev, fp):
        d = self.dev
        code = ev["code"]
        if ev["seq"] != seq or ev["op"] != op:
            self.flag("error_echo", bytes(buf[:n]).hex())
        if code == P.ERR_INTERNAL:
            self.crashes += 1
            self._record("crash", "internal_error", bytes(buf[:n]).hex())
        if op == P.OP_SETPOINT:
            # the hot-path decoder must agree with the codec's decode_command
            try:
                P.decode_command(bytes(buf[:n]))
                want = P.ERR_BAD_SLOT  # valid frame: only an empty slot is refused
            except P.ProtocolError as x:
                want = x.code
            if code != want:
                self.flag("setpoint_error_code", bytes(buf[:n]).hex() + " code %d want %d" % (code, want))
        now = self._fp(op)
        if now != fp:
            bug = None
            if (op == P.OP_DEFINE and n == 18 and code == P.ERR_PATTERN_ORDER
                    and fp[7] == (buf[2], 1) and now[7] == (-1, 0)):
                bug = "define-error-commits"
            diff = []
            for i in range(len(fp)):
                if fp[i] != now[i]:
                    diff.append(i)
            self.flag("error_changed_state", bytes(buf[:n]).hex() + " fields " + str(diff), bug)
        if code == P.ERR_OUT_OF_RANGE and op != P.OP_SET_CONFIG:
            try:
                P.decode_command(bytes(buf[:n]))
            except P.ProtocolError:
                return
            bug = None
            if op == P.OP_DEFINE and buf[4] == 0 and buf[5] == P.LOOPS_DEFAULT:
                bug = "define-loops-default"
            self.flag("codec_accepts_device_refuses", bytes(buf[:n]).hex(), bug)

    def _accept_checks(self, buf, n, op, seq, ev, r, state0):
        d = self.dev
        e = ev["event"]
        try:
            P.decode_command(bytes(buf[:n]))
        except P.ProtocolError as x:
            self.flag("accepted_invalid", bytes(buf[:n]).hex() + " code %d" % x.code)
            return
        if ev["seq"] != seq:
            self.flag("seq_echo", bytes(buf[:n]).hex())
        if op == P.OP_GET_CONFIG:
            want = "config"
            self.replies[4] += 1
            if e == want and (ev["key"] != buf[2] or ev["value"] != d.cfg[buf[2]]):
                self.flag("config_reply", r.hex())
        elif op == P.OP_GET_CAPS:
            want = "caps"
            self.replies[5] += 1
        elif op == P.OP_GET_STATUS:
            want = "status"
            self.replies[1] += 1
            # the record is the state the command found (SAFE before it re-arms the link)
            if e == want and ev["state"] != state0:
                self.flag("status_reply", r.hex())
        else:
            want = "ack"
            self.replies[3] += 1
            if e == want and ev["op"] != op:
                self.flag("ack_op", r.hex())
            if op == P.OP_SAVE_CONFIG and e == want:
                self.saved = (dict(d.cfg), d.bank.to_list())
                self.saves += 1
        if e != want:
            self.flag("reply_kind", bytes(buf[:n]).hex() + " -> " + r.hex())

    def _goal_pulses(self, pos, depth):
        # The pulses a setpoint aims at: its own (the table's depth is 0.01
        # mm), or, while a table is rebuilt, the transit point's (parked).
        d = self.dev
        exp = self.exp
        if d.pending is not None:
            d.servos.pulses(d.transit_p, d.transit_d, exp)
        else:
            d.servos.pulses(min(pos, d.stroke_cap), min(depth, d.depth_cap) * 10, exp)
        return exp

    def _rebuilt(self, op, n, buf):
        # The LUT was rebuilt: only a throttled command may do that.
        self.rebuilds += 1
        self.pending = self.dev.pending
        now = self.hal.ticks_ms()
        dt = self.hal.ticks_diff(now, self.rb_refill)
        if dt >= D.HEAVY_REFILL_MS:
            self.rb_tokens = min(D.HEAVY_BURST, self.rb_tokens + dt // D.HEAVY_REFILL_MS)
            self.rb_refill = now
        if self.rb_tokens <= 0:
            bug = None
            if op == P.OP_SET_CONFIG and n == 7 and buf[2] not in _HEAVY_KEYS:
                bug = "config-rebuild-unthrottled"
            self.flag("unthrottled_rebuild", bytes(buf[:n]).hex(), bug)
        else:
            self.rb_tokens -= 1

    # ticks and outputs -----------------------------------------------------------------
    def tick(self, dt=10):
        self._hist("t", b"", dt)
        self._tick(dt)

    def _tick(self, dt):
        self.hal.advance(dt)
        try:
            self.dev.tick(self.hal.ticks_ms())
        except Exception as e:
            self._crash("tick_raised", e)
        self._check_outputs(dt)

    def _check_outputs(self, dt):
        d = self.dev
        hal = self.hal
        st = d.state
        if st == P.STATE_IDLE or st == P.STATE_ACTIVE or st == P.STATE_SAFE:
            self.state_ticks[st] += 1
        else:
            self.flag("bad_state", str(st))
        for i in range(2):
            lo, hi = d.servos.pulse_limits_ns(i)
            p = hal.servo_ns[i]
            t = d.target[i]
            if p != d.pulse[i]:
                self.flag("servo_write", "servo %d hal %d pulse %d" % (i, p, d.pulse[i]))
            if t < lo or t > hi:
                self.flag("target_range", "servo %d target %d limits %d..%d" % (i, t, lo, hi))
            lim = self.lim[i]
            if lim is None or lim[0] != lo or lim[1] != hi:
                self.lim[i] = (lo, hi)
                if lim is not None:
                    self.stale[i] = True  # recalibrated: the slew may still be outside
                    self.prevd[i] = -1
            if lo <= p <= hi:
                self.stale[i] = False
                self.prevd[i] = -1
                continue
            dist = lo - p if p < lo else p - hi
            prev = self.prevd[i]
            bug = None
            if self.stale[i] and (prev < 0 or dist < prev or (dist == prev and dt == 0)):
                bug = "slew-past-limits"
            self.prevd[i] = dist
            self.flag("servo_range", "servo %d pulse %d limits %d..%d" % (i, p, lo, hi), bug)
        o0 = hal.motor_pct[0]
        o1 = hal.motor_pct[1]
        if o0 > 100 or o1 > 100 or d.out[0] > 100 or d.out[1] > 100 or d.mix[0] > 100 or d.mix[1] > 100:
            self.flag("motor_range", "duty %d %d mix %d %d" % (o0, o1, d.mix[0], d.mix[1]))
        h = hal.servo_ns[0] + (hal.servo_ns[1] << 1) + (o0 << 24) + (o1 << 28) + st
        self.digest = ((self.digest ^ h) * 16777619) & MASK32

    # serial link ----------------------------------------------------------------------
    def feed_bytes(self, data, dt=10, service=False, step=None):
        """Feed a byte stream through SerialLink (by its byte handler, or by
        service() reading the in-memory rx), one delimited envelope at a
        time, each checked against cohaptics_protocol.unwrap; tick after
        each envelope."""
        self._step(step, "e", data, dt, "service" if service else None)
        start = 0
        n = len(data)
        while start < n:
            end = start
            while end < n and data[end] != 0:
                end += 1
            if end < n:
                end += 1  # include the delimiter
            self._segment(data[start:end], service)
            start = end
            if data[end - 1] == 0:
                self._tick(dt)

    def _segment(self, seg, service):
        # Mirror the link's receive state and decide what it must do.
        expect_repl = 0
        pend = self.pend
        outcome = None  # None: incomplete; "bad"; or the frame
        for b in seg:
            if b:
                # 0x0D 0x03 only arms the REPL break; it fires on an idle
                # line, which a fed segment never leaves: no escape expected.
                if len(pend) < P.MAX_ENVELOPE:
                    pend.append(b)
                else:
                    self.pend_over = True
            elif len(pend) or self.pend_over:
                if self.pend_over:
                    outcome = "bad"
                else:
                    try:
                        outcome = bytearray(P.unwrap(bytes(pend)))
                    except P.ProtocolError:
                        outcome = "bad"
                self.pend = pend = bytearray()
                self.pend_over = False
        d = self.dev
        link = self.link
        op = outcome[0] if isinstance(outcome, bytearray) and len(outcome) else 0
        fp = self._snap(op)
        ee = d.envelope_errors
        self.tx.buf = bytearray()
        repl = 0
        if service:
            self.rx.load(seg)
            guard = 0
            while self.rx.any() and guard < 1000:
                guard += 1
                try:
                    link.service(64)
                except ReplRequested:
                    repl += 1
                except Exception as e:
                    self._crash("link_raised", e)
        else:
            for b in seg:
                try:
                    link._byte(b)
                except ReplRequested:
                    repl += 1
                except Exception as e:
                    self._crash("link_raised", e)
        self.repl_requests += repl
        if repl != expect_repl:
            self.flag("repl_request", "got %d expected %d in %s" % (repl, expect_repl, bytes(seg).hex()))
        if link.closed:
            self.flag("link_closed", bytes(seg).hex())
            link.closed = False
        try:
            replies = split_replies(self.tx.buf)
        except Exception as e:
            self.flag("bad_reply_envelope", bytes(self.tx.buf).hex() + " " + repr(e))
            replies = []
        if outcome is None:
            if replies or d.envelope_errors != ee:
                self.flag("partial_envelope_acted", bytes(seg).hex())
            return
        self.envelopes += 1
        if outcome == "bad":
            self.bad_envelopes += 1
            if replies or d.envelope_errors != (ee + 1 if ee < 0xFFFF else ee):
                self.flag("bad_envelope_not_counted", bytes(seg).hex())
            if self._snap(op) != fp:
                self.flag("bad_envelope_changed_state", bytes(seg).hex())
            return
        if d.envelope_errors != ee:
            self.flag("good_envelope_counted_bad", bytes(seg).hex())
        if len(replies) > 1:
            self.flag("several_replies", bytes(self.tx.buf).hex())
        self.frames += 1
        self.after(outcome, len(outcome), replies[0] if replies else None, fp)

    # known-good probe ---------------------------------------------------------------------
    def probe(self, rng):
        """A valid SETPOINT, a few ticks, a PLAY of a built-in slot and a
        GET_STATUS must all be obeyed whatever came before."""
        d = self.dev
        self.probes += 1
        seq = rng.below(256)
        pos = rng.below(P.POS_MAX + 1) if rng.below(2) else rng.pick(POSITIONS)
        depth = rng.below(P.DEPTH_MAX + 1)
        vib = rng.pick((P.VIB_OFF, P.VIB_KEEP, 1, 2, 3, 4, 5, 6, 7))
        f = bytearray(P.encode_setpoint(seq, pos, depth, vib))
        try:
            r = self._probe_send(f)
        except Exception as e:
            self._crash("probe_raised", e)
            return
        if r is not None:
            self.flag("probe_setpoint_refused", f.hex() + " -> " + bytes(r).hex())
        exp = self._goal_pulses(pos, depth)
        if d.target[0] != exp[0] or d.target[1] != exp[1]:
            self.flag("probe_target", "%s target %d %d want %d %d"
                      % (f.hex(), d.target[0], d.target[1], exp[0], exp[1]))
        if d.state != P.STATE_ACTIVE or d.seq != seq or d.position != pos or d.depth != depth:
            self.flag("probe_state", "%s state %d" % (f.hex(), d.state))
        if vib == P.VIB_OFF:
            if d.player.playing_slot != 0 or d.slot != 0 or d.direct_on:
                self.flag("probe_vib_off", f.hex())
        elif vib != P.VIB_KEEP:
            if d.player.playing_slot != vib or d.slot != vib or d.direct_on:
                self.flag("probe_vib_slot", f.hex())
        for _ in range(3):
            # Task-space motion: the commanded point closes on its goal
            # every tick (or the pulses close on the table's, after a swap).
            g = abs(d.goal_p - d.cur_p) + abs(d.goal_d - d.cur_d)
            r0 = d.resync
            q = (d.pulse[0], d.pulse[1])
            self.tick(10)
            ng = abs(d.goal_p - d.cur_p) + abs(d.goal_d - d.cur_d)
            moved = (d.pulse[0], d.pulse[1]) != q
            if not (r0 or d.resync or d.pending is not None) and ((g and ng >= g) or (not g and (ng or moved))):
                self.flag("probe_slew", "distance %d -> %d" % (g, ng))
        if vib == P.VIB_OFF and (d.mix[0] or d.mix[1]):
            self.flag("probe_motors_on", "%d %d" % (d.mix[0], d.mix[1]))
        slot = 1 + rng.below(P.BUILTIN_SLOTS)
        seq2 = (seq + 1) & 0xFF
        f = bytearray(P.encode_command(P.OP_PLAY, seq2, slot, rng.below(P.SCALE_MAX + 1), rng.below(256)))
        try:
            r = self._probe_send(f)
        except Exception as e:
            self._crash("probe_raised", e)
            return
        if r is None or bytes(r) != P.encode_ack(seq2, P.OP_PLAY):
            self.flag("probe_play", f.hex() + " -> " + ("None" if r is None else bytes(r).hex()))
        if d.player.playing_slot != slot or not d.player.active or d.slot != slot:
            self.flag("probe_play_state", f.hex())
        self.tick(10)
        seq3 = (seq + 2) & 0xFF
        f = bytearray(P.encode_command(P.OP_GET_STATUS, seq3))
        try:
            r = self._probe_send(f)
            ev = P.decode_event(bytes(r))
        except Exception as e:
            self.flag("probe_status", repr(e))
            return
        if (ev["event"] != "status" or ev["seq"] != seq3 or ev["state"] != P.STATE_ACTIVE
                or (self.dev.pending is None and (ev["position"] != pos or ev["depth"] != depth))
                or ev["slot"] != slot):  # (a table rebuild parks the contact: STATUS says where)
            self.flag("probe_status", bytes(r).hex())

    def _probe_send(self, f):
        self._hist("f", f, 0)
        return self.dev.handle(f, len(f))

    def summary(self):
        return {
            "frames": self.frames, "envelopes": self.envelopes, "bad_envelopes": self.bad_envelopes,
            "repl_requests": self.repl_requests, "probes": self.probes,
            "violations": self.violations, "crashes": self.crashes, "kinds": self.kinds,
            "known_hits": self.known_hits, "rebuilds": self.rebuilds, "reboots": self.reboots, "saves": self.saves,
            "uploads": self.uploads, "uploads_committed": self.uploads_committed,
            "state_ticks": list(self.state_ticks), "replies": list(self.replies),
            "digest": self.digest, "records": self.records,
        }


# --- the fuzzer --------------------------------------------------------------------------
class Fuzzer:
    """One epoch: a fresh device driven by one PRNG stream."""

    def __init__(self, seed, known=(), probe_every=100, config_period=2500, reboot_period=10000):
        self.rng = rng = Rng(seed)
        self.h = Harness(known)
        self.corpus = build_corpus(rng)
        self.envs = [P.wrap(f) for f in self.corpus]
        self.probe_every = probe_every
        self.config_period = config_period
        self.reboot_period = reboot_period
        self.next_probe = probe_every
        self.seq = 0

    def _dt(self):
        return self.rng.pick(DTS)

    def _seq(self):
        self.seq = (self.seq + 1) & 0xFF
        return self.seq

    def run(self, frames):
        h = self.h
        rng = self.rng
        while h.frames < frames:
            if self.config_period and rng.below(self.config_period) == 0:
                self.config_step()
            elif self.reboot_period and rng.below(self.reboot_period) == 0:
                h.reboot()
            else:
                self.step()
            if self.probe_every and h.frames >= self.next_probe:
                self.next_probe = h.frames + self.probe_every
                h.probe(rng)

    def step(self):
        # One fuzzing move (subclasses replace it; run() keeps the schedule).
        r = self.rng.below(1000)
        if r < 35:
            self.upload_step()
        elif r < 95:
            self.envelope_step()
        else:
            self.frame_step()

    def frame_step(self):
        rng = self.rng
        f = rng.pick(self.corpus)
        if rng.below(4) == 0:
            f = bytearray(f)
            f[1] = rng.next() & 0xFF
        else:
            f = mutate(rng, f, self.corpus)
            if rng.below(3) == 0:
                f = mutate(rng, f, self.corpus)
            if len(f) > 32:
                f = f[:32]
        extra = rng.bytes(1 + rng.below(6)) if rng.below(8) == 0 else None
        self.h.feed(f, self._dt(), extra)

    def config_step(self):
        rng = self.rng
        if rng.below(10) == 0:
            key = rng.pick((0, 23, 24, 0x7F, 0xFF))
            lo, hi, dflt = 0, 0, 0
        else:
            row = rng.pick(P.CONFIG_KEYS)
            key, lo, hi, dflt = row[0], row[2], row[3], row[4]
            if rng.below(2):  # the factory envelope's edges (inside it, the LUT rebuilds)
                lo, hi = _ENVELOPE["limits"][key]
        k = rng.below(12)
        if k < 3:
            v = lo
        elif k < 6:
            v = hi
        elif k == 6:
            v = lo - 1
        elif k == 7:
            v = hi + 1
        elif k == 8:
            v = dflt
        elif k == 9:
            v = lo + rng.below(hi - lo + 1)
        else:
            v = rng.pick(INT32)
        f = set_config_raw(self._seq(), key, v)
        if rng.below(4) == 0:
            f = mutate(rng, f, self.corpus)
        self._send(f, self._dt())

    def _send(self, f, dt):
        return self.h.feed(f, dt)

    def upload_step(self):
        rng = self.rng
        h = self.h
        h.uploads += 1
        k = rng.below(12)
        if k == 0:
            slot = rng.pick((0, 1, 7, 16, 255))
        else:
            slot = P.USER_SLOT_FIRST + rng.below(P.USER_SLOT_LAST - P.USER_SLOT_FIRST + 1)
        nseg = 17 if rng.below(20) == 0 else 1 + rng.below(P.MAX_SEGMENTS)
        loops = P.LOOPS_DEFAULT if rng.below(16) == 0 else rng.below(255)
        segs = [_rand_segment(rng) for _ in range(nseg)]
        valid = P.USER_SLOT_FIRST <= slot <= P.USER_SLOT_LAST and nseg <= P.MAX_SEGMENTS
        chunks = []
        for first in range(0, nseg, 2):
            part = tuple(segs[first:first + 2])
            if valid:
                chunks.append(bytearray(P.encode_command(P.OP_DEFINE, self._seq(), slot, nseg, first, loops, part)))
            else:
                chunks.append(define_raw(self._seq(), slot, nseg, first, loops, part))
        m = rng.below(14)
        clean = m < 6
        nc = len(chunks)
        if m == 6:  # duplicate a chunk
            i = rng.below(nc)
            chunks.insert(i, bytearray(chunks[i]))
        elif m == 7 and nc > 1:  # swap two chunks
            i = rng.below(nc - 1)
            c = chunks[i]
            chunks[i] = chunks[i + 1]
            chunks[i + 1] = c
        elif m == 8:  # drop a chunk: the slot must not change
            chunks.pop(rng.below(nc))
        elif m == 9:  # mutate one chunk
            i = rng.below(nc)
            chunks[i] = mutate(rng, chunks[i], self.corpus)
        elif m == 10:  # restart midway
            chunks.insert(rng.below(nc + 1), bytearray(chunks[0]))
        elif m == 11:  # interleave a chunk of another upload
            other = P.USER_SLOT_FIRST + rng.below(8)
            chunks.insert(rng.below(nc + 1), bytearray(P.encode_command(
                P.OP_DEFINE, self._seq(), other, 2, 0, 1, (_rand_segment(rng),))))
        elif m == 12:  # a chunk that claims another total
            i = rng.below(nc)
            chunks[i][3] = rng.pick((0, 1, 2, 15, 16, 17, 255))
        elif m == 13:  # reversed order
            chunks.reverse()
        if loops == P.LOOPS_DEFAULT:
            clean = False  # known: refused by the device (define-loops-default)
        via_link = rng.below(4) == 0
        acks = 0
        gen0 = h.dev.bank.gen[slot] if 0 <= slot < P.N_SLOTS else 0
        stale = h.dev.bank.pending()[0] == slot  # an older upload may be completed
        mism = h.mismatches
        for c in chunks:
            dt = rng.pick((0, 1, 10, 10, 10, 30))
            if via_link:
                h.feed_bytes(bytearray(b"\x00") + P.wrap(c), dt, rng.below(2) == 0)
                try:
                    r = (split_replies(h.tx.buf) or [None])[0]
                except P.ProtocolError:
                    r = None
            else:
                r = h.feed(c, dt)
            if r is not None and len(c) > 1 and bytes(r) == P.encode_ack(c[1], P.OP_DEFINE):
                acks += 1
        bank = h.dev.bank
        if clean and valid:
            if acks != len(chunks) or bank.segments(slot) != [tuple(s) for s in segs] \
                    or bank.loops[slot] != loops:
                h.flag("upload_not_committed", "slot %d %d segs %d acks" % (slot, nseg, acks))
            else:
                h.uploads_committed += 1
        elif m == 8 and valid and not stale and bank.gen[slot] != gen0:
            # an upload with a chunk missing must never reach the slot
            h.flag("partial_upload_committed", "slot %d" % slot,
                   "define-total-mismatch" if h.mismatches != mism else None)
        if 0 <= slot < P.N_SLOTS and rng.below(2):
            if rng.below(2):
                h.feed(bytearray(P.encode_command(P.OP_PLAY, self._seq(), slot if slot else 1,
                                                  rng.below(201), rng.below(256))), self._dt())
            else:
                h.feed(bytearray(P.encode_setpoint(self._seq(), rng.below(P.POS_MAX + 1),
                                                   rng.below(P.DEPTH_MAX + 1), slot if slot else 1)),
                       self._dt())

    def envelope_step(self):
        rng = self.rng
        data = bytearray()
        if rng.below(2):
            data.append(0)  # resynchronise first
        for _ in range(1 + rng.below(3)):
            c = rng.below(12)
            if c < 4:
                data.extend(rng.pick(self.envs))
            elif c < 6:
                data.extend(P.wrap(mutate(rng, rng.pick(self.corpus), self.corpus)[:22]))
            elif c < 8:
                e = bytearray(rng.pick(self.envs))
                data.extend(mutate(rng, e, self.envs))
                if rng.below(2):
                    data.append(0)
            elif c == 8:
                data.extend(rng.bytes(1 + rng.below(30)))
            elif c == 9:
                for _ in range(25 + rng.below(16)):
                    data.append(1 + rng.below(255))
                data.append(0)
            elif c == 10:
                e = rng.pick(self.envs)
                data.extend(e[:len(e) - 1])  # no delimiter: runs into the next one
            else:
                data.append(0)
                data.append(0x0D)
                data.append(0x03 if rng.below(2) else rng.next() & 0xFF)
                data.extend(rng.pick(self.envs))
        service = rng.below(2) == 0
        self.h.feed_bytes(data, self._dt(), service)


MODES = ("open", "auth", "legit")


def _fuzzer(mode, seed, known, probe_every, config_period, reboot_period):
    if mode == "open":
        return Fuzzer(seed, known, probe_every, config_period, reboot_period)
    import fuzz_auth  # the auth-required device (tests/mp/fuzz_auth.py)

    return fuzz_auth.AuthFuzzer(seed, known, mode == "legit", probe_every, config_period, reboot_period)


def run(seed, frames, known=(), epoch_len=25000, first_epoch=0, probe_every=100,
        config_period=2500, reboot_period=10000, progress=None, mode="open"):
    """Fuzz `frames` frames in epochs of epoch_len (each a fresh device and
    PRNG stream mix32(seed, epoch), so any epoch replays on its own).
    mode: "open" (no secret), "auth" (provisioned device; the fuzzer holds
    the secret and mixes its sealed frames with forgeries and handshakes) or
    "legit" (a legitimate host streams sealed setpoints, an attacker without
    the secret interleaves its frames). Returns the merged summary dict (see
    Harness.summary) + elapsed_us."""
    if mode not in MODES:
        raise ValueError("mode must be one of %r" % (MODES,))
    total = None
    e = first_epoch
    done = 0
    t0 = now_us()
    while done < frames:
        n = epoch_len if frames - done > epoch_len else frames - done
        fz = _fuzzer(mode, mix32(seed, e), known, probe_every, config_period, reboot_period)
        fz.h.tag = (seed, e)
        fz.run(n)
        s = fz.h.summary()
        done += s["frames"]
        total = s if total is None else _merge(total, s)
        e += 1
        if progress is not None:
            progress(done, total)
    total["elapsed_us"] = elapsed_us(t0)
    total["seed"] = seed
    total["mode"] = mode
    total["epochs"] = e - first_epoch
    return total


def _merge(a, b):
    out = {}
    for k in a:
        va = a[k]
        vb = b[k]
        if k == "digest":
            out[k] = ((va ^ vb) * 16777619) & MASK32
        elif k == "records":
            out[k] = (va + vb)[:MAX_RECORDS]
        elif isinstance(va, dict):
            m = dict(va)
            for kk in vb:
                m[kk] = m.get(kk, 0) + vb[kk]
            out[k] = m
        elif isinstance(va, list):
            out[k] = [va[i] + vb[i] for i in range(len(va))]
        else:
            out[k] = va + vb
    return out


def fuzz_frames(seed, n):
    """The first n direct-path fuzz frames of a seed (no device): the
    baseline workload."""
    rng = Rng(seed)
    corpus = build_corpus(rng)
    out = []
    for _ in range(n):
        f = mutate(rng, rng.pick(corpus), corpus) if rng.below(4) else bytearray(rng.pick(corpus))
        out.append(f)
    return out


def baseline(seed, n=20000):
    """Frames/s of the bare codec decode (decode_command, or the setpoint
    decoder for SETPOINTs) over fuzz frames, in the same interpreter."""
    frames = fuzz_frames(seed, n)
    sp = [0, 0, 0, 0]
    t0 = now_us()
    for f in frames:
        if f and f[0] == P.OP_SETPOINT:
            P.decode_setpoint_into(f, len(f), sp)
        else:
            try:
                P.decode_command(bytes(f))
            except P.ProtocolError:
                pass
    us = elapsed_us(t0)
    return {"frames": n, "elapsed_us": us, "fps": n * 1000000 // (us if us > 0 else 1)}


def run_vector(vec, known=(), probe_seed=1):
    """Replay one regression vector (steps [kind, hex, dt]: "f" frame, "e"
    serial bytes, "t" tick, "r" reboot) on a fresh device, then a probe.
    Returns the summary. A vector with "auth" runs on the provisioned
    device (fuzz_auth.run_vector)."""
    if vec.get("auth"):
        import fuzz_auth

        return fuzz_auth.run_vector(vec, known, probe_seed)
    h = Harness(known, start_ms=vec.get("start_ms", START_MS))
    for step in vec["steps"]:
        kind = step[0]
        data = bytearray(bytes.fromhex(step[1]))
        dt = step[2]
        if kind == "f":
            h.feed(data, dt)
        elif kind == "e":
            h.feed_bytes(data, dt, len(step) > 3 and step[3] == "service")
        elif kind == "t":
            h.tick(dt)
        elif kind == "r":
            h.reboot()
    h.probe(Rng(probe_seed))
    return h.summary()
