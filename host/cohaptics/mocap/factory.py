"""``open_source(spec)``: a pose source from its connection string.

Above both the built-in sources (:mod:`.sources`) and the vendor table
(:mod:`.vendors`, whose clients build on :mod:`.bodies`), so none of them
imports another upward."""

from __future__ import annotations

import time

from cohaptics.freshness import FreshnessPolicy

from ._errors import PoseSourceError
from .pose_auth import TrackerKey
from .sources import DEFAULT_FRESHNESS, Clock, PoseSource, ReplaySource, SimulatedHandSource, UdpPoseSource
from .vendors import VENDOR_KINDS, VENDOR_USAGE, open_vendor

__all__ = ["open_source"]


def open_source(spec: str, *, clock: Clock = time.monotonic, key: TrackerKey | None = None,
                insecure_unauthenticated: bool = False, period: float | None = None) -> PoseSource:
    """Open a pose source from a string.

    ``udp:PORT`` (binds 127.0.0.1), ``udp:HOST:PORT`` (binds HOST, e.g.
    0.0.0.0 for a bridge on another machine: needs ``key``, see
    UdpPoseSource), ``replay:FILE`` (CSV, see ReplaySource), ``sim`` or
    ``sim:MODE`` with MODE circle, walk or static. ``key`` makes a UDP source
    accept only CHP3 packets signed with it, their age bounded for a loop of
    control ``period`` seconds (FreshnessPolicy.for_period; default 100 Hz). ``natnet:``, ``qtm:`` and
    ``motioncapture:`` open a vendor's client (see cohaptics.mocap.vendors);
    they follow named rigid bodies and need their ``mocap-*`` extra.
    """
    usage = "use udp:PORT, udp:HOST:PORT, replay:FILE, sim, sim:circle|walk|static, " + VENDOR_USAGE
    kind, _, rest = spec.partition(":")
    kind = kind.strip().lower()
    if kind != "udp" and key is not None:
        raise PoseSourceError("a tracker key applies to udp: sources only, not %r" % spec)
    if kind == "udp":
        host, _, port = rest.rpartition(":")
        try:
            port_n = int(port)
        except ValueError:
            raise PoseSourceError("bad mocap source %r: UDP port must be a number; %s" % (spec, usage)) from None
        freshness = DEFAULT_FRESHNESS if period is None else FreshnessPolicy.for_period(period)
        return UdpPoseSource(port_n, host or "127.0.0.1", clock=clock, key=key,
                             insecure_unauthenticated=insecure_unauthenticated, freshness=freshness)
    if kind == "replay":
        if not rest:
            raise PoseSourceError("bad mocap source %r: missing file name; %s" % (spec, usage))
        return ReplaySource(rest, clock=clock)
    if kind == "sim":
        return SimulatedHandSource(rest or "walk", clock=clock)
    if kind in VENDOR_KINDS:
        return open_vendor(spec, clock=clock)
    raise PoseSourceError("unknown mocap source %r; %s" % (spec, usage))
