"""Authenticated control: HMAC/CMAC against RFC vectors, the handshake,
refusal of unauthenticated actuation, replay and wrong keys."""

import os
import random
import sys

import pytest

import cohaptics_protocol as P
from conftest import ROOT, run_micropython
from recyglide import auth as fw_auth
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS

sys.path.insert(0, str(ROOT / "tests" / "mp"))
from auth_host import Session  # noqa: E402

DEV_ID = bytes.fromhex("c0ffee01")
SECRET = bytes(range(32))

CRYPTO_VECTORS = r"""
import cohaptics_protocol as P
# RFC 4493 section 4, AES-128 key, examples 1 and 2 (the one-block cases)
c = P.Cmac(bytes.fromhex('2b7e151628aed2a6abf7158809cf4f3c'), P.default_aes())
print(c.k1.hex() == 'fbeed618357133667c85e08f7236a8de', c.k2.hex() == 'f7ddac306ae266ccf90bc11ee46d513b')
print(c.full_tag(b'').hex() == 'bb1d6929e95937287fa37d129b756746')
print(c.full_tag(bytes.fromhex('6bc1bee22e409f96e93d7e117393172a')).hex() == '070a16b46b4d4144f79bdd9dd04a287c')
# RFC 4231 test cases 1 and 2
print(P.hmac_sha256(b'\x0b' * 20, b'Hi There').hex() == 'b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7')
print(P.hmac_sha256(b'Jefe', b'what do ya want for nothing?').hex() == '5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843')
# RFC 4231 test case 6: key longer than the block
print(P.hmac_sha256(b'\xaa' * 131, b'Test Using Larger Than Block-Size Key - Hash Key First').hex() == '60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54')
"""


def test_crypto_vectors_cpython():
    ns = {}
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(CRYPTO_VECTORS, ns)
    assert "False" not in buf.getvalue() and buf.getvalue().count("True") == 7


def test_crypto_vectors_micropython():
    out = run_micropython(CRYPTO_VECTORS)
    assert "False" not in out and out.count("True") == 7


def make(secret=SECRET):
    hal = EmuHal()
    dev = Device(hal, MemFS(), secret=(DEV_ID, secret), rng=lambda n: bytes(random.getrandbits(8) for _ in range(n)))
    return hal, dev


def tick(hal, dev, ms):
    for _ in range(ms // 10):
        hal.advance(10)
        dev.tick(hal.ticks_ms())


def test_caps_advertise_auth_and_status_is_readable_without_it():
    hal, dev = make()
    s = Session(dev, SECRET)
    caps = s.send(P.encode_command(P.OP_GET_CAPS, 1))
    assert caps["flags"] & P.CAP_AUTH and caps["flags"] & P.CAP_AUTH_REQUIRED
    assert s.send(P.encode_command(P.OP_GET_STATUS, 2))["event"] == "status"


def test_handshake_then_sealed_commands_actuate():
    hal, dev = make()
    s = Session(dev, SECRET)
    assert s.login()["event"] == "auth_ok"
    assert dev.flags & P.FLAG_AUTHENTICATED
    assert s.send(s.seal(P.encode_setpoint(1, 7500, 20, P.SLOT_NEAR))) is None
    tick(hal, dev, 300)
    assert dev.state == P.STATE_ACTIVE and dev.mix[0] == 40
    assert s.send(s.seal(P.encode_command(P.OP_SET_CONFIG, 2, P.CFG_M1_THRESHOLD, 30)))["event"] == "ack"
    # DEFINE fits with the suffix when sent one segment per chunk
    for first, segs in P.split_pattern([(100, 0, 50, 0, 0), (50, 50, 50, 9, 9)], per_chunk=1):
        f = s.seal(P.encode_command(P.OP_DEFINE, 3 + first, 8, 2, first, 1, segs))
        assert len(f) <= P.MAX_FRAME
        assert s.send(f)["event"] == "ack"
    assert dev.bank.count(8) == 2


ACTUATING = [
    P.encode_setpoint(1, 7500, 40, P.SLOT_CRITICAL),
    P.encode_command(P.OP_VIBRATE, 2, 100, 100, 0),
    P.encode_command(P.OP_PLAY, 3, P.SLOT_PULSE, 200, 0),
    P.encode_command(P.OP_DEFINE, 4, 8, 1, 0, 0, ((100, 100, 100, 100, 100),)),
    P.encode_command(P.OP_STOP, 5),
    P.encode_command(P.OP_SET_CONFIG, 6, P.CFG_LINK_TIMEOUT_MS, 10000),
    P.encode_command(P.OP_GET_CONFIG, 7, P.CFG_LINK_TIMEOUT_MS),
    P.encode_command(P.OP_SAVE_CONFIG, 8),
    P.encode_command(P.OP_HEARTBEAT, 9),
]


def test_unauthenticated_actuation_rejected_every_time():
    hal, dev = make()
    s = Session(dev, SECRET)
    rnd = random.Random(7)
    attempts = 0
    for _ in range(300):
        for f in ACTUATING:
            # plain, with a forged suffix, and with random bytes appended
            for frame in (f, f + os.urandom(P.AUTH_SUFFIX), f + bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 8)))):
                frame = frame[:P.MAX_FRAME]
                before = (list(dev.target), dev.player.playing_slot, dict(dev.cfg), dev.last_rx, bytes(dev.direct))
                r = s.send(frame)
                attempts += 1
                assert r["event"] == "error" and r["code"] in (P.ERR_NOT_AUTHENTICATED, P.ERR_AUTH_FAILED), (frame.hex(), r)
                assert (list(dev.target), dev.player.playing_slot, dict(dev.cfg), dev.last_rx, bytes(dev.direct)) == before
        tick(hal, dev, 10)
    assert attempts == 300 * len(ACTUATING) * 3
    # unauthenticated frames never kept the watchdog quiet
    tick(hal, dev, 1000)
    assert dev.state in (P.STATE_IDLE, P.STATE_SAFE)


def test_authenticated_session_refuses_forged_tags():
    hal, dev = make()
    s = Session(dev, SECRET)
    s.login()
    f = bytearray(s.seal(P.encode_setpoint(1, 100, 0, 0)))
    f[-1] ^= 1
    assert s.send(bytes(f))["code"] == P.ERR_AUTH_FAILED
    f = bytearray(s.seal(P.encode_setpoint(1, 100, 0, 0)))
    f[2] ^= 1  # tamper the position
    assert s.send(bytes(f))["code"] == P.ERR_AUTH_FAILED


def test_replayed_streams_rejected():
    hal, dev = make()
    s = Session(dev, SECRET)
    s.login()
    recorded = [s.seal(P.encode_setpoint(i, i * 10, 0, P.VIB_OFF)) for i in range(50)]
    for f in recorded:
        assert s.send(f) is None
    # the same stream again, in the same session
    assert all(s.send(f)["code"] == P.ERR_REPLAY for f in recorded)
    # later, after a new handshake (another central, or the same one)
    other = Session(dev, SECRET, host_nonce=b"\x09" * 8)
    assert other.login()["event"] == "auth_ok"
    codes = [s.send(f)["code"] for f in recorded]
    # the bad-tag limit ends that session: the rest is refused outright
    assert codes == [P.ERR_AUTH_FAILED] * P.MAX_BAD_TAGS + [P.ERR_NOT_AUTHENTICATED] * (50 - P.MAX_BAD_TAGS)
    hal.advance(P.LOCKOUT_MS)
    assert other.login()["event"] == "auth_ok"
    # reordering inside a session: an older counter is a replay
    a, b = other.seal(P.encode_command(P.OP_HEARTBEAT, 1)), other.seal(P.encode_command(P.OP_HEARTBEAT, 2))
    assert other.send(b)["event"] == "ack" and other.send(a)["code"] == P.ERR_REPLAY


def test_replay_of_recorded_handshake_fails():
    hal, dev = make()
    s = Session(dev, SECRET)
    ch = s.send(P.encode_auth_hello(1, s.host_nonce))
    t = P.auth_transcript(ch["device_id"], ch["nonce"], s.host_nonce)
    proof = P.encode_auth_prove(2, P.host_proof(SECRET, t))
    assert s.send(proof)["event"] == "auth_ok"
    # an eavesdropper replays hello + proof: the fresh nonce makes the proof stale
    hal.advance(2000)
    s.send(P.encode_auth_hello(1, s.host_nonce))
    assert s.send(proof)["code"] == P.ERR_AUTH_FAILED


def test_wrong_key_one_clear_error_and_lockout():
    hal, dev = make()
    s = Session(dev, b"\xee" * 32)
    r = s.login()
    assert r == {"event": "error", "seq": 201, "code": P.ERR_AUTH_FAILED, "op": P.OP_AUTH_PROVE}
    assert P.ERROR_NAMES[r["code"]] == "authentication failed"
    assert s.send(P.encode_auth_hello(3, s.host_nonce))["code"] == P.ERR_RATE_LIMITED
    hal.advance(fw_auth.LOCKOUT_MS)
    good = Session(dev, SECRET)
    assert good.login()["event"] == "auth_ok"


def test_prove_without_challenge_and_link_reset():
    hal, dev = make()
    s = Session(dev, SECRET)
    assert s.send(P.encode_auth_prove(1, bytes(16)))["code"] == P.ERR_BAD_STATE
    s.login()
    dev.link_reset()
    assert not dev.flags & P.FLAG_AUTHENTICATED
    assert s.send(s.seal(P.encode_command(P.OP_HEARTBEAT, 1)))["code"] == P.ERR_NOT_AUTHENTICATED


@pytest.mark.parametrize("content", [b"{}", b"not json", b'{"id": "zz", "key": "00"}', b'{"id": "c0ffee01", "key": "0011"}'])
def test_unusable_secret_file_fails_closed(content):
    loaded = fw_auth.load_secret(MemFS({fw_auth.SECRET_FILE: content}))
    assert loaded is not None and loaded[1] is None
    hal = EmuHal()
    dev = Device(hal, MemFS(), secret=loaded)
    s = Session(dev, bytes(32))
    assert s.login()["code"] == P.ERR_AUTH_FAILED
    assert s.send(P.encode_setpoint(1, 0, 0, 0))["code"] == P.ERR_NOT_AUTHENTICATED


def test_secret_file_round_trip():
    data = b'{"id": "c0ffee01", "key": "%s"}' % SECRET.hex().encode()
    assert fw_auth.load_secret(MemFS({fw_auth.SECRET_FILE: data})) == (DEV_ID, SECRET)
    assert fw_auth.load_secret(MemFS()) is None


AUTH_HOT_PATH = r"""
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from auth_host import Session
hal = EmuHal(trace_capacity=64)
dev = Device(hal, MemFS(), secret=(bytes.fromhex('c0ffee01'), bytes(range(32))))
s = Session(dev, bytes(range(32)))
print(s.login()['event'])
frames = [bytearray(s.seal(P.encode_setpoint(i & 0xFF, (i * 37) % 7501, i % 41, P.SLOT_NEAR))) for i in range(3000)]
def hot(a, b):
    bad = 0
    for i in range(a, b):
        if dev.handle(frames[i], len(frames[i])) is not None:
            bad += 1
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0
    return bad
hot(0, 100)
micropython.heap_lock()
try:
    bad = hot(100, 3000)
finally:
    micropython.heap_unlock()
print('ok', bad, dev.state)
"""


def test_authenticated_hot_path_does_not_allocate_micropython():
    out = run_micropython(AUTH_HOT_PATH).split()
    assert out == ["auth_ok", "ok", "0", str(P.STATE_ACTIVE)]


SEALED_STATUS_HOT_PATH = r"""
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from auth_host import Session
hal = EmuHal(start_ms=(1 << 30) - 5000, trace_capacity=64)  # crosses the tick wrap
dev = Device(hal, MemFS(), secret=(bytes.fromhex('c0ffee01'), bytes(range(32))))
s = Session(dev, bytes(range(32)))
print(s.login()['event'])
frames = [bytearray(s.seal(P.encode_setpoint(i & 0xFF, (i * 37) % 7501, i % 41, P.SLOT_NEAR))) for i in range(2000)]
n = [0]
def hot(a, b):
    for i in range(a, b):
        dev.handle(frames[i], len(frames[i]))
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        if dev.status_due(hal.now):
            if len(dev.status_frame(hal.now)) == 20:
                n[0] += 1
        hal.n = 0
hot(0, 100)
dev.status_period = 10  # a status on every tick
n[0] = 0
micropython.heap_lock()
try:
    hot(100, 2000)
finally:
    micropython.heap_unlock()
last = bytes(dev.status_frame(hal.now))
ev = s.open(last)
print('ok', n[0], len(last), ev['event'], ev['m1'], ev['state'], ev['seq'] == 1999 & 0xFF)
"""


def test_sealed_status_on_the_hot_path_does_not_allocate_micropython():
    out = run_micropython(SEALED_STATUS_HOT_PATH).split()
    assert out == ["auth_ok", "ok", "1900", "20", "status", "40", str(P.STATE_ACTIVE), "True"]


SEALED_EVENTS = r"""
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from auth_host import Session
hal = EmuHal()
dev = Device(hal, MemFS(), secret=(bytes.fromhex('c0ffee01'), bytes(range(32))))
s = Session(dev, bytes(range(32)))
def raw(frame):
    return bytes(dev.handle(frame, len(frame)))
out = [s.login()['event'] == 'auth_ok']
stop = s.seal(P.encode_command(P.OP_STOP, 5))
r = raw(stop)
# ACK . tag, bound to the STOP's counter: no other counter opens it
out.append(len(r) == 3 + P.TAG_LEN and P.open_reply(s.cmac, r, s.ctr) == bytes([P.EV_ACK, 5, P.OP_STOP]))
out.append(P.open_reply(s.cmac, r, s.ctr + 1) is None and P.open_reply(s.cmac, r, s.ctr - 1) is None)
# an error answering a verified command is sealed too; CONFIG as well
e = s.open(raw(s.seal(P.encode_command(P.OP_PLAY, 6, 12, 100, 1))))
out.append(e.get('sealed') is True and e['code'] == P.ERR_BAD_SLOT)
c = s.open(raw(s.seal(P.encode_command(P.OP_GET_CONFIG, 7, P.CFG_LINK_TIMEOUT_MS))))
out.append(c.get('sealed') is True and c['value'] == 500)
# a frame that fails verification gets a plain error: the device has no counter it trusts
f = bytearray(s.seal(P.encode_command(P.OP_STOP, 8)))
f[-1] ^= 0x55
r = raw(bytes(f))
out.append(len(r) == 4 and P.decode_event(r)['code'] == P.ERR_AUTH_FAILED)
# STATUS in a session is sealed, pushed or requested, and its uptime strictly
# increases even for two statuses in the same millisecond
a = raw(P.encode_command(P.OP_GET_STATUS, 9))
b = bytes(dev.status_frame(hal.ticks_ms()))
sa, sb = s.open(a), s.open(b)
out.append(len(a) == 20 and a[0] == P.EV_SEALED_STATUS and sa['seq'] == 9 and sa['flags'] & P.FLAG_AUTHENTICATED != 0)
out.append(P.sealed_uptime_newer(sb['uptime_ms'], sa['uptime_ms']))
t = bytearray(b)
t[6] = 76  # a relay rewrites motor 1
out.append(s.open(bytes(t))['event'] == 'bad-tag')
# no session, plain STATUS again
dev.link_reset()
out.append(len(dev.status_frame(hal.ticks_ms())) == P.STATUS_LEN)
print(out)
"""


@pytest.mark.parametrize("backend", ["cpython", "micropython"])
def test_device_seals_confirmations_in_a_session(backend):
    if backend == "micropython":
        out = run_micropython(SEALED_EVENTS)
    else:
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            exec(SEALED_EVENTS, {})
        out = buf.getvalue()
    assert out.strip() == str([True] * 10)
