"""The authenticated device's replies, frame by frame, against the golden
vectors (``auth.device_replies``, made independently of the codec by
tools/gen_auth_reply_vectors.py): the error precedence of PROTOCOL.md
(Sealed frames), counter exhaustion, and the tagged INTERNAL answer to a
verified command when the heap is full. The firmware's own Device runs the
same script under CPython and the MicroPython unix port."""

import json

import pytest

import cohaptics_protocol_core as P
from conftest import PROTOCOL, run_micropython

AUTH = json.loads((PROTOCOL / "golden_vectors.json").read_text())["auth"]
REPLIES = AUTH["device_replies"]

# Shared by both interpreters: a device with the vectors' secret and nonce,
# the handshake, then every step; prints one reply per line ("-" for none).
SCRIPT = r"""
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
A = %(auth)s
dev = Device(EmuHal(), MemFS(), secret=(bytes.fromhex(A['device_id']), bytes.fromhex(A['secret'])),
             rng=lambda n: bytes.fromhex(A['device_nonce'])[:n])
def send(hexframe):
    f = bytearray(bytes.fromhex(hexframe))
    r = dev.handle(f, len(f))
    return '-' if r is None else bytes(r).hex()
print(send(A['hello']))
print(send('1106' + A['host_proof']))
for s in A['device_replies']['steps']:
    print(send(s['frame']))
print(dev.flags & 0x08)
"""


def _expected():
    ok = P.encode_auth_ok(6, bytes.fromhex(AUTH["device_proof"])).hex()
    return [AUTH["challenge"], ok] + [s["reply"] for s in REPLIES["steps"]] + ["0"]


def _run_cpython(script):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(script, {})
    return buf.getvalue()


@pytest.mark.parametrize("interp", ["cpython", "micropython"])
def test_device_replies_match_the_golden_vectors(interp):
    script = SCRIPT % {"auth": repr(AUTH)}
    out = (run_micropython(script) if interp == "micropython" else _run_cpython(script)).split()
    names = ["challenge", "auth_ok"] + [s["name"] for s in REPLIES["steps"]] + ["authenticated flag after the end"]
    for name, got, want in zip(names, out, _expected()):
        assert got == want, name
    assert len(out) == len(names)


# The heap is full when a verified sealed command arrives: the INTERNAL reply
# is tagged for that command's counter, from preallocated buffers.
HEAP_FULL = SCRIPT.replace("print(dev.flags & 0x08)\n", "") + r"""
import micropython
dev = Device(EmuHal(), MemFS(), secret=(bytes.fromhex(A['device_id']), bytes.fromhex(A['secret'])),
             rng=lambda n: bytes.fromhex(A['device_nonce'])[:n])
send(A['hello'])
send('1106' + A['host_proof'])
f = bytearray(bytes.fromhex(A['device_replies']['internal']['frame']))
got = bytearray(9)  # the reply copied here, its length last: the test itself must not allocate
def run():
    r = dev.handle(f, len(f))
    for i in range(len(r)):
        got[i] = r[i]
    got[8] = len(r)
micropython.heap_lock()
try:
    run()
finally:
    micropython.heap_unlock()
print(bytes(got[:got[8]]).hex(), dev.internal_errors)
"""


def test_internal_reply_to_a_verified_command_is_tagged_micropython():
    out = run_micropython(HEAP_FULL % {"auth": repr(AUTH)}).split()
    assert out[-2:] == [REPLIES["internal"]["reply"], "1"]


def test_internal_reply_to_a_verified_command_is_tagged_cpython(monkeypatch):
    from recyglide.device import Device
    from recyglide.hal_emu import EmuHal, MemFS

    dev = Device(EmuHal(), MemFS(), secret=(bytes.fromhex(AUTH["device_id"]), bytes.fromhex(AUTH["secret"])),
                 rng=lambda n: bytes.fromhex(AUTH["device_nonce"])[:n])
    for f in (AUTH["hello"], "1106" + AUTH["host_proof"]):
        dev.handle(bytearray.fromhex(f), len(f) // 2)

    def no_heap(*a, **k):  # CPython cannot fill its heap on demand
        raise MemoryError()

    monkeypatch.setattr(P, "decode_command", no_heap)
    f = bytearray.fromhex(REPLIES["internal"]["frame"])
    assert bytes(dev.handle(f, len(f))).hex() == REPLIES["internal"]["reply"]
    assert dev.internal_errors == 1
