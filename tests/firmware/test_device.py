"""Device core: frame handling, bad input, watchdog, hot path, and the same
session traced identically under CPython and MicroPython."""

import json
import sys

import pytest

import cohaptics_protocol as P
from conftest import ROOT, run_micropython
from recyglide import config
from recyglide.device import Device
from recyglide.hal_emu import KIND_MOTOR, KIND_SERVO, EmuHal, MemFS

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import fw_session  # noqa: E402


def make(fs=None, start=0):
    hal = EmuHal(start_ms=start)
    return hal, Device(hal, fs if fs is not None else MemFS())


def run(hal, dev, ms):
    for _ in range(ms // 10):
        hal.advance(10)
        dev.tick(hal.ticks_ms())


def send(dev, frame):
    r = dev.handle(frame, len(frame))
    return None if r is None else P.decode_event(bytes(r))


def test_setpoint_moves_servos_and_plays_mode():
    hal, dev = make()
    home = list(dev.pulse)
    assert send(dev, P.encode_setpoint(1, 3750, 20, P.SLOT_CRITICAL)) is None
    run(hal, dev, 400)  # within the 500 ms link timeout
    assert list(dev.pulse) != home
    assert dev.state == P.STATE_ACTIVE and list(dev.mix) == [70, 70]
    pos, depth = dev.servos.contact_from_pulses(dev.pulse[0], dev.pulse[1])
    assert abs(pos - 37.5) < 0.1 and abs(depth - 2.0) < 0.1


@pytest.mark.parametrize("vec", json.loads((ROOT / "protocol" / "golden_vectors.json").read_text())["invalid_commands"],
                         ids=lambda v: v["name"])
def test_bad_frame_gets_its_error_and_changes_no_actuator(vec):
    hal, dev = make()
    send(dev, P.encode_setpoint(1, 3000, 10, P.SLOT_NEAR))
    run(hal, dev, 300)
    before = (list(dev.target), list(dev.pulse), dev.player.playing_slot, dev.state, dict(dev.cfg))
    frame = bytes.fromhex(vec["hex"])
    reply = send(dev, frame)
    assert reply["event"] == "error" and reply["code"] == vec["error"]
    assert (list(dev.target), list(dev.pulse), dev.player.playing_slot, dev.state, dict(dev.cfg)) == before
    hal.drain()
    run(hal, dev, 50)
    # Only the pattern keeps going: servos hold, motor writes continue unchanged.
    recs = hal.drain()
    assert {r[3] for r in recs if r[1] == KIND_SERVO} <= set(before[1])


def test_empty_user_slot_is_refused():
    hal, dev = make()
    reply = send(dev, P.encode_setpoint(3, 100, 0, 9))
    assert reply == {"event": "error", "seq": 3, "code": P.ERR_BAD_SLOT, "op": P.OP_SETPOINT}
    assert dev.state == P.STATE_IDLE


def test_watchdog_enters_safe_state_within_timeout():
    hal, dev = make()
    timeout = dev.cfg[P.CFG_LINK_TIMEOUT_MS]
    send(dev, P.encode_setpoint(1, 6000, 30, P.SLOT_CRITICAL))
    run(hal, dev, timeout)  # exactly the timeout: still active
    assert dev.state == P.STATE_ACTIVE
    run(hal, dev, 10)
    assert dev.state == P.STATE_SAFE and dev.flags & P.FLAG_LINK_LOST
    home = [0, 0]
    dev.servos.home(home)
    assert list(dev.target) == home
    run(hal, dev, 2000)  # cue ends, contact home, motors off
    assert list(dev.pulse) == home and list(dev.out) == [0, 0]
    # a heartbeat keeps it alive
    hal2, dev2 = make()
    send(dev2, P.encode_setpoint(1, 6000, 30, P.SLOT_NEAR))
    for i in range(20):
        run(hal2, dev2, timeout // 2)
        send(dev2, P.encode_command(P.OP_HEARTBEAT, i))
    assert dev2.state == P.STATE_ACTIVE


def test_configurable_watchdog_timeout():
    hal, dev = make()
    assert send(dev, P.encode_command(P.OP_SET_CONFIG, 1, P.CFG_LINK_TIMEOUT_MS, 200))["event"] == "ack"
    send(dev, P.encode_setpoint(2, 100, 0, P.VIB_OFF))
    run(hal, dev, 200)
    assert dev.state == P.STATE_ACTIVE
    run(hal, dev, 10)
    assert dev.state == P.STATE_SAFE


def test_slew_rate_limit():
    hal, dev = make()
    send(dev, P.encode_command(P.OP_SET_CONFIG, 1, P.CFG_SLEW_DEG_S, 100))
    start = list(dev.pulse)
    send(dev, P.encode_setpoint(2, 7500, 40, P.VIB_OFF))
    step = dev.servos.max_step_ns(100, 10)
    hal.advance(10)
    dev.tick(hal.ticks_ms())
    for i in range(2):
        assert abs(dev.pulse[i] - start[i]) <= step + 1
    run(hal, dev, 3000)
    assert list(dev.pulse) == list(dev.target)


def test_config_get_set_save_and_reload():
    fs = MemFS()
    hal, dev = make(fs)
    assert dev.flags & P.FLAG_CONFIG_DEFAULTED  # first boot: no file yet
    assert send(dev, P.encode_command(P.OP_SET_CONFIG, 1, P.CFG_S1_TRIM, -25))["event"] == "ack"
    send(dev, P.encode_command(P.OP_DEFINE, 2, 8, 1, 0, 3, ((100, 10, 20, 30, 40),)))
    assert send(dev, P.encode_command(P.OP_SAVE_CONFIG, 3)) == {"event": "ack", "seq": 3, "op": P.OP_SAVE_CONFIG}
    hal2, dev2 = make(fs)
    assert not dev2.flags & P.FLAG_CONFIG_DEFAULTED
    assert send(dev2, P.encode_command(P.OP_GET_CONFIG, 4, P.CFG_S1_TRIM)) == {
        "event": "config", "seq": 4, "key": P.CFG_S1_TRIM, "value": -25}
    assert dev2.bank.segments(8) == [(100, 10, 20, 30, 40)]


@pytest.mark.parametrize("content", [b"", b"garbage", b'{"v": 1}\n0000', b"\xff" * 100,
                                     config.encode({P.CFG_S1_TRIM: 5}, [])[:-1] + b"0",
                                     b'{"v": 2, "cfg": {}}\n' + b"%04x" % P.crc16(b'{"v": 2, "cfg": {}}'),
                                     b'{"v": 1, "cfg": {"1": 5}, "patterns": []}\n'
                                     + b"%04x" % P.crc16(b'{"v": 1, "cfg": {"1": 5}, "patterns": []}')],
                         ids=["empty", "garbage", "no-crc-match", "binary", "bad-crc", "foreign-version", "out-of-range"])
def test_corrupt_config_gives_defaults_and_flag(content):
    hal, dev = make(MemFS({config.CONFIG_FILE: content}))
    assert dev.flags & P.FLAG_CONFIG_DEFAULTED
    assert dev.cfg == config.defaults()
    assert dev.store.errors == 1
    status = P.decode_event(bytes(dev.status_frame(hal.ticks_ms())))
    assert status["flags"] & P.FLAG_CONFIG_DEFAULTED


def test_config_save_interrupted_at_every_step_leaves_old_or_new():
    old = config.defaults()
    new = dict(old)
    new[P.CFG_S1_TRIM] = 77
    base = MemFS()
    config.ConfigStore(base).save(old, [])
    cut = 0
    outcomes = set()
    while True:
        fs = MemFS(base.files, cut_at=cut)
        err = config.ConfigStore(fs).save(new, [])
        cfg, _, ok = config.ConfigStore(MemFS(fs.files)).load()
        assert ok and cfg in (old, new), "cut at step %d left %r" % (cut, cfg)
        outcomes.add(cfg[P.CFG_S1_TRIM])
        if err == 0:
            break
        cut += 1
    assert cut >= 4 and outcomes == {0, 77}


def test_handler_never_raises_on_internal_failure(monkeypatch):
    hal, dev = make()

    def boom(*a):
        raise RuntimeError("simulated fault")

    monkeypatch.setattr(dev.player, "play", boom)
    reply = send(dev, P.encode_command(P.OP_PLAY, 9, P.SLOT_PULSE, 100, 1))
    assert reply["code"] == P.ERR_INTERNAL


def test_session_trace_identical_in_cpython_and_micropython():
    lines, replies, state = fw_session.session()
    assert state == P.STATE_SAFE and len(lines) > 1000
    out = run_micropython("import fw_session\nl, r, s = fw_session.session()\nprint('\\n'.join(l))\nprint('R', ' '.join(r))\nprint('S', s)")
    mp_lines = out.strip().splitlines()
    assert mp_lines[-1] == "S %d" % state
    assert mp_lines[-2] == "R " + " ".join(replies)
    assert mp_lines[:-2] == lines


HOT_PATH = r"""
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
hal = EmuHal(trace_capacity=64)
dev = Device(hal, MemFS())
frames = [bytearray(P.encode_setpoint(i & 0xFF, (i * 37) % 7501, i % 41, (P.SLOT_NEAR, P.SLOT_CRITICAL, P.VIB_KEEP, P.VIB_OFF, P.SLOT_PULSE)[i % 5])) for i in range(256)]
def hot(n):
    bad = 0
    for i in range(n):
        f = frames[i & 0xFF]
        if dev.handle(f, 6) is not None:
            bad += 1
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        hal.n = 0
    return bad
hot(300)
micropython.heap_lock()
try:
    bad = hot(10000)
finally:
    micropython.heap_unlock()
print('ok', bad, dev.state, dev.pulse[0] > 0)
"""


def test_hot_path_10000_setpoints_under_heap_lock():
    assert run_micropython(HOT_PATH).split() == ["ok", "0", str(P.STATE_ACTIVE), "True"]


@pytest.mark.parametrize("march", ["xtensawin", "x64"])  # the ESP32 board; the unix port here
def test_every_firmware_and_protocol_file_compiles_with_mpy_cross(tmp_path, march):
    import subprocess

    import mpy_cross  # noqa: F401  (installed)

    # @micropython.native functions need a target architecture (flash --march).
    files = sorted((ROOT / "firmware").rglob("*.py")) + sorted((ROOT / "protocol").glob("*.py"))
    assert len(files) >= 10
    for f in files:
        proc = subprocess.run([sys.executable, "-m", "mpy_cross", "-march=" + march, "-o", str(tmp_path / "x.mpy"),
                               str(f)], capture_output=True, text=True)
        assert proc.returncode == 0, "%s: %s" % (f, proc.stderr)


def test_status_uptime_counts_through_the_tick_wrap_and_stalls():
    hal, dev = make(start=(1 << 30) - 500)  # the 2**30 tick wrap comes after 0.5 s
    up = []
    for step in (10,) * 100 + (5000,) + (10,) * 10:  # a 5 s stall in the middle
        hal.advance(step)
        dev.tick(hal.ticks_ms())
        up.append(P.decode_event(bytes(dev.status_frame(hal.ticks_ms())))["uptime_ms"])
    assert up == sorted(up) and up[-1] == 100 * 10 + 5000 + 10 * 10
