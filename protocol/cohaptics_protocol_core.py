# CoHaptics wire protocol, device core: the one definition of every constant
# and check, shared by the RecyGlide firmware (MicroPython) and the host SDK
# (CPython). See PROTOCOL.md. This module is all the board gets of the
# protocol: constants, the command decoders, the device's event encoders, the
# serial envelope's device half, and the handshake / CMAC / sealed-event code
# the firmware runs. The host's encoders, event decoders, the envelope reader
# and the CPython AES stand-in are in cohaptics_protocol (host extras), which
# imports this module and redefines nothing.
#
# Portability rules: no typing, no dataclasses, no f-strings, struct and
# plain byte indexing only. The setpoint decoder used by the device's 100 Hz
# path writes into a caller-owned list and allocates nothing.
# Per-frame device functions are @micropython.native: MicroPython takes the
# frame of a bytecode function whose locals + stack exceed 11 words from the
# heap at every call; native code keeps it on the C stack (and runs faster).
# Native loops do not run scheduled callbacks (BLE IRQs), so keep them short.
# On CPython the decorator is a no-op.

import struct
import sys

if sys.implementation.name == "micropython":
    import micropython
else:  # CPython (host SDK, firmware tests), even with a PyPI "micropython" around

    class micropython:
        """No-op stand-ins for the MicroPython compiler's markers, defined
        once here: the firmware modules import this name from this module.
        MicroPython recognises `@micropython.native` only written literally,
        so every module using it needs the name `micropython` bound."""

        @staticmethod
        def native(f):
            return f

        @staticmethod
        def const(x):
            return x


# 2.0: in a session, ACK / ERROR / CONFIG carry a tag and STATUS becomes
# SEALED_STATUS (PROTOCOL.md, Versioning and Sealed events); the factory
# envelope (errors 19, 20; status flag 0x10).
PROTO_MAJOR = 2
PROTO_MINOR = 1

# --- GATT layout -----------------------------------------------------------
SERVICE_UUID = "c0a70001-5e1d-4b7a-9f3c-52ec0bada701"
COMMAND_UUID = "c0a70002-5e1d-4b7a-9f3c-52ec0bada701"
EVENT_UUID = "c0a70003-5e1d-4b7a-9f3c-52ec0bada701"
CAPS_UUID = "c0a70004-5e1d-4b7a-9f3c-52ec0bada701"
DEVICE_NAME = "RecyGlide"

MAX_FRAME = 20  # default ATT payload: no host or OS ever splits a frame

# --- command opcodes (host -> device) ----------------------------------------
OP_SETPOINT = 0x01
OP_VIBRATE = 0x02
OP_PLAY = 0x03
OP_DEFINE = 0x04
OP_STOP = 0x05
OP_GET_CONFIG = 0x06
OP_SET_CONFIG = 0x07
OP_SAVE_CONFIG = 0x08
OP_HEARTBEAT = 0x09
OP_GET_CAPS = 0x0A
OP_GET_STATUS = 0x0B
# 0x10-0x1F: reserved for the authentication handshake (CAP_AUTH).
OP_AUTH_FIRST = 0x10
OP_AUTH_LAST = 0x1F
OP_AUTH_HELLO = 0x10  # host nonce -> EV_CHALLENGE
OP_AUTH_PROVE = 0x11  # host proof -> EV_AUTH_OK or ERR_AUTH_FAILED

# --- event opcodes (device -> host) -------------------------------------------
EV_STATUS = 0x80
EV_ERROR = 0x81
EV_ACK = 0x82
EV_CONFIG = 0x83
EV_CAPS = 0x84
EV_CHALLENGE = 0x85
EV_AUTH_OK = 0x86
EV_SEALED_STATUS = 0x87  # STATUS inside an authenticated session (tagged)

# --- error codes ---------------------------------------------------------------
ERR_TOO_SHORT = 1
ERR_TOO_LONG = 2
ERR_UNKNOWN_OPCODE = 3
ERR_OUT_OF_RANGE = 4
ERR_BAD_SLOT = 5
ERR_PATTERN_ORDER = 6
ERR_PATTERN_TOO_LARGE = 7
ERR_BAD_CONFIG_KEY = 8
ERR_READ_ONLY = 9
ERR_STORAGE = 10
ERR_BAD_CRC = 11
ERR_BAD_ENVELOPE = 12
ERR_NOT_AUTHENTICATED = 13
ERR_AUTH_FAILED = 14
ERR_REPLAY = 15
ERR_RATE_LIMITED = 16
ERR_BAD_STATE = 17
ERR_INTERNAL = 18
ERR_OUTSIDE_ENVELOPE = 19
ERR_CONFIG_CONFLICT = 20

ERROR_NAMES = {
    ERR_TOO_SHORT: "frame too short",
    ERR_TOO_LONG: "frame too long",
    ERR_UNKNOWN_OPCODE: "unknown opcode",
    ERR_OUT_OF_RANGE: "field out of range",
    ERR_BAD_SLOT: "bad pattern slot",
    ERR_PATTERN_ORDER: "pattern chunk out of order",
    ERR_PATTERN_TOO_LARGE: "pattern too large",
    ERR_BAD_CONFIG_KEY: "unknown config key",
    ERR_READ_ONLY: "read-only",
    ERR_STORAGE: "storage failure",
    ERR_BAD_CRC: "bad CRC in envelope",
    ERR_BAD_ENVELOPE: "malformed envelope",
    ERR_NOT_AUTHENTICATED: "not authenticated",
    ERR_AUTH_FAILED: "authentication failed",
    ERR_REPLAY: "replayed or stale command",
    ERR_RATE_LIMITED: "rate limited",
    ERR_BAD_STATE: "not allowed in this state",
    ERR_INTERNAL: "internal firmware error (frame ignored)",
    ERR_OUTSIDE_ENVELOPE: "outside the device's factory envelope (only 'cohaptics flash --envelope' changes it)",
    ERR_CONFIG_CONFLICT: "conflicts with the rest of the config (a pulse minimum above its maximum, "
                         "home past the stroke, or a linkage that cannot reach the contact line)",
}

# --- setpoint units and limits ------------------------------------------------
POS_MAX = 7500  # contact position along the stroke, 0.01 mm units (75 mm)
DEPTH_MAX = 40  # contact depth, 0.1 mm units (4 mm)
VIB_OFF = 0x00  # setpoint vibration byte: motors off
VIB_KEEP = 0xFF  # setpoint vibration byte: leave vibration as it is

# --- pattern slots ----------------------------------------------------------------
SLOT_NONE = 0
SLOT_SLIDE = 1  # mode 1, d > d_AT: slide only, no vibration
SLOT_NEAR = 2  # mode 2, d_ACT < d <= d_AT: one motor at 40 %
SLOT_CRITICAL = 3  # mode 3, d <= d_ACT (FDCM): both motors at 70 %
SLOT_PULSE = 4
SLOT_DOUBLE_PULSE = 5
SLOT_RAMP = 6
SLOT_LINK_LOST = 7
BUILTIN_SLOTS = 7
USER_SLOT_FIRST = 8
USER_SLOT_LAST = 15
N_SLOTS = 16
MAX_SEGMENTS = 16  # per pattern
SEG_SIZE = 6  # u16 duration ms, u8 m1 start, u8 m1 end, u8 m2 start, u8 m2 end
SEGS_PER_CHUNK = 2
INTENSITY_MAX = 100  # percent
SCALE_MAX = 200  # percent, play-pattern intensity scale

# --- device states --------------------------------------------------------------
STATE_IDLE = 0
STATE_ACTIVE = 1
STATE_SAFE = 2

# status flags
FLAG_CONFIG_DEFAULTED = 0x01  # config file missing or corrupt at boot
FLAG_LINK_LOST = 0x02  # the link watchdog has tripped since boot
FLAG_CLAMPED = 0x04  # last setpoint was clamped into the workspace
FLAG_AUTHENTICATED = 0x08
FLAG_ENVELOPE_FAULT = 0x10  # factory.json present but unreadable: depth held at 0

# capability flags
CAP_AUTH = 0x0001  # device supports the authentication handshake
CAP_AUTH_REQUIRED = 0x0002  # actuation refused until authenticated
CAP_PERSIST = 0x0004  # config persisted to flash
CAP_BATTERY = 0x0008

# --- configuration keys -------------------------------------------------------------
# (key, name, minimum, maximum, default); every value is an int32 on the wire.
# Lengths are micrometres, angles tenths of a degree, pulses microseconds.
CFG_LINK_TIMEOUT_MS = 1
CFG_STATUS_PERIOD_MS = 2
CFG_SLEW_DEG_S = 3
CFG_M1_THRESHOLD = 4
CFG_M2_THRESHOLD = 5
CFG_S1_PULSE_MIN = 6
CFG_S1_PULSE_MAX = 7
CFG_S1_TRIM = 8
CFG_S1_DIR = 9
CFG_S1_NEUTRAL = 10
CFG_S2_PULSE_MIN = 11
CFG_S2_PULSE_MAX = 12
CFG_S2_TRIM = 13
CFG_S2_DIR = 14
CFG_S2_NEUTRAL = 15
CFG_AXIS_SEP = 16
CFG_PROXIMAL = 17
CFG_DISTAL = 18
CFG_CONTACT_Y = 19
CFG_HOME_POS = 20
CFG_HOME_LIFT = 21
CFG_US_PER_90 = 22
CFG_CONTACT_SPEED = 23
CFG_SERVO_MS_PER_60 = 24

CONFIG_KEYS = (
    (CFG_LINK_TIMEOUT_MS, "link_timeout_ms", 100, 10000, 500),
    (CFG_STATUS_PERIOD_MS, "status_period_ms", 0, 5000, 100),
    (CFG_SLEW_DEG_S, "slew_deg_s", 10, 3000, 600),
    (CFG_M1_THRESHOLD, "m1_threshold_pct", 0, 100, 20),
    (CFG_M2_THRESHOLD, "m2_threshold_pct", 0, 100, 20),
    (CFG_S1_PULSE_MIN, "s1_pulse_min_us", 400, 2600, 500),
    (CFG_S1_PULSE_MAX, "s1_pulse_max_us", 400, 2600, 2500),
    (CFG_S1_TRIM, "s1_trim_ddeg", -300, 300, 0),
    (CFG_S1_DIR, "s1_direction", -1, 1, 1),
    (CFG_S1_NEUTRAL, "s1_neutral_ddeg", -1800, 1800, 1400),
    (CFG_S2_PULSE_MIN, "s2_pulse_min_us", 400, 2600, 500),
    (CFG_S2_PULSE_MAX, "s2_pulse_max_us", 400, 2600, 2500),
    (CFG_S2_TRIM, "s2_trim_ddeg", -300, 300, 0),
    (CFG_S2_DIR, "s2_direction", -1, 1, 1),
    (CFG_S2_NEUTRAL, "s2_neutral_ddeg", -1800, 1800, 400),
    (CFG_AXIS_SEP, "axis_sep_um", 2000, 80000, 20000),
    (CFG_PROXIMAL, "proximal_um", 5000, 100000, 25000),
    (CFG_DISTAL, "distal_um", 5000, 150000, 50000),
    (CFG_CONTACT_Y, "contact_y_um", 5000, 200000, 45000),
    (CFG_HOME_POS, "home_pos", 0, POS_MAX, 0),
    (CFG_HOME_LIFT, "home_lift_um", 0, 10000, 3000),
    (CFG_US_PER_90, "us_per_90deg", 300, 2000, 1000),
    # The contact's speed along its path, and the servo's own top speed
    # (its datasheet's time per 60 deg; hobby servos 100..200 ms at
    # 4.8-6 V, the default the slow end): PROTOCOL.md, Motion.
    (CFG_CONTACT_SPEED, "contact_speed_mm_s", 5, 500, 150),
    (CFG_SERVO_MS_PER_60, "servo_ms_per_60deg", 50, 2000, 200),
)

CONFIG_BY_KEY = {}
CONFIG_BY_NAME = {}
for _row in CONFIG_KEYS:
    CONFIG_BY_KEY[_row[0]] = _row
    CONFIG_BY_NAME[_row[1]] = _row
_DIRECTION_KEYS = (CFG_S1_DIR, CFG_S2_DIR)


def check_config(key, value):
    """Return 0 if value is acceptable for key, else an ERR_* code."""
    row = CONFIG_BY_KEY.get(key)
    if row is None:
        return ERR_BAD_CONFIG_KEY
    if value < row[2] or value > row[3]:
        return ERR_OUT_OF_RANGE
    if key in _DIRECTION_KEYS and value == 0:
        return ERR_OUT_OF_RANGE
    return 0


# --- factory envelope (PROTOCOL.md, Security: Factory envelope) -----------------
# Hard limits SET_CONFIG cannot leave. `cohaptics flash` writes them to the
# board's ENVELOPE_FILE in maintenance mode; no command writes that file. A
# board without one uses these conservative defaults: the servo pulse range
# of typical hobby servos, +-5 deg of trim, the linkage and servo model as
# built, and a contact line that may be raised 5 mm but never lowered (its
# upper limit is the contact line the depth is measured from).
ENVELOPE_FILE = "factory.json"
ENVELOPE_VERSION = 1
ENVELOPE_LIMITS = (  # (key, lo, hi); other keys: their CONFIG_KEYS range
    (CFG_S1_PULSE_MIN, 500, 2500), (CFG_S1_PULSE_MAX, 500, 2500),
    (CFG_S2_PULSE_MIN, 500, 2500), (CFG_S2_PULSE_MAX, 500, 2500),
    (CFG_S1_TRIM, -50, 50), (CFG_S2_TRIM, -50, 50),
    (CFG_S1_DIR, 1, 1), (CFG_S2_DIR, 1, 1),
    (CFG_S1_NEUTRAL, 1400, 1400), (CFG_S2_NEUTRAL, 400, 400),
    (CFG_US_PER_90, 1000, 1000),
    (CFG_AXIS_SEP, 20000, 20000), (CFG_PROXIMAL, 25000, 25000), (CFG_DISTAL, 50000, 50000),
    (CFG_CONTACT_Y, 40000, 45000),
    (CFG_CONTACT_SPEED, 5, 300), (CFG_SERVO_MS_PER_60, 200, 2000),
)
_PULSE_PAIRS = ((CFG_S1_PULSE_MIN, CFG_S1_PULSE_MAX), (CFG_S2_PULSE_MIN, CFG_S2_PULSE_MAX))


def default_envelope():
    """The envelope of a board without ENVELOPE_FILE: {"limits": {key: (lo,
    hi)} for every config key, "depth_max": 0.1 mm, "stroke": 0.01 mm}."""
    limits = {}
    for row in CONFIG_KEYS:
        limits[row[0]] = (row[2], row[3])
    for key, lo, hi in ENVELOPE_LIMITS:
        limits[key] = (lo, hi)
    return {"limits": limits, "depth_max": DEPTH_MAX, "stroke": POS_MAX}


def _int_in(v, lo, hi, what):
    if not isinstance(v, int) or isinstance(v, bool) or v < lo or v > hi:
        raise ValueError("%s must be a whole number %d..%d, got %r" % (what, lo, hi, v))
    return v


def parse_envelope(obj):
    """ENVELOPE_FILE contents (decoded JSON) -> envelope dict; ValueError
    says what is wrong. Limits are by key name; unnamed keys keep the
    defaults; every limit must lie inside the key's protocol range."""
    if not isinstance(obj, dict) or obj.get("v") != ENVELOPE_VERSION:
        raise ValueError("not a version %d factory envelope" % ENVELOPE_VERSION)
    env = default_envelope()
    env["depth_max"] = _int_in(obj.get("depth_max", DEPTH_MAX), 0, DEPTH_MAX, "depth_max (0.1 mm)")
    env["stroke"] = _int_in(obj.get("stroke", POS_MAX), 0, POS_MAX, "stroke (0.01 mm)")
    limits = obj.get("limits", {})
    if not isinstance(limits, dict):
        raise ValueError("limits must map config key names to [min, max]")
    for name in limits:
        row = CONFIG_BY_NAME.get(name)
        pair = limits[name]
        if row is None:
            raise ValueError("unknown config key %r in limits" % name)
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise ValueError("limits.%s must be [min, max]" % name)
        lo = _int_in(pair[0], row[2], row[3], "limits.%s min" % name)
        hi = _int_in(pair[1], lo, row[3], "limits.%s max" % name)
        if row[0] in _DIRECTION_KEYS and lo == 0 and hi == 0:
            raise ValueError("limits.%s cannot be only 0" % name)
        env["limits"][row[0]] = (lo, hi)
    return env


def check_envelope(env, key, value):
    """0, or ERR_OUTSIDE_ENVELOPE if value leaves the envelope's limit for key."""
    lo, hi = env["limits"][key]
    return ERR_OUTSIDE_ENVELOPE if value < lo or value > hi else 0


def check_config_set(cfg, env):
    """Rules across keys for a whole config (dict key -> value): 0 or
    ERR_CONFIG_CONFLICT. (The linkage check needs the kinematics: the
    firmware adds it.)"""
    for lo_key, hi_key in _PULSE_PAIRS:
        if cfg[lo_key] >= cfg[hi_key]:
            return ERR_CONFIG_CONFLICT
    if cfg[CFG_HOME_POS] > env["stroke"]:
        return ERR_CONFIG_CONFLICT
    return 0


class ProtocolError(Exception):
    """A frame or field the protocol does not allow; .code is an ERR_* code."""

    def __init__(self, code, message=None):
        super().__init__(message or ERROR_NAMES.get(code, "protocol error"))
        self.code = code


# --- command frames ------------------------------------------------------------------
# opcode -> (frame length, field names, struct format of the payload after op+seq)
# DEFINE is the one variable-length command: a 6-byte header plus 1 or 2 segments.
COMMANDS = {
    OP_SETPOINT: (6, ("position", "depth", "vib"), "<HBB"),
    OP_VIBRATE: (6, ("m1", "m2", "duration_ms"), "<BBH"),
    OP_PLAY: (5, ("slot", "scale", "loops"), "<BBB"),
    OP_DEFINE: (18, ("slot", "total", "first", "loops", "segments"), None),
    OP_STOP: (2, (), ""),
    OP_GET_CONFIG: (3, ("key",), "<B"),
    OP_SET_CONFIG: (7, ("key", "value"), "<Bi"),
    OP_SAVE_CONFIG: (2, (), ""),
    OP_HEARTBEAT: (2, (), ""),
    OP_GET_CAPS: (2, (), ""),
    OP_GET_STATUS: (2, (), ""),
}
DEFINE_HEADER = 6
LOOPS_DEFAULT = 0xFF  # PLAY/DEFINE loops byte: use the slot's default loop count


def _check_len(op, n):
    if n > MAX_FRAME:
        return ERR_TOO_LONG
    if n < 2:
        return ERR_TOO_SHORT
    spec = COMMANDS.get(op)
    if spec is None:
        return ERR_UNKNOWN_OPCODE
    if op == OP_DEFINE:
        if n < DEFINE_HEADER + SEG_SIZE:
            return ERR_TOO_SHORT
        if n > DEFINE_HEADER + SEGS_PER_CHUNK * SEG_SIZE:
            return ERR_TOO_LONG
        if (n - DEFINE_HEADER) % SEG_SIZE:
            return ERR_TOO_SHORT
        return 0
    if n < spec[0]:
        return ERR_TOO_SHORT
    if n > spec[0]:
        return ERR_TOO_LONG
    return 0


def _vib_ok(vib):
    return vib == VIB_OFF or vib == VIB_KEEP or 1 <= vib < N_SLOTS


@micropython.native
def decode_setpoint_into(buf, n, out):
    """Hot-path decoder: validate a SETPOINT frame held in buf[0:n] and write
    [seq, position, depth, vib] into the caller's list out. Returns 0 or an
    ERR_* code (out untouched on error). Allocates nothing."""
    if n > MAX_FRAME:
        return ERR_TOO_LONG
    if n < 6:
        return ERR_TOO_SHORT
    if n > 6:
        return ERR_TOO_LONG
    if buf[0] != OP_SETPOINT:
        return ERR_UNKNOWN_OPCODE
    pos = buf[2] | (buf[3] << 8)
    if pos > POS_MAX or buf[4] > DEPTH_MAX:
        return ERR_OUT_OF_RANGE
    vib = buf[5]
    if not (vib == VIB_OFF or vib == VIB_KEEP or 1 <= vib < N_SLOTS):
        return ERR_BAD_SLOT
    out[0] = buf[1]
    out[1] = pos
    out[2] = buf[4]
    out[3] = vib
    return 0


def _check_segment(dur, a1, b1, a2, b2):
    if dur < 1:
        return ERR_OUT_OF_RANGE
    for v in (a1, b1, a2, b2):
        if v > INTENSITY_MAX:
            return ERR_OUT_OF_RANGE
    return 0


def _check_fields(op, args):
    """Range checks shared by the encoders and decode_command; 0 or ERR_*."""
    if op == OP_SETPOINT:
        if not (0 <= args[0] <= POS_MAX and 0 <= args[1] <= DEPTH_MAX):
            return ERR_OUT_OF_RANGE
        if not _vib_ok(args[2]):
            return ERR_BAD_SLOT
    elif op == OP_VIBRATE:
        if not (0 <= args[0] <= INTENSITY_MAX and 0 <= args[1] <= INTENSITY_MAX):
            return ERR_OUT_OF_RANGE
        if not 0 <= args[2] <= 0xFFFF:
            return ERR_OUT_OF_RANGE
    elif op == OP_PLAY:
        if not 1 <= args[0] < N_SLOTS:
            return ERR_BAD_SLOT
        if not 0 <= args[1] <= SCALE_MAX:
            return ERR_OUT_OF_RANGE
        if not 0 <= args[2] <= 0xFF:
            return ERR_OUT_OF_RANGE
    elif op == OP_DEFINE:
        slot, total, first, loops, segs = args
        if not USER_SLOT_FIRST <= slot <= USER_SLOT_LAST:
            return ERR_READ_ONLY if 1 <= slot <= BUILTIN_SLOTS else ERR_BAD_SLOT
        if total > MAX_SEGMENTS:
            return ERR_PATTERN_TOO_LARGE
        if total < 1 or first + len(segs) > total:
            return ERR_OUT_OF_RANGE  # total 0, or a chunk past the total it declares
        if not 0 <= loops <= 0xFF:
            return ERR_OUT_OF_RANGE
        for s in segs:
            if len(s) != 5:
                return ERR_OUT_OF_RANGE
            if not 0 <= s[0] <= 0xFFFF or min(s) < 0:
                return ERR_OUT_OF_RANGE
            e = _check_segment(s[0], s[1], s[2], s[3], s[4])
            if e:
                return e
    elif op == OP_GET_CONFIG:
        if args[0] not in CONFIG_BY_KEY:
            return ERR_BAD_CONFIG_KEY
    elif op == OP_SET_CONFIG:
        return check_config(args[0], args[1])
    return 0


def decode_command(frame):
    """Decode any command frame into (opcode, seq, args tuple).
    Raises ProtocolError with the exact ERR_* code on any defect."""
    n = len(frame)
    op = frame[0] if n else 0
    err = _check_len(op, n)
    if err:
        raise ProtocolError(err)
    seq = frame[1]
    if op == OP_DEFINE:
        segs = []
        i = DEFINE_HEADER
        while i < n:
            segs.append(struct.unpack_from("<HBBBB", frame, i))
            i += SEG_SIZE
        args = (frame[2], frame[3], frame[4], frame[5], tuple(segs))
    else:
        args = struct.unpack_from(COMMANDS[op][2], frame, 2)
    err = _check_fields(op, args)
    if err:
        raise ProtocolError(err)
    return op, seq, args


# --- events -------------------------------------------------------------------------
STATUS_FORMAT = "<BBBBHBBBBHHBI"
STATUS_LEN = 19
BATTERY_UNKNOWN = 0xFF
CAPS_FORMAT = "<BBBBBHBBBHBBB"


def pack_status_into(buf, seq, state, flags, position, depth, m1, m2, slot,
                     frame_errors, envelope_errors, battery, uptime_ms):
    """Device side: fill a preallocated bytearray(STATUS_LEN)."""
    struct.pack_into(STATUS_FORMAT, buf, 0, EV_STATUS, seq, state, flags, position, depth,
                     m1, m2, slot, frame_errors & 0xFFFF, envelope_errors & 0xFFFF,
                     battery, uptime_ms & 0xFFFFFFFF)


def encode_error(seq, code, op):
    return bytes(bytearray((EV_ERROR, seq & 0xFF, code, op & 0xFF)))


def encode_ack(seq, op):
    return bytes(bytearray((EV_ACK, seq & 0xFF, op & 0xFF)))


def encode_config_value(seq, key, value):
    return struct.pack("<BBBi", EV_CONFIG, seq & 0xFF, key, value)


def encode_caps_payload(fw_version, flags, proto=None, stroke=POS_MAX, depth_max=DEPTH_MAX):
    """The capabilities record: GATT-readable as is, and the body of EV_CAPS.
    stroke and depth_max: the factory envelope's (0.01 mm, 0.1 mm)."""
    major, minor = proto if proto else (PROTO_MAJOR, PROTO_MINOR)
    return struct.pack(CAPS_FORMAT, major, minor, fw_version[0], fw_version[1], fw_version[2],
                       flags, N_SLOTS, USER_SLOT_FIRST, MAX_SEGMENTS, stroke, depth_max, 2, 2)


def encode_caps(seq, payload):
    return bytes(bytearray((EV_CAPS, seq & 0xFF))) + payload


# --- serial envelope: COBS(frame + CRC-16/CCITT-FALSE little-endian) + 0x00 ---------
@micropython.native
def crc16(data, n=-1, crc=0xFFFF):
    """CRC-16/CCITT-FALSE over data[0:n] (all of it by default); no allocation."""
    if n < 0:
        n = len(data)
    for i in range(n):
        crc ^= data[i] << 8
        for _ in range(8):
            if crc & 0x8000:
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF
            else:
                crc = (crc << 1) & 0xFFFF
    return crc


@micropython.native
def cobs_decode_into(src, n, dst):
    """Decode the COBS block src[0:n] into dst; return the decoded length or
    -1 if malformed or too long for dst. Allocates nothing (device link)."""
    i = 0
    o = 0
    cap = len(dst)
    while i < n:
        code = src[i]
        if code == 0 or i + code > n:
            return -1
        j = i + 1
        end = i + code
        while j < end:
            if o >= cap:
                return -1
            dst[o] = src[j]
            o += 1
            j += 1
        i = end
        if code != 0xFF and i < n:
            if o >= cap:
                return -1
            dst[o] = 0
            o += 1
    return o


def cobs_encode(data):
    out = bytearray(1)
    code_at = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at = len(out)
                out.append(0)
                code = 1
    out[code_at] = code
    return bytes(out)


def wrap(frame):
    """Frame -> serial envelope, delimiter included."""
    c = crc16(frame)
    return cobs_encode(bytes(frame) + bytes(bytearray((c & 0xFF, c >> 8)))) + b"\x00"


MAX_ENVELOPE = MAX_FRAME + 4  # bytes before the 0x00 delimiter (not counting it)


# --- authentication (see PROTOCOL.md, Security) ----------------------------------
# Handshake: HMAC-SHA256 challenge-response over a fresh device nonce, with
# the per-device secret provisioned at flash time. Session: every command
# after it carries AUTH_SUFFIX = counter u24 LE + 4-byte AES-128-CMAC tag
# over (frame + counter) with the session key. frame + counter is at most
# 16 bytes, so the tag is always a single-block CMAC.
HOST_NONCE_LEN = 8
DEVICE_NONCE_LEN = 12
DEVICE_ID_LEN = 4
PROOF_LEN = 16
SECRET_LEN = 32
CTR_LEN = 3
TAG_LEN = 4
AUTH_SUFFIX = CTR_LEN + TAG_LEN
CTR_MAX = 0xFFFFFF
AUTH_HELLO_LEN = 2 + HOST_NONCE_LEN
AUTH_PROVE_LEN = 2 + PROOF_LEN
LABEL_HOST = b"CHv1-host"
LABEL_DEVICE = b"CHv1-device"
LABEL_KEY = b"CHv1-session"
UNAUTHENTICATED_OPS = (OP_GET_CAPS, OP_GET_STATUS)  # read-only, always answered


def hmac_sha256(key, msg):
    """HMAC (RFC 2104) from its definition; MicroPython has no hmac module."""
    import hashlib

    if len(key) > 64:
        key = hashlib.sha256(key).digest()
    key = bytes(key) + bytes(64 - len(key))
    ipad = bytearray(64)
    opad = bytearray(64)
    for i in range(64):
        ipad[i] = key[i] ^ 0x36
        opad[i] = key[i] ^ 0x5C
    inner = hashlib.sha256(bytes(ipad) + bytes(msg)).digest()
    return hashlib.sha256(bytes(opad) + inner).digest()


def auth_transcript(dev_id, dev_nonce, host_nonce):
    return bytes(dev_id) + bytes(dev_nonce) + bytes(host_nonce)


def host_proof(secret, transcript):
    return hmac_sha256(secret, LABEL_HOST + transcript)[:PROOF_LEN]


def device_proof(secret, transcript):
    return hmac_sha256(secret, LABEL_DEVICE + transcript)[:PROOF_LEN]


def session_key(secret, transcript):
    return hmac_sha256(secret, LABEL_KEY + transcript)[:16]


def _dbl(block):
    # Doubling in GF(2^128) for the CMAC subkeys (RFC 4493 2.3).
    out = bytearray(16)
    carry = 0
    for i in range(15, -1, -1):
        v = (block[i] << 1) | carry
        out[i] = v & 0xFF
        carry = v >> 8
    if block[0] & 0x80:
        out[15] ^= 0x87
    return out


class Cmac:
    """AES-128-CMAC (RFC 4493) for messages of at most one block. `aes` is a
    factory with MicroPython cryptolib's interface: aes(key, 1) -> object
    with encrypt(in_buf, out_buf). tag_into() allocates nothing."""

    def __init__(self, key, aes):
        self.cipher = aes(bytes(key), 1)
        l_ = bytearray(16)
        self.cipher.encrypt(bytearray(16), l_)
        self.k1 = _dbl(l_)
        self.k2 = _dbl(self.k1)
        self.block = bytearray(16)
        self.out = bytearray(16)

    @micropython.native
    def tag_into(self, msg, n, dst, off):
        """Write the TAG_LEN-byte tag of msg[0:n] (n <= 16) into dst[off:]."""
        b = self.block
        if n == 16:
            k = self.k1
            for i in range(16):
                b[i] = msg[i] ^ k[i]
        else:
            k = self.k2
            for i in range(16):
                if i < n:
                    v = msg[i]
                elif i == n:
                    v = 0x80
                else:
                    v = 0
                b[i] = v ^ k[i]
        self.cipher.encrypt(b, self.out)
        for i in range(TAG_LEN):
            dst[off + i] = self.out[i]

    def full_tag(self, msg):
        """The untruncated 16-byte CMAC (for test vectors)."""
        self.tag_into(msg, len(msg), bytearray(TAG_LEN), 0)
        return bytes(self.out)


def default_aes():
    """cryptolib.aes on MicroPython; on CPython (host SDK, firmware run
    in-process) the stand-in in cohaptics_cpython_aes, which a board never
    holds (a leaf: the core imports no host module)."""
    try:
        from cryptolib import aes

        return aes
    except ImportError:
        pass
    try:
        from cohaptics_cpython_aes import CpythonAes
    except ImportError:  # an editable install made before the module existed
        raise ImportError("cohaptics_cpython_aes is missing: reinstall cohaptics (pip install -e .)") from None
    return CpythonAes


def encode_challenge(seq, dev_id, dev_nonce):
    return bytes(bytearray((EV_CHALLENGE, seq & 0xFF))) + bytes(dev_id) + bytes(dev_nonce)


def encode_auth_ok(seq, proof):
    return bytes(bytearray((EV_AUTH_OK, seq & 0xFF))) + bytes(proof)


# --- sealed events (PROTOCOL.md, Security: Sealed events) --------------------------
# In a session the device tags what confirms actuation. ACK, ERROR and CONFIG
# answer a sealed command: tag = CMAC(session key, event . counter of that
# command)[0:4], appended; the counter is not sent (the host knows it). STATUS
# becomes SEALED_STATUS: a 16-byte body whose uptime strictly increases within
# a session, + tag = CMAC(session key, body)[0:4] = 20 bytes. The first byte
# (event opcodes >= 0x80, commands < 0x20) keeps the two directions apart.
MAX_BAD_TAGS = 8  # the 8th bad tag in a session ends it (and is a strike)
LOCKOUT_MS = 1000  # handshake lockout after the first failed proof or killed session
LOCKOUT_MAX_MS = 32000  # each further strike doubles the lockout, up to this
SEALED_REPLIES = (EV_ACK, EV_ERROR, EV_CONFIG)
SEALED_STATUS_LEN = 16  # the body; on the wire + TAG_LEN = 20


def lockout_ms(strikes):
    """Handshake lockout after `strikes` (>= 1) consecutive failures."""
    ms = LOCKOUT_MS
    while strikes > 1 and ms < LOCKOUT_MAX_MS:
        ms <<= 1
        strikes -= 1
    return ms if ms < LOCKOUT_MAX_MS else LOCKOUT_MAX_MS


def _reply_msg(frame, n, ctr):
    msg = bytearray(frame[:n])
    msg.append(ctr & 0xFF)
    msg.append((ctr >> 8) & 0xFF)
    msg.append((ctr >> 16) & 0xFF)
    return msg


def seal_reply(cmac, frame, ctr):
    """Device side: ACK / ERROR / CONFIG answering the sealed command with
    counter ctr -> frame + tag. Replies are not on the 100 Hz path."""
    out = bytearray(frame)
    out.extend(bytes(TAG_LEN))
    msg = _reply_msg(frame, len(frame), ctr)
    cmac.tag_into(msg, len(msg), out, len(frame))
    return bytes(out)


@micropython.native
def pack_sealed_status_into(buf, cmac, seq, state, flags, position, depth, m1, m2, slot,
                            frame_errors, envelope_errors, battery, up_s, up_ms):
    """Device side: fill a preallocated bytearray(SEALED_STATUS_LEN +
    TAG_LEN) and tag it. Counters saturate at 255; uptime (up_s s + up_ms
    ms) is written mod 2**32 with small ints only. Allocates nothing."""
    buf[0] = EV_SEALED_STATUS
    buf[1] = seq & 0xFF
    buf[2] = flags & 0xFF
    buf[3] = position & 0xFF
    buf[4] = (position >> 8) & 0xFF
    buf[5] = depth
    buf[6] = m1
    buf[7] = m2
    buf[8] = ((state & 0x0F) << 4) | (slot & 0x0F)
    buf[9] = frame_errors if frame_errors < 255 else 255
    buf[10] = envelope_errors if envelope_errors < 255 else 255
    buf[11] = battery
    lo = (up_s & 0xFFFF) * 1000 + up_ms
    hi = ((up_s >> 16) * 1000 + (lo >> 16)) & 0xFFFF
    buf[12] = lo & 0xFF
    buf[13] = (lo >> 8) & 0xFF
    buf[14] = hi & 0xFF
    buf[15] = hi >> 8
    cmac.tag_into(buf, SEALED_STATUS_LEN, buf, SEALED_STATUS_LEN)
