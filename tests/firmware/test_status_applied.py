"""STATUS reports the setpoint the device applies, after clamping, and the
home position once STOP or link loss has sent the contact home (issue 12
section 7). CPython and the MicroPython unix port give the same record."""

import sys
from array import array

import cohaptics_protocol as P
from conftest import ROOT, run_micropython
from recyglide.fivebar import ServoMap

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import status_checks  # noqa: E402

EXPECT = ["ack",
          (P.STATE_ACTIVE, 9, 40, P.FLAG_CLAMPED),  # moved 0.09 mm into the workspace
          (P.STATE_IDLE, 0, 0, P.FLAG_CLAMPED),  # home (lifted: depth 0); the flag is the last setpoint's
          (P.STATE_ACTIVE, 5000, 20, 0),
          (P.STATE_SAFE, 0, 0, 0)]


def test_status_reports_clamped_setpoint_and_home_after_stop_and_link_loss():
    assert status_checks.applied() == EXPECT
    out = run_micropython("import status_checks\nprint(status_checks.applied())")
    assert out.strip() == str(EXPECT)


def test_contact_of_an_out_of_reach_contact_line_is_where_the_clamp_puts_it():
    # The case (the device now refuses this config; the map itself
    # still clamps): contact line at 70 mm, setpoint 0 / 0.
    sm = ServoMap({P.CFG_CONTACT_Y: 70000})
    out = array("i", [0, 0])
    at = array("i", [0, 0])
    assert sm.pulses(0, 0, out) == P.FLAG_CLAMPED
    sm.contact(at)
    pos, depth = sm.contact_from_pulses(out[0], out[1])
    assert at[0] > 1000 and abs(at[0] / 100.0 - pos) < 0.05 and abs(at[1] / 10.0 - depth) < 0.1
