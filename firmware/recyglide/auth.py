# Authenticated control: challenge-response with the per-device secret, then
# a session in which every command carries counter + CMAC tag (PROTOCOL.md,
# Security). verify() runs on the 100 Hz path and allocates nothing.

import cohaptics_protocol as P
from cohaptics_protocol import micropython  # the real module, or the CPython stand-in

SECRET_FILE = "secret.key"  # JSON {"id": 8 hex digits, "key": 64 hex digits}
LOCKOUT_MS = 1000  # after a failed proof, refuse the next handshake this long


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
        self.locked_at = None
        self.tag = bytearray(P.TAG_LEN)
        self.failures = 0

    @property
    def session(self):
        return self.cmac is not None

    def reset(self):
        """Link dropped or a new central: forget the session."""
        self.transcript = None
        self.cmac = None
        self.last_ctr = 0

    def hello(self, seq, host_nonce, now):
        if self.locked_at is not None and self.ticks_diff(now, self.locked_at) < LOCKOUT_MS:
            return P.ERR_RATE_LIMITED, None
        self.locked_at = None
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
            self.failures += 1
            self.locked_at = now
            return P.ERR_AUTH_FAILED, None
        self.cmac = P.Cmac(P.session_key(self.secret, t), self.aes)
        self.last_ctr = 0
        return 0, P.encode_auth_ok(seq, P.device_proof(self.secret, t))

    @micropython.native
    def verify(self, buf, n):
        """Check the counter + tag suffix of a sealed frame in buf[0:n].
        Returns 0 or an ERR_* code. No allocation."""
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
            return P.ERR_AUTH_FAILED
        c = m - P.CTR_LEN
        ctr = buf[c] | (buf[c + 1] << 8) | (buf[c + 2] << 16)
        if ctr <= self.last_ctr:
            return P.ERR_REPLAY
        self.last_ctr = ctr
        return 0
