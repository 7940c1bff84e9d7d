"""Issue 22 §2: an on-path relay that forwards every authentic pose unchanged,
only later, is caught, counted against the TRUE hand (relay_rig.py has the
rig: run_live, SimRobot, the real UdpPoseSource and guard, the real
PoseSender, a relay on loopback sockets, virtual time).

The same rig against the older CHP2 path (receive-stamped, freshness=None)
must show the harm, or the rig could not see an attack at all.
"""

from __future__ import annotations

import pytest

import relay_rig as R

from cohaptics.freshness import FreshnessPolicy

POLICY = FreshnessPolicy()  # the defaults: what `cohaptics run --tracker NAME` uses
chp3_source, chp2_source, Chp3Bridge, Chp2Bridge = R.chp3_source, R.chp2_source, R.Chp3Bridge, R.Chp2Bridge


ATTACKS = R.ATTACKS


@pytest.fixture(scope="module")
def baseline():
    return R.run(chp3_source, Chp3Bridge, R.no_delay, max_age=POLICY.max_age)


def test_without_a_relay_the_robot_works(baseline):
    assert baseline.stops <= 5  # the start: no sample, then the first echo and 3 fresh samples
    assert baseline.too_old_used == 0 and baseline.blind_position == 0
    assert baseline.closest >= 0.09  # FDCM at d_ACT = 0.10 m holds the robot as the hand comes


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_a_delaying_relay_is_caught(attack, baseline):
    f = R.run(chp3_source, Chp3Bridge, ATTACKS[attack], max_age=POLICY.max_age)
    assert f.near_moving <= baseline.near_moving, f.row()
    assert f.blind_position == 0, f.row()
    assert f.too_old_used == 0, f.row()
    assert f.detect_s is not None and f.detect_s <= POLICY.max_age + R.PERIOD, f.row()
    assert f.stops > 0.7 * f.cycles  # from the attack on (t = 2 s of 10) the robot stays stopped
    assert set(f.reasons) <= {"missing", "recovering", "no_echo", "slow_echo", "stale"}, f.reasons


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_the_rig_sees_the_attack_on_the_unbounded_chp2_path(attack):
    before = R.run(chp2_source, Chp2Bridge, R.no_delay, max_age=POLICY.max_age)
    f = R.run(chp2_source, Chp2Bridge, ATTACKS[attack], max_age=POLICY.max_age)
    assert f.refused == 0 and f.too_old_used > 100
    assert f.near_moving > before.near_moving + 50 and f.blind_position > 100, f.row()


def test_a_relay_within_the_bounds_is_tolerated():
    """A slow but honest link (4 ms each way) is not a fault: the bounds leave room for it."""
    f = R.run(chp3_source, Chp3Bridge, lambda t: 0.004, max_age=POLICY.max_age)
    assert f.stops <= 6 and f.too_old_used == 0, (f.row(), f.reasons)


def test_a_relay_delaying_only_the_challenges_is_caught():
    """The back channel is on the path too: held challenges widen the offset
    bound, so every pose reads older, and the echoes come back late."""
    f = R.run(chp3_source, Chp3Bridge, R.step_to(0.5), max_age=POLICY.max_age, delay_challenges_only=True)
    assert f.too_old_used == 0 and f.blind_position == 0 and f.stops > 0.7 * f.cycles, f.row()
