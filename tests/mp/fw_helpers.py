# Firmware helpers that only the tests use, kept off the board (issue 13 §4):
# each is a thin reader or writer over the firmware objects' own state and
# validation. Runs under CPython and the MicroPython unix port (tests/mp is
# on MICROPYPATH in run_micropython, and on sys.path in the CPython tests).

from recyglide import fivebar
from recyglide.patterns import USER_DEFAULT_LOOPS


def ik(x, y, geom):
    """Contact point (x, y) mm -> proximal angles (th1, th2) rad, or None if
    unreachable in the firmware's fixed configuration (fivebar._pose)."""
    p = fivebar._pose(x, y, geom)
    if p is None:
        return None
    return p[0], p[1]


def finish_rebuild(dev, hal, period_ms=10):
    """Tick (keeping the link alive) until a pending servo table rebuild
    has taken over: a table key's SET_CONFIG builds it in slices while the
    old table parks the contact. Returns the ticks it took."""
    n = 0
    while dev.pending is not None or dev.resync:
        dev.last_rx = hal.ticks_ms()
        hal.advance(period_ms)
        dev.tick(hal.ticks_ms())
        n += 1
    return n


def lut_checksum(servo_map):
    """Order-sensitive checksum of a ServoMap's table and home pulses."""
    c = 0
    for v in servo_map._lut:
        c = (c * 31 + v) % 1000000007
    from array import array

    home = array("i", [0, 0])
    servo_map.home(home)
    c = (c * 31 + home[0]) % 1000000007
    return (c * 31 + home[1]) % 1000000007


def define(bank, slot, segments, loops=USER_DEFAULT_LOOPS):
    """Write a user slot of a PatternBank from a list of 5-tuples in one
    go, through the bank's own check; 0 or the ERR_* code (nothing changes
    on error). The firmware itself uploads with begin/put_chunk or load."""
    e = bank.check(slot, segments, loops)
    if e:
        return e
    bank._store(slot, segments, loops)
    return 0


def abort(bank):
    """Drop a PatternBank's unfinished upload (its playable slots untouched)."""
    bank._st_slot = -1
    bank._st_next = 0
