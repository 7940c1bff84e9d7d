"""Motion capture: tracker->base calibration, 1€ filtering, sample checks, pose sources.

Typical use, once per control tick::

    tracker = HandTracker(open_source("udp:7700"), RigidFit.load("calib.json"))
    est = tracker.update(now)
    if not est.ok:
        stop_robot(reason=est.reason)  # protective stop: zero velocity
    else:
        use(est.position)  # base frame, metres, filtered

HandTracker keeps the safety-relevant order in one place: every sample, and
every fault the source saw on its input (bad MAC, second sender, counter
jump, flood, a missing or slow echo), goes through the SampleGuard first (tracker clock, tracker frame), is then
transformed to the base frame and filtered; any fault resets the filter so
it never smooths across a gap or glitch. ``position`` is None whenever ok is
False: there is no stale "last known" position to mistake for the hand.

A vendor source (``natnet:``, ``qtm:``, ``motioncapture:``) follows several
named rigid bodies; :class:`MultiHandTracker` runs the same chain once per
body and reports all of them as the controller's tracked points. One body
lost, or any fault of the stream, is a fault of the whole estimate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from .calibration import CalibrationError, CalibrationWarning, RigidFit, fit_rigid
from .guard import SampleGuard, Verdict
from .bodies import BodySource
from .one_euro import OneEuroFilter
from .pose_auth import PoseSender, PoseSigner, TrackerKey
from .vendors import VENDOR_KINDS
from .sources import (
    PoseSample,
    PoseSource,
    PoseSourceError,
    ReplaySource,
    SimulatedHandSource,
    UdpPoseSource,
    decode_packet,
    encode_packet,
)
from .factory import open_source

__all__ = [
    "CalibrationError",
    "CalibrationWarning",
    "HandEstimate",
    "HandTracker",
    "MultiHandTracker",
    "OneEuroFilter",
    "PoseSample",
    "PoseSender",
    "PoseSigner",
    "PoseSource",
    "PoseSourceError",
    "ReplaySource",
    "RigidFit",
    "SampleGuard",
    "SimulatedHandSource",
    "TrackerKey",
    "UdpPoseSource",
    "Verdict",
    "decode_packet",
    "encode_packet",
    "fit_rigid",
    "open_source",
    "open_tracker",
]


@dataclass(frozen=True, eq=False)
class HandEstimate:
    """What the controller gets each tick.

    ok False means protective stop; reason and code say why (see guard).
    position: filtered hand position in the base frame (metres) or None.
    sample: the raw sample in the base frame (None if missing).
    points: (N, 3) filtered positions of every followed body when ok (the
    controller's tracked points; None from a single-point tracker, whose
    point is ``position``). names: the bodies, in the order of ``points``.
    """

    ok: bool
    position: np.ndarray | None
    reason: str | None
    code: str | None
    sample: PoseSample | None
    points: np.ndarray | None = None
    names: tuple[str, ...] = ()


class HandTracker:
    """Source -> guard -> calibration -> 1€ filter, with a reset on every fault.

    fit: tracker->base transform (``RigidFit.identity()`` for a source that
    already reports in the base frame, such as the simulated hand).
    filter: the OneEuroFilter to use (default parameters if None).
    guard: the SampleGuard (default: one whose max_age is the source's, when
    the source declares one, e.g. a CHP3 UDP source's freshness policy).
    """

    def __init__(self, source: PoseSource, fit: RigidFit | None = None, guard: SampleGuard | None = None,
                 filter: OneEuroFilter | None = None) -> None:
        self.source = source
        self.fit = fit if fit is not None else RigidFit.identity()
        if guard is None:
            max_age = getattr(source, "max_age", None)
            guard = SampleGuard() if max_age is None else SampleGuard(max_age=max_age)
        self.guard = guard
        self.filter = filter if filter is not None else OneEuroFilter()
        self.verdict: Verdict | None = None

    def update(self, now: float) -> HandEstimate:
        """Read the newest sample and judge it at controller time ``now``."""
        raw = self.source.read()
        take_fault = getattr(self.source, "take_fault", None)  # duck-typed sources may lack it
        v = self.guard.check(raw, now, take_fault() if take_fault is not None else None)
        self.verdict = v
        sample = None if raw is None else self.fit.transform_sample(raw)
        if not v.ok:
            self.filter.reset()
            return HandEstimate(False, None, v.reason, v.code, sample)
        pos = self.filter(sample.t, sample.position)
        return HandEstimate(True, pos, None, None, sample)

    def close(self) -> None:
        self.source.close()


class MultiHandTracker:
    """HandTracker's chain (guard -> calibration -> 1€ filter, reset on every
    fault) once per rigid body of a :class:`BodySource`. Every body is
    checked every tick, so each guard keeps its own history; the estimate is
    ok only if all of them are, and then carries all points."""

    def __init__(self, source: BodySource, fit: RigidFit | None = None) -> None:
        self.source = source
        self.fit = fit if fit is not None else RigidFit.identity()
        self.guards = [SampleGuard() for _ in source.bodies]
        self.filters = [OneEuroFilter() for _ in source.bodies]
        self.verdict: Verdict | None = None

    def update(self, now: float) -> HandEstimate:
        """Read every body's newest sample and judge them at ``now``."""
        pairs = self.source.read_bodies()
        stream_fault = self.source.take_source_fault()
        points, bad = [], None
        first = None
        for name, guard, filt, (raw, lost) in zip(self.source.bodies, self.guards, self.filters, pairs):
            v = guard.check(raw, now, stream_fault or lost)
            sample = None if raw is None else self.fit.transform_sample(raw)
            first = sample if first is None else first
            if not v.ok:
                filt.reset()
                bad = bad or (name, v)
            elif bad is None:
                points.append(filt(sample.t, sample.position))
            else:
                filt(sample.t, sample.position)  # keep this body's filter current
        names = self.source.bodies
        if bad is not None:
            self.verdict = bad[1]
            return HandEstimate(False, None, "%s: %s" % (bad[0], bad[1].reason), bad[1].code, first, None, names)
        self.verdict = v
        pts = np.array(points)
        return HandEstimate(True, pts[0], None, None, first, pts, names)

    def close(self) -> None:
        self.source.close()


def open_tracker(spec: str, calibration: Optional[str] = None,
                 sim_center: Optional[Sequence[float]] = None, *, tracker_key: Optional[TrackerKey] = None,
                 insecure_unauthenticated: bool = False,
                 clock: Callable[[], float] = time.monotonic,
                 period: Optional[float] = None) -> "HandTracker | MultiHandTracker":
    """Open a pose source behind the guard, calibration and 1€ filter. A
    simulated hand (``sim``, ``sim:MODE``) wanders around ``sim_center``.
    ``tracker_key``: accept only UDP poses signed with it (CHP2); without it
    a UDP source binds loopback only, unless ``insecure_unauthenticated``.
    Every source reads ``clock`` (sim and replay sample at it, UDP and the
    vendor sources stamp a sample when the loop takes it): pass the loop's
    :class:`cohaptics.live.ControllerClock` so they share the controller's time;
    those return a :class:`MultiHandTracker`, one point per named body.
    ``period``: the loop's control period, from which a signed UDP source
    derives its age bounds (FreshnessPolicy.for_period; default 100 Hz)."""
    kind = spec.partition(":")[0].strip().lower()
    fit = RigidFit.load(calibration) if calibration else RigidFit.identity()  # first: a bad file opens nothing
    if kind == "sim" and sim_center is not None and tracker_key is None:
        source: PoseSource = SimulatedHandSource(spec.partition(":")[2] or "walk", center=tuple(sim_center),
                                                 clock=clock)
    elif kind in ("sim", "replay"):
        source = open_source(spec, clock=clock)
    elif kind in VENDOR_KINDS:  # a tracker key is refused: these links carry no MAC
        source = open_source(spec, clock=clock, key=tracker_key)
    else:
        # A UDP source stamps a sample when read() takes it: at the loop's clock too.
        source = open_source(spec, clock=clock, key=tracker_key, insecure_unauthenticated=insecure_unauthenticated,
                             period=period)
    if isinstance(source, BodySource):
        return MultiHandTracker(source, fit)
    return HandTracker(source, fit)
