"""The measured age (cohaptics.cell.echo) on simulated clocks: a sender
``skew`` s off and a link that holds every message ``delay`` s each way.
True time is ``t``; the receiver's clock reads t, the sender's t + skew."""

from __future__ import annotations

import itertools

import pytest

from cohaptics.cell.echo import Challenger, EchoBook, FreshnessError, max_age_for


class Link:
    """One receiver, one sender, a period-long step each, delay each way."""

    def __init__(self, skew: float, delay: float, max_rtt: float = 0.04, period: float = 0.01) -> None:
        self.t, self.skew, self.delay, self.period = 100.0, skew, delay, period
        n = itertools.count()
        self.rx = Challenger(lambda: self.t, max_rtt=max_rtt, rand=lambda k: next(n).to_bytes(k, "little"))
        self.stream = self.rx.stream()
        self.book = EchoBook(lambda: self.t + self.skew)

    def cycle(self) -> float:
        """Challenge, the sender's next message, its arrival: (age bound, true age) at arrival."""
        nonce = self.rx.issue()
        self.t += self.delay  # the challenge travels
        self.book.heard("r1", nonce)
        self.t += self.period / 2  # the sender's next step
        stamp = self.t + self.skew
        echoes = self.book.take(stamp)
        sent = self.t
        self.t += self.delay  # the message travels
        age = self.stream.age(stamp, echoes, self.t, self.t)
        return age, self.t - sent


@pytest.mark.parametrize("skew", [0.0, 1.8, -1.8, 3600.0])
def test_skew_drops_out_and_the_bound_is_never_younger_than_the_truth(skew):
    link = Link(skew, delay=0.001)
    for _ in range(20):
        age, true = link.cycle()
        assert true <= age <= true + 2 * link.delay + 1e-9


@pytest.mark.parametrize("skew", [1.8, -1.8])
def test_a_delay_on_the_path_is_a_slow_echo_whatever_the_skew(skew):
    """The issue's attack: a clock 1.8 s ahead plus 1.5 s delay read as zero transit in v1."""
    link = Link(skew, delay=0.001)
    link.cycle()
    link.delay = 1.5
    with pytest.raises(FreshnessError) as e:
        link.cycle()
    assert e.value.code == "slow_echo" and "3000 ms" in str(e.value)  # the hold in the sender is not transit


def test_a_delay_that_grows_between_echoes_shows_as_age():
    link = Link(1.8, delay=0.001)
    link.cycle()
    stamp = link.t + link.skew  # a message made now, held 0.3 s, echoing nothing
    link.t += 0.3
    assert link.stream.age(stamp, [], link.t, link.t) == pytest.approx(0.3 + 0.002, abs=0.006)


def test_no_echo_yet_or_for_too_long_is_unmeasured():
    link = Link(0.0, delay=0.001)
    with pytest.raises(FreshnessError) as e:
        link.stream.age(link.t, [], link.t, link.t)
    assert e.value.code == "no_echo"
    link.cycle()
    link.t += 0.6  # beyond ECHO_MAX_AGE without a challenge answered
    with pytest.raises(FreshnessError, match="no echo .* for 0.60 s") as e:
        link.stream.age(link.t + link.skew, [], link.t, link.t)
    assert e.value.code == "no_echo"


def test_a_forward_step_of_the_sender_clock_is_caught_and_measured_again():
    link = Link(0.0, delay=0.001)
    link.cycle()
    link.skew += 0.5  # the sender's clock jumps ahead
    with pytest.raises(FreshnessError, match="stepped forward") as e:
        link.stream.age(link.t + link.skew, [], link.t, link.t)
    assert e.value.code == "no_echo"
    age, true = link.cycle()  # a fresh echo measures the new offset
    assert true <= age <= true + 0.003


def test_only_this_receivers_nonces_count_and_several_receivers_share_a_sender():
    t = [0.0]
    a, b = Challenger(lambda: t[0]), Challenger(lambda: t[0])
    sa, sb = a.stream(), b.stream()
    book = EchoBook(lambda: t[0])
    book.heard("a", a.issue())
    book.heard("b", b.issue())
    t[0] += 0.002
    echoes = book.take(t[0])
    assert len(echoes) == 2 and book.take(t[0]) == []  # each nonce echoed once
    t[0] += 0.001
    assert sa.age(t[0] - 0.001, echoes, t[0], t[0]) <= 0.003
    assert sb.age(t[0] - 0.001, echoes, t[0], t[0]) <= 0.003
    forged = [(b"x" * 8, 0.0)]
    with pytest.raises(FreshnessError):
        Challenger(lambda: t[0]).stream().age(t[0], forged, t[0], t[0])


def test_the_sender_book_is_bounded_and_ignores_bad_nonces():
    book = EchoBook(lambda: 0.0, limit=4)
    for i in range(100):
        book.heard("r%d" % i, bytes(8))
    book.heard("r0", b"short")
    assert len(book.take(0.0)) == 4


def test_the_default_maximum_age_is_two_periods_and_a_round_trip():
    assert max_age_for(0.01, 0.04) == pytest.approx(0.06)
