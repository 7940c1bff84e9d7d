# CoHaptics wire protocol, host extras: what only the host SDK (and the
# tests) use, on top of the device core cohaptics_protocol_core, which holds
# every constant and check and is all the board gets. `import
# cohaptics_protocol` gives both: this module re-exports the core and defines
# no constant of its own that the core has. See PROTOCOL.md.
#
# Same portability rules as the core (it also runs under the MicroPython
# unix port: the tests' host-side scripts and the golden vectors there).

import struct

from cohaptics_protocol_core import *  # noqa: F401,F403 (the core is part of this module's API)
from cohaptics_protocol_core import _check_fields, _reply_msg


# --- names for people -------------------------------------------------------------
SLOT_NAMES = {
    SLOT_SLIDE: "slide",
    SLOT_NEAR: "near",
    SLOT_CRITICAL: "critical",
    SLOT_PULSE: "pulse",
    SLOT_DOUBLE_PULSE: "double-pulse",
    SLOT_RAMP: "ramp",
    SLOT_LINK_LOST: "link-lost",
}
STATE_NAMES = {STATE_IDLE: "idle", STATE_ACTIVE: "active", STATE_SAFE: "safe"}


# --- factory envelope file (cohaptics flash writes it) ----------------------------
def envelope_json(env):
    """The envelope as the JSON-able object ENVELOPE_FILE holds (every key)."""
    limits = {}
    for row in CONFIG_KEYS:
        lo, hi = env["limits"][row[0]]
        limits[row[1]] = [lo, hi]
    return {"v": ENVELOPE_VERSION, "depth_max": env["depth_max"], "stroke": env["stroke"], "limits": limits}


# --- command encoders ---------------------------------------------------------------
def encode_command(op, seq, *args):
    """Encode a command frame after the same checks the device applies."""
    spec = COMMANDS.get(op)
    if spec is None:
        raise ProtocolError(ERR_UNKNOWN_OPCODE)
    if not 0 <= seq <= 0xFF:
        raise ProtocolError(ERR_OUT_OF_RANGE, "sequence must be 0..255")
    if len(args) != len(spec[1]):
        raise ProtocolError(ERR_OUT_OF_RANGE, "wrong number of fields")
    err = _check_fields(op, args)
    if err:
        raise ProtocolError(err)
    if op == OP_DEFINE:
        slot, total, first, loops, segs = args
        if not 1 <= len(segs) <= SEGS_PER_CHUNK:
            raise ProtocolError(ERR_PATTERN_TOO_LARGE, "1 or 2 segments per DEFINE frame")
        out = bytearray(struct.pack("<BBBBBB", op, seq, slot, total, first, loops))
        for s in segs:
            out.extend(struct.pack("<HBBBB", s[0], s[1], s[2], s[3], s[4]))
        return bytes(out)
    return bytes(bytearray((op, seq))) + struct.pack(spec[2], *args)


def encode_setpoint(seq, position, depth, vib):
    return encode_command(OP_SETPOINT, seq, position, depth, vib)


def split_pattern(segments, per_chunk=SEGS_PER_CHUNK):
    """Split a pattern's segments into DEFINE chunks: [(first, segs), ...].
    Authenticated sessions send one segment per chunk (see AUTH_SUFFIX)."""
    if not 1 <= len(segments) <= MAX_SEGMENTS:
        raise ProtocolError(ERR_PATTERN_TOO_LARGE, "a pattern has 1..%d segments" % MAX_SEGMENTS)
    chunks = []
    for first in range(0, len(segments), per_chunk):
        chunks.append((first, tuple(tuple(s) for s in segments[first:first + per_chunk])))
    return chunks


# --- event decoders -----------------------------------------------------------------
STATUS_FIELDS = ("seq", "state", "flags", "position", "depth", "m1", "m2", "slot",
                 "frame_errors", "envelope_errors", "battery", "uptime_ms")
CAPS_FIELDS = ("proto_major", "proto_minor", "fw_major", "fw_minor", "fw_patch", "flags",
               "n_slots", "user_slot_first", "max_segments", "stroke", "depth_max",
               "motors", "servos")
CAPS_MIN_LEN = 7  # major, minor, firmware version, flags: the part every version has


def decode_caps_payload(data):
    """Decode by length: fields a newer device appends are ignored, fields an
    older device lacks are absent from the dict."""
    if len(data) < CAPS_MIN_LEN:
        raise ProtocolError(ERR_TOO_SHORT, "capabilities record too short")
    out = {}
    off = 0
    for i in range(len(CAPS_FIELDS)):
        fmt = "<" + CAPS_FORMAT[i + 1]
        size = struct.calcsize(fmt)
        if off + size > len(data):
            break
        out[CAPS_FIELDS[i]] = struct.unpack_from(fmt, data, off)[0]
        off += size
    return out


def decode_event(frame):
    """Decode a device event into a dict with at least 'event' and 'seq'."""
    n = len(frame)
    if n < 2:
        raise ProtocolError(ERR_TOO_SHORT)
    if n > MAX_FRAME:
        raise ProtocolError(ERR_TOO_LONG)
    ev = frame[0]
    if ev == EV_STATUS:
        if n < STATUS_LEN:
            raise ProtocolError(ERR_TOO_SHORT)
        vals = struct.unpack_from(STATUS_FORMAT, frame, 0)
        out = {"event": "status"}
        for i in range(len(STATUS_FIELDS)):
            out[STATUS_FIELDS[i]] = vals[i + 1]
        return out
    if ev == EV_ERROR:
        if n != 4:
            raise ProtocolError(ERR_TOO_SHORT if n < 4 else ERR_TOO_LONG)
        return {"event": "error", "seq": frame[1], "code": frame[2], "op": frame[3]}
    if ev == EV_ACK:
        if n != 3:
            raise ProtocolError(ERR_TOO_SHORT if n < 3 else ERR_TOO_LONG)
        return {"event": "ack", "seq": frame[1], "op": frame[2]}
    if ev == EV_CONFIG:
        if n != 7:
            raise ProtocolError(ERR_TOO_SHORT if n < 7 else ERR_TOO_LONG)
        _, seq, key, value = struct.unpack("<BBBi", frame)
        return {"event": "config", "seq": seq, "key": key, "value": value}
    if ev == EV_CHALLENGE:
        if n != 2 + DEVICE_ID_LEN + DEVICE_NONCE_LEN:
            raise ProtocolError(ERR_TOO_SHORT if n < 18 else ERR_TOO_LONG)
        return {"event": "challenge", "seq": frame[1], "device_id": bytes(frame[2:6]),
                "nonce": bytes(frame[6:18])}
    if ev == EV_AUTH_OK:
        if n != 2 + PROOF_LEN:
            raise ProtocolError(ERR_TOO_SHORT if n < 18 else ERR_TOO_LONG)
        return {"event": "auth_ok", "seq": frame[1], "proof": bytes(frame[2:18])}
    if ev == EV_SEALED_STATUS:
        # Only the opened body (open_status: tag checked and removed) decodes.
        if n != SEALED_STATUS_LEN:
            raise ProtocolError(ERR_TOO_SHORT if n < SEALED_STATUS_LEN else ERR_TOO_LONG)
        return _decode_sealed_status(frame)
    if ev == EV_CAPS:
        out = decode_caps_payload(frame[2:])
        out["event"] = "caps"
        out["seq"] = frame[1]
        return out
    raise ProtocolError(ERR_UNKNOWN_OPCODE)


# --- serial envelope, host half ---------------------------------------------------
def cobs_decode(data):
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            raise ProtocolError(ERR_BAD_ENVELOPE)
        out.extend(data[i + 1:i + code])
        i += code
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def unwrap(envelope):
    """Envelope (without the 0x00 delimiter) -> frame, or ProtocolError with
    ERR_BAD_CRC or ERR_BAD_ENVELOPE (bad COBS, longer than MAX_ENVELOPE, or
    no frame byte before the CRC). Receivers drop and count these, never
    answer them."""
    if len(envelope) > MAX_ENVELOPE:
        raise ProtocolError(ERR_BAD_ENVELOPE, "envelope longer than %d bytes" % MAX_ENVELOPE)
    raw = cobs_decode(envelope)
    if len(raw) < 3:
        raise ProtocolError(ERR_BAD_ENVELOPE, "envelope holds no frame")
    c = raw[-2] | (raw[-1] << 8)
    if crc16(raw, len(raw) - 2) != c:
        raise ProtocolError(ERR_BAD_CRC)
    return raw[:-2]


class EnvelopeReader:
    """Accumulates a byte stream and yields frames; bad envelopes are dropped
    and counted (self.bad), never returned."""

    def __init__(self, limit=64):
        self.buf = bytearray()
        self.limit = limit
        self.bad = 0
        self.overflow = False

    def feed(self, data):
        frames = []
        for b in data:
            if b == 0:
                if self.buf and not self.overflow:
                    try:
                        frames.append(unwrap(bytes(self.buf)))
                    except ProtocolError:
                        self.bad += 1
                elif self.overflow:
                    self.bad += 1
                self.buf = bytearray()
                self.overflow = False
            elif len(self.buf) < self.limit:
                self.buf.append(b)
            else:
                self.overflow = True
        return frames


# --- authentication, host half ------------------------------------------------------
def seal(cmac, frame, ctr):
    """Host side: frame -> frame + counter + tag for an authenticated session."""
    if len(frame) + AUTH_SUFFIX > MAX_FRAME:
        raise ProtocolError(ERR_TOO_LONG, "frame too long to authenticate")
    if not 1 <= ctr <= CTR_MAX:
        raise ProtocolError(ERR_REPLAY, "session counter exhausted: authenticate again")
    out = bytearray(frame)
    out.append(ctr & 0xFF)
    out.append((ctr >> 8) & 0xFF)
    out.append(ctr >> 16)
    out.extend(bytes(TAG_LEN))
    cmac.tag_into(out, len(out) - TAG_LEN, out, len(out) - TAG_LEN)
    return bytes(out)


def encode_auth_hello(seq, host_nonce):
    if len(host_nonce) != HOST_NONCE_LEN:
        raise ProtocolError(ERR_OUT_OF_RANGE, "host nonce must be %d bytes" % HOST_NONCE_LEN)
    return bytes(bytearray((OP_AUTH_HELLO, seq & 0xFF))) + bytes(host_nonce)


def encode_auth_prove(seq, proof):
    if len(proof) != PROOF_LEN:
        raise ProtocolError(ERR_OUT_OF_RANGE, "proof must be %d bytes" % PROOF_LEN)
    return bytes(bytearray((OP_AUTH_PROVE, seq & 0xFF))) + bytes(proof)


# --- sealed events, host half -----------------------------------------------------
SEALED_STATUS_FORMAT = "<BBBHBBBBBBBI"
SEALED_STATUS_FIELDS = ("seq", "flags", "position", "depth", "m1", "m2", "state_slot",
                        "frame_errors", "envelope_errors", "battery", "uptime_ms")
UPTIME_HALF = 1 << 31  # sealed uptimes compare modulo 2**32 within this window


def _tag_ok(cmac, msg, n, tag, off):
    # Constant-time compare of tag[off:off + TAG_LEN] with the tag of msg[0:n].
    mine = bytearray(TAG_LEN)
    cmac.tag_into(msg, n, mine, 0)
    diff = 0
    for i in range(TAG_LEN):
        diff |= mine[i] ^ tag[off + i]
    return diff == 0


def open_reply(cmac, frame, ctr):
    """Host side: the reply without its tag if the tag is right for the
    command sent with counter ctr, else None."""
    n = len(frame) - TAG_LEN
    if n < 3 or ctr < 1 or not _tag_ok(cmac, _reply_msg(frame, n, ctr), n + CTR_LEN, frame, n):
        return None
    return bytes(frame[:n])


def open_status(cmac, frame):
    """Host side: the 16-byte body of a SEALED_STATUS whose tag is right,
    else None (freshness is the caller's: see sealed_uptime_newer)."""
    if len(frame) != SEALED_STATUS_LEN + TAG_LEN or frame[0] != EV_SEALED_STATUS:
        return None
    if not _tag_ok(cmac, frame, SEALED_STATUS_LEN, frame, SEALED_STATUS_LEN):
        return None
    return bytes(frame[:SEALED_STATUS_LEN])


def sealed_uptime_newer(uptime, last):
    """True if uptime is strictly after last, modulo 2**32."""
    d = (uptime - last) & 0xFFFFFFFF
    return 0 < d < UPTIME_HALF


def _decode_sealed_status(body):
    vals = struct.unpack_from(SEALED_STATUS_FORMAT, body, 0)
    out = {"event": "status"}
    for i in range(len(SEALED_STATUS_FIELDS)):
        out[SEALED_STATUS_FIELDS[i]] = vals[i + 1]
    ss = out.pop("state_slot")
    out["state"] = ss >> 4
    out["slot"] = ss & 0x0F
    out["sealed"] = True
    return out
