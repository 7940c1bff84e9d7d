"""Sealed events (issue 12 §3): a relay on the link (a compromised serial or
BLE bridge: it can drop, rewrite and inject frames, but has no session key)
drops the sealed STOP and forges its ACK, or rewrites STATUS. The SDK must
not confirm anything: stop() raises, forged statuses are never published.
Against the firmware in-process (virtual time) and under the MicroPython
unix port behind a real pty; the relay is the one stand-in, a wrapper
transport defined here. Also: the honest lockout message (§5)."""

import asyncio
import os

import pytest

import cohaptics_protocol as P
from cohaptics.device.auth import AuthError, HostSession
from cohaptics.device.client import Device
from cohaptics.emu import EmulatedRecyGlide, EmuTransport
from cohaptics.device.keystore import KeyStore, secret_file
from cohaptics.emu.pty import PtyEmulator
from cohaptics.device.serial_transport import SerialTransport
from cohaptics.device.transport import Transport
from cohaptics.errors import DeviceTimeoutError

DEV_ID, SECRET = bytes.fromhex("c0ffee01"), bytes(range(32))
SEALED_STATUS = getattr(P, "EV_SEALED_STATUS", 0x87)


class Relay(Transport):
    """Forwards frames between the SDK and a real link, and when armed drops
    every sealed STOP and answers it with a forged ACK (`forge`: "bare" ACK,
    "random" tag, or the "copied" tag of the last genuine STOP ACK); with
    `rewrite` it sets motor 1 to 0 in every STATUS it forwards."""

    def __init__(self, inner: Transport, forge: str = "bare") -> None:
        super().__init__(inner.description)
        self.inner = inner
        self.forge = forge
        self.armed = False
        self.rewrite = False
        self.dropped = []
        self.last_ack_tag = bytes(P.TAG_LEN)
        self.virtual_clock = inner.virtual_clock
        self.emulator = getattr(inner, "emulator", None)

    @property
    def mtu(self) -> int:
        return self.inner.mtu

    async def open(self, timeout):
        self.inner.on_frame = self._from_device
        self.inner.on_disconnect = self._lost
        await self.inner.open(timeout)
        self._open = True

    async def close(self):
        self._open = False
        await self.inner.close()

    async def release(self):
        await self.inner.release()

    async def read_caps(self, timeout):
        return await self.inner.read_caps(timeout)

    def _intercepted(self, frame: bytes) -> bool:
        if not (self.armed and frame[0] == P.OP_STOP and len(frame) > 2):
            return False
        self.dropped.append(frame)
        ack = bytes([P.EV_ACK, frame[1], P.OP_STOP])
        tag = {"bare": b"", "random": os.urandom(P.TAG_LEN), "copied": self.last_ack_tag}[self.forge]
        if self.virtual_clock:
            self._deliver(ack + tag)
        else:
            asyncio.get_running_loop().call_soon(self._deliver, ack + tag)
        return True

    async def send(self, frame, response):
        if not self._intercepted(frame):
            await self.inner.send(frame, response)

    def send_nowait(self, frame):
        if not self._intercepted(frame):
            self.inner.send_nowait(frame)

    def _from_device(self, frame: bytes) -> None:
        if frame[0] == P.EV_ACK and len(frame) == 3 + P.TAG_LEN and frame[2] == P.OP_STOP:
            self.last_ack_tag = frame[3:]
        if self.rewrite and frame[0] in (P.EV_STATUS, SEALED_STATUS):
            f = bytearray(frame)
            f[6 if frame[0] == SEALED_STATUS else 7] = 0  # motor 1 %
            frame = bytes(f)
        self._deliver(frame)


@pytest.fixture
def store(tmp_path):
    ks = KeyStore(tmp_path / "keys.json")
    ks.put(DEV_ID, SECRET, "bench")
    return ks


@pytest.mark.parametrize("forge", ["bare", "random", "copied"])
def test_relay_cannot_forge_the_ack_of_a_dropped_stop(store, forge):
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        relay = Relay(EmuTransport(emu, realtime=False), forge)
        dev = Device(relay, keystore=store)
        await dev.open()
        await dev.stop()  # a genuine STOP: its ACK is sealed (the "copied" relay keeps its tag)
        await dev.vibrate(76, 76)
        relay.armed = True
        with pytest.raises(AuthError, match="STOP not confirmed.*no valid session tag"):
            await dev.stop()
        assert len(relay.dropped) == 1 and dev.stats["bad_tags"] == 1
        emu.advance(50)
        assert emu.device.mix[0] == 76 and emu.device.out[0] > 0  # the motors really still run
        relay.armed = False
        await dev.stop()  # the genuine path still works
        emu.advance(50)
        assert emu.device.mix[0] == 0
        await dev.close()

    asyncio.run(go())


def test_relay_rewriting_status_is_never_published(store):
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        relay = Relay(EmuTransport(emu, realtime=False))
        dev = Device(relay, keystore=store)
        await dev.open()
        await dev.set_config("link_timeout_ms", 10000)  # virtual time: no heartbeats
        await dev.vibrate(76, 76)
        seen = []
        dev.on_status(seen.append)
        relay.rewrite = True
        emu.advance(1000)  # ten pushed statuses, all rewritten
        with pytest.raises(AuthError, match="GET_STATUS not confirmed"):
            await dev.get_status()
        # a plain STATUS injected into the session is refused as well
        fake = bytearray(P.STATUS_LEN)
        P.pack_status_into(fake, 0, P.STATE_IDLE, P.FLAG_AUTHENTICATED, 0, 0, 0, 0, 0, 0, 0, 255, 10 ** 6)
        relay._deliver(bytes(fake))
        assert seen == [] and dev.stats["bad_tags"] >= 11
        relay.rewrite = False
        emu.advance(200)
        assert seen and all(st.m1 == 76 for st in seen)
        assert (await dev.get_status()).m1 == 76
        await dev.close()

    asyncio.run(go())


def test_replayed_statuses_do_not_hide_a_dead_link(store):
    """A relay that cuts the link but keeps replaying the last genuine
    STATUS must not keep the SDK's dead-link detector quiet."""
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        relay = Relay(EmuTransport(emu, realtime=True))
        dev = Device(relay, keystore=store, reconnect=False, dead_after=0.5)
        events = []
        dev.on_connection(lambda what, detail: events.append(what))
        last = []
        await dev.open()
        relay.inner.on_frame = lambda f: (last.append(f) if f[0] in (P.EV_STATUS, SEALED_STATUS) else None,
                                          relay._from_device(f))
        await dev.wait_for_status(timeout=2.0)
        relay.inner.on_frame = lambda f: None  # cut both ways
        relay.send = lambda frame, response: asyncio.sleep(0)
        relay.send_nowait = lambda frame: None
        for _ in range(100):  # 5 s at most
            relay._deliver(last[-1])  # the last status the SDK saw, again and again
            if "lost" in events:
                break
            await asyncio.sleep(0.05)
        await dev.close()
        return events, dev.stats.get("bad_tags", 0)

    events, bad = asyncio.run(go())
    assert "lost" in events and bad > 0


def test_injected_bad_tags_end_the_session_and_the_sdk_authenticates_again(store):
    """MAX_BAD_TAGS forged frames injected toward the device end its session
    (safe state); the SDK notices the silence and makes a new handshake
    after the device's back-off."""
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        relay = Relay(EmuTransport(emu, realtime=True))
        dev = Device(relay, keystore=store, backoff=(0.1, 0.5), dead_after=0.5)
        events = []
        dev.on_connection(lambda what, detail: events.append(what))
        await dev.open()
        await dev.vibrate(76, 76)
        for i in range(P.MAX_BAD_TAGS):
            await relay.inner.send(P.encode_command(P.OP_VIBRATE, i, 100, 100, 0) + os.urandom(P.AUTH_SUFFIX), False)
        assert emu.device.state == P.STATE_SAFE and emu.status()["flags"] & P.FLAG_AUTHENTICATED == 0
        for _ in range(200):  # 10 s at most
            if "reconnected" in events or "reauthenticated" in events:
                break
            if not relay.inner.is_open:
                emu.advance(50)  # the emulator's clock stops with its transport; a board's does not
            await asyncio.sleep(0.05)
        # Renewed in place (the device answers NOT_AUTHENTICATED) or through
        # the dead-link path: either way a fresh handshake, never silence.
        assert events[:2] in (["lost", "reconnected"], ["session-lost", "reauthenticated"]), events
        await dev.vibrate(30, 30)  # a new session works
        await dev.close()
        return emu.device.auth.failures

    assert asyncio.run(go()) == 1


def test_replayed_sealed_status_is_refused():
    """A relay replaying an older genuine STATUS of the same session (motors
    still off then) is refused: sealed uptimes must increase."""
    emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
    s = HostSession()
    ch = P.decode_event(emu.handle(s.hello(1)))
    ok = P.decode_event(emu.handle(s.prove(2, ch, SECRET)))
    s.accept(ok)
    old = bytes(emu.device.status_frame(emu.now_ms))
    emu.handle(s.seal(P.encode_command(P.OP_VIBRATE, 3, 76, 76, 0)))
    emu.advance(100)
    new = bytes(emu.device.status_frame(emu.now_ms))
    assert s.open_event(old) is not None and s.open_event(new) is not None
    assert s.open_event(old) is None and s.open_event(new) is None


def test_relay_over_the_pty_under_micropython(tmp_path, store):
    """The firmware's own sealing under the MicroPython unix port, reached
    by the real serial transport through the relay."""
    (tmp_path / "flash").mkdir()
    (tmp_path / "flash" / "secret.key").write_bytes(secret_file(DEV_ID, SECRET))

    async def go(path):
        relay = Relay(SerialTransport(path))
        dev = Device(relay, keystore=store)
        await dev.open()
        await dev.set_config("status_period_ms", 20)
        await dev.vibrate(76, 76)
        relay.armed = True
        with pytest.raises(AuthError, match="STOP not confirmed"):
            await dev.stop()
        relay.armed = False
        relay.rewrite = True
        with pytest.raises((AuthError, DeviceTimeoutError)):
            await dev.wait_for_status(lambda st: st.m1 == 0, timeout=0.5)
        relay.rewrite = False
        st = await dev.get_status()  # authentic: the STOP never arrived
        assert st.m1 == 76 and st.flags & P.FLAG_AUTHENTICATED
        assert dev.stats["bad_tags"] >= 2
        await dev.stop()
        assert (await dev.wait_for_status(lambda st: st.m1 == 0, timeout=2.0)).m1 == 0
        await dev.close()

    with PtyEmulator("micropython", config_dir=str(tmp_path / "flash")) as emu:
        asyncio.run(asyncio.wait_for(go(emu.path), 60))


def test_lockout_message_does_not_blame_the_key(store):
    """An attacker's failed handshake locks the device out for a moment:
    the SDK says so, and does not send the user to re-provision."""
    async def go():
        emu = EmulatedRecyGlide(secret=(DEV_ID, SECRET))
        intruder = HostSession()
        ch = P.decode_event(emu.handle(intruder.hello(1)))
        emu.handle(intruder.prove(2, ch, b"\x66" * 32))  # wrong key: a strike
        with pytest.raises(AuthError) as e:
            await Device(EmuTransport(emu, realtime=False), keystore=store).open()
        return str(e.value)

    msg = asyncio.run(go())
    assert "too many failed attempts" in msg and "rate limited" in msg and "someone else" in msg
    assert "flash" not in msg and "\n" not in msg
