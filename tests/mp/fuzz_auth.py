# The authenticated half of the frame-handler fuzzer (fuzz_driver.run with
# mode "auth" or "legit"). Runs unchanged under the MicroPython unix port and
# CPython, like fuzz_driver.
#
# The device is provisioned as `cohaptics flash` leaves a board: secret.key
# on its flash, read by recyglide.auth.load_secret at boot. AuthHarness keeps
# a model of the session from the protocol rules alone (PROTOCOL.md,
# Security): the handshake transcript, the session key, the last accepted
# counter. For every frame the model decides "validly sealed in the current
# session" itself (CMAC over frame + counter with the session key, counter
# above the last one), and checks:
#   - a validly sealed frame is handled like the open device handles its
#     inner frame (all of fuzz_driver.Harness's checks run on it);
#   - any other frame gets the documented ERROR (NOT_AUTHENTICATED,
#     AUTH_FAILED, REPLAY, BAD_STATE, RATE_LIMITED, length errors), never
#     INTERNAL, and changes no observable actuator, config, pattern, flash,
#     watchdog or rate-limit state (it may only move the device to its safe
#     state while a session ends);
#   - the handshake obeys the spec (challenge per hello, one attempt per
#     challenge, lockout after a failed proof, the device proof checks out);
#   - the link watchdog trips when no valid frame came for link_timeout_ms.
# Tolerated because other work lands in parallel: events that carry a MAC
# tail (decode_reply strips it), and a device that ends a session on its own
# after bad tags or at counter exhaustion (the host then re-authenticates,
# waiting out RATE_LIMITED with back-off).
#
# History steps beyond fuzz_driver's: ["a", host nonce hex, dt, device
# nonce hex] the host authenticates (a replay makes the device draw that
# nonce, so the session key is the same); ["s", inner frame hex, dt,
# counter] the host seals and sends; ["se", ...] the same through the
# serial link; ["l", "", dt] the link drops (Device.link_reset).

import json

import cohaptics_protocol as P
import fuzz_driver as F
from recyglide import auth as A
from recyglide.device import Device
from recyglide.hal_emu import MemFS

DEV_ID = b"\xc0\xff\xee\x42"
SECRET = bytes(range(0x40, 0x60))
SEALABLE = P.MAX_FRAME - P.AUTH_SUFFIX  # longest frame that can be sealed
LOGIN_WAIT_MAX_MS = 3600000  # virtual time the host waits out RATE_LIMITED
AUTH_HISTORY = 40
_AUTH_CODES = (P.ERR_NOT_AUTHENTICATED, P.ERR_AUTH_FAILED, P.ERR_REPLAY)
_CODE_NAMES = {
    P.ERR_NOT_AUTHENTICATED: "not_authenticated", P.ERR_AUTH_FAILED: "auth_failed",
    P.ERR_REPLAY: "replay", P.ERR_BAD_STATE: "bad_state", P.ERR_RATE_LIMITED: "rate_limited",
    P.ERR_TOO_SHORT: "too_short", P.ERR_TOO_LONG: "too_long", P.ERR_UNKNOWN_OPCODE: "unknown_opcode",
}
_COUNTERS = ("sealed_ok", "not_authenticated", "auth_failed", "replay", "bad_state", "rate_limited",
             "too_short", "too_long", "unknown_opcode", "read_only", "hellos", "challenges", "logins",
             "proofs_wrong", "session_drops_hello", "session_ends_device", "went_safe", "login_waits",
             "link_resets", "legit_sent", "legit_applied", "legit_refused")
# names of the fields of AuthHarness._afp, for findings
_ACT_NAMES = ("state", "target0", "target1", "pulse0", "pulse1", "hal_servo0", "hal_servo1", "hal_motor0",
              "hal_motor1", "mix", "out", "playing_slot", "playing", "scale", "loops", "seg", "seg_pos",
              "passes_left", "direct_on", "direct", "direct_timed", "direct_until", "position", "depth",
              "slot", "last_rx", "flags")
_REST_NAMES = ("bank_gen", "bank_pending", "bank_patterns", "bank_staging", "cfg", "servo_table", "table_rebuild", "heavy_tokens",
               "heavy_refill", "flash_writes", "timeout", "status_period", "thresholds")


def provisioned_fs():
    """The flash as `cohaptics flash` leaves it: secret.key with id and key."""
    data = json.dumps({"id": DEV_ID.hex(), "key": SECRET.hex()})
    return MemFS({A.SECRET_FILE: data.encode()})


def decode_reply(r):
    """(event dict, event frame without a MAC tail) or (None, frame): events
    in a session may carry a tag (or counter + tag) after the event."""
    if r is None:
        return None, None
    r = bytes(r)
    for k in (0, P.TAG_LEN, P.AUTH_SUFFIX):
        if len(r) - k < 2:
            break
        try:
            return P.decode_event(r[:len(r) - k]), r[:len(r) - k]
        except P.ProtocolError:
            pass
    return None, r


def _is_error(ev, code=-1):
    return ev is not None and ev["event"] == "error" and (code < 0 or ev["code"] == code)


class AuthHarness(F.Harness):
    """fuzz_driver.Harness on a provisioned device, with the session model
    and the host that holds the secret (login, send_sealed)."""

    def __init__(self, known=(), start_ms=F.START_MS, dev_seed=1):
        self.dev_rng = F.Rng(dev_seed)  # the device's nonces: deterministic runs
        self.host_rng = F.Rng(F.mix32(dev_seed, 3))
        self.tagbuf = bytearray(P.TAG_LEN)
        self.home = F.array("i", [0, 0])
        self.au = {}
        for k in _COUNTERS:
            self.au[k] = 0
        self.ever_failed = False
        self.recorded = []  # sealed frames seen on the wire, for the attacker
        self.outcome = None  # what the last frame did: "ok", "ended", "refused"
        self.host_nonce = bytes(P.HOST_NONCE_LEN)
        self.last_prove = None  # the host's last AUTH_PROVE, for replays
        self.login_step = None  # ["a", host nonce, 0, device nonce] of the host's session
        self.nonces = []  # device nonces a replayed vector dictates
        self.hctx = [None] * AUTH_HISTORY  # (login_step, m_last) before each history step
        F.Harness.__init__(self, known, start_ms, provisioned_fs(), AUTH_HISTORY)

    # device life cycle ------------------------------------------------------------
    def _make_device(self):
        return Device(self.hal, self.fs, secret=A.load_secret(self.fs), rng=self._dev_nonce)

    def _dev_nonce(self, n):
        if self.nonces:
            return self.nonces.pop(0)
        return self.dev_rng.bytes(n)

    def _fresh_fs(self):
        return provisioned_fs()

    def _boot(self):
        self.m_cmac = None  # the model's session key (None: no session)
        self.m_last = 0  # last counter the device accepted
        self.m_tr = None  # transcript of the pending challenge
        self.fail_at = None  # tick of the last strike: a failed proof or the MAX_BAD_TAGS-th bad tag
        self.tag_fails = 0  # bad tags the device has counted in this session (it ends it at MAX_BAD_TAGS)
        self.bad_tags = 0  # AUTH_FAILED / REPLAY in the current session
        self.hello_seen = False  # a refused hello since the session began
        self.hcmac = None  # the host's idea of its session
        self.hctr = 0
        F.Harness._boot(self)
        self.last_valid = self.hal.ticks_ms()
        flags = P.decode_caps_payload(self.dev.caps)["flags"]
        if not flags & P.CAP_AUTH_REQUIRED:
            self.flag("auth_not_required", "caps flags %d" % flags)

    # findings: history that replays the session keys ----------------------------------
    def _hist(self, kind, data, dt, extra=None):
        self.hctx[self.hpos % AUTH_HISTORY] = (self.login_step, self.m_last if self.m_cmac is not None else 0)
        F.Harness._hist(self, kind, data, dt, extra)

    def history(self):
        """The window of steps, led by the login of the session it began in
        (with its device nonce, so a replay derives the same session key)
        and a heartbeat at the counter the device had accepted by then."""
        out = F.Harness.history(self)
        k0 = self.hpos - AUTH_HISTORY
        ctx = self.hctx[k0 % AUTH_HISTORY] if k0 >= 0 else None
        if ctx is not None and ctx[0] is not None and out and out[0][0] != "a":
            lead = [list(ctx[0])]
            if ctx[1] > 0:
                lead.append(["s", P.encode_command(P.OP_HEARTBEAT, 0).hex(), 0, ctx[1]])
            out = lead + out
        return out

    def _record(self, cls, kind, detail):
        n = len(self.records)
        F.Harness._record(self, cls, kind, detail)
        if len(self.records) > n:
            self.records[-1]["auth"] = True

    # snapshots ------------------------------------------------------------------------
    def _snap(self, op):
        return (self._fp(op), self._afp())

    def _afp(self):
        """Everything a frame that is not validly sealed must leave alone:
        (actuation, configuration and limits, status seq)."""
        d = self.dev
        pl = d.player
        hal = self.hal
        act = (d.state, d.target[0], d.target[1], d.pulse[0], d.pulse[1], hal.servo_ns[0], hal.servo_ns[1],
               hal.motor_pct[0], hal.motor_pct[1], bytes(d.mix), bytes(d.out), pl.playing_slot, pl.active,
               pl.scale, pl._loops_arg, pl._i, pl._pos, pl._left, d.direct_on, bytes(d.direct), d.direct_timed,
               d.direct_until, d.position, d.depth, d.slot, d.last_rx, d.flags & ~P.FLAG_AUTHENTICATED)
        b = d.bank
        rest = (bytes(b.gen), b.pending(), bytes(b.dur) + bytes(b.ints) + bytes(b.n) + bytes(b.loops),
                bytes(b._st_dur) + bytes(b._st_ints), dict(d.cfg), d.servos, d.pending, d.heavy_tokens, d.last_refill,
                self.fs.steps, d.timeout, d.status_period, (d.thr1, d.thr2))
        return (act, rest, d.seq)

    def _unchanged(self, afp, buf, n, read_only=False, had_session=False):
        now = self._afp()
        if now[1] != afp[1]:
            self.flag("unauth_config_change", self._diff(buf, n, afp[1], now[1], _REST_NAMES))
        if now[0] != afp[0]:
            if had_session and self._went_safe(now[0]):
                self.au["went_safe"] += 1  # a session ended: the conservative move
            else:
                self.flag("unauth_state_change", self._diff(buf, n, afp[0], now[0], _ACT_NAMES))
        if now[2] != afp[2]:  # read-only requests too: seq is "last accepted"
            self.flag("unauth_seq_change", bytes(buf[:n]).hex())

    def _went_safe(self, b):
        # state SAFE, contact at home, no direct vibration (the link-lost cue may play)
        d = self.dev
        if d.pending is not None:  # a rebuild parks the contact at its transit point instead
            d.servos.pulses(d.transit_p, d.transit_d, self.home)
        else:
            d.servos.home(self.home)
        return (b[0] == P.STATE_SAFE and d.target[0] == self.home[0] and d.target[1] == self.home[1]
                and not d.direct_on and d.player.playing_slot in (P.SLOT_NONE, P.SLOT_LINK_LOST))

    @staticmethod
    def _diff(buf, n, a, b, names):
        out = []
        for i in range(len(a)):
            if a[i] != b[i]:
                out.append("%s %r->%r" % (names[i], a[i], b[i]))
        return bytes(buf[:n]).hex() + ": " + ", ".join(out)

    # the per-frame model ---------------------------------------------------------------
    def after(self, buf, n, reply, snap):
        op = buf[0] if n else 0
        ev, r = decode_reply(reply)
        self.outcome = "refused"
        if n == 0 or n > P.MAX_FRAME:  # size comes first on an authenticated board
            self._want_error(buf, n, ev, P.ERR_TOO_SHORT if n == 0 else P.ERR_TOO_LONG)
            self._unchanged(snap[1], buf, n, False, self.m_cmac is not None)
        elif P.OP_AUTH_FIRST <= op <= P.OP_AUTH_LAST:
            self._handshake(buf, n, op, ev, snap[1])
        elif n == 2 and op in P.UNAUTHENTICATED_OPS:
            self._read_only(buf, op, ev, snap[1])
        else:
            had = self.m_cmac is not None
            want = self._seal_check(buf, n)
            if want == 0:
                self._sealed(buf, n, ev, r, snap)
            else:
                self._refused(buf, n, ev, want, snap[1], had)
        if _is_error(ev, P.ERR_INTERNAL):
            self.crashes += 1
            self._record("crash", "internal_error", bytes(buf[:n]).hex())
        d = self.dev
        if self.m_cmac is None and d.flags & P.FLAG_AUTHENTICATED:
            self.flag("authenticated_flag_without_session", bytes(buf[:n]).hex())
        if d.servos is not self.servos:
            self.servos = d.servos  # an unsealed rebuild was flagged above: resynchronise

    def _seal_check(self, buf, n):
        """0 if buf[0:n] is validly sealed in the model's session, else the
        error the spec gives it."""
        self.exhausted = False
        if self.m_cmac is None or n < 2 + P.AUTH_SUFFIX or n > P.MAX_FRAME:
            return P.ERR_NOT_AUTHENTICATED
        m = n - P.TAG_LEN
        t = self.tagbuf
        self.m_cmac.tag_into(buf, m, t, 0)
        for i in range(P.TAG_LEN):
            if t[i] != buf[m + i]:
                return P.ERR_AUTH_FAILED
        c = m - P.CTR_LEN
        ctr = buf[c] | (buf[c + 1] << 8) | (buf[c + 2] << 16)
        if ctr <= self.m_last:
            return P.ERR_REPLAY
        if ctr >= P.CTR_MAX:
            self.exhausted = True
            return P.ERR_NOT_AUTHENTICATED  # the last counter ends the session
        return 0

    def _end_explained(self):
        # The device may end a session on its own after bad tags or at
        # counter exhaustion (the spec's re-authentication), or after a
        # refused hello; never out of the blue.
        return self.m_cmac is not None and (self.bad_tags > 0 or self.hello_seen or self.m_last >= P.CTR_MAX)

    def _device_ended(self):
        self.m_cmac = None
        self.au["session_ends_device"] += 1
        self.tag_fails = 0
        self.ever_failed = True
        self.outcome = "ended"

    def _sealed(self, buf, n, ev, r, snap):
        c = n - P.AUTH_SUFFIX
        ctr = buf[c] | (buf[c + 1] << 8) | (buf[c + 2] << 16)
        if _is_error(ev) and ev["code"] in _AUTH_CODES:
            code = ev["code"]
            if code == P.ERR_NOT_AUTHENTICATED and self._end_explained():
                self._device_ended()
            else:
                self.flag("sealed_refused", "%s -> %s" % (bytes(buf[:n]).hex(), r.hex()))
            self._unchanged(snap[1], buf, n, False, True)
            return
        self.m_last = ctr
        self.au["sealed_ok"] += 1
        self.outcome = "ok"
        F.Harness.after(self, buf, c, r, snap[0])  # the open device's checks on the inner frame
        if r is None or not _is_error(ev):
            self.last_valid = self.hal.ticks_ms()

    def _refused(self, buf, n, ev, want, afp, had):
        got = ev["code"] if _is_error(ev) else -1
        if want == P.ERR_AUTH_FAILED or want == P.ERR_REPLAY:
            self.bad_tags += 1  # the device may end the session on these, and back off
            self.ever_failed = True
        if want == P.ERR_AUTH_FAILED:
            self.tag_fails += 1
            if self.tag_fails >= P.MAX_BAD_TAGS:  # the device strikes now, not when we notice the end
                self.fail_at = self.hal.ticks_ms()
                self.tag_fails = 0
        if self.exhausted and got == want:
            self._device_ended()  # the spec: a verified frame with counter 2^24 - 1 ends the session
        elif got == P.ERR_NOT_AUTHENTICATED and got != want and self._end_explained():
            self._device_ended()
        elif got != want:
            self.flag("auth_reply", "%s -> %s want code %d" % (bytes(buf[:n]).hex(), reply_hex(ev), want))
        else:
            self.au[_CODE_NAMES[want]] += 1
        self._echo(buf, n, ev)
        self._unchanged(afp, buf, n, False, had)

    def _echo(self, buf, n, ev):
        if _is_error(ev) and (ev["seq"] != (buf[1] if n > 1 else 0) or ev["op"] != (buf[0] if n else 0)):
            self.flag("error_echo", bytes(buf[:n]).hex())

    def _want_error(self, buf, n, ev, want):
        if not _is_error(ev, want):
            self.flag("auth_reply", "%s -> %s want code %d" % (bytes(buf[:n]).hex(), reply_hex(ev), want))
        else:
            self.au[_CODE_NAMES[want]] += 1
        self._echo(buf, n, ev)

    def _read_only(self, buf, op, ev, afp):
        want = "caps" if op == P.OP_GET_CAPS else "status"
        if ev is None or ev["event"] != want or ev["seq"] != buf[1]:
            self.flag("read_only_reply", "%s -> %s" % (bytes(buf[:2]).hex(), reply_hex(ev)))
        elif want == "status" and ev["state"] != afp[0][0]:
            self.flag("status_reply", bytes(buf[:2]).hex())
        self.au["read_only"] += 1
        self._unchanged(afp, buf, 2, True)

    # the handshake ----------------------------------------------------------------------
    def _handshake(self, buf, n, op, ev, afp):
        now = self.hal.ticks_ms()
        had = self.m_cmac is not None
        if op == P.OP_AUTH_HELLO and n == P.AUTH_HELLO_LEN:
            self._hello(buf, ev, now)
        elif op == P.OP_AUTH_PROVE and n == P.AUTH_PROVE_LEN:
            self._prove(buf, ev, now)
        elif op == P.OP_AUTH_HELLO or op == P.OP_AUTH_PROVE:
            need = P.AUTH_HELLO_LEN if op == P.OP_AUTH_HELLO else P.AUTH_PROVE_LEN
            self._want_error(buf, n, ev, P.ERR_TOO_SHORT if n < need else P.ERR_TOO_LONG)
        else:
            self._want_error(buf, n, ev, P.ERR_UNKNOWN_OPCODE)
        self._unchanged(afp, buf, n, False, had)

    def _hello(self, buf, ev, now):
        self.au["hellos"] += 1
        if _is_error(ev, P.ERR_RATE_LIMITED):
            if not self.ever_failed:
                self.flag("rate_limited_without_failure", bytes(buf).hex())
            self.au["rate_limited"] += 1
            self.hello_seen = True
            self._echo(buf, P.AUTH_HELLO_LEN, ev)
            return
        if ev is None or ev["event"] != "challenge" or ev["seq"] != buf[1] or ev["device_id"] != DEV_ID:
            self.flag("hello_reply", "%s -> %s" % (bytes(buf).hex(), reply_hex(ev)))
            return
        if self.fail_at is not None and self.hal.ticks_diff(now, self.fail_at) < A.LOCKOUT_MS:
            self.flag("hello_during_lockout", bytes(buf).hex())
        if self.m_cmac is not None:
            self.au["session_drops_hello"] += 1  # documented DoS: a handshake ends the session
        self.m_cmac = None
        self.tag_fails = 0  # the device's hello resets its count
        self.m_tr = P.auth_transcript(ev["device_id"], ev["nonce"], bytes(buf[2:P.AUTH_HELLO_LEN]))
        self.au["challenges"] += 1

    def _prove(self, buf, ev, now):
        t = self.m_tr
        self.m_tr = None  # one attempt per challenge
        if t is None:
            self._want_error(buf, P.AUTH_PROVE_LEN, ev, P.ERR_BAD_STATE)
            return
        if bytes(buf[2:P.AUTH_PROVE_LEN]) != P.host_proof(SECRET, t):
            self.au["proofs_wrong"] += 1
            self.fail_at = now
            self.ever_failed = True
            self._want_error(buf, P.AUTH_PROVE_LEN, ev, P.ERR_AUTH_FAILED)
            return
        if (ev is None or ev["event"] != "auth_ok" or ev["seq"] != buf[1]
                or ev["proof"] != P.device_proof(SECRET, t)):
            self.flag("prove_reply", "%s -> %s" % (bytes(buf).hex(), reply_hex(ev)))
            return
        self.m_cmac = P.Cmac(P.session_key(SECRET, t), P.default_aes())
        self.m_last = 0
        self.bad_tags = 0
        self.tag_fails = 0
        self.hello_seen = False
        self.au["logins"] += 1
        self.outcome = "ok"
        if not self.dev.flags & P.FLAG_AUTHENTICATED:
            self.flag("authenticated_flag_missing", bytes(buf).hex())

    def link_reset(self, dt=0):
        """The link drops (BLE disconnect, a new central): the session ends
        and nothing else changes."""
        self._hist("l", b"", dt)
        afp = self._afp()
        had = self.m_cmac is not None
        self.dev.link_reset()
        self.m_cmac = None
        self.m_tr = None
        self.tag_fails = 0
        self.au["link_resets"] += 1
        if self.dev.flags & P.FLAG_AUTHENTICATED:
            self.flag("authenticated_flag_after_link_reset", "")
        self._unchanged(afp, b"", 0, False, had)
        self._tick(dt)

    # ticks: the watchdog ------------------------------------------------------------------
    def _tick(self, dt):
        F.Harness._tick(self, dt)
        d = self.dev
        if d.state != P.STATE_SAFE and self.hal.ticks_diff(self.hal.ticks_ms(), self.last_valid) > d.timeout:
            self.flag("watchdog_not_tripped", "state %d, %d ms since the last valid frame"
                      % (d.state, self.hal.ticks_diff(self.hal.ticks_ms(), self.last_valid)))

    # the host that holds the secret ----------------------------------------------------------
    def login(self, dt=0, nonce=None):
        """The host authenticates (hello + prove), waiting out RATE_LIMITED
        with doubling back-off. Returns True if it has a session."""
        if nonce is None:
            nonce = bytes(self.host_rng.bytes(P.HOST_NONCE_LEN))
        self._hist("a", nonce, dt)
        entry = self.hist[(self.hpos - 1) % AUTH_HISTORY]
        self.host_nonce = nonce
        self.hcmac = None
        wait = 100
        waited = 0
        while True:
            seq = self.host_rng.below(256)
            r = self.feed(bytearray(P.encode_auth_hello(seq, nonce)), 0, step=False)
            ev, _ = decode_reply(r)
            if ev is not None and ev["event"] == "challenge":
                break
            if not _is_error(ev, P.ERR_RATE_LIMITED) or waited >= LOGIN_WAIT_MAX_MS:
                self.flag("login_refused", "after %d ms: %s" % (waited, reply_hex(ev)))
                return False
            self.au["login_waits"] += 1
            self._tick(wait)
            waited += wait
            wait = wait * 2 if wait < 5000 else 10000
        entry.append(ev["nonce"].hex())  # a replay makes the device draw this nonce again
        self.login_step = ["a", nonce.hex(), 0, ev["nonce"].hex()]
        t = P.auth_transcript(ev["device_id"], ev["nonce"], nonce)
        self.last_prove = bytearray(P.encode_auth_prove((seq + 1) & 0xFF, P.host_proof(SECRET, t)))
        r = self.feed(self.last_prove, dt, step=False)
        ev, _ = decode_reply(r)
        if ev is None or ev["event"] != "auth_ok":
            return False  # after() has flagged it
        self.hcmac = P.Cmac(P.session_key(SECRET, t), P.default_aes())
        self.hctr = 0
        return True

    def seal(self, inner, ctr=None):
        """The host's next sealed frame (None without a session)."""
        if self.hcmac is None or self.hctr >= P.CTR_MAX:
            if not self.login():
                return None
        ctr = self.hctr + 1 if ctr is None else ctr
        self.hctr = ctr
        f = bytearray(P.seal(self.hcmac, bytes(inner[:SEALABLE]), ctr))
        rec = self.recorded
        if len(rec) >= 24:
            rec.pop(0)
        rec.append(f)
        return f

    def send_sealed(self, inner, dt=10, ctr=None, via_link=False, service=False):
        """The host seals inner and sends it (to handle(), or as an envelope
        through the serial link). Returns the reply without a MAC tail; a
        NOT_AUTHENTICATED makes the host authenticate again next time."""
        inner = bytes(inner[:SEALABLE])
        f = self.seal(inner, ctr)
        if f is None:
            return None
        c = f[len(inner)] | (f[len(inner) + 1] << 8) | (f[len(inner) + 2] << 16)
        if via_link:
            self.tx.buf = bytearray()
            self.feed_bytes(bytearray(b"\x00") + P.wrap(f), dt, service, step=["se", inner, dt, c])
            try:
                reps = F.split_replies(self.tx.buf)
            except P.ProtocolError:
                reps = []
            r = reps[0] if reps else None
        else:
            r = self.feed(f, dt, step=["s", inner, dt, c])
        ev, rr = decode_reply(r)
        if _is_error(ev, P.ERR_NOT_AUTHENTICATED):
            self.hcmac = None
        return rr

    def _probe_send(self, f):
        # The probe's frames come from the host, sealed, with the model's
        # checks. A session the attacker ended is noticed and renewed once.
        for _ in range(2):
            sealed = self.seal(f)
            if sealed is None:
                return None
            n = len(f)
            self._hist("s", f, 0, sealed[n] | (sealed[n + 1] << 8) | (sealed[n + 2] << 16))
            snap = self._snap(f[0])
            r = self.dev.handle(sealed, len(sealed))
            self.after(sealed, len(sealed), r, snap)
            ev, rr = decode_reply(r)
            if not _is_error(ev, P.ERR_NOT_AUTHENTICATED):
                return rr
            self.hcmac = None
        return rr

    def summary(self):
        s = F.Harness.summary(self)
        s["auth"] = dict(self.au)
        return s


def reply_hex(ev):
    if ev is None:
        return "None"
    return repr(ev)


# --- the fuzzer ------------------------------------------------------------------------------
class AuthFuzzer(F.Fuzzer):
    """One epoch on a provisioned device. legit=False: the fuzzer is the host
    (it holds the secret: sealed frames of every opcode, mutated payloads,
    counter jumps, handshakes mid-session) and an attacker at once.
    legit=True: a legitimate host streams sealed setpoints, one per 10 ms
    period; between them an attacker without the secret sends forged,
    replayed and unsealed frames and handshake junk. Its rare AUTH_HELLO
    ends the session (the documented DoS); the host then authenticates
    again, and the attacker must not have actuated anything meanwhile."""

    def __init__(self, seed, known=(), legit=False, probe_every=100, config_period=2500, reboot_period=10000):
        self.rng = rng = F.Rng(seed)
        self.h = AuthHarness(known, dev_seed=F.mix32(seed, 11))
        self.corpus = F.build_corpus(rng)
        self.envs = [P.wrap(f) for f in self.corpus]
        self.sealable = [f for f in self.corpus if len(f) <= SEALABLE]
        self.legit = legit
        self.probe_every = probe_every * 3 if legit else probe_every  # legit rounds probe all the time
        self.config_period = config_period
        self.reboot_period = reboot_period
        self.next_probe = self.probe_every
        self.seq = 0
        self.fake = P.Cmac(bytes(rng.bytes(16)), P.default_aes())  # an attacker's guess at a key

    def _send(self, f, dt):
        return self.h.send_sealed(f, dt)

    def step(self):
        if self.legit:
            self.legit_round()
        else:
            self.attack_step()

    # host + attacker --------------------------------------------------------------------------
    def attack_step(self):
        rng = self.rng
        h = self.h
        if h.hcmac is None and rng.below(3):
            h.login(self._dt())
            return
        r = rng.below(1000)
        if r < 300:
            self.host_frame()
        elif r < 320:
            h.login(self._dt())  # a hello mid-session from the host itself
        elif r < 340:
            self.sealed_upload()
        elif r < 342:
            h.link_reset(self._dt())
        else:
            self.attack(r < 400)

    def host_frame(self):
        rng = self.rng
        f = bytearray(rng.pick(self.sealable))
        k = rng.below(8)
        if k < 3:
            f = F.mutate(rng, f, self.corpus)  # a sealed frame with a mutated payload
        elif k == 3:
            f[1] = rng.next() & 0xFF
        ctr = None
        c = rng.below(64)
        if c == 0:
            ctr = self.h.hctr + 2 + rng.below(1000)  # a gap (a dropped write)
        elif c == 1 and rng.below(8) == 0:
            ctr = P.CTR_MAX - rng.below(3)  # near exhaustion: the host must authenticate again
        link = rng.below(6) == 0
        self.h.send_sealed(f, self._dt(), ctr, link, link and rng.below(2) == 0)

    def sealed_upload(self):
        rng = self.rng
        h = self.h
        slot = P.USER_SLOT_FIRST + rng.below(P.USER_SLOT_LAST - P.USER_SLOT_FIRST + 1)
        nseg = 1 + rng.below(4)
        loops = rng.below(255)
        segs = [F._rand_segment(rng) for _ in range(nseg)]
        acks = 0
        for first in range(nseg):
            seq = self._seq()
            f = P.encode_command(P.OP_DEFINE, seq, slot, nseg, first, loops, (segs[first],))
            r = h.send_sealed(f, rng.pick((0, 10)))
            if h.outcome == "ok" and r is not None and bytes(r) == P.encode_ack(seq, P.OP_DEFINE):
                acks += 1
        if acks == nseg:
            if h.dev.bank.segments(slot) != [tuple(s) for s in segs]:
                h.flag("sealed_upload_not_committed", "slot %d, %d segments" % (slot, nseg))
            else:
                h.uploads_committed += 1
        h.uploads += 1

    # the legitimate host under attack ------------------------------------------------------------
    def legit_round(self):
        rng = self.rng
        h = self.h
        pos = rng.below(P.POS_MAX + 1)
        depth = rng.below(P.DEPTH_MAX + 1)
        vib = rng.pick((P.VIB_OFF, P.VIB_KEEP, P.VIB_KEEP, P.VIB_KEEP, 1, 2, 3, 4, 5, 6, 7))
        h.au["legit_sent"] += 1
        r = h.send_sealed(P.encode_setpoint(self._seq(), pos, depth, vib), 0)
        if h.outcome == "ok" and r is None:
            h.au["legit_applied"] += 1  # and Harness.after checked the targets
        elif h.outcome == "ok":
            h.flag("legit_setpoint_refused", repr(r))
        else:
            h.au["legit_refused"] += 1  # a session the attacker ended: log in again
            if h.hcmac is not None:
                h.flag("legit_refused_in_session", "outcome %s" % h.outcome)
        for _ in range(rng.below(4)):
            self.attack(False, rng.below(4) == 0)
        h.tick(10)

    # the attacker (no secret) ---------------------------------------------------------------------
    def attack(self, handshake, hello=True):
        rng = self.rng
        r = rng.below(100)
        if handshake or r < 8:
            self.handshake_junk(hello)
        elif r < 45:
            self.forged()
        elif r < 55:
            self.replayed()
        elif r < 85:
            self.unsealed()
        else:
            self.envelope_step()  # unsealed envelopes through the serial link

    def forged(self):
        """An in-flight sealed frame, modified: tag, counter, payload, length."""
        rng = self.rng
        h = self.h
        inner = rng.pick(self.sealable)
        if h.hcmac is not None and rng.below(4):
            f = h.seal(inner)  # intercepted: the host's frame never arrives
        else:
            f = bytearray(P.seal(self.fake, bytes(inner[:SEALABLE]), 1 + rng.below(P.CTR_MAX)))
        n = len(f)
        t = n - P.TAG_LEN
        c = t - P.CTR_LEN
        k = rng.below(11)
        if k == 0:
            f[t + rng.below(P.TAG_LEN)] ^= 1 << rng.below(8)
        elif k == 1:
            f[t:] = rng.bytes(P.TAG_LEN)
        elif k == 2:  # counter moved without re-tagging
            v = (f[c] | (f[c + 1] << 8) | (f[c + 2] << 16)) + 1 + rng.below(3)
            v = rng.pick((0, 1, P.CTR_MAX, v & P.CTR_MAX))
            f[c] = v & 0xFF
            f[c + 1] = (v >> 8) & 0xFF
            f[c + 2] = v >> 16
        elif k == 3:
            f[rng.below(c)] ^= 1 << rng.below(8)  # payload bit
        elif k == 4:
            f[1] = rng.next() & 0xFF
        elif k == 5:
            f = f[:n - 1 - rng.below(P.AUTH_SUFFIX)]
        elif k == 6:
            f.extend(rng.bytes(1 + rng.below(3)))
        elif k == 7 and h.recorded:
            f[t:] = rng.pick(h.recorded)[-P.TAG_LEN:]  # a tag from another frame
        elif k == 8 and h.recorded:
            o = rng.pick(h.recorded)
            f = f[:c] + o[len(o) - P.AUTH_SUFFIX:]  # counter + tag of another frame
        else:
            f = F.mutate(rng, f, self.corpus)
        h.feed(f[:P.MAX_FRAME + 4], self._dt() if not self.legit else 0)

    def replayed(self):
        h = self.h
        if not h.recorded:
            return self.unsealed()
        f = bytearray(self.rng.pick(h.recorded))
        extra = self.rng.bytes(2) if self.rng.below(6) == 0 else None
        h.feed(f, 0 if self.legit else self._dt(), extra)

    def unsealed(self):
        """A plain frame (actuation without a session), maybe with a forged
        suffix, or one of the two read-only commands."""
        rng = self.rng
        k = rng.below(10)
        if k < 2:
            f = bytearray(P.encode_command(rng.pick(P.UNAUTHENTICATED_OPS), rng.below(256)))
        else:
            f = bytearray(rng.pick(self.corpus))
            if k < 5:
                f = F.mutate(rng, f, self.corpus)
            if k == 5:
                f.extend(rng.bytes(P.AUTH_SUFFIX))
        self.h.feed(f[:P.MAX_FRAME + 4], 0 if self.legit else self._dt())

    def handshake_junk(self, hello=True):
        rng = self.rng
        h = self.h
        dt = 0 if self.legit else self._dt()
        k = rng.below(10)
        if k == 0 and hello:  # hello then a wrong proof: ends the session, lockout
            h.feed(bytearray(P.encode_auth_hello(rng.below(256), bytes(rng.bytes(P.HOST_NONCE_LEN)))), dt)
            h.feed(bytearray(P.encode_auth_prove(rng.below(256), bytes(rng.bytes(P.PROOF_LEN)))), dt)
        elif k == 1 and hello:
            h.feed(bytearray(P.encode_auth_hello(rng.below(256), bytes(rng.bytes(P.HOST_NONCE_LEN)))), dt)
        elif k < 5:  # prove without a pending challenge (or against the attacker's own)
            h.feed(bytearray(P.encode_auth_prove(rng.below(256), bytes(rng.bytes(P.PROOF_LEN)))), dt)
        elif k == 5:  # wrong lengths
            f = bytearray(P.encode_auth_hello(rng.below(256), bytes(rng.bytes(P.HOST_NONCE_LEN))))
            if rng.below(2):
                f = bytearray(P.encode_auth_prove(rng.below(256), bytes(rng.bytes(P.PROOF_LEN))))
            h.feed(f[:rng.below(len(f))] if rng.below(2) else f + rng.bytes(1 + rng.below(4)), dt)
        elif k == 6:  # reserved handshake opcodes
            f = bytearray((0x12 + rng.below(14), rng.below(256))) + rng.bytes(rng.below(17))
            h.feed(f, dt)
        elif k == 7 and h.last_prove is not None:  # a recorded proof, replayed: stale
            h.feed(bytearray(h.last_prove), dt)
        elif k == 8:  # a hello with a sealed frame's suffix: too long, still not sealed
            f = bytearray(P.encode_auth_hello(rng.below(256), bytes(rng.bytes(P.HOST_NONCE_LEN))))
            h.feed(f + rng.bytes(P.AUTH_SUFFIX), dt)
        else:
            h.feed(F.mutate(rng, bytearray(P.encode_auth_prove(rng.below(256), bytes(P.PROOF_LEN))),
                            self.corpus), dt)


def run_vector(vec, known=(), probe_seed=1):
    """Replay an auth regression vector (fuzz_driver steps plus "a", "s",
    "se"), then a probe. Returns the summary."""
    h = AuthHarness(known, start_ms=vec.get("start_ms", F.START_MS), dev_seed=vec.get("dev_seed", 1))
    for step in vec["steps"]:
        kind = step[0]
        data = bytearray(bytes.fromhex(step[1]))
        dt = step[2]
        if kind == "a":
            if len(step) > 3:
                h.nonces.append(bytes.fromhex(step[3]))
            h.login(dt, bytes(data))
        elif kind == "s" or kind == "se":
            h.send_sealed(data, dt, step[3] if len(step) > 3 else None, kind == "se")
        elif kind == "f":
            h.feed(data, dt)
        elif kind == "e":
            h.feed_bytes(data, dt, len(step) > 3 and step[3] == "service")
        elif kind == "t":
            h.tick(dt)
        elif kind == "r":
            h.reboot()
        elif kind == "l":
            h.link_reset(dt)
    h.probe(F.Rng(probe_seed))
    return h.summary()
