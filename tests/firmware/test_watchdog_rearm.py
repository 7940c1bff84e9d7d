"""PROTOCOL.md's one rule for the link watchdog: exactly the commands the
device accepts from a trusted source re-arm it (on an authenticated board, a
sealed command that verified and was applied or answered with ACK, CONFIG,
CAPS or STATUS); no error reply, unsealed read, handshake frame or forgery
does."""

import random
import sys

import pytest

import cohaptics_protocol as P
from conftest import ROOT
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS

sys.path.insert(0, str(ROOT / "tests" / "mp"))
from auth_host import Session  # noqa: E402

DEV_ID = bytes.fromhex("c0ffee01")
SECRET = bytes(range(32))


def _device():
    hal = EmuHal()
    dev = Device(hal, MemFS(), secret=(DEV_ID, SECRET), rng=lambda n: bytes(random.getrandbits(8) for _ in range(n)))
    s = Session(dev, SECRET)
    assert s.login()["event"] == "auth_ok"
    assert s.send(s.seal(P.encode_setpoint(1, 3000, 10, P.VIB_OFF))) is None
    return hal, dev, s


def _ticks(hal, dev, ms):
    for _ in range(ms // 10):
        hal.advance(10)
        dev.tick(hal.ticks_ms())


NOT_REARMING = {
    "sealed error reply (PLAY of an empty slot)": lambda s: s.seal(P.encode_command(P.OP_PLAY, 9, 9, 100, 1)),
    "unsealed GET_STATUS": lambda s: P.encode_command(P.OP_GET_STATUS, 9),
    "unsealed GET_CAPS": lambda s: P.encode_command(P.OP_GET_CAPS, 9),
    "unsealed STOP": lambda s: P.encode_command(P.OP_STOP, 9),
    "forged tag": lambda s: bytes(s.seal(P.encode_command(P.OP_STOP, 9))[:-1]) + b"\x00",
    "over-long frame": lambda s: bytes((P.OP_STOP, 9)) + bytes(19),
    "AUTH_PROVE without a challenge": lambda s: bytes((P.OP_AUTH_PROVE, 9)) + bytes(16),
}


@pytest.mark.parametrize("what", sorted(NOT_REARMING))
def test_frames_that_are_not_accepted_commands_do_not_rearm(what):
    hal, dev, s = _device()
    timeout = dev.timeout
    for _ in range(timeout // 50 + 2):  # one every 50 ms, past the timeout
        _ticks(hal, dev, 50)
        f = NOT_REARMING[what](s)
        dev.handle(bytearray(f), len(f))
    assert dev.state == P.STATE_SAFE, what


@pytest.mark.parametrize("command", ["HEARTBEAT", "GET_CONFIG", "GET_STATUS"])
def test_accepted_sealed_commands_rearm(command):
    hal, dev, s = _device()
    frames = {"HEARTBEAT": lambda seq: P.encode_command(P.OP_HEARTBEAT, seq),
              "GET_CONFIG": lambda seq: P.encode_command(P.OP_GET_CONFIG, seq, P.CFG_SLEW_DEG_S),
              "GET_STATUS": lambda seq: P.encode_command(P.OP_GET_STATUS, seq)}
    for i in range(3 * dev.timeout // 50):
        _ticks(hal, dev, 50)
        assert s.send(s.seal(frames[command](i & 0xFF)))["event"] in ("ack", "config", "status")
    assert dev.state == P.STATE_ACTIVE
