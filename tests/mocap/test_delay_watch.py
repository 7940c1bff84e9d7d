"""bodies.DelayWatch: the least lag of a vendor stream, pure (times passed in)."""

import pytest

from cohaptics.mocap.bodies import DelayWatch


def test_a_constant_offset_is_no_age_and_added_delay_is():
    w = DelayWatch(drift=0.0)
    for k in range(10):  # tracker clock 500 s ahead, 1 ms path
        assert w.arrived(500.0 + k * 0.01, k * 0.01 + 0.001) == pytest.approx(k * 0.01 + 0.001)
    # Made at receiver time 100.0 (tracker 600.0), held 0.3 s on top of the 1 ms path.
    assert 100.301 - w.arrived(600.0, 100.301) == pytest.approx(0.3)


def test_drift_is_allowed_for_at_its_rate():
    w = DelayWatch(drift=1e-4)
    w.arrived(0.0, 0.0)
    # The tracker clock runs 100 ppm slow: after 100 s its frames read 10 ms "later".
    stamp = w.arrived(100.0 * (1 - 1e-4), 100.0)
    assert stamp == pytest.approx(100.0, abs=1e-9)


def test_a_reconnect_keeps_the_floor_unless_the_trackers_clock_went_back():
    w = DelayWatch(drift=0.0)
    w.arrived(10.0, 1.0)
    w.new_session()
    assert w.arrived(11.0, 2.5) == pytest.approx(2.0)  # same clock, 0.5 s late: seen
    w.new_session()
    assert w.arrived(0.5, 3.0) == pytest.approx(3.0)  # the tracker restarted: a new floor
