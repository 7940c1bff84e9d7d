# Host half of the handshake for firmware tests, written with the protocol
# module only so it runs under MicroPython as well as CPython.
import cohaptics_protocol as P


class Session:
    def __init__(self, device, secret, host_nonce=b"\x01\x02\x03\x04\x05\x06\x07\x08"):
        self.device = device
        self.secret = secret
        self.host_nonce = host_nonce
        self.ctr = 0
        self.cmac = None

    def send(self, frame):
        r = self.device.handle(frame, len(frame))
        return None if r is None else self.open(bytes(r))

    def open(self, r, ctr=None):
        """Decode an event; in a session check its tag (against the counter
        of the last sealed frame unless ctr is given): a bad one decodes as
        {"event": "bad-tag"}, a good one gets "sealed": True."""
        if self.cmac is not None and r[0] == P.EV_SEALED_STATUS:
            body = P.open_status(self.cmac, r)
            return {"event": "bad-tag"} if body is None else P.decode_event(body)
        try:
            return P.decode_event(r)
        except P.ProtocolError:
            if self.cmac is None or r[0] not in P.SEALED_REPLIES:
                raise
        body = P.open_reply(self.cmac, r, self.ctr if ctr is None else ctr)
        if body is None:
            return {"event": "bad-tag"}
        d = P.decode_event(body)
        d["sealed"] = True
        return d

    def login(self, seq=200):
        ch = self.send(P.encode_auth_hello(seq, self.host_nonce))
        if ch["event"] != "challenge":
            return ch
        t = P.auth_transcript(ch["device_id"], ch["nonce"], self.host_nonce)
        ok = self.send(P.encode_auth_prove(seq + 1, P.host_proof(self.secret, t)))
        if ok["event"] == "auth_ok":
            if ok["proof"] != P.device_proof(self.secret, t):
                return {"event": "bad-device-proof"}
            self.cmac = P.Cmac(P.session_key(self.secret, t), P.default_aes())
            self.ctr = 0
        return ok

    def seal(self, frame):
        self.ctr += 1
        return P.seal(self.cmac, frame, self.ctr)
