"""Measured age: a challenge the receiver issues, echoed in the sender's next signed message.

Why: a sender's own timestamp says nothing about how long its message took.
A clock 1.8 s ahead plus a 1.5 s delay on the path reads as zero transit,
and a relay needs no key to delay authentic messages. So the receiver
measures instead (issue 22 §2):

1. The receiver (:class:`Challenger`) publishes a fresh random nonce every
   step and notes when, on *its own* clock: ``t_c``.
2. The sender (:class:`EchoBook`) notes when each receiver's newest nonce
   arrived, on *its* clock, and puts ``(nonce, hold)`` into its next signed
   message: ``hold`` = the time from the nonce's arrival to that message's
   stamp ``s``. The tag covers the echo, so only the key holder can echo.
3. The receiver gets that message at ``t_r``: the network round trip is
   ``rtt = t_r - t_c - hold``, and since the nonce cannot reach the sender
   before ``t_c``, the message was sent no earlier than ``t_c + hold`` on the
   receiver's clock. So ``L = t_c + hold - s`` is a lower bound of the clock
   offset, and any later message stamped ``s'`` is at most
   ``now - (s' + L)`` old. A skewed sender clock changes ``s`` and ``L``
   alike and drops out; delay shows up as age, never as zero.

Faults (a :class:`FreshnessError` with the guard's code), every one
conservative, named as the pose stream's (``cohaptics.mocap`` fault codes):
``slow_echo`` (an echo's round trip over ``max_rtt``: the link delays), and
``no_echo`` (no echo of a recent nonce yet, or none within ``echo_max_age``,
so the measurement is repeated while running; or a message that would be
younger than zero: the sender's clock stepped forward, and the offset is
measured again). An age bound over the stream's maximum age is the
caller's ``stale``.

One :class:`Challenger` per receiving node serves every sender it hears
(each sender stream keeps its own :class:`Freshness`); one :class:`EchoBook`
per sending node answers every receiver. The nonces travel unsigned: a
forged or dropped nonce can only withhold an echo, which is a fault, never
a younger age. Clocks are passed in (seconds); this module does no I/O.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict, deque
from typing import Callable, Dict, Iterable, List, Optional, Tuple

from cohaptics.errors import CohapticsError

__all__ = ["NONCE_LEN", "FreshnessError", "Challenger", "Freshness", "EchoBook", "max_age_for",
           "DEFAULT_MAX_RTT", "ECHO_MAX_AGE"]

NONCE_LEN = 8
DEFAULT_MAX_RTT = 0.04  # s: a switched LAN is < 1 ms; the rest covers scheduling on a loaded host (the whole test cell on 2 shared cores: loopback p50 6.7 ms, p99 17 ms, max 24 ms)
ECHO_MAX_AGE = 0.5  # s without a valid echo before the offset counts as unmeasured
KEEP_NONCES = 64  # outstanding nonces per receiver (0.64 s at 100 Hz, beyond ECHO_MAX_AGE)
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


class Challenger:
    """The receiver's nonces: :meth:`issue` one per step (publish it), and
    give each sender stream a :meth:`stream`."""

    def __init__(self, clock: Callable[[], float], *, max_rtt: float = DEFAULT_MAX_RTT,
                 echo_max_age: float = ECHO_MAX_AGE, rand: Callable[[int], bytes] = os.urandom) -> None:
        self.clock, self.max_rtt, self.echo_max_age = clock, float(max_rtt), float(echo_max_age)
        self._rand = rand
        self._sent: "OrderedDict[bytes, float]" = OrderedDict()

    def issue(self) -> bytes:
        """A fresh nonce, noted at ``clock()``."""
        nonce = self._rand(NONCE_LEN)
        self._sent[nonce] = self.clock()
        while len(self._sent) > KEEP_NONCES:
            self._sent.popitem(last=False)
        return nonce

    def sent_at(self, nonce: bytes) -> Optional[float]:
        return self._sent.get(nonce)

    def stream(self) -> "Freshness":
        return Freshness(self)


class Freshness:
    """One sender's stream as one receiver measures it (module docstring).

    The offset is the largest lower bound of the echoes of the last
    ``echo_max_age`` s: each is valid while the sender's clock runs evenly,
    and the largest is the tightest, so successive samples keep their order
    on this node's clock. A forward step of the sender's clock is caught
    as ``no_echo`` once it exceeds a sample's age, and ages out with the
    window in any case."""

    def __init__(self, challenger: Challenger) -> None:
        self.challenger = challenger
        # (measured at, L), L: receiver time >= stamp + L; L strictly falling
        # front to back (a later, larger bound makes the older, smaller ones
        # moot), so the front is the window's largest: O(1) per message.
        self._bounds: "deque[Tuple[float, float]]" = deque()
        self.rtt: Optional[float] = None  # the newest valid echo's round trip (s)
        self.measured_at = float("-inf")  # when the newest valid echo arrived

    @property
    def offset(self) -> Optional[float]:
        return self._bounds[0][1] if self._bounds else None

    def _echo(self, stamp: float, echoes: Iterable[Tuple[bytes, float]], arrived: float) -> None:
        ch = self.challenger
        for nonce, hold in echoes:
            t_c = ch.sent_at(nonce)
            if t_c is None:
                continue  # another receiver's nonce, or one too old to remember
            rtt = arrived - t_c - hold
            if rtt > ch.max_rtt:  # the older bounds stay valid lower bounds: only this message is refused
                raise FreshnessError("the echo of this node's challenge took %.0f ms (limit %.0f ms): the link "
                                     "delays messages" % (1e3 * rtt, 1e3 * ch.max_rtt), "slow_echo")
            bound = t_c + hold - stamp
            while self._bounds and self._bounds[-1][1] <= bound:
                self._bounds.pop()
            self._bounds.append((arrived, bound))
            self.rtt, self.measured_at = max(rtt, 0.0), arrived
        while self._bounds and arrived - self._bounds[0][0] > ch.echo_max_age:
            self._bounds.popleft()

    def age(self, stamp: float, echoes: Iterable[Tuple[bytes, float]], arrived: float, now: float) -> float:
        """The most this message (sender stamp ``stamp``, s) can be old at ``now``;
        ``arrived``: when it reached this node. FreshnessError if unknown."""
        self._echo(stamp, echoes, arrived)
        offset = self.offset
        if now - self.measured_at > self.challenger.echo_max_age and self.measured_at > float("-inf"):
            raise FreshnessError("no echo of this node's challenge for %.2f s (limit %.2f s)"
                                 % (now - self.measured_at, self.challenger.echo_max_age), "no_echo")
        if offset is None:
            raise FreshnessError("no echo of this node's challenge yet: the message's age is unmeasured",
                                 "no_echo")
        age = now - (stamp + offset)
        if age < -CLOCK_STEP_TOL:
            self._bounds.clear()
            raise FreshnessError("message %.0f ms younger than possible: the sender's clock stepped forward; "
                                 "measuring again" % (-1e3 * age), "no_echo")
        return max(age, 0.0)


class EchoBook:
    """The sender's side: the newest nonce of each receiver, and when it came.

    :meth:`heard` runs on the bus's threads; :meth:`take` (the step) returns
    ``(nonce, hold)`` for every nonce heard since the last take, ``hold``
    measured to ``stamp`` on the same ``clock``."""

    def __init__(self, clock: Callable[[], float], limit: int = 64) -> None:
        self.clock, self.limit = clock, int(limit)
        self._lock = threading.Lock()
        self._heard: Dict[str, Tuple[bytes, float]] = {}

    def heard(self, receiver: str, nonce: bytes) -> None:
        if len(nonce) != NONCE_LEN:
            return
        t = self.clock()
        with self._lock:
            if receiver in self._heard or len(self._heard) < self.limit:
                self._heard[receiver] = (bytes(nonce), t)

    def take(self, stamp: float) -> List[Tuple[bytes, float]]:
        with self._lock:
            got, self._heard = self._heard, {}
        return [(n, max(0.0, stamp - t)) for n, t in got.values()]
