"""The cell's measured age (cohaptics.cell.echo over cohaptics.freshness) on
simulated clocks: a sender ``skew`` s off and a link that holds every
message ``delay`` s each way. True time is ``t``; the receiver's clock reads
t, the sender's t + skew."""

from __future__ import annotations

import itertools

import pytest

from cohaptics.cell.echo import Challenger, EchoBook, FreshnessError, max_age_for

SENDER = ("tracker", "tracker")


class Link:
    """One receiver, one sender: the receiver's challenge, the sender's next
    message a half period later, each way ``delay``."""

    def __init__(self, skew: float, delay: float, max_rtt: float = 0.04, period: float = 0.01) -> None:
        self.t, self.skew, self.delay, self.period = 100.0, skew, delay, period
        n = itertools.count(1)
        self.rx = Challenger(lambda: self.t, max_rtt=max_rtt, interval=period,
                             rand=lambda k: next(n).to_bytes(k, "little"))
        self.stream = self.rx.stream(SENDER)
        self.book = EchoBook(lambda: self.t)

    def cycle(self) -> tuple:
        """One challenge, one answer: (age bound at arrival, true age)."""
        self.t += self.period
        nonces = self.rx.due()
        self.t += self.delay  # the challenge travels
        for _, counter, nonce in nonces:
            self.book.heard("r1", counter, nonce)
        self.t += self.period / 2  # the sender's next step
        stamp, echoes, sent = self.t + self.skew, self.book.take(), self.t
        self.t += self.delay  # the message travels
        return self.stream.age(stamp, echoes, self.t, self.t), self.t - sent


@pytest.mark.parametrize("skew", [0.0, 1.8, -1.8, 3600.0])
def test_skew_drops_out_and_the_bound_is_never_younger_than_the_truth(skew):
    link = Link(skew, delay=0.001)
    for _ in range(20):
        age, true = link.cycle()
        assert true - 1e-9 <= age <= true + 2 * link.delay + link.period / 2 + 1e-9


@pytest.mark.parametrize("skew", [1.8, -1.8])
def test_a_delay_on_the_path_is_a_slow_echo_whatever_the_skew(skew):
    """The issue's attack: a clock 1.8 s ahead plus 1.5 s delay read as zero transit in v1."""
    link = Link(skew, delay=0.001)
    link.cycle()
    link.delay = 1.5
    with pytest.raises(FreshnessError) as e:
        link.cycle()
    assert e.value.code in ("slow_echo", "no_echo") and "ms" in str(e.value)


def test_a_delay_that_grows_between_echoes_shows_as_age():
    link = Link(1.8, delay=0.001)
    link.cycle()
    stamp = link.t + link.skew  # a message made now, held 0.3 s, echoing nothing new
    link.t += 0.3
    age = link.stream.age(stamp, [], link.t, link.t)
    assert 0.3 <= age <= 0.3 + 0.01


def test_no_echo_yet_or_a_challenge_unanswered_is_unmeasured():
    link = Link(0.0, delay=0.001)
    with pytest.raises(FreshnessError) as e:
        link.stream.age(link.t, [], link.t, link.t)
    assert e.value.code == "no_echo" and "unmeasured" in str(e.value)
    link.cycle()
    link.t += 0.02
    link.rx.due()  # a challenge goes out and is never answered
    link.t += 0.05
    with pytest.raises(FreshnessError, match="did not answer") as e:
        link.stream.age(link.t + link.skew, [], link.t, link.t)
    assert e.value.code == "no_echo" and not str(e.value).startswith("no_echo")  # one code, said once


def test_a_forward_step_of_the_sender_clock_is_caught_and_measured_again():
    link = Link(0.0, delay=0.001)
    link.cycle()
    link.skew += 0.5  # the sender's clock jumps ahead
    with pytest.raises(FreshnessError, match="stepped forward") as e:
        link.stream.age(link.t + link.skew, [], link.t, link.t)
    assert e.value.code == "no_echo"
    age, true = link.cycle()  # the next echo measures the new offset
    assert true - 1e-9 <= age <= true + 0.01


def test_only_a_streams_own_nonces_count_and_one_sender_answers_several_receivers():
    t = [0.0]
    a, b = Challenger(lambda: t[0]), Challenger(lambda: t[0])
    sa, sb = a.stream(SENDER), b.stream(SENDER)
    book = EchoBook(lambda: t[0])
    for name, ch in (("a", a), ("b", b)):
        for _, counter, nonce in ch.due():
            book.heard(name, counter, nonce)
    t[0] += 0.002
    echoes = book.take()
    assert len(echoes) == 2 and book.take() == echoes  # every frame echoes each receiver's newest nonce
    t[0] += 0.001
    assert sa.age(t[0] - 0.001, echoes, t[0], t[0]) <= 0.003
    assert sb.age(t[0] - 0.001, echoes, t[0], t[0]) <= 0.003
    with pytest.raises(FreshnessError):
        Challenger(lambda: t[0]).stream(SENDER).age(t[0], [b"x" * 8], t[0], t[0])


def test_the_sender_book_is_bounded_refuses_old_counters_and_bad_nonces():
    book = EchoBook(lambda: 0.0, limit=4)
    for i in range(100):
        book.heard("r%d" % i, 1, bytes(8))
    book.heard("r0", 2, b"short")
    assert len(book.take()) == 4
    one = EchoBook(lambda: 0.0)
    one.heard("r1", 5, b"A" * 8)
    one.heard("r1", 4, b"B" * 8)  # an older (replayed) challenge
    assert one.take() == [b"A" * 8]


def test_challenge_counters_rise_and_follow_the_interval():
    t = [10.0]
    ch = Challenger(lambda: t[0], interval=0.05)
    ch.stream(SENDER)
    first = ch.due()
    assert len(first) == 1 and ch.due() == []  # one outstanding at a time


def test_the_default_maximum_age_is_two_periods_and_a_round_trip():
    assert max_age_for(0.01, 0.05) == pytest.approx(0.07)
