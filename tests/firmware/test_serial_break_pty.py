"""The serial REPL break, end to end: the firmware under the MicroPython unix
port on a real pseudo-terminal (recyglide.emu_main behind PtyEmulator).
A malformed frame whose envelope starts 0x0D 0x03 is answered and the link
stays; mpremote's CR, Ctrl-C followed by silence ends the link."""

import os
import select
import time

import cohaptics_protocol as P
from cohaptics.emu.pty import PtyEmulator

REPRO_PLAY = bytes.fromhex("03010464011111111111")


def _replies(fd, want, seconds=5.0):
    reader = P.EnvelopeReader()
    got = []
    end = time.monotonic() + seconds
    while len(got) < want and time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            got += [P.decode_event(f) for f in reader.feed(os.read(fd, 4096)) if f[0] != P.EV_STATUS]
    return got


def test_pty_malformed_play_is_answered_and_break_still_works():
    e = PtyEmulator("micropython").start()
    try:
        fd = e.slave
        env = P.wrap(REPRO_PLAY)
        assert env[:2] == b"\x0d\x03"
        os.write(fd, env)
        time.sleep(0.3)  # far longer than the break's idle time
        os.write(fd, P.wrap(P.encode_command(P.OP_GET_CAPS, 2)))
        got = _replies(fd, 2)
        assert [(g["event"], g.get("code"), g["seq"]) for g in got] == [
            ("error", P.ERR_TOO_LONG, 1), ("caps", None, 2)]
        assert e.alive
        os.write(fd, b"\r\x03")  # what mpremote sends, then it waits
        end = time.monotonic() + 5.0
        while e.alive and time.monotonic() < end:
            time.sleep(0.05)
        assert not e.alive and "ReplRequested" in e.stderr_tail()
    finally:
        e.close()
