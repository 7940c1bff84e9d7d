"""cohaptics.freshness: the challenge/echo bound on a message's true age.

Pure code with clocks passed in: the sender and receiver clocks below are
plain numbers with a chosen offset, and every delay is a number, so each
bound is checked against the true age the test knows.
"""

import itertools

import pytest

from cohaptics.freshness import NONCE_LEN, EchoClock, EchoResponder, FreshnessPolicy


def _counting_nonces():
    c = itertools.count(1)
    return lambda n: next(c).to_bytes(n, "big")


def _clock(**kw):
    return EchoClock(FreshnessPolicy(**kw), nonce=_counting_nonces())


def _round_trip(ec, t_send, up, hold, down, offset):
    """Challenge at t_send, up-link delay, the sender holds it ``hold`` s,
    down-link delay; returns (accepted, sender_t, arrival)."""
    n = ec.challenge(t_send)
    assert n is not None and len(n) == NONCE_LEN
    made = t_send + up + hold
    arrival = made + down
    return ec.echo(n, made + offset, arrival), made + offset, arrival


@pytest.mark.parametrize("offset", [0.0, 1.8, -1.8, 12345.6])
@pytest.mark.parametrize("up,hold,down", [(0.0005, 0.002, 0.0005), (0.009, 0.0, 0.001), (0.0, 0.0, 0.0)])
def test_age_bound_is_never_below_the_true_age_and_at_most_one_rtt_above(offset, up, hold, down):
    ec = _clock()
    ok, _, arrival = _round_trip(ec, 10.0, up, hold, down, offset)
    assert ok and ec.fault(arrival) is None
    assert ec.rtt == pytest.approx(up + hold + down)
    lo, hi = ec.offset
    assert lo <= offset + 1e-12 and hi >= offset - 1e-12
    for made, true_age in [(arrival + 0.1, 0.0), (arrival + 0.1, 0.03), (arrival + 0.5, 1.9)]:
        bound = ec.age(made + offset, made + true_age)
        assert true_age - 1e-9 <= bound <= true_age + ec.rtt + 1e-4 * 1.0 + 1e-9


def test_a_relay_delaying_everything_cannot_hide_the_delay():
    """Every message (echoes included) arrives D late: either the round trip
    shows D, or, if the relay only delays later messages, their age does."""
    ec = _clock()
    ok, _, arrival = _round_trip(ec, 0.0, 0.0005, 0.001, 0.0005, offset=3.0)
    assert ok
    delay = 0.5
    made = arrival + 1.0
    assert ec.age(made + 3.0, made + delay) >= delay
    # The next challenge is held too: its echo comes back late.
    n = ec.challenge(made)
    assert ec.echo(n, made + delay + 3.0, made + 2 * delay) is True
    assert ec.fault(made + 2 * delay).code == "slow_echo"


def test_missing_echo_is_a_fault_after_max_rtt_and_latched_until_a_good_echo():
    ec = _clock(max_rtt=0.02, max_age=0.04)
    n = ec.challenge(1.0)
    assert ec.fault(1.0199) is None
    assert ec.fault(1.0201).code == "no_echo"
    assert ec.echo(n, 5.0, 1.03) is False  # expired: not outstanding any more
    n2 = ec.challenge(1.0301)  # re-issued at once after a miss
    assert n2 is not None and n2 != n
    assert ec.fault(1.031).code == "no_echo"  # still latched
    assert ec.echo(n2, 5.0, 1.032) is True
    assert ec.fault(1.032) is None


def test_unknown_and_repeated_nonces_are_ignored_and_age_is_unknown_before_the_first_echo():
    ec = _clock()
    assert ec.earliest(1.0) is None and ec.age(1.0, 2.0) is None
    n = ec.challenge(0.0)
    assert ec.echo(b"\0" * NONCE_LEN, 0.001, 0.001) is False
    assert ec.echo(n, 0.001, 0.002) is True
    assert ec.echo(n, 0.003, 0.004) is False  # the sender repeats it until the next challenge
    assert ec.echoes == 1
    assert ec.echo(n, float("nan"), 0.004) is False


def test_challenges_follow_the_interval():
    ec = _clock(interval=0.05)
    n = ec.challenge(0.0)
    assert ec.challenge(0.01) is None  # outstanding, within max_rtt
    ec.echo(n, 0.0, 0.002)
    assert ec.challenge(0.049) is None
    assert ec.challenge(0.05) is not None


def test_drift_widens_the_bound_with_sender_time_since_the_echo():
    ec = EchoClock(FreshnessPolicy(drift=1e-3), nonce=_counting_nonces())
    n = ec.challenge(0.0)
    ec.echo(n, 100.0, 0.0)  # zero round trip: offset exactly 100
    assert ec.earliest(100.0) == pytest.approx(0.0)
    assert ec.earliest(110.0) == pytest.approx(10.0 - 0.01)


@pytest.mark.parametrize("kw", [dict(max_age=0), dict(max_rtt=-1), dict(interval=float("nan")),
                                dict(max_rtt=0.05, max_age=0.04), dict(drift=0.5), dict(max_age="1")])
def test_policy_refuses_nonsense(kw):
    with pytest.raises(ValueError):
        FreshnessPolicy(**kw)


def test_policy_for_period():
    p = FreshnessPolicy.for_period(0.01)
    assert p.max_age == pytest.approx(0.04) and p.max_rtt == pytest.approx(0.03)
    assert FreshnessPolicy().max_age == p.max_age and FreshnessPolicy().max_rtt == p.max_rtt
    with pytest.raises(ValueError):
        FreshnessPolicy.for_period(0.0)


def test_responder_keeps_the_newest_nonce_per_receiver_and_refuses_replayed_challenges():
    r = EchoResponder(max_peers=2, expire=1.0)
    assert r.heard("a", 1, b"n1", 0.0) and r.nonce("a") == b"n1"
    assert r.heard("b", 7, b"m7", 0.1)
    assert not r.heard("a", 1, b"xx", 0.2) and r.nonce("a") == b"n1"  # replayed counter
    assert r.heard("a", 2, b"n2", 0.3) and r.nonce("a") == b"n2"
    assert r.heard("c", 1, b"k1", 0.4)  # a third receiver pushes out the least recently heard ("b")
    assert set(r.peers(0.5)) == {"a", "c"} and r.nonce("b") is None
    assert r.peers(1.35) == ["c"]  # "a" last heard at 0.3
    with pytest.raises(ValueError):
        EchoResponder(max_peers=0)
