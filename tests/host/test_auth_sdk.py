"""Authenticated control end to end: the SDK's handshake and sealed frames
against the firmware's own auth code, in-process and under the MicroPython
unix port over a real pty; the key store; one clear error for a wrong key."""

import asyncio
import json
import os
import stat
import subprocess
import sys
import time

import pytest

import cohaptics_protocol as P
from cohaptics.device import connect
from cohaptics.device.auth import AuthError
from cohaptics.emu import EmulatedRecyGlide
from cohaptics.device.keystore import KeyStore, new_identity, secret_file
from cohaptics.emu.pty import PtyEmulator
from cohaptics.errors import ConfigError, DeviceRejectedError

DEV_ID, SECRET = bytes.fromhex("c0ffee01"), bytes(range(32))


@pytest.fixture
def store(tmp_path):
    ks = KeyStore(tmp_path / "keys.json")
    ks.put(DEV_ID, SECRET, "bench")
    return ks


def test_key_store_is_private_and_round_trips(tmp_path):
    ks = KeyStore(tmp_path / "sub" / "keys.json")
    dev_id, key = new_identity()
    ks.put(dev_id, key)
    assert stat.S_IMODE(os.stat(ks.path).st_mode) == 0o600
    assert ks.get(dev_id) == key and ks.get(b"\0\0\0\0") is None
    ks.put(dev_id, SECRET)  # replace keeps the mode
    assert ks.get(dev_id) == SECRET and stat.S_IMODE(os.stat(ks.path).st_mode) == 0o600


@pytest.mark.parametrize("content", ["", "{", "[]", '{"format": "other", "version": 1, "devices": {}}',
                                     '{"format": "cohaptics-keys", "version": 1, "devices": {"zz": {"key": "00"}}}'])
def test_corrupt_key_store_is_one_clear_error(tmp_path, content):
    p = tmp_path / "keys.json"
    p.write_text(content)
    p.chmod(0o600)  # private like a real store: the mode warning is another test's subject
    with pytest.raises(ConfigError, match="not a valid cohaptics key file"):
        KeyStore(p).get(DEV_ID)


def test_in_process_authenticated_session(store):
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        dev = await connect("emu:virtual", emulator=emu, keystore=store)
        assert dev.caps.auth_required and emu.device.flags & P.FLAG_AUTHENTICATED
        dev.set_setpoint(60.0, 2.0, "near")
        emu.advance(480)  # from home, 65 mm at the default contact speed (150 mm/s)
        pos, depth, m1, m2 = emu.rendered()
        assert abs(pos - 60.0) < 0.2 and emu.device.mix[0] == 40 and m1 > 0
        await dev.define_pattern(9, [(100, 10, 90, 0, 0), (50, 90, 90, 30, 30), (70, 0, 0, 0, 0)], loops=2)
        assert emu.device.bank.segments(9) == [(100, 10, 90, 0, 0), (50, 90, 90, 30, 30), (70, 0, 0, 0, 0)]
        await dev.set_config("m1_threshold_pct", 25)
        assert await dev.get_config("m1_threshold_pct") == 25
        await dev.close()

    asyncio.run(go())


def test_wrong_key_is_one_clear_error_at_connect(tmp_path):
    ks = KeyStore(tmp_path / "keys.json")
    ks.put(DEV_ID, b"\x55" * 32)

    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        t0 = time.monotonic()
        with pytest.raises(AuthError, match="refused our key") as e:
            await connect("emu:virtual", emulator=emu, keystore=ks)
        assert "\n" not in str(e.value) and time.monotonic() - t0 < 2.0
        assert not emu.device.flags & P.FLAG_AUTHENTICATED

    asyncio.run(go())


def test_unknown_device_names_the_key_store(tmp_path):
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        with pytest.raises(AuthError, match="c0ffee01.*keys.json"):
            await connect("emu:virtual", emulator=emu, keystore=KeyStore(tmp_path / "keys.json"))

    asyncio.run(go())


def test_unauthenticated_client_cannot_actuate():
    """A client that skips the handshake (here: raw frames through the
    emulator) is refused on every actuating command."""
    emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
    before = emu.rendered()
    for op, args in ((P.OP_SETPOINT, (7500, 40, P.SLOT_CRITICAL)), (P.OP_VIBRATE, (100, 100, 0)),
                     (P.OP_PLAY, (P.SLOT_PULSE, 100, 1)), (P.OP_STOP, ()), (P.OP_SAVE_CONFIG, ())):
        ev = P.decode_event(emu.handle(P.encode_command(op, 1, *args)))
        assert ev["event"] == "error" and ev["code"] == P.ERR_NOT_AUTHENTICATED
    emu.advance(200)
    assert emu.rendered() == before


@pytest.mark.parametrize("backend", ["micropython", "cpython"])
def test_authenticated_session_over_the_pty(tmp_path, store, backend):
    """The firmware's own auth under the MicroPython unix port, reached by
    the real serial transport."""
    (tmp_path / "flash").mkdir()
    (tmp_path / "flash" / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))

    async def go(path):
        dev = await connect("serial:" + path, keystore=store)
        assert dev.caps.auth_required
        await dev.set_config("status_period_ms", 20)
        seq = await dev.send_setpoint(40.0, 1.0, "critical")
        st = await dev.wait_for_status(lambda s: s.seq == seq and s.m1 == 70, timeout=3.0)
        assert st.flags & P.FLAG_AUTHENTICATED
        await dev.define_pattern(8, [(80, 50, 50, 50, 50)] * 3, loops=1)
        await dev.play(8)
        await dev.close()

    with PtyEmulator(backend, config_dir=str(tmp_path / "flash")) as emu:
        asyncio.run(go(emu.path))


def test_cli_info_with_key_store_env(tmp_path, store):
    (tmp_path / "flash").mkdir()
    (tmp_path / "flash" / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))
    with PtyEmulator("cpython", config_dir=str(tmp_path / "flash")) as emu:
        env = dict(os.environ, COHAPTICS_KEYS=str(store.path))
        ok = subprocess.run([sys.executable, "-m", "cohaptics", "info", "-d", "serial:" + emu.path],
                            capture_output=True, text=True, timeout=60, env=env)
        assert ok.returncode == 0 and "auth" in ok.stdout, ok.stderr
        env["COHAPTICS_KEYS"] = str(tmp_path / "empty.json")
        bad = subprocess.run([sys.executable, "-m", "cohaptics", "info", "-d", "serial:" + emu.path],
                             capture_output=True, text=True, timeout=60, env=env)
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no key" in bad.stderr
        assert "Traceback" not in bad.stderr
