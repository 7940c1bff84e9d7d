"""How old can a message be? A bound, by challenge and echo, that an on-path
relay cannot shrink without the key.

A relay that forwards every authentic message unchanged, only later, needs
no key: a MAC proves who made a message, not when. This module bounds the
*true* age instead, from a round trip the receiver measures itself.

Contract (pure: no sockets, no crypto, every clock passed in as ``now``):

1. The receiver keeps one :class:`EchoClock` per sender. ``challenge(now)``
   returns a fresh random nonce when one is due (one outstanding at a time,
   a new one every ``policy.interval``, at once when the last went
   unanswered). Call it *before* sending the nonce, signed, to the sender.
2. The sender (:class:`EchoResponder`, one table for several receivers)
   keeps the newest nonce each receiver sent and copies it into every
   signed message it makes for that receiver, beside its own timestamp
   ``sender_t`` (its own clock, seconds).
3. For a verified message echoing a nonce, the receiver calls
   ``echo(nonce, sender_t, now)``. The message holds the nonce, so it was
   made after the challenge left (``t_c``) and before it arrived (``now``):
   its age is at most ``rtt = now - t_c``, and the sender's clock offset
   (sender minus receiver) lies in ``[sender_t - now, sender_t - t_c]``.
4. Any later message stamped ``sender_t`` was therefore made no earlier than
   ``earliest(sender_t) = sender_t - offset_hi`` on the receiver's clock
   (``offset_hi`` widened by ``policy.drift`` per second of sender time
   since the echo). ``age(sender_t, now)`` is at most the true age plus one
   round trip, and never less than the true age.

Faults (:meth:`EchoClock.fault`), latched until the next good echo:
``no_echo`` (the outstanding challenge is older than ``max_rtt``) and
``slow_echo`` (an echo came back after more than ``max_rtt``). Until the
first good echo ``earliest`` is None: the age is unknown, so the caller
must not use the message. A message whose ``age`` exceeds ``max_age`` is
the caller's to refuse.

What a relay on the path can still do: hold every message up to the bounds
(``max_age`` for a message, ``max_rtt`` for an echo), and drop things (a
missing echo is a fault: the safe direction). It cannot make a message look
younger: that needs a ``sender_t`` or an echo it cannot sign.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass
from typing import Callable, Hashable

__all__ = ["EchoClock", "EchoFault", "EchoResponder", "FreshnessPolicy", "NONCE_LEN"]

NONCE_LEN = 8


@dataclass(frozen=True)
class FreshnessPolicy:
    """The bounds. Defaults: a 10 ms control period, a LAN (:meth:`for_period`).

    max_age: the oldest a message may be when it is used, seconds. Default
      40 ms = two control periods + a 20 ms link round trip.
    max_rtt: the longest a challenge's round trip may take, seconds, as the
      receiver sees it: a receiver that reads once per control period sees
      an echo up to one period after it came, so the default is the 20 ms
      link round trip (a LAN answers in under 1 ms, a 500 Hz sender adds up
      to 2 ms before its next message, the rest is slack for a loaded host)
      + one 10 ms period = 30 ms.
    interval: seconds between challenges (default 50 ms: 20 echoes/s).
    drift: relative rate error of the two clocks (default 1e-4, 100 ppm,
      well above a quartz oscillator's), widening the offset bound between
      echoes.
    """

    max_age: float = 0.04
    max_rtt: float = 0.03
    interval: float = 0.05
    drift: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("max_age", "max_rtt", "interval"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError("freshness %s must be a finite number of seconds > 0, got %r" % (name, v))
        if not (isinstance(self.drift, (int, float)) and 0 <= self.drift < 0.01):
            raise ValueError("freshness drift must be in [0, 0.01), got %r" % (self.drift,))
        if self.max_rtt > self.max_age:
            raise ValueError("freshness max_rtt (%g s) must not exceed max_age (%g s): a message's age bound "
                             "includes one round trip" % (self.max_rtt, self.max_age))

    @classmethod
    def for_period(cls, period: float, link_rtt: float = 0.02, periods: int = 2, **kw: float) -> "FreshnessPolicy":
        """The bounds of a receiver reading once per control ``period``:
        max_age = ``periods`` periods + ``link_rtt`` (the controller may act on
        a message made ``periods`` cycles ago, plus what the round trip leaves
        uncertain); max_rtt = ``link_rtt`` + one period (the read's lag)."""
        if not (math.isfinite(period) and period > 0) or int(periods) < 1 or not link_rtt > 0:
            raise ValueError("period and link_rtt must be > 0 s and periods >= 1, got %r, %r, %r"
                             % (period, link_rtt, periods))
        return cls(max_age=int(periods) * float(period) + float(link_rtt), max_rtt=float(link_rtt) + float(period),
                   **kw)


@dataclass(frozen=True)
class EchoFault:
    """code: ``no_echo`` or ``slow_echo``; reason: one line for people."""

    code: str
    reason: str


class EchoClock:
    """The receiver's side for one sender (see the module docstring)."""

    def __init__(self, policy: FreshnessPolicy | None = None, *,
                 nonce: Callable[[int], bytes] = secrets.token_bytes) -> None:
        self.policy = policy if policy is not None else FreshnessPolicy()
        self._nonce = nonce
        self._outstanding: tuple[bytes, float] | None = None  # (nonce, time it was issued)
        self._last_issue: float | None = None
        self._offset: tuple[float, float, float] | None = None  # (lo, hi, sender_t of the echo)
        self._fault: EchoFault | None = None
        self.rtt: float | None = None  # the last good round trip, seconds
        self.echoes = 0  # good echoes so far

    def challenge(self, now: float) -> bytes | None:
        """A new nonce if one is due at ``now`` (then send it), else None."""
        p = self.policy
        if self._outstanding is not None:
            if now - self._outstanding[1] <= p.max_rtt:
                return None
            self._expire(now)
        elif self._last_issue is not None and now - self._last_issue < p.interval:
            return None
        n = bytes(self._nonce(NONCE_LEN))
        if len(n) != NONCE_LEN:
            raise ValueError("nonce source returned %d bytes, expected %d" % (len(n), NONCE_LEN))
        self._outstanding = (n, now)
        self._last_issue = now
        return n

    def _expire(self, now: float) -> None:
        nonce_t = self._outstanding[1]
        self._outstanding = None
        self._last_issue = None  # unanswered: the next challenge is due at once
        self._fault = EchoFault("no_echo", "no_echo: the sender did not answer a challenge within %.0f ms "
                                "(%.0f ms ago): the link delays or drops messages"
                                % (self.policy.max_rtt * 1e3, (now - nonce_t) * 1e3))

    def echo(self, nonce: bytes, sender_t: float, now: float) -> bool:
        """A verified message echoed ``nonce`` with timestamp ``sender_t``;
        True if it answered the outstanding challenge (older nonces and
        repeats are ignored: False)."""
        if self._outstanding is None or bytes(nonce) != self._outstanding[0] or not math.isfinite(sender_t):
            return False
        t_c = self._outstanding[1]
        self._outstanding = None
        rtt = now - t_c
        if rtt > self.policy.max_rtt:
            self._last_issue = None  # the next challenge is due at once
            self._fault = EchoFault("slow_echo", "slow_echo: a challenge's round trip took %.0f ms (limit %.0f ms): "
                                    "the link delays messages" % (rtt * 1e3, self.policy.max_rtt * 1e3))
            return True
        self.rtt = rtt
        self.echoes += 1
        self._offset = (sender_t - now, sender_t - t_c, sender_t)
        self._fault = None
        return True

    def fault(self, now: float) -> EchoFault | None:
        """The latched fault at ``now`` (None when the echoes are good)."""
        if self._outstanding is not None and now - self._outstanding[1] > self.policy.max_rtt:
            self._expire(now)
        return self._fault

    @property
    def offset(self) -> tuple[float, float] | None:
        """(lo, hi) bounds of sender clock minus receiver clock, from the last good echo."""
        return None if self._offset is None else self._offset[:2]

    def earliest(self, sender_t: float) -> float | None:
        """The earliest receiver time at which a message stamped ``sender_t``
        can have been made; None before the first good echo."""
        if self._offset is None or not math.isfinite(sender_t):
            return None
        _, hi, ts_echo = self._offset
        return sender_t - hi - self.policy.drift * max(0.0, sender_t - ts_echo)

    def age(self, sender_t: float, now: float) -> float | None:
        """Upper bound of the true age at ``now`` of a message stamped ``sender_t``."""
        t = self.earliest(sender_t)
        return None if t is None else now - t


class EchoResponder:
    """The sender's side: the newest nonce of each receiver, for several receivers.

    ``heard(peer, counter, nonce, now)`` after the transport verified a
    challenge's MAC; ``counter`` must increase per peer (a replayed challenge
    is refused: False). ``nonce(peer)`` is what to echo to that peer.
    ``peers(now)`` lists those heard within ``expire`` seconds, newest
    ``max_peers`` kept (older ones are forgotten when a new one arrives)."""

    def __init__(self, max_peers: int = 8, expire: float = 1.0) -> None:
        if int(max_peers) < 1 or not expire > 0:
            raise ValueError("max_peers must be >= 1 and expire > 0 s")
        self.max_peers, self.expire = int(max_peers), float(expire)
        self._peers: dict[Hashable, tuple[int, bytes, float]] = {}  # peer -> (counter, nonce, heard at)

    def heard(self, peer: Hashable, counter: int, nonce: bytes, now: float) -> bool:
        old = self._peers.get(peer)
        if old is not None and counter <= old[0]:
            return False
        self._peers.pop(peer, None)
        self._peers[peer] = (int(counter), bytes(nonce), now)
        while len(self._peers) > self.max_peers:
            del self._peers[next(iter(self._peers))]
        return True

    def nonce(self, peer: Hashable) -> bytes | None:
        entry = self._peers.get(peer)
        return None if entry is None else entry[1]

    def peers(self, now: float) -> list:
        for peer in [p for p, e in self._peers.items() if now - e[2] > self.expire]:
            del self._peers[peer]
        return list(self._peers)
