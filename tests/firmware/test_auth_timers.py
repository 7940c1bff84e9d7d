"""Brute force and timers (issue 12 §5): the bad-tag limit ends a session,
hellos back off, and the handshake lockout and the heavy-command bucket keep
working across the 2**30 ms tick wrap. Each scenario is one script run both
by CPython and by the MicroPython unix port, in virtual time."""

import contextlib
import io
import sys

import pytest

import cohaptics_protocol as P
from conftest import ROOT, run_micropython

sys.path.insert(0, str(ROOT / "tests" / "mp"))

PRELUDE = r"""
import cohaptics_protocol as P
from recyglide.device import HEAVY_BURST, Device
from recyglide.hal_emu import EmuHal, MemFS
from auth_host import Session
SECRET = bytes(range(32))
DAY = 86400000
def make(auth=True, start=0):
    hal = EmuHal(start_ms=start)
    sec = (bytes.fromhex('c0ffee01'), SECRET) if auth else None
    return hal, Device(hal, MemFS(), secret=sec, rng=lambda n: bytes(range(n)))
def idle(hal, dev, ms, step):
    # The main loop ticks every 10 ms; coarser steps in virtual time are
    # enough for timers that are kept fresh on each tick.
    while ms > 0:
        d = step if step < ms else ms
        hal.advance(d)
        dev.tick(hal.ticks_ms())
        ms -= d
def hello(dev, s):
    return s.send(P.encode_auth_hello(9, s.host_nonce))
"""

LOCKOUT_WRAP = PRELUDE + r"""
out = []
for days in (7, 13):
    hal, dev = make()
    bad = Session(dev, b'\xee' * 32)
    out.append(bad.login()['code'] == P.ERR_AUTH_FAILED)
    out.append(hello(dev, bad)['code'] == P.ERR_RATE_LIMITED)
    # days later, the device ticking all along (hourly steps)
    idle(hal, dev, days * DAY, 3600000)
    out.append(Session(dev, SECRET).login()['event'] == 'auth_ok')
# 6.2 .. 12.4 days without a single tick: the stale stamp reads as negative
hal, dev = make()
bad = Session(dev, b'\xee' * 32)
bad.login()
hal.advance(7 * DAY)
out.append(Session(dev, SECRET).login()['event'] == 'auth_ok')
print(out)
"""

BUCKET_WRAP = PRELUDE + r"""
out = []
for auth in (False, True):
    hal, dev = make(auth)
    s = Session(dev, SECRET)
    if auth:
        s.login()
    def heavy(seq):
        f = P.encode_command(P.OP_SET_CONFIG, seq, P.CFG_S1_TRIM, seq % 20 - 10)  # a table key: heavy
        return s.send(s.seal(f) if auth else f)['event']
    burst = [heavy(i) for i in range(HEAVY_BURST + 1)]  # in one instant
    out.append(burst.count('ack') == HEAVY_BURST and burst[-1] == 'error')
    # a week of idling (heartbeats keep the session and the watchdog quiet)
    for h in range(7 * 24):
        idle(hal, dev, 3600000, 3600000)
    out.append(heavy(100) == 'ack')
print(out)
"""

BAD_TAGS = PRELUDE + r"""
out = []
hal, dev = make()
s = Session(dev, SECRET)
s.login()
out.append(s.send(s.seal(P.encode_setpoint(1, 5000, 20, P.SLOT_NEAR))) is None)
def forged(i):
    f = bytearray(s.seal(P.encode_setpoint(2, 100, 0, 0)))
    f[-1] ^= 1 + (i & 0x7F)
    return s.send(bytes(f))['code']
codes = [forged(i) for i in range(P.MAX_BAD_TAGS - 1)]
out.append(codes == [P.ERR_AUTH_FAILED] * (P.MAX_BAD_TAGS - 1))
# the session survives fewer than MAX_BAD_TAGS: a genuine frame still works
out.append(s.send(s.seal(P.encode_command(P.OP_HEARTBEAT, 3)))['event'] == 'ack')
out.append(forged(99) == P.ERR_AUTH_FAILED)
# the last one ended the session: safe state now, nothing sealed accepted
out.append(dev.state == P.STATE_SAFE and not dev.flags & P.FLAG_AUTHENTICATED)
out.append(s.send(s.seal(P.encode_command(P.OP_HEARTBEAT, 4)))['code'] == P.ERR_NOT_AUTHENTICATED)
out.append(dev.auth.failures == 1 and all(forged(i) == P.ERR_NOT_AUTHENTICATED for i in range(1000)))
# a new handshake is needed, after a back-off
out.append(hello(dev, s)['code'] == P.ERR_RATE_LIMITED)
idle(hal, dev, P.LOCKOUT_MS, 10)
out.append(s.login()['event'] == 'auth_ok')
# repeated strikes double the lockout (up to LOCKOUT_MAX_MS)
for i in range(P.MAX_BAD_TAGS):
    forged(i)
idle(hal, dev, P.LOCKOUT_MS, 10)
out.append(hello(dev, s)['code'] == P.ERR_RATE_LIMITED)
idle(hal, dev, P.LOCKOUT_MS, 10)
out.append(s.login()['event'] == 'auth_ok')
out.append([P.lockout_ms(k) for k in (1, 2, 3, 6, 7, 40)] == [1000, 2000, 4000, 32000, 32000, 32000])
print(out)
"""


def run_cpython(script):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(script, {"__name__": "script"})
    return buf.getvalue()


RUNNERS = {"cpython": run_cpython, "micropython": run_micropython}


@pytest.mark.parametrize("backend", sorted(RUNNERS))
def test_lockout_expires_across_the_tick_wrap(backend):
    assert RUNNERS[backend](LOCKOUT_WRAP).strip() == str([True] * 7)


@pytest.mark.parametrize("backend", sorted(RUNNERS))
def test_heavy_bucket_refills_across_the_tick_wrap(backend):
    assert RUNNERS[backend](BUCKET_WRAP).strip() == str([True] * 4)


@pytest.mark.parametrize("backend", sorted(RUNNERS))
def test_bad_tag_limit_ends_the_session_with_back_off(backend):
    assert RUNNERS[backend](BAD_TAGS).strip() == str([True] * 12)

