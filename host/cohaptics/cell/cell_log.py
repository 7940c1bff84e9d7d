"""What the recorder keeps of a cell run for the metrics: per robot, its
state messages (time, TCP in the cell frame, branch, d_RO per worker); per
worker, its model's final counts and the haptics node's. One ``.npz`` file
(numpy only, no pickle), so the metrics need nothing the recorder did not
write.

The full-fidelity record (every sample, decision and frame, MCAP) is the
recording layer's job (cohaptics.record, not in this tree yet); the
recorder node hands every message to a :class:`~cohaptics.cell.recorder.Sink`,
and an MCAP sink plugs in there.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from cohaptics.errors import CohapticsError
from cohaptics.control.apf import BRANCH_CODES

__all__ = ["RobotTrack", "RobotTrackBuilder", "CellLog", "branch_code"]


def branch_code(name: str) -> int:
    """The metrics' code of a branch name (unknown names count as a stop:
    the conservative reading)."""
    return BRANCH_CODES.get(str(name), BRANCH_CODES["protective_stop"])


@dataclass
class RobotTrack:
    """One robot's states, in arrival order: t (K,) s on the cell clock, tcp
    (K, 3) m cell frame, branch (K,) codes, d (K, M) d_RO per worker of the
    layout's order (nan: that worker's position unknown)."""

    t: np.ndarray
    tcp: np.ndarray
    branch: np.ndarray
    d: np.ndarray

    @property
    def n(self) -> int:
        return int(len(self.t))


class RobotTrackBuilder:
    """Collects one robot's state messages (appends to lists; arrays once at
    the end). Messages that arrive out of order (t not increasing) are
    dropped and counted: a recorder must not reorder a robot's history."""

    def __init__(self, workers: Sequence[str]) -> None:
        self.index = {w: i for i, w in enumerate(workers)}
        self.rows: list[tuple] = []
        self.d: list[list[float]] = []
        self.dropped = 0

    def add(self, t: float, tcp: Sequence[float], branch: str, d_ro: dict) -> None:
        if self.rows and t <= self.rows[-1][0]:
            self.dropped += 1
            return
        d = [math.nan] * len(self.index)
        for w, v in d_ro.items():
            i = self.index.get(w)
            if i is not None and v is not None:
                d[i] = float(v)
        self.rows.append((float(t), float(tcp[0]), float(tcp[1]), float(tcp[2]), branch_code(branch)))
        self.d.append(d)

    def track(self) -> RobotTrack:
        k, m = len(self.rows), len(self.index)
        a = np.array(self.rows, dtype=float).reshape(k, 5)
        return RobotTrack(a[:, 0].copy(), a[:, 1:4].copy(), a[:, 4].astype(np.int8),
                          np.array(self.d, dtype=float).reshape(k, m))


@dataclass
class CellLog:
    """A cell run for the metrics: robots (name -> track), worker names (the
    column order of every track's d), per-worker info and run info."""

    robots: dict
    workers: list
    worker_info: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def save(self, path: str) -> None:
        arrays = {}
        for name, tr in self.robots.items():
            for k in ("t", "tcp", "branch", "d"):
                arrays["%s.%s" % (name, k)] = getattr(tr, k)
        meta = {"robots": list(self.robots), "workers": list(self.workers), "worker_info": self.worker_info,
                "info": self.info}
        text = json.dumps(meta, default=lambda x: None)  # nan stays NaN (json's own), odd objects null
        arrays["meta"] = np.frombuffer(text.encode(), dtype=np.uint8)
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str) -> "CellLog":
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"]).decode())
                robots = {r: RobotTrack(*(z["%s.%s" % (r, k)] for k in ("t", "tcp", "branch", "d")))
                          for r in meta["robots"]}
        except (OSError, KeyError, ValueError) as e:
            raise CohapticsError("cannot read the cell log %s (%s): run 'cohaptics cell' to write one" % (path, e)) \
                from None
        return cls(robots, list(meta["workers"]), dict(meta["worker_info"]), dict(meta["info"]))
