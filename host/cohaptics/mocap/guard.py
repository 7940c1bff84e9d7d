"""Checks every tracker sample before the controller may use it.

The controller asks ``SampleGuard.check(sample, now)`` once per tick and uses
the hand position only if the verdict is ok; otherwise it goes to a
protective stop (zero velocity) and reports ``verdict.reason``. A bad or old
sample is never turned into "no hand nearby": there is no path through the
guard that says ok without a fresh, finite, plausible sample.

Checks, in this order (the first that fails names the fault):

source fault  the source saw its input attacked or broken this cycle (its
              ``take_fault()``): malformed, bad_mac, other_sender,
              second_sender, seq_jump, replay or flood (see SOURCE_FAULT_CODES
              in sources.py). The code is the source's; the sample is not
              looked at and does not become the reference.
missing       no sample (``None``).
nonfinite     NaN or inf in the position or orientation, or in t.
future        ``t`` lies more than ``max_future`` ahead of ``now``: the sample
              clock and the controller clock differ, so age cannot be known.
stale         ``now - t > max_age``. Default 0.05 s = 25 tracker periods of
              2 ms (5 control ticks at 100 Hz); at 2 m/s a hand moves 10 cm
              in that time, which the separation margin has to absorb. A
              CHP3 UDP source stamps ``t`` with the earliest time the pose
              can have been made (its echo, cohaptics.freshness), so this
              bounds the pose's true age, not its time since arrival; its
              HandTracker then uses the source's ``max_age`` (the freshness
              policy's, 40 ms).
out_of_order  ``t`` is not newer than the last accepted sample. Re-reading
              the very same sample (same t, same position) is not a fault by
              default: sources return their newest sample again when nothing
              new has arrived, and the age check covers it. Such a repeat is
              ok while fresh but never counts towards recovery. Set
              ``allow_repeat=False`` to flag it as out of order too.
jump          the displacement from the last accepted sample exceeds
              ``max_speed * dt + jump_slack``. Default max_speed 5 m/s: ISO
              13855 assumes 2.0 m/s hand approach (1.6 m/s walking), and fast
              deliberate hand motions peak around 3-4 m/s, so real motion never
              trips it while tracker glitches (relocalisation, a swapped
              marker: metres in milliseconds) do. ``jump_slack`` (10 mm)
              absorbs tracker noise at 2 ms sample spacing.

After any fault, and at start, the guard needs ``resume_after`` (default 3)
consecutive fresh valid samples before it says ok again; until then the
verdict is "recovering". A sample that jumped becomes the new reference, so
a tracker that relocalised recovers after ``resume_after`` consistent samples
instead of staying faulted for ever. The guard does not filter: reset the 1€
filter whenever a verdict is not ok (``HandTracker`` in this package does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .sources import SOURCE_FAULT_CODES, PoseSample, SourceFault

__all__ = ["SampleGuard", "Verdict", "FAULT_CODES"]

FAULT_CODES = SOURCE_FAULT_CODES + ("missing", "nonfinite", "future", "stale", "out_of_order", "jump", "recovering")


@dataclass(frozen=True)
class Verdict:
    """Outcome of one check. ok False always comes with a reason.

    code: one of FAULT_CODES (None when ok). age: now - sample.t if known.
    """

    ok: bool
    reason: str | None = None
    code: str | None = None
    age: float | None = None


class SampleGuard:
    """Stateful per-sample check; see the module docstring for the rules."""

    def __init__(self, max_age: float = 0.05, max_speed: float = 5.0, resume_after: int = 3, *,
                 jump_slack: float = 0.01, max_future: float = 0.005, allow_repeat: bool = True) -> None:
        if not max_age > 0:
            raise ValueError("max_age must be > 0 s, got %r" % (max_age,))
        if not max_speed > 0:
            raise ValueError("max_speed must be > 0 m/s, got %r" % (max_speed,))
        if int(resume_after) < 1:
            raise ValueError("resume_after must be >= 1, got %r" % (resume_after,))
        if jump_slack < 0 or max_future < 0:
            raise ValueError("jump_slack and max_future must be >= 0")
        self.max_age = float(max_age)
        self.max_speed = float(max_speed)
        self.resume_after = int(resume_after)
        self.jump_slack = float(jump_slack)
        self.max_future = float(max_future)
        self.allow_repeat = bool(allow_repeat)
        self.faults: dict[str, int] = {c: 0 for c in FAULT_CODES if c != "recovering"}
        self.reset()

    def reset(self) -> None:
        """Forget history: the next ``resume_after`` valid samples are needed."""
        self._ref_t: float | None = None
        self._ref_pos: np.ndarray | None = None
        self._good = 0
        self._last_fault = "no tracker sample yet"

    @property
    def ok(self) -> bool:
        """Whether the last fresh sample was accepted (the guard is not recovering)."""
        return self._good >= self.resume_after

    @property
    def last_fault(self) -> str:
        """Reason of the most recent fault (or the start condition)."""
        return self._last_fault

    def _fault(self, code: str, reason: str, age: float | None = None) -> Verdict:
        self.faults[code] += 1
        self._good = 0
        self._last_fault = reason
        return Verdict(False, reason, code, age)

    def check(self, sample: PoseSample | None, now: float, source_fault: SourceFault | None = None) -> Verdict:
        """Judge one sample at controller time ``now`` (same clock as sample.t).

        source_fault: what the source's ``take_fault()`` returned this cycle.
        """
        if source_fault is not None:
            return self._fault(source_fault.code, source_fault.reason)
        if sample is None:
            return self._fault("missing", "missing: no tracker sample")
        t = sample.t
        pos = sample.position
        if not (math.isfinite(t) and np.all(np.isfinite(pos))
                and (sample.orientation is None or np.all(np.isfinite(sample.orientation)))):
            return self._fault("nonfinite", "nonfinite: tracker sample contains NaN or inf (tracking lost?)")
        age = now - t
        if age < -self.max_future:
            return self._fault("future", "future: sample is %.3f s ahead of the controller clock; "
                               "source and controller must share one clock" % -age, age)
        if not age <= self.max_age:
            return self._fault("stale", "stale: newest tracker sample is %.3f s old (limit %.3f s)"
                               % (age, self.max_age), age)
        if self._ref_t is not None and t <= self._ref_t:
            if t == self._ref_t and self.allow_repeat and np.array_equal(pos, self._ref_pos):
                # Same sample again: usable while fresh, but it is no new evidence.
                if self.ok:
                    return Verdict(True, None, None, age)
                return self._recovering(age)
            return self._fault("out_of_order", "out_of_order: sample t=%.6f s is not newer than the last "
                               "accepted t=%.6f s" % (t, self._ref_t), age)
        jumped = None
        if self._ref_t is not None:
            dt = t - self._ref_t
            dist = float(np.linalg.norm(pos - self._ref_pos))
            if dist > self.max_speed * dt + self.jump_slack:
                jumped = "jump: hand moved %.3f m in %.4f s (limit %.1f m/s + %.0f mm)" % (
                    dist, dt, self.max_speed, self.jump_slack * 1000)
        # Valid enough to be the reference for the next sample, even if it jumped.
        self._ref_t = t
        self._ref_pos = np.array(pos)
        if jumped is not None:
            return self._fault("jump", jumped, age)
        self._good = min(self._good + 1, self.resume_after)
        if self.ok:
            return Verdict(True, None, None, age)
        return self._recovering(age)

    def _recovering(self, age: float | None) -> Verdict:
        return Verdict(False, "recovering: %d of %d fresh valid samples after %s"
                       % (self._good, self.resume_after, self._last_fault), "recovering", age)
