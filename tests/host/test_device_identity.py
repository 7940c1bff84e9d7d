"""No downgrade, no impostor (issue 12 §3, host side).

A host that expects an authenticated RecyGlide must not drive whatever
answers in clear: with ``require_auth``, a pinned ``#id``, or keys in its key
store it refuses an open device, and a device whose challenge names another
id. ``ble:NAME`` passes over devices it may not drive and picks one it holds
a key for. Serial cases run the firmware under the MicroPython unix port on
a pty; BLE cases use the fake bleak backend (a stand-in: no Bluetooth stack
runs here; see fake_bleak_backend.py) in front of the firmware's own code.
"""

import asyncio
import os
import subprocess
import sys

import pytest

import cohaptics_protocol as P
import fake_bleak_backend as fake
from cohaptics.device import connect
from cohaptics.device.client import IdentityError
from cohaptics.device.connect import BadTargetError, parse_target
from cohaptics.emu import EmulatedRecyGlide
from cohaptics.device.keystore import KeyStore, secret_file
from cohaptics.emu.pty import PtyEmulator

DEV_ID, SECRET = bytes.fromhex("c0ffee04"), bytes(range(96, 128))
OTHER_ID = bytes.fromhex("0badcafe")
B = dict(ble_backend=fake.FakeClient, scanner_backend=fake.FakeScanner, scan_timeout=0.5)


def run(coro, limit=60):
    return asyncio.run(asyncio.wait_for(coro, limit))


@pytest.fixture
def store(tmp_path):
    ks = KeyStore(tmp_path / "keys.json")
    ks.put(DEV_ID, SECRET, "bench")
    return ks


@pytest.fixture
def open_board(tmp_path):
    (tmp_path / "open").mkdir()  # no secret.key: an open board
    with PtyEmulator("micropython", config_dir=str(tmp_path / "open")) as emu:
        yield emu


@pytest.fixture
def auth_board(tmp_path):
    flash = tmp_path / "flash"
    flash.mkdir()
    (flash / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))
    with PtyEmulator("micropython", config_dir=str(flash)) as emu:
        yield emu


def refused(target, match, **kw):
    async def go():
        with pytest.raises(IdentityError, match=match) as ei:
            await connect(target, **kw)
        return str(ei.value)

    msg = run(go())
    assert "\n" not in msg
    return msg


def test_open_device_is_refused_when_auth_is_required(open_board, tmp_path):
    empty = KeyStore(tmp_path / "none.json")
    refused("serial:" + open_board.path, "does not require authentication.*require_auth", keystore=empty,
            require_auth=True)


def test_open_device_is_refused_while_the_key_store_holds_keys(open_board, store, tmp_path):
    msg = refused("serial:" + open_board.path, "key store .*keys.json holds device keys", keystore=store)
    assert "--allow-open" in msg

    async def allowed(**kw):
        dev = await connect("serial:" + open_board.path, **kw)
        await dev.play("pulse")  # driven, deliberately
        await dev.close()

    run(allowed(keystore=store, allow_open=True))  # the bench opt-out
    run(allowed(keystore=KeyStore(tmp_path / "none.json")))  # no keys held: open boards are fine


def test_in_process_emulator_is_not_an_impostor(store):
    async def go():
        dev = await connect("emu:", keystore=store)
        assert not dev.caps.auth_required
        await dev.close()

    run(go())


def test_pinned_id_must_match_the_challenge(auth_board, store):
    refused("serial:%s#%s" % (auth_board.path, OTHER_ID.hex()), "presents device id c0ffee04 but 0badcafe",
            keystore=store)

    async def good():
        dev = await connect("serial:%s#%s" % (auth_board.path, DEV_ID.hex()), keystore=store)
        assert dev.caps.auth_required and (await dev.get_status()).flags & P.FLAG_AUTHENTICATED
        await dev.close()

    run(good())


def test_pinned_id_refuses_an_open_device(open_board, tmp_path):
    refused("serial:%s#%s" % (open_board.path, DEV_ID.hex()), "device id c0ffee04 was asked for",
            keystore=KeyStore(tmp_path / "none.json"))


def test_a_device_that_comes_back_open_is_refused(tmp_path, store):
    # Authenticated first; then the board behind the same port boots without
    # its secret (an impostor swapped in, or a wiped board): never driven in clear.
    flash = tmp_path / "flash"
    flash.mkdir()
    (flash / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))
    with PtyEmulator("micropython", config_dir=str(flash)) as emu:
        async def go():
            dev = await connect("serial:" + emu.path, keystore=store, allow_open=True, backoff=(0.05, 0.2))
            assert dev.caps.auth_required
            os.remove(flash / "secret.key")
            await asyncio.get_running_loop().run_in_executor(None, emu.restart)
            for _ in range(500):
                if dev.failure is not None:
                    break
                await asyncio.sleep(0.02)
            failure = dev.failure
            await dev.close()
            return failure

        failure = run(go())
        assert isinstance(failure, IdentityError) and "authenticated as device c0ffee04 before" in str(failure)


def test_connection_string_pin_is_parsed_and_checked():
    t = parse_target("ble:RecyGlide#C0FFEE04")
    assert (t.kind, t.value, t.device_id) == ("ble", "RecyGlide", "c0ffee04") and str(t) == "ble:RecyGlide#c0ffee04"
    assert parse_target("serial:/dev/ttyUSB0@115200#c0ffee04").baudrate == 115200
    with pytest.raises(BadTargetError, match="8 hex digits"):
        parse_target("ble:RecyGlide#zz")


@pytest.fixture
def radio(monkeypatch):
    impostor = fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:10", rssi=-20)  # open, loudest, first seen
    stranger = fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:11", rssi=-30)
    stranger.emulator = EmulatedRecyGlide(secret=(OTHER_ID, bytes(32)))  # authenticated, no key here
    ours = fake.FakePeripheral("RecyGlide", "AA:BB:CC:DD:EE:12", rssi=-80)
    ours.emulator = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
    devs = [impostor, stranger, ours]
    monkeypatch.setattr(fake, "PERIPHERALS", devs)
    return devs


def test_ble_name_picks_the_device_we_hold_a_key_for(radio, store):
    impostor, stranger, ours = radio

    async def go():
        dev = await connect("ble:RecyGlide", keystore=store, **B)
        addr = dev.transport.address
        await dev.play("pulse")
        await dev.close()
        return addr

    assert run(go()) == ours.address
    assert not [w for w in impostor.writes if w[1][:1] == bytes([P.OP_PLAY])]  # the impostor was never driven


def test_ble_name_with_no_device_we_may_drive_is_one_clear_error(radio, store):
    radio[2].advertising = False
    msg = refused("ble:RecyGlide", "no RecyGlide named 'RecyGlide' that this host may drive", keystore=store, **B)
    assert "AA:BB:CC:DD:EE:10" in msg or "does not require authentication" in msg


def test_cli_require_auth_refuses_an_open_board(open_board, tmp_path):
    env = dict(os.environ, COHAPTICS_KEYS=str(tmp_path / "none.json"))
    proc = subprocess.run([sys.executable, "-m", "cohaptics", "info", "-d", "serial:" + open_board.path,
                           "--require-auth"], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "does not require authentication" in proc.stderr and "Traceback" not in proc.stderr
