"""Host half of the authentication handshake (protocol/PROTOCOL.md, Security).

Built entirely on the protocol module's definitions, which the firmware uses
too: the proofs, the session key and the sealing of frames are computed by
the same code on both sides.
"""

from __future__ import annotations

import secrets
from typing import Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError

__all__ = ["AuthError", "HostSession"]


class AuthError(CohapticsError):
    """Authentication with the device failed (wrong or missing key)."""


class HostSession:
    """One authenticated session: create, send :meth:`hello`, feed the
    challenge to :meth:`prove`, the AUTH_OK to :meth:`accept`, then
    :meth:`seal` every command and :meth:`open_event` every event."""

    def __init__(self) -> None:
        self.host_nonce = secrets.token_bytes(P.HOST_NONCE_LEN)
        self.device_id: Optional[bytes] = None
        self._transcript: Optional[bytes] = None
        self._secret: Optional[bytes] = None
        self._cmac: Optional[P.Cmac] = None
        self.counter = 0
        # Counter each seq was last sealed with. A seq last used by a plain
        # GET_CAPS / GET_STATUS keeps an older counter, which is harmless: a
        # reply carries its opcode under the tag, and an old ACK or CONFIG
        # cannot answer a CAPS or STATUS request.
        self._ctr_by_seq = [0] * 256
        self._last_uptime: Optional[int] = None  # of the last sealed STATUS

    @property
    def active(self) -> bool:
        return self._cmac is not None

    def hello(self, seq: int) -> bytes:
        return P.encode_auth_hello(seq, self.host_nonce)

    def prove(self, seq: int, challenge: dict, secret: bytes) -> bytes:
        self.device_id = challenge["device_id"]
        self._secret = secret
        self._transcript = P.auth_transcript(challenge["device_id"], challenge["nonce"], self.host_nonce)
        return P.encode_auth_prove(seq, P.host_proof(secret, self._transcript))

    def accept(self, auth_ok: dict) -> None:
        """Check the device's proof; raise AuthError if it does not know the key."""
        assert self._transcript is not None and self._secret is not None
        if auth_ok["proof"] != P.device_proof(self._secret, self._transcript):
            raise AuthError("device %s did not prove the shared key: it is not the device this key was made for"
                            % self.device_id.hex())
        self._cmac = P.Cmac(P.session_key(self._secret, self._transcript), P.default_aes())
        self.counter = 0
        self._ctr_by_seq = [0] * 256
        self._last_uptime = None

    def seal(self, frame: bytes) -> bytes:
        """frame -> frame + counter + tag. Raises AuthError when the session
        counter is exhausted (authenticate again)."""
        assert self._cmac is not None
        self.counter += 1
        if self.counter >= P.CTR_MAX:  # the device ends the session at 2^24 - 1
            raise AuthError("authenticated session used up its %d frames: reconnect" % (P.CTR_MAX - 1))
        sealed = P.seal(self._cmac, frame, self.counter)
        self._ctr_by_seq[frame[1]] = self.counter
        return sealed

    def open_event(self, frame: bytes) -> Optional[Tuple[bytes, bool]]:
        """Check an event received in the session (PROTOCOL.md, Sealed
        events). Returns (frame to decode, tag removed; sealed), or None for
        a confirmation whose tag is missing, wrong, or a replay: such a frame
        must confirm nothing. Unsealed frames that pass (sealed False) are a
        plain ERROR, which can only fail a request, and CAPS and the
        handshake events; they are no sign that the device is there."""
        assert self._cmac is not None
        if not frame:
            return None
        ev = frame[0]
        if ev == P.EV_SEALED_STATUS:
            body = P.open_status(self._cmac, frame)
            if body is None:
                return None
            up = P.decode_event(body)["uptime_ms"]
            if self._last_uptime is not None and not P.sealed_uptime_newer(up, self._last_uptime):
                return None  # replayed or reordered
            self._last_uptime = up
            return body, True
        if ev == P.EV_ERROR and len(frame) == 4:
            return frame, False
        if ev in P.SEALED_REPLIES:
            body = P.open_reply(self._cmac, frame, self._ctr_by_seq[frame[1]]) if len(frame) > 1 else None
            return None if body is None else (body, True)
        if ev == P.EV_STATUS:
            return None  # a plain STATUS inside a session: not from the device
        return frame, False
