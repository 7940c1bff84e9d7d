"""The servo table build must not outlast the hardware watchdog (issue 15 §4).

`Esp32Hal` starts the 2 s hardware watchdog before `Device()` builds the
servo table. With clamped nodes that build is ~0.1-0.4 s of float work on
the unix port, seconds on an ESP32: a stored narrow-servo config could
boot-loop a board. These tests run the real firmware under the MicroPython
unix port on a virtual watchdog scaled to the board's speed: a clock that
advances BOARD_MS_PER_SOLVE for every inverse-kinematics pose (`_pose`) and
every forward-kinematics sample (`fk`) the build computes, the units all of
its float work comes in. The figure is deliberately pessimistic: <= 50 us
per pose with its share of the node's other float work on this unix port
(measured 12-46 us on a loaded machine), times 50, the slow end of the
ESP32's 30-50x. Counting work instead of reading a clock keeps the test
deterministic: it fails on a build that does too much between two feeds,
not on a busy machine.
"""

import pytest

import cohaptics_protocol as P

SCRIPT = r"""
import sys


class _Hw:  # hal_esp32 imports machine: not on the unix port; only WDT_MS is read
    pass


class machine:
    ADC = PWM = WDT = Pin = _Hw


sys.modules["machine"] = machine

from recyglide import config, fivebar
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.hal_esp32 import WDT_MS

BOARD_US_PER_SOLVE = %(us)d


class BoardWatchdogHal(EmuHal):
    # The watchdog starts with the hal, as in Esp32Hal.__init__; `worst` is
    # the longest board time (ms) that passed without a feed.
    def __init__(self):
        EmuHal.__init__(self, trace_capacity=16)
        self.board_us = 0
        self.fed_at = 0
        self.worst = 0

    def work(self):
        self.board_us += BOARD_US_PER_SOLVE

    def feed(self):
        gap = (self.board_us - self.fed_at) // 1000
        self.worst = gap if gap > self.worst else self.worst
        self.fed_at = self.board_us
        self.feeds += 1


HAL = [None]
_pose = fivebar._pose
_fk = fivebar.fk


def pose(x, y, g):
    HAL[0].work()
    return _pose(x, y, g)


def fk(t1, t2, g):
    HAL[0].work()
    return _fk(t1, t2, g)


fivebar._pose = pose  # the module's own globals: ServoMap calls these
fivebar.fk = fk


def boot(stored):
    hal = BoardWatchdogHal()
    HAL[0] = hal
    fs = MemFS()
    if stored is not None:
        cfg = config.defaults(P.default_envelope())
        for k in stored:
            cfg[k] = stored[k]
        assert config.ConfigStore(fs).save(cfg, []) == 0
    dev = Device(hal, fs)
    boot_ms = hal.board_us // 1000  # before the main loop (and the links) start
    stored_kept = True
    for k in stored or ():
        stored_kept = stored_kept and dev.cfg[k] == stored[k]
    hal.feed()  # the main loop's first tick
    return hal, dev, stored_kept, boot_ms


def loop_until_built(hal, dev):
    # The main loop while a table is rebuilt in slices: the longest board
    # time one pass (tick + slice) took, i.e. how long the links waited.
    worst = 0
    passes = 0
    while dev.pending is not None or dev.resync:
        t0 = hal.board_us
        hal.advance(10)
        dev.last_rx = hal.ticks_ms()  # the host keeps the link alive
        dev.tick(hal.ticks_ms())
        gap = (hal.board_us - t0) // 1000
        worst = gap if gap > worst else worst
        passes += 1
    return worst, passes


def report(name, hal, extra):
    print(name, hal.worst <= WDT_MS, hal.worst, hal.board_us // 1000, extra)


for name, stored in CASES:
    hal, dev, kept, boot_ms = boot(stored)
    worst_pass, passes = loop_until_built(hal, dev)
    report(name, hal, "%%d %%s %%d %%d %%d" %% (dev.servos.clamped_nodes, kept, boot_ms, worst_pass, passes))

# At run time too: a SET_CONFIG that narrows a servo rebuilds the table;
# handle() itself only checks the contact line, the build runs in slices.
hal, dev, kept, boot_ms = boot(None)
hal.worst = 0
hal.fed_at = hal.board_us
worst_handle = worst_pass = 0
for key, value, event in SETS:
    frame = P.encode_command(P.OP_SET_CONFIG, 1, key, value)
    t0 = hal.board_us
    r = P.decode_event(bytes(dev.handle(bytearray(frame), len(frame))))
    worst_handle = max(worst_handle, (hal.board_us - t0) // 1000)
    assert r["event"] == event, r
    worst_pass = max(worst_pass, loop_until_built(hal, dev)[0])
hal.feed()
report("set_config", hal, "%%d %%d %%d" %% (dev.servos.clamped_nodes, worst_handle, worst_pass))
"""

# Stored configs: narrowed servos the linkage still works with (clamped
# nodes below the contact line: kept), a narrow servo 1 it cannot use over
# the stroke (its table is built, then refused: defaults rebuilt), and a
# tiny servo-2 range with trim (every node clamped, refused likewise).
NARROW_OK = {P.CFG_S1_PULSE_MIN: 870, P.CFG_S2_PULSE_MIN: 900, P.CFG_S2_PULSE_MAX: 2100}
CASES = [
    ("default", None),
    ("narrow_kept", NARROW_OK),
    ("narrow_servo_1", {P.CFG_S1_PULSE_MIN: 1200, P.CFG_S1_PULSE_MAX: 1700}),
    ("tiny_servo_2", {P.CFG_S2_PULSE_MIN: 1450, P.CFG_S2_PULSE_MAX: 1550, P.CFG_S2_TRIM: 40}),
]
# At run time: each SET_CONFIG of a geometry key rebuilds; the refused one
# builds a clamped table before the reach check refuses it.
SETS = [(k, v, "ack") for k, v in sorted(NARROW_OK.items())] + [(P.CFG_S1_PULSE_MAX, 1300, "error")]
NARROW_KEPT_CLAMPED = 185  # 8 below the line as before, the rest lifted nodes a narrow servo cannot reach


def _run(mp, us_per_solve=2500):
    script = "import cohaptics_protocol as P\nCASES = %r\nSETS = %r\n" % (CASES, SETS) + SCRIPT % {"us": us_per_solve}
    rows = {}
    for line in mp(script).strip().splitlines():
        name, ok, worst, total, *rest = line.split()
        rows[name] = (ok == "True", int(worst), int(total), rest)
    return rows


# The longest the main loop may be held (board ms at the pessimistic
# figure) by one pass while a table is rebuilt, or by one SET_CONFIG:
# BUILD_SLICE solves plus the node or anchor row it started, or the
# contact line's check. Before issue 22 a stored config held the board
# 13-20 s at boot without servicing a link, a SET_CONFIG 0.86-20 s.
PASS_BUDGET_MS = 250


def test_boot_with_any_stored_config_feeds_the_watchdog_in_time(mp):
    rows = _run(mp)
    assert sorted(rows) == sorted([c[0] for c in CASES] + ["set_config"])
    for name, (ok, worst, total, rest) in rows.items():
        assert ok, "%s: %d ms without a feed at board speed (whole build %d ms)" % (name, worst, total)
    # The cases are the heavy ones they claim to be: clamped nodes, a
    # stored config kept or refused.
    assert rows["narrow_kept"][3][:2] == ["%d" % NARROW_KEPT_CLAMPED, "True"]
    assert rows["narrow_servo_1"][3][:2] == ["0", "False"]
    assert rows["tiny_servo_2"][3][:2] == ["0", "False"]
    assert rows["set_config"][3][0] == "%d" % NARROW_KEPT_CLAMPED


def test_no_stored_or_runtime_config_holds_the_loop(mp):
    rows = _run(mp)
    default_boot = int(rows["default"][3][2])
    for name in ("default", "narrow_kept", "narrow_servo_1", "tiny_servo_2"):
        clamped, kept, boot_ms, worst_pass, passes = rows[name][3]
        # Boot builds only the factory defaults' table before the loop starts
        # (plus the stored config's line check); a kept stored config is
        # built in slices by the running loop, a refused one not at all.
        assert int(boot_ms) <= default_boot + PASS_BUDGET_MS, (name, boot_ms)
        assert int(worst_pass) <= PASS_BUDGET_MS, (name, worst_pass)
    assert int(rows["narrow_kept"][3][4]) > 20  # it really was built across many passes
    _clamped, worst_handle, worst_pass = rows["set_config"][3]
    assert int(worst_handle) <= PASS_BUDGET_MS and int(worst_pass) <= PASS_BUDGET_MS


def test_virtual_watchdog_bites_a_build_that_never_feeds(mp):
    # The same measure catches a silent build: one pose costing the whole
    # watchdog period makes every gap too long (a check that can fail).
    rows = _run(mp, us_per_solve=2_100_000)
    assert not rows["default"][0] and rows["default"][1] > 2000
