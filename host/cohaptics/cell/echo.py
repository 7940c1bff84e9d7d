"""Measured age on the cell bus: the pose stream's primitive (:mod:`cohaptics.freshness`) per bus stream.

Why: a sender's own timestamp says nothing about how long its message took.
A clock 1.8 s ahead plus a 1.5 s delay reads as zero transit, and a relay
needs no key to delay authentic messages. So the receiver measures instead
(issue 22 §2), with the same challenge/echo as the UDP pose stream:

1. A receiving node keeps one :class:`cohaptics.freshness.EchoClock` per
   sender stream (:meth:`Challenger.stream`). Each step, :meth:`Challenger.due`
   gives the nonces due (one outstanding per stream, a new one every
   ``interval``, at once after a fault); the node publishes each on
   ``echo/<its kind>/<its name>/<sender kind>/<sender>`` with a rising
   counter (:func:`cohaptics.cell.bus.encode_challenge`).
2. The sender (:class:`EchoBook`, an :class:`EchoResponder`: several
   receivers) keeps each receiver's newest nonce and echoes it in every
   signed frame it sends; the tag covers the echoes, so only the key holder
   can echo.
3. The receiver's stream (:class:`Freshness`) takes the echo, and from it
   bounds the sender's clock offset; any frame's age is then at most
   ``now - earliest(stamp)``, never less than the truth. A skewed sender
   clock drops out; delay shows as a slow echo or as age.

Faults (a :class:`FreshnessError`, the pose stream's codes): ``slow_echo``
(an echo's round trip over ``max_rtt``), ``no_echo`` (no echo yet, a
challenge unanswered within ``max_rtt``, or a frame younger than zero: the
sender's clock stepped forward). An age over the stream's maximum age is the
caller's ``stale``. The nonces travel unsigned on the bus (the frame that
echoes them is signed): a forged or dropped nonce can only withhold an echo,
a fault, never a younger age. Clocks are passed in; this module does no I/O.
"""

from __future__ import annotations

import os
import threading
from typing import Callable, Dict, Hashable, Iterable, List, Optional, Tuple

from cohaptics.errors import CohapticsError
from cohaptics.freshness import NONCE_LEN, EchoClock, EchoResponder, FreshnessPolicy

__all__ = ["NONCE_LEN", "FreshnessError", "Challenger", "Freshness", "EchoBook", "max_age_for",
           "DEFAULT_MAX_RTT", "CHALLENGE_INTERVAL"]

# s: a switched LAN answers in < 1 ms; the rest is the sender's wait for its
# next step (up to a period) and scheduling on a loaded host (the whole test
# cell on 2 shared cores at load 13-15: echoes of 40-50 ms are common).
DEFAULT_MAX_RTT = 0.05
CHALLENGE_INTERVAL = 0.05  # s between challenges of one stream (20 echoes/s)
CLOCK_STEP_TOL = 0.002  # s: an age bound below -this is a sender clock step, not rounding


def max_age_for(period: float, max_rtt: float = DEFAULT_MAX_RTT) -> float:
    """The default maximum age of a message sent and read every ``period`` s:
    a sample can wait one period in the sender and one in the receiver's
    inbox, plus the uncertainty of the offset, at most the round trip."""
    return 2.0 * float(period) + float(max_rtt)


class FreshnessError(CohapticsError):
    """A message whose age cannot be bounded, or whose link is too slow. ``code``: for the guard."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


def _reason(code: str, reason: str) -> str:
    prefix = code + ": "
    return reason[len(prefix):] if reason.startswith(prefix) else reason


class Freshness:
    """One sender's stream as one receiver measures it: an EchoClock's verdicts as errors."""

    def __init__(self, clock: EchoClock) -> None:
        self.clock = clock

    @property
    def rtt(self) -> Optional[float]:
        """The last good echo's round trip (s)."""
        return self.clock.rtt

    def age(self, stamp: float, echoes: Iterable[bytes], arrived: float, now: float) -> float:
        """The most a verified frame (sender stamp ``stamp``, s; its echoed
        nonces; ``arrived`` at this node) can be old at ``now``; FreshnessError if unknown."""
        for nonce in echoes:
            self.clock.echo(nonce, stamp, arrived)
        fault = self.clock.fault(now)
        if fault is not None:
            raise FreshnessError(_reason(fault.code, fault.reason), fault.code)
        age = self.clock.age(stamp, now)
        if age is None:
            raise FreshnessError("no echo of this node's challenge yet: the message's age is unmeasured", "no_echo")
        if age < -CLOCK_STEP_TOL:
            raise FreshnessError("message %.0f ms younger than possible: the sender's clock stepped forward; "
                                 "waiting for the next echo" % (-1e3 * age), "no_echo")
        return max(age, 0.0)


class Challenger:
    """A receiving node's challenges: one EchoClock per sender stream."""

    def __init__(self, clock: Callable[[], float], *, max_rtt: float = DEFAULT_MAX_RTT,
                 interval: float = CHALLENGE_INTERVAL, rand: Callable[[int], bytes] = os.urandom) -> None:
        self.clock = clock
        self.policy = FreshnessPolicy(max_age=max_rtt, max_rtt=max_rtt, interval=interval)
        self._rand = rand
        self._clocks: Dict[Hashable, EchoClock] = {}
        self.counter = 0

    def stream(self, sender: Hashable) -> Freshness:
        """The stream of ``sender`` (one per sender node)."""
        c = self._clocks[sender] = EchoClock(self.policy, nonce=self._rand)
        return Freshness(c)

    @property
    def senders(self) -> List[Hashable]:
        return list(self._clocks)

    def due(self) -> List[Tuple[Hashable, int, bytes]]:
        """(sender, counter, nonce) of every challenge to publish now; the counter rises strictly."""
        now = self.clock()
        out = []
        for sender, c in self._clocks.items():
            nonce = c.challenge(now)
            if nonce is not None:
                self.counter = max(self.counter + 1, int(now * 1e6))
                out.append((sender, self.counter, nonce))
        return out


class EchoBook:
    """The sender's side: the newest nonce of each receiver (an EchoResponder).

    :meth:`heard` runs on the bus's threads; :meth:`take` (the step) lists
    the nonces to echo in the next frame: every receiver heard within 1 s,
    at most ``limit``."""

    def __init__(self, clock: Callable[[], float], limit: int = 64) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._responder = EchoResponder(max_peers=limit, expire=1.0)

    def heard(self, receiver: str, counter: int, nonce: bytes) -> None:
        if len(nonce) != NONCE_LEN:
            return
        with self._lock:
            self._responder.heard(receiver, counter, nonce, self.clock())

    def take(self) -> List[bytes]:
        with self._lock:
            r = self._responder
            return [r.nonce(p) for p in r.peers(self.clock())]
