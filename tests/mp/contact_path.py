# The contact's physical path, measured the way issue 22 §1 asks: the real
# firmware (Device on EmuHal's virtual clock) is driven through moves, and
# after EVERY 10 ms tick the forward kinematics of the pulses it commands is
# taken in the frame of the config in force at that tick (the table that
# drives motion, Device.servos). Shared by tests/firmware/test_contact_path.py
# (CPython and the MicroPython unix port) and tools/soak_contact_path.py.
#
# A Probe records the deepest point past the contact line (mm) and the
# furthest excursion outside the stroke [0, stroke cap] (mm) over all ticks.

import cohaptics_protocol as P
from recyglide import app
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS

PERIOD_MS = 10
SETTLE_TICKS = 300  # a move ends when the pulses stop changing, or after 3 s


class Probe:
    def __init__(self, stored=None, fs=None):
        """stored: {config key: value} saved before boot (None: defaults)."""
        self.hal = EmuHal(trace_capacity=4)
        if stored:
            from recyglide import config

            fs = fs or MemFS()
            cfg = config.defaults(P.default_envelope())
            for k in stored:
                cfg[k] = stored[k]
            config.ConfigStore(fs).save(cfg, [])
        self.fs = fs
        self.seq = 0
        self.deepest = -1e9  # mm past the contact line
        self.outside = 0.0  # mm outside the stroke
        self.ticks = 0
        self.moves = 0
        self.overspeed = 0.0  # fastest servo step / the joint limit of that tick
        self.dev = Device(self.hal, fs)
        self.last = (self.hal.servo_ns[0], self.hal.servo_ns[1])
        self.measure()

    # --- the measure -----------------------------------------------------------
    def measure(self):
        dev = self.dev
        ns = self.hal.servo_ns
        c = dev.servos.contact_from_pulses(ns[0], ns[1])
        if c is None:  # pulses no linkage closure reaches: worst case
            self.deepest = 1e9
            return
        pos, depth = c
        step = max(abs(ns[0] - self.last[0]), abs(ns[1] - self.last[1]))
        self.last = (ns[0], ns[1])
        ratio = step / (dev.joint_ns_ms * PERIOD_MS)
        if ratio > self.overspeed:
            self.overspeed = ratio
        if depth > self.deepest:
            self.deepest = depth
        over = max(-pos, pos - dev.stroke_cap / 100.0)
        if over > self.outside:
            self.outside = over

    def tick(self):
        self.hal.advance(PERIOD_MS)
        app.step(self.dev, (), self.hal.ticks_ms())  # the tick (and a slice of any table build)
        self.ticks += 1
        self.measure()

    # --- frames --------------------------------------------------------------
    def send(self, frame):
        self.seq = (self.seq + 1) & 0xFF
        buf = bytearray(frame)
        buf[1] = self.seq
        r = self.dev.handle(buf, len(buf))
        return None if r is None else P.decode_event(bytes(r))

    def settle(self, frame=None, max_ticks=SETTLE_TICKS):
        """Tick until the commanded pulses rest (or max_ticks), resending
        frame every tick (the host's 100 Hz stream) when given."""
        ns = self.hal.servo_ns
        still = 0
        for _ in range(max_ticks):
            if frame is not None:
                self.send(frame)
            before = (ns[0], ns[1])
            self.tick()
            still = still + 1 if (ns[0], ns[1]) == before else 0
            if still >= 3:
                break
        self.moves += 1

    # --- the moves -------------------------------------------------------------
    def setpoint(self, pos, depth):
        self.settle(P.encode_setpoint(0, pos, depth, P.VIB_OFF))

    def stop(self):
        self.send(P.encode_command(P.OP_STOP, 0))
        self.settle(P.encode_command(P.OP_HEARTBEAT, 0))

    def silent(self):
        """The host goes quiet: the link watchdog fires, the contact goes home."""
        for _ in range(self.dev.timeout // PERIOD_MS + 2):
            if self.dev.state == P.STATE_SAFE:
                break
            self.tick()
        self.settle(None)

    def set_config(self, key, value):
        """SET_CONFIG while the host keeps the link alive; returns 0 or the
        error code. Ticks until the motion it causes has settled."""
        for _ in range(200):  # wait out a rate limit (the heavy bucket)
            r = self.send(P.encode_command(P.OP_SET_CONFIG, 0, key, value))
            if r["event"] != "error" or r["code"] != P.ERR_RATE_LIMITED:
                break
            self.tick()
        self.settle(P.encode_command(P.OP_HEARTBEAT, 0))
        return r["code"] if r["event"] == "error" else 0

    def reboot(self):
        """Power cycle with the stored config (the first pulse is unbounded:
        the measure restarts at the boot pose)."""
        self.hal = EmuHal(trace_capacity=4)
        self.dev = Device(self.hal, self.fs)
        self.last = (self.hal.servo_ns[0], self.hal.servo_ns[1])
        self.measure()


# --- random runs (the property test and the soak tool) ------------------------
# Every transition issue 22 lists: setpoints (streamed for a while, often
# cut short by the next action), STOP, the host falling silent (the link
# watchdog), config changes that move the contact (contact_y, trims, pulse
# ranges, home position and lift) or its speed, and a reboot with the
# config saved. Values: anywhere inside the default factory envelope.
CONFIG_RANGES = (
    (P.CFG_CONTACT_Y, 40000, 45000), (P.CFG_S1_TRIM, -50, 50), (P.CFG_S2_TRIM, -50, 50),
    (P.CFG_HOME_POS, 0, P.POS_MAX), (P.CFG_HOME_LIFT, 0, 10000), (P.CFG_SLEW_DEG_S, 10, 3000),
    (P.CFG_CONTACT_SPEED, 5, 300), (P.CFG_SERVO_MS_PER_60, 200, 2000),
    (P.CFG_S1_PULSE_MIN, 500, 900), (P.CFG_S1_PULSE_MAX, 2100, 2500),
    (P.CFG_S2_PULSE_MIN, 500, 900), (P.CFG_S2_PULSE_MAX, 2100, 2500),
)
KINDS = ("sp", "sp", "sp", "sp", "stop", "silent", "cfg", "cfg", "reboot")


class Lcg:
    """The same pseudo-random numbers under CPython and MicroPython."""

    def __init__(self, seed):
        self.x = (seed * 2654435761 + 12345) & 0x7FFFFFFF

    def below(self, n):
        self.x = (self.x * 1103515245 + 12345) & 0x7FFFFFFF
        return (self.x >> 8) % n


def random_actions(seed, n):
    r = Lcg(seed)
    out = []
    for _ in range(n):
        kind = KINDS[r.below(len(KINDS))]
        ticks = 1 + r.below(60)
        if kind == "sp":
            out.append(("sp", r.below(P.POS_MAX + 1), r.below(P.DEPTH_MAX + 1), ticks))
        elif kind == "cfg":
            key, lo, hi = CONFIG_RANGES[r.below(len(CONFIG_RANGES))]
            out.append(("cfg", key, lo + r.below(hi - lo + 1), ticks))
        elif kind == "stop":
            out.append(("stop", ticks))
        else:
            out.append((kind,))
    return out


def run_actions(actions, probe=None):
    """Drive a probe (default: a fresh board with a filesystem) through
    actions; returns it (deepest, outside, ticks, moves)."""
    p = probe or Probe(fs=MemFS())
    hb = P.encode_command(P.OP_HEARTBEAT, 0)
    for a in actions:
        kind = a[0]
        if kind == "sp":
            frame = P.encode_setpoint(0, a[1], a[2], P.VIB_OFF)
            for _ in range(a[3]):
                p.send(frame)
                p.tick()
        elif kind == "stop":
            p.send(P.encode_command(P.OP_STOP, 0))
            for _ in range(a[1]):
                p.send(hb)
                p.tick()
        elif kind == "cfg":
            p.send(P.encode_command(P.OP_SET_CONFIG, 0, a[1], a[2]))
            for _ in range(a[3]):
                p.send(hb)
                p.tick()
        elif kind == "silent":
            p.silent()
        elif kind == "reboot":
            p.send(P.encode_command(P.OP_SAVE_CONFIG, 0))
            p.reboot()
        p.moves += 1
    return p


def arrival(p, pos=3750, depth=20):
    """Stream one setpoint for up to 30 s of board time; the distance (mm)
    between where the pulses put the contact and where it was sent."""
    frame = P.encode_setpoint(0, pos, depth, P.VIB_OFF)
    for _ in range(3000):
        p.send(frame)
        p.tick()
        d = p.dev
        if d.pending is None and d.cur_p == d.goal_p and d.cur_d == d.goal_d and not d.resync:
            break
    c = p.dev.servos.contact_from_pulses(p.hal.servo_ns[0], p.hal.servo_ns[1])
    return abs(c[0] - pos / 100.0) + abs(c[1] - depth / 10.0)


def random_run(seed, n):
    """(deepest mm past the line, mm outside the stroke, fastest servo step
    / its limit, mm off a setpoint at the end, ticks, moves)."""
    p = run_actions(random_actions(seed, n))
    off = arrival(p)
    return round(p.deepest, 4), round(p.outside, 4), round(p.overspeed, 4), round(off, 4), p.ticks, p.moves


def named_move(name):
    """Deepest point past the line (mm) of one move of the issue's table."""
    if name == "slew_3000":
        p = Probe({P.CFG_SLEW_DEG_S: 3000})
    else:
        p = Probe()
    start = {"setpoint_0_0_to_75_4": (0, 0), "setpoint_0_4_to_75_0": (0, 4 * 10)}.get(name, (7500, 40))
    p.setpoint(start[0], start[1])
    p.deepest = -1e9  # measured from the start point on
    if name == "watchdog":
        p.silent()
    elif name == "stop":
        p.stop()
    elif name in ("setpoint_75_4_to_0_0", "slew_3000"):
        p.setpoint(0, 0)
    elif name == "setpoint_0_0_to_75_4":
        p.setpoint(7500, 40)
    elif name == "setpoint_0_4_to_75_0":
        p.setpoint(7500, 0)
    return p.deepest


NAMED = ("watchdog", "stop", "setpoint_75_4_to_0_0", "setpoint_0_0_to_75_4", "setpoint_0_4_to_75_0", "slew_3000")
