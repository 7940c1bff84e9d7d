"""The firmware's serial link: noise between envelopes is dropped and
counted while good frames still apply; a flood cannot starve the 100 Hz
tick; mpremote's interrupt hands the board back. CPython and MicroPython."""

import sys

import cohaptics_protocol as P
from conftest import ROOT, run_micropython

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import link_checks  # noqa: E402


def test_line_noise_cpython():
    exact, bad_envelopes, clean, sent = link_checks.noise(seed=3, frames=300)
    assert exact  # every envelope noise did not touch was applied, in order
    assert bad_envelopes >= sent - clean and bad_envelopes > 50
    assert clean > 100


def test_line_noise_identical_in_micropython():
    expect = [link_checks.noise(seed=s, frames=200) for s in (1, 2)]
    out = run_micropython("import link_checks\nprint([link_checks.noise(seed=s, frames=200) for s in (1, 2)])")
    assert out.strip() == str(expect)


def test_flood_does_not_starve_tick_or_watchdog():
    ticks, state = link_checks.flood(2000)
    # 2000 ms of virtual time, every clock read costing 1 ms: ~200 ticks at 100 Hz
    assert 180 <= ticks <= 202, ticks
    assert state == P.STATE_ACTIVE
    out = run_micropython("import link_checks\nprint(link_checks.flood(2000))")
    mp_ticks, mp_state = eval(out.strip())
    assert 180 <= mp_ticks <= 202 and mp_state == P.STATE_ACTIVE


def test_mpremote_interrupt_returns_to_repl():
    assert link_checks.repl_escape() == "ack"
    assert run_micropython("import link_checks\nprint(link_checks.repl_escape())").strip() == "ack"


def test_malformed_frame_starting_0d_03_is_answered_not_a_repl_break():
    expect = ([("error", P.ERR_TOO_LONG, 1), ("ack", None, 2)], 1, "0d03")
    assert link_checks.malformed_play_is_an_envelope() == expect
    out = run_micropython("import link_checks\nprint(link_checks.malformed_play_is_an_envelope())")
    assert out.strip() == str(expect)


def test_golden_invalid_envelopes_are_dropped_and_counted_never_answered():
    got = link_checks.golden_envelopes()
    assert got and all(err in (P.ERR_BAD_CRC, P.ERR_BAD_ENVELOPE) and sent == 0 and counted == 1
                       for err, sent, counted in got), got
    assert run_micropython("import link_checks\nprint(link_checks.golden_envelopes())").strip() == str(got)
