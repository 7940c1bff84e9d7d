"""A radio link model between the renderer and the emulated RecyGlide, and
the link-timing sweep (``cohaptics experiment 3 --link-sweep``).

BLE moves data only at connection events, one every connection interval
(7.5 ms to 4 s; 7.5-50 ms is usual for a peripheral like RecyGlide). The
model, on the simulation's virtual clock:

* a frame written by the host is ready after ``latency_ms`` plus a
  half-normal jitter (host stack, OS scheduling);
* at each connection event every ready frame is delivered in order (the
  firmware handles each one), unless the event is lost (probability
  ``loss``: CRC error, retransmitted at the next event) or a dropout burst is
  under way (entered with rate ``burst_rate_hz``, exponential length of mean
  ``burst_ms``);
* at most ``queue`` ready frames wait for an event; older ones are dropped
  (a write-without-response buffer is finite).

The virtual bumble link has none of this; these are assumptions, not
measurements (the README says so). Long outages trip the firmware's own link
watchdog, as they would on a real board.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams

from .runner import DeviceLink

__all__ = ["LinkParams", "RadioLink"]


@dataclass(frozen=True)
class LinkParams(DictParams):
    """Radio link between host and device (ms, probabilities, Hz)."""

    interval_ms: float = 30.0  # BLE connection interval
    latency_ms: float = 0.0  # extra one-way latency before a frame is ready
    jitter_ms: float = 2.0  # scale of the half-normal jitter on top
    loss: float = 0.0  # chance a connection event carries nothing
    burst_rate_hz: float = 0.0  # dropout bursts per second
    burst_ms: float = 300.0  # their mean length
    queue: int = 16  # frames the host side can hold

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise ConfigError("LinkParams.%s must be a finite number >= 0, got %r" % (f.name, v))
        if not 7.5 <= self.interval_ms <= 4000.0:
            raise ConfigError("LinkParams.interval_ms must be 7.5..4000 ms (BLE), got %r" % self.interval_ms)
        if self.loss >= 1.0:
            raise ConfigError("LinkParams.loss must be < 1, got %r" % self.loss)
        if self.queue < 1:
            raise ConfigError("LinkParams.queue must be >= 1, got %r" % self.queue)

    def wrap(self, device: DeviceLink, rng: Any) -> "RadioLink":
        """``device`` behind this link (what the simulator calls, so the
        runner needs no import of this module)."""
        return RadioLink(device, self, rng)


class RadioLink(DeviceLink):
    """Wraps a virtual-clock device link (:class:`InProcessDevice`) with the
    radio model. ``stats()`` reports delivered / dropped frames, lost events,
    bursts and the one-way latency of delivered frames."""

    def __init__(self, device: DeviceLink, params: LinkParams, rng: np.random.Generator) -> None:
        if getattr(device, "realtime", False):
            raise ConfigError("the radio link model needs a virtual-clock device (in-process)")
        self.dev = device
        self.p = params
        self.rng = rng
        self.name = device.name + "+radio"
        self._now = 0.0  # ms, this link's clock (the device's)
        self._dev_ms = 0
        self._next_event = float(rng.uniform(0.0, params.interval_ms))  # random phase
        self._burst_until = -1.0
        self._q: deque = deque()  # (ready time, send time, frame)
        self.delivered = 0
        self.dropped = 0
        self.lost_events = 0
        self.bursts = 0
        self._lat: list[float] = []

    @property
    def frames(self) -> int:
        return getattr(self.dev, "frames", 0)

    @property
    def errors(self) -> list:
        return getattr(self.dev, "errors", [])

    def send(self, frame: bytes) -> None:
        p = self.p
        ready = self._now + p.latency_ms + abs(float(self.rng.standard_normal())) * p.jitter_ms
        self._q.append((ready, self._now, bytes(frame)))

    def _advance_device(self, t_ms: float) -> None:
        ms = int(math.floor(t_ms)) - self._dev_ms
        if ms > 0:
            self.dev.advance(ms)
            self._dev_ms += ms

    def _event(self, t: float) -> None:
        p = self.p
        if t < self._burst_until:
            return
        if p.burst_rate_hz > 0 and self.rng.uniform() < p.burst_rate_hz * p.interval_ms / 1000.0:
            self.bursts += 1
            self._burst_until = t + float(self.rng.exponential(p.burst_ms))
            return
        if p.loss > 0 and self.rng.uniform() < p.loss:
            self.lost_events += 1
            return
        ready = [x for x in self._q if x[0] <= t]
        for x in ready[:max(0, len(ready) - self.p.queue)]:  # the buffer keeps the newest
            self._q.remove(x)
            self.dropped += 1
        while self._q and self._q[0][0] <= t:
            _, sent, frame = self._q.popleft()
            self.dev.send(frame)
            self.delivered += 1
            self._lat.append(t - sent)

    def advance(self, ms: int) -> None:
        end = self._now + ms
        while self._next_event <= end:
            t = self._next_event
            self._advance_device(t)
            self._event(t)
            self._next_event = t + self.p.interval_ms
        self._advance_device(end)
        self._now = end

    def rendered(self):
        return self.dev.rendered()

    def close(self) -> None:
        self.dev.close()

    def stats(self) -> dict:
        lat = np.asarray(self._lat, float)
        return {"params": self.p.to_dict(), "delivered": self.delivered, "dropped": self.dropped,
                "lost_events": self.lost_events, "bursts": self.bursts,
                "latency_mean_ms": float(lat.mean()) if lat.size else math.nan,
                "latency_p95_ms": float(np.percentile(lat, 95)) if lat.size else math.nan,
                "latency_max_ms": float(lat.max()) if lat.size else math.nan}


# --- the link-timing sweep ------------------------------------------------------------------

LATENCIES_MS = (0.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0, 6400.0)
LOSSES = (0.0, 0.25, 0.5, 0.75, 0.9)
SWEEP_BASE = LinkParams(interval_ms=30.0, jitter_ms=2.0, loss=0.05, burst_rate_hz=0.05, burst_ms=300.0)


def run_link_sweep(seeds=(0, 1, 2), *, scenario=None, jobs: int = 1, progress: bool = True,
                   latencies=LATENCIES_MS, losses=LOSSES, base: LinkParams = SWEEP_BASE) -> dict:
    """Experiment 3's effects against the link's extra latency (at ``base``
    interval, jitter, loss and bursts) and against its loss (no extra
    latency). The without-haptics runs do not depend on the link (the worker
    feels nothing, the robot never reads the device): run once per seed."""
    from .effects import EFFECT_METRICS, exp3_effects
    from .metrics import experiment_metrics
    from .runner import Progress, run_jobs
    from .scenarios import Exp3Scenario

    scn0 = scenario or Exp3Scenario()
    seeds = [int(s) for s in seeds]
    settings = [("ideal", math.nan, None)]
    settings += [("latency_ms", float(v), base.replace(latency_ms=float(v))) for v in latencies]
    settings += [("loss", float(v), base.replace(loss=float(v), latency_ms=0.0, burst_rate_hz=0.0)) for v in losses]
    plan = [(3, "none", seeds[0], scn0)] + [(3, "without", s, scn0) for s in seeds]
    for _, _, lp in settings:
        plan += [(3, "with", s, scn0.replace(link=lp)) for s in seeds]
    bar = Progress(100.0 * len(plan), "link sweep", enabled=progress)
    traces = run_jobs(plan, jobs, bar)
    bar.close()
    ref, without = traces[0], dict(zip(seeds, traces[1:1 + len(seeds)]))
    rows, i = [], 1 + len(seeds)
    for name, value, lp in settings:
        by_key = {("none", seeds[0]): ref}
        lat = []
        for s in seeds:
            by_key[("without", s)] = without[s]
            by_key[("with", s)] = traces[i]
            lat.append(traces[i].info.get("link", {}).get("latency_mean_ms", 0.0))
            i += 1
        m = experiment_metrics(3, by_key, seeds, scn0.replace(link=lp))
        rows.append({"parameter": name, "value": value, "link": lp.to_dict() if lp else None,
                     "mean_one_way_latency_ms": float(np.nanmean(lat)) if lp else 0.0,
                     "effects": exp3_effects(m["summary"])})
    return {"seeds": seeds, "settings": rows, "thresholds": _thresholds(rows, [k for k, *_ in EFFECT_METRICS])}


def _thresholds(rows: list, keys: list) -> dict:
    """Per effect, along the latency sweep: the latency from which on haptics
    no longer help (the effect has lost its sign at that and every larger
    latency), and from which on less than half of the ideal link's benefit
    is left. "From which on" keeps a single noisy setting from naming it."""
    ideal = rows[0]["effects"]
    lat_rows = [r for r in rows if r["parameter"] == "latency_ms"]
    out = {}
    for k in keys:
        d0 = ideal[k]["sim"]["delta"]
        dk = lambda r: r["effects"][k]["sim"]["delta"]  # noqa: E731
        gone = _from_on(lat_rows, lambda r: dk(r) * d0 <= 0)
        half = _from_on(lat_rows, lambda r: abs(dk(r)) < 0.5 * abs(d0) or dk(r) * d0 <= 0)
        out[k] = {"ideal_delta": d0, "no_benefit_at_latency_ms": gone, "half_benefit_at_latency_ms": half,
                  "max_latency_ms": lat_rows[-1]["mean_one_way_latency_ms"] if lat_rows else math.nan}
    return out


def _from_on(rows: list, pred) -> float | None:
    """The latency of the first row from which on ``pred`` holds to the end."""
    found = None
    for r in reversed(rows):
        if not pred(r):
            break
        found = r["mean_one_way_latency_ms"]
    return found
