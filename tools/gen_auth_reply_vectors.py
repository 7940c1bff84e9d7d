"""Generate golden_vectors.json's ``auth.device_replies``: what an
authenticated RecyGlide answers, frame by frame, after the vectors'
handshake (PROTOCOL.md, Sealed frames: error precedence).

Independent of the codec on purpose: tags come from Python's ``hmac`` and
``cryptography``'s CMAC, frames are written out by hand from PROTOCOL.md's
tables. ``tests/protocol/test_device_replies.py`` replays the script
against the firmware's own ``Device`` under CPython and MicroPython.

    python tools/gen_auth_reply_vectors.py          # print the section
    python tools/gen_auth_reply_vectors.py --write  # update protocol/golden_vectors.json
"""

from __future__ import annotations

import hashlib
import hmac
import json
import sys
from pathlib import Path

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

VECTORS = Path(__file__).resolve().parents[1] / "protocol" / "golden_vectors.json"
# PROTOCOL.md, by hand: opcodes, error codes, the last counter.
OP_SETPOINT, OP_PLAY, OP_STOP, OP_GET_CONFIG = 0x01, 0x03, 0x05, 0x06
EV_ACK, EV_ERROR = 0x82, 0x81
TOO_SHORT, TOO_LONG, UNKNOWN_OPCODE, BAD_SLOT = 1, 2, 3, 5
NOT_AUTHENTICATED, AUTH_FAILED, REPLAY = 13, 14, 15
CTR_LAST = 2 ** 24 - 1


def _u24(n: int) -> bytes:
    return n.to_bytes(3, "little")


def _tag(key: bytes, msg: bytes) -> bytes:
    c = cmac.CMAC(algorithms.AES(key))
    c.update(msg)
    return c.finalize()[:4]


def build(auth: dict) -> dict:
    secret = bytes.fromhex(auth["secret"])
    t = bytes.fromhex(auth["device_id"]) + bytes.fromhex(auth["device_nonce"]) + bytes.fromhex(auth["host_nonce"])
    key = hmac.new(secret, b"CHv1-session" + t, hashlib.sha256).digest()[:16]
    assert key.hex() == auth["session_key"]

    def sealed(frame: bytes, ctr: int) -> bytes:
        return frame + _u24(ctr) + _tag(key, frame + _u24(ctr))

    def reply(event: bytes, ctr: int) -> bytes:
        return event + _tag(key, event + _u24(ctr))

    def err(seq: int, code: int, op: int) -> bytes:
        return bytes((EV_ERROR, seq, code, op))

    stop = lambda seq: bytes((OP_STOP, seq))  # noqa: E731
    bad_tag = bytearray(sealed(stop(4), 3))
    bad_tag[-1] ^= 0x01
    steps = [
        ("21 bytes: TOO_LONG before anything else, plain", bytes((OP_STOP, 1)) + bytes(19), err(1, TOO_LONG, OP_STOP)),
        ("empty: TOO_SHORT, plain", b"", err(0, TOO_SHORT, 0)),
        ("an unsealed SETPOINT: NOT_AUTHENTICATED, plain", bytes.fromhex("0102a60e1402"),
         err(2, NOT_AUTHENTICATED, OP_SETPOINT)),
        ("sealed STOP with a wrong tag: AUTH_FAILED, plain", bytes(bad_tag), err(4, AUTH_FAILED, OP_STOP)),
        ("sealed STOP, counter 5: tagged ACK", sealed(stop(5), 5), reply(bytes((EV_ACK, 5, OP_STOP)), 5)),
        ("the same again: REPLAY, plain", sealed(stop(5), 5), err(5, REPLAY, OP_STOP)),
        ("sealed PLAY of an empty slot, counter 6: tagged BAD_SLOT", sealed(bytes((OP_PLAY, 6, 9, 100, 1)), 6),
         reply(err(6, BAD_SLOT, OP_PLAY), 6)),
        ("sealed unknown opcode 0x0c, counter 7: tagged UNKNOWN_OPCODE", sealed(bytes((0x0C, 7)), 7),
         reply(err(7, UNKNOWN_OPCODE, 0x0C), 7)),
        ("sealed STOP, counter 2^24 - 1: NOT_AUTHENTICATED, plain; the session ends", sealed(stop(8), CTR_LAST),
         err(8, NOT_AUTHENTICATED, OP_STOP)),
        ("after the end, a sealed STOP with a fresh counter: NOT_AUTHENTICATED, plain", sealed(stop(9), 9),
         err(9, NOT_AUTHENTICATED, OP_STOP)),
    ]
    return {
        "comment": "After the handshake above (AUTH_HELLO, then AUTH_PROVE with host_proof), each frame in order "
                   "and the device's reply. Tags with Python's hmac and cryptography's CMAC, frames from "
                   "PROTOCOL.md by hand (tools/gen_auth_reply_vectors.py). internal: the tagged INTERNAL (18) "
                   "a verified sealed GET_CONFIG with counter 10 gets when the device's heap is full.",
        "steps": [{"name": n, "frame": f.hex(), "reply": r.hex()} for n, f, r in steps],
        "internal": {"frame": sealed(bytes((OP_GET_CONFIG, 10, 0x01)), 10).hex(),
                     "reply": reply(err(10, 18, OP_GET_CONFIG), 10).hex()},
    }


def main() -> int:
    data = json.loads(VECTORS.read_text())
    data["auth"]["device_replies"] = build(data["auth"])
    if "--write" in sys.argv[1:]:
        VECTORS.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
    else:
        print(json.dumps(data["auth"]["device_replies"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
