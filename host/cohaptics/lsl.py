"""Lab Streaming Layer outlets: the loop beside EEG, EMG or eye tracking.

:class:`LSLOutlets` is a :class:`cohaptics.telemetry.Sink` with five
outlets (stream names ``<prefix>.<what>``, source ids ``<source_id>.<what>``):

=========  =======  =====================================================================
stream     type     channels (float32 unless said)
=========  =======  =====================================================================
hand       Mocap    x0 y0 z0 x1 ... : the filtered tracked points, base frame, m (NaN: lost)
tcp        Mocap    x y z: the TCP, base frame, m
d_ro       Control  d_ro: robot to the nearest tracked point, m (NaN: none)
branch     Markers  string, irregular: the controller's branch, pushed when it changes
cues       Haptics  sent_position_mm sent_depth_mm sent_slot sent_cue, then what the device
                    reports rendering: position_mm depth_mm m1 m2 (NaN until its first STATUS)
=========  =======  =====================================================================

The hand stream is opened at the first cycle that has tracked points (its
channel count is their number; a later cycle with more is cut, with fewer
padded with NaN). Timestamps: the loop's clock plus one offset taken at
the first cycle, so LSL's own clock (``local_clock``) and the loop's
stay in step and the intervals are the loop's own.

Concurrency: the loop only stamps and copies each record; a thread pushes
the samples in chunks (:class:`LSLOutlets`), and liblsl sends them on its
own threads; nothing here waits for a consumer. Where the streams
go is liblsl's configuration (``LSLAPICFG``, ``lsl_api.cfg``):
:data:`LOOPBACK_CONFIG` keeps discovery and data on this machine.
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional

import numpy as np

from cohaptics import extras
from cohaptics.publisher import BatchPublisher
from cohaptics.telemetry import Cycle, Event

__all__ = ["LSLOutlets", "open_lsl", "LOOPBACK_CONFIG", "STREAMS", "CUE_CHANNELS"]

STREAMS = ("hand", "tcp", "d_ro", "branch", "cues")
CUE_CHANNELS = ("sent_position_mm", "sent_depth_mm", "sent_slot", "sent_cue",
                "position_mm", "depth_mm", "m1", "m2")

# liblsl settings for ``--lsl local``: the streams are found by LSL programs
# on this machine (LabRecorder, a default ``resolve_streams()``), because
# the SessionID is liblsl's default and the multicast responder answers on
# 127.0.0.1 (the address every default resolver also queries); no multicast
# group is joined or sent to and queries go to 127.0.0.1 only, so no other
# host discovers them. What liblsl's configuration cannot do: its TCP data
# server and UDP time server bind the wildcard address whatever the
# configuration says (socket_utils.cpp binds ``endpoint(protocol, port)``;
# ``ListenAddress`` applies to the multicast responder only). So a host that
# knows or scans ports 16572+ can still read the streams: discoverability
# here wins over confinement, because these are outputs (nothing received
# over LSL moves the robot or the device); firewall the ports where that
# matters (README, LSL).
LOOPBACK_CONFIG = """\
[log]
level = -1
[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
ListenAddress = 127.0.0.1
AddressesOverride = {127.0.0.1}
TTLOverride = 0
[lab]
KnownPeers = {127.0.0.1}
SessionID = default
"""


def open_lsl(rate_hz: float, **kw: Any) -> "LSLOutlets":
    """The LSL sink; a one-line error naming the ``lsl`` extra without pylsl."""
    extras.require("pylsl", extras.LSL, "LSL outlets (--lsl)")
    return LSLOutlets(rate_hz, **kw)


class LSLOutlets:
    """Telemetry sink: one LSL outlet per stream in :data:`STREAMS`.

    ``cycle()`` / ``event()`` only stamp and copy the record; a
    :class:`cohaptics.publisher.BatchPublisher` thread pushes each stream's
    samples as one chunk every ``publish_period`` s (a lone push wakes
    liblsl's sender: 4 pushes paced at 100 Hz took 0.37 ms median, 5.7 ms
    worst, here). The samples keep their own timestamps, so batching delays
    delivery by at most a period and changes no time a recorder sees."""

    def __init__(self, rate_hz: float, *, prefix: str = "cohaptics", source_id: str = "cohaptics",
                 publish_period: float = 0.02) -> None:
        import pylsl

        self._lsl = pylsl
        self.rate_hz, self.prefix, self.source_id = float(rate_hz), prefix, source_id
        self._out: Dict[str, Any] = {}
        self._n_points = 0
        self._offset: Optional[float] = None
        self._branch: Optional[str] = None
        self._rendered = [math.nan] * 4
        self._open("tcp", "Mocap", ["x", "y", "z"])
        self._open("d_ro", "Control", ["d_ro"])
        self._open("branch", "Markers", ["branch"], irregular=True)
        self._open("cues", "Haptics", list(CUE_CHANNELS))
        self.publisher = BatchPublisher(self._publish, period=publish_period, name="cohaptics-lsl")

    def _open(self, what: str, kind: str, channels: List[str], irregular: bool = False) -> None:
        lsl = self._lsl
        info = lsl.StreamInfo("%s.%s" % (self.prefix, what), kind, len(channels),
                              lsl.IRREGULAR_RATE if irregular else self.rate_hz,
                              lsl.cf_string if irregular else lsl.cf_float32, "%s.%s" % (self.source_id, what))
        chans = info.desc().append_child("channels")
        for name in channels:
            chans.append_child("channel").append_child_value("label", name)
        self._out[what] = lsl.StreamOutlet(info)

    def stamp(self, t: float) -> float:
        """The LSL timestamp of loop time ``t``."""
        if self._offset is None:
            self._offset = self._lsl.local_clock() - t
        return t + self._offset

    def cycle(self, c: Cycle) -> None:
        sp = c.setpoint
        sent = ((math.nan,) * 4 if sp is None else
                (float(sp.position_mm), float(sp.depth_mm), float(sp.slot), float(bool(getattr(sp, "cue", False)))))
        self.publisher.put(("cycle", (self.stamp(c.t), np.array(c.points, dtype=float),
                                      np.array(c.tcp[:3], dtype=float), np.array(c.d_ro, dtype=float), c.branch,
                                      sent)))

    def event(self, e: Event) -> None:
        if e.kind == "status":
            self.publisher.put(("status", [float(e.fields.get(k, math.nan))
                                           for k in ("position_mm", "depth_mm", "m1", "m2")]))

    def close(self) -> None:
        self.publisher.close()
        self._out.clear()  # liblsl closes an outlet when it is released

    def _publish(self, batch: list) -> None:
        rows: Dict[str, list] = {w: [] for w in STREAMS}
        stamps: Dict[str, list] = {w: [] for w in STREAMS}
        for kind, item in batch:
            if kind == "status":  # what the device renders from now on
                self._rendered = item
                continue
            ts, pts, tcp, d_ro, branch, sent = item
            for what, row in self._rows(pts, tcp, d_ro, branch, sent):
                rows[what].append(row)
                stamps[what].append(ts)
        for what, chunk in rows.items():
            if chunk:
                self._out[what].push_chunk(chunk, stamps[what])

    def _rows(self, pts: np.ndarray, tcp: np.ndarray, d_ro: np.ndarray, branch: str, sent: tuple) -> list:
        """(stream, sample) pairs of one cycle."""
        pts = pts.reshape(-1, 3)
        if "hand" not in self._out and pts.shape[0]:
            self._n_points = pts.shape[0]
            self._open("hand", "Mocap", ["%s%d" % (a, i) for i in range(self._n_points) for a in "xyz"])
        out = []
        if "hand" in self._out:
            row = np.full((self._n_points, 3), np.nan)
            n = min(self._n_points, pts.shape[0])
            row[:n] = pts[:n]
            out.append(("hand", row.ravel().tolist()))
        d = d_ro.ravel()
        d = d[np.isfinite(d)]
        out += [("tcp", tcp.tolist()), ("d_ro", [float(d.min()) if d.size else math.nan]),
                ("cues", list(sent) + self._rendered)]
        if branch != self._branch:
            self._branch = branch
            out.append(("branch", [str(branch)]))
        return out
