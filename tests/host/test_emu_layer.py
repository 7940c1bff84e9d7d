"""The emulation layer (cohaptics.emu): one step function shared with the
board's main loop, one wall-clock hardware layer, one bluetooth stand-in
(the package layering is tests/host/test_layering.py's, over the whole tree)."""

from __future__ import annotations

import time

import cohaptics_protocol as P
from recyglide import app
from recyglide.hal_emu import KIND_SERVO, TICKS_PERIOD, WallClockHal

from cohaptics.emu import EmulatedRecyGlide
from conftest import ROOT, run_micropython

def test_emulator_runs_the_board_loops_own_step(monkeypatch):
    calls = []
    real = app.step

    def spy(device, links, now):
        calls.append(now)
        return real(device, links, now)

    monkeypatch.setattr(app, "step", spy)
    emu = EmulatedRecyGlide({"status_period_ms": 20})
    emu.handle(P.encode_setpoint(1, 3000, 20, P.VIB_OFF))
    pushed = emu.advance(100)
    assert calls == [10, 20, 30, 40, 50, 60, 70, 80, 90, 100]  # one step per 10 ms tick, on tick times
    assert len(pushed) == 5 and all(P.decode_event(f)["event"] == "status" for f in pushed)


def test_step_ticks_then_pushes_the_due_status_to_every_link():
    emu = EmulatedRecyGlide({"status_period_ms": 10})

    class Sink:
        def __init__(self):
            self.frames = []

        def send(self, frame):
            self.frames.append(bytes(frame))

    a, b = Sink(), Sink()
    dev = emu.device
    dev.handle(bytearray(P.encode_setpoint(1, 3000, 20, P.VIB_OFF)), 6)
    app.step(dev, [a, b], 10)
    assert a.frames == b.frames and len(a.frames) == 1
    assert P.decode_event(a.frames[0])["state"] == P.STATE_ACTIVE
    assert any(r[1] == KIND_SERVO for r in emu.hal.drain())  # the tick drove the servos


def test_wall_clock_hal_follows_the_monotonic_clock_plus_skew_and_keeps_no_trace():
    hal = WallClockHal()
    before = int(time.monotonic() * 1000.0)
    t = hal.ticks_ms()
    after = int(time.monotonic() * 1000.0)
    mask = TICKS_PERIOD - 1
    assert (before & mask) <= t <= (after & mask) or before & mask > after & mask  # (a wrap in between)
    hal.skew = 1000
    assert hal.ticks_diff(hal.ticks_ms(), t) >= 1000
    hal.servo(0, 1500000)
    hal.motor(1, 40)
    assert (hal.n, hal.dropped, hal.servo_ns[0], hal.motor_pct[1]) == (0, 0, 1500000, 40)


def test_wall_clock_hal_under_micropython_uses_ticks_ms():
    out = run_micropython(r"""
import time
from recyglide.hal_emu import WallClockHal
hal = WallClockHal(8)
a = time.ticks_ms()
t = hal.ticks_ms()
b = time.ticks_ms()
print(time.ticks_diff(t, a) >= 0 and time.ticks_diff(b, t) >= 0, hal.now == t)
hal.skew = 500
print(time.ticks_diff(hal.ticks_ms(), t) >= 500)
hal.servo(1, 1200000)
print(hal.n, hal.dropped)
""")
    assert out.split() == ["True", "True", "True", "1", "0"]


def test_one_bluetooth_stand_in():
    stand_ins = [p for p in ROOT.rglob("bluetooth.py") if ".git" not in p.parts and "site-packages" not in p.parts]
    assert [str(p.relative_to(ROOT)) for p in stand_ins] == ["host/cohaptics/emu/mp/bluetooth.py"]


def test_sim_micropython_link_sends_the_renderers_frames_as_they_are():
    # The simulator's MicroPython DeviceLink on the emulation layer's pty:
    # the renderer's SETPOINT bytes reach the firmware unchanged (its own
    # sequence number comes back in the status), nothing is re-encoded.
    import pytest

    from cohaptics.errors import CohapticsError
    from cohaptics.sim.runner import MicroPythonDevice

    dev = MicroPythonDevice()
    try:
        with pytest.raises(CohapticsError, match="only streams SETPOINT"):
            dev.send(P.encode_command(P.OP_GET_STATUS, 9))
        assert dev.frames == 0
        for _ in range(300):  # at most 3 s of real time: status every 10 ms
            dev.send(P.encode_setpoint(77, 3000, 20, P.VIB_OFF))
            dev.advance(10)
            st = dev.status
            if st is not None and st.seq == 77 and st.position_mm == 30.0:
                break
        assert st is not None and (st.seq, st.position_mm, st.depth_mm) == (77, 30.0, 2.0)
        assert dev.errors == [] and dev.cue_health() is not None
    finally:
        dev.close()
