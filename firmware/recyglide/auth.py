# Authenticated control: challenge-response with the per-device secret, then
# a session in which every command carries counter + CMAC tag (PROTOCOL.md,
# Security). verify(), tick() and seal_status() run on the 100 Hz path and
# allocate nothing. A failed proof, or a session ended after P.MAX_BAD_TAGS
# bad tags, is a strike: hellos are refused for P.lockout_ms(strikes).

import cohaptics_protocol_core as P
from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in

SECRET_FILE = "secret.key"  # JSON {"id": 8 hex digits, "key": 64 hex digits}
LOCKOUT_MS = P.LOCKOUT_MS  # first lockout; it doubles per strike (P.lockout_ms)


def load_secret(fs):
    """Return (device_id, secret) or None if the file is definitely absent
    (fs.read gives None only for ENOENT). A file that is present but
    unreadable or unusable returns (id, None): auth stays required and can
    never succeed, so the device fails closed."""
    import json

    try:
        data = fs.read(SECRET_FILE)
        if data is None:
            return None
        d = json.loads(data)
        dev_id = bytes.fromhex(d["id"])
        key = bytes.fromhex(d["key"])
        if len(dev_id) != P.DEVICE_ID_LEN or len(key) != P.SECRET_LEN:
            raise ValueError()
        return dev_id, key
    except Exception:
        return bytes(P.DEVICE_ID_LEN), None


class Auth:
    def __init__(self, dev_id, secret, ticks_diff, rng=None, aes=None):
        import os

        self.dev_id = bytes(dev_id)
        self.secret = secret
        self.ticks_diff = ticks_diff
        self.rng = rng or os.urandom
        self.aes = aes or P.default_aes()
        self.transcript = None  # pending challenge
        self.cmac = None  # session
        self.last_ctr = 0
        self.bad_tags = 0  # in this session
        self.ended = False  # set by verify() when bad tags ended the session
        self.strikes = 0  # recent failures: the lockout doubles with each
        self.locked_at = None  # last strike; None once forgotten (tick())
        self.lock_ms = 0
        self.tag = bytearray(P.TAG_LEN)
        self.status_buf = bytearray(P.SEALED_STATUS_LEN + P.TAG_LEN)
        self.reply_msg = bytearray(4 + P.CTR_LEN)  # ERROR · counter, for seal_error_into
        self.sealed_err = bytearray(4 + P.TAG_LEN)
        self.up_s = 0  # last sealed uptime: sealed STATUS uptimes strictly increase
        self.up_ms = -1
        self.failures = 0

    @property
    def session(self):
        return self.cmac is not None

    def reset(self):
        """Link dropped or a new central: forget the session."""
        self.transcript = None
        self.cmac = None
        self.last_ctr = 0
        self.bad_tags = 0

    @micropython.native
    def tick(self, now):
        """Forget the last strike LOCKOUT_MAX_MS after its lockout ended, while
        the timestamp is fresh: one left for 2**29 ms would read as recent
        again after the tick wrap."""
        if self.locked_at is not None:
            d = self.ticks_diff(now, self.locked_at)
            if d < 0 or d >= self.lock_ms + P.LOCKOUT_MAX_MS:
                self.locked_at = None
                self.strikes = 0

    def locked(self, now):
        """True while the lockout of the last strike runs."""
        self.tick(now)  # also covers a caller that has not ticked
        return self.locked_at is not None and self.ticks_diff(now, self.locked_at) < self.lock_ms

    def strike(self, now):
        """A failed proof or a session ended by bad tags: back off hellos."""
        self.failures += 1
        self.strikes += 1
        self.lock_ms = P.lockout_ms(self.strikes)
        self.locked_at = now

    def hello(self, seq, host_nonce, now):
        if self.locked(now):
            return P.ERR_RATE_LIMITED, None
        self.reset()
        nonce = self.rng(P.DEVICE_NONCE_LEN)
        self.transcript = P.auth_transcript(self.dev_id, nonce, host_nonce)
        return 0, P.encode_challenge(seq, self.dev_id, nonce)

    def prove(self, seq, proof, now):
        t = self.transcript
        self.transcript = None  # one attempt per challenge
        if t is None:
            return P.ERR_BAD_STATE, None
        ok = self.secret is not None
        expect = P.host_proof(self.secret, t) if ok else bytes(P.PROOF_LEN)
        diff = 0
        for i in range(P.PROOF_LEN):
            diff |= expect[i] ^ proof[i]
        if not ok or diff:
            self.strike(now)
            return P.ERR_AUTH_FAILED, None
        self.cmac = P.Cmac(P.session_key(self.secret, t), self.aes)
        self.last_ctr = 0
        self.bad_tags = 0
        self.up_s = 0
        self.up_ms = -1
        return 0, P.encode_auth_ok(seq, P.device_proof(self.secret, t))

    @micropython.native
    def verify(self, buf, n):
        """Check the counter + tag suffix of a sealed frame in buf[0:n].
        Returns 0 or an ERR_* code. No allocation. The MAX_BAD_TAGS-th bad
        tag ends the session (self.ended tells the device to strike)."""
        if self.cmac is None:
            return P.ERR_NOT_AUTHENTICATED
        if n < 2 + P.AUTH_SUFFIX or n > P.MAX_FRAME:
            return P.ERR_NOT_AUTHENTICATED
        m = n - P.TAG_LEN
        self.cmac.tag_into(buf, m, self.tag, 0)
        diff = 0
        for i in range(P.TAG_LEN):
            diff |= self.tag[i] ^ buf[m + i]
        if diff:
            self.bad_tags += 1
            if self.bad_tags >= P.MAX_BAD_TAGS:
                self.reset()
                self.ended = True
            return P.ERR_AUTH_FAILED
        c = m - P.CTR_LEN
        ctr = buf[c] | (buf[c + 1] << 8) | (buf[c + 2] << 16)
        if ctr <= self.last_ctr:
            return P.ERR_REPLAY
        if ctr >= P.CTR_MAX:
            # The counter reached 2^24 - 1: the session ends (no strike: the
            # host simply failed to renew in time) and the host authenticates again.
            self.reset()
            return P.ERR_NOT_AUTHENTICATED
        self.last_ctr = ctr
        return 0

    @micropython.native
    def seal_error_into(self, err):
        """Tag the 4-byte ERROR `err` answering the frame verify() just
        passed, into a preallocated buffer: no allocation (INTERNAL is sent
        when the heap is full). Without a session, err goes out plain."""
        if self.cmac is None:
            return err
        msg = self.reply_msg
        out = self.sealed_err
        for i in range(4):
            msg[i] = err[i]
            out[i] = err[i]
        c = self.last_ctr
        msg[4] = c & 0xFF
        msg[5] = (c >> 8) & 0xFF
        msg[6] = (c >> 16) & 0xFF
        self.cmac.tag_into(msg, 7, out, 4)
        return out

    def seal_reply(self, frame):
        """Tag an ACK / ERROR / CONFIG answering the frame verify() just passed."""
        if self.cmac is None or frame is None or frame[0] not in P.SEALED_REPLIES:
            return frame
        return P.seal_reply(self.cmac, frame, self.last_ctr)

    @micropython.native
    def seal_status(self, seq, state, flags, position, depth, m1, m2, slot, ferr, eerr, battery, up_s, up_ms):
        """SEALED_STATUS into the preallocated buffer; no allocation. Two
        statuses in one millisecond get successive uptimes (strictly
        increasing in a session: the host refuses any other as a replay)."""
        if up_s < self.up_s or (up_s == self.up_s and up_ms <= self.up_ms):
            up_s = self.up_s
            up_ms = self.up_ms + 1
            if up_ms >= 1000:
                up_s += 1
                up_ms = 0
        self.up_s = up_s
        self.up_ms = up_ms
        P.pack_sealed_status_into(self.status_buf, self.cmac, seq, state, flags, position, depth, m1, m2,
                                  slot, ferr, eerr, battery, up_s, up_ms)
        return self.status_buf
