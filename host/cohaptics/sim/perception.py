"""What the simulated worker can SEE of the robot: a perception model between
the true state and the worker (a MODEL, figures from the literature).

Contract: the runner owns the true robot state and hands the worker only a
:class:`Sighting` (or None) made here; :class:`~cohaptics.sim.worker.TaskWorker`
refuses anything else. Nothing the worker decides on about the robot comes
from the true state except through :meth:`Vision.observe`:

* **latency** -- the worker sees where the robot was ``latency`` s ago;
* **fixations** -- one new percept per fixation (``fixation`` s); between
  fixations the last one is all the worker has;
* **field of view** -- the robot is seen only within ``field_half_angle_deg``
  of where the worker looks (:meth:`TaskWorker.gaze_point`: its task target,
  or its own hand after an alarming cue, a "look-up");
* **localisation error** -- the direction is off by a Gaussian angle that
  grows with eccentricity, and the distance along the line of sight by a
  share of the viewing distance (depth is the weak cue at arm's length).

Sources (docs/worker-model.md, values typed in from the cited papers, no web
access here): latency, a visual position available ~100 ms after the light
(Schmolesky et al. 1998, J Neurophysiol 79:3272, visual response onsets
~40-110 ms; the flash-lag effect of ~80 ms, Nijhawan 1994, Nature 370:256);
fixation durations 200-400 ms in scene viewing and manual tasks (Rayner 1998,
Psychol Bull 124:372; Land & Hayhoe 2001, Vision Res 41:3559, who also show
that gaze goes to the target of the hand's next action); the useful field of
view tested out to 30 deg eccentricity under a central task (Ball et al.
1988, J Opt Soc Am A 5:2210); position acuity that worsens linearly with
eccentricity (Levi, Klein & Aitsebaomo 1985, Vision Res 25:963); distance
judgements in near space with a few per cent of error (Viguier, Clement &
Trotter 2001, Perception 30:115).

Everything random comes from the Generator passed in (its own stream of the
run's seed).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams

__all__ = ["VisionParams", "Sighting", "Vision", "eyes_of"]


@dataclass(frozen=True)
class VisionParams(DictParams):
    """The worker's vision of the robot, SI units; every value *lit.* (module docstring)."""

    latency: float = 0.10  # s from the robot being somewhere to the worker knowing it
    fixation: float = 0.30  # s per fixation: one new percept each
    field_half_angle_deg: float = 30.0  # the robot is seen within this angle of the gaze line
    angular_sd_deg: float = 0.5  # sd of the perceived direction at the fovea, deg
    eccentricity_gain: float = 0.05  # extra direction sd per degree of eccentricity
    depth_sd_rel: float = 0.05  # sd of the perceived viewing distance, share of the distance

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise ConfigError("VisionParams.%s must be a finite number >= 0, got %r" % (f.name, v))
        if self.fixation <= 0:
            raise ConfigError("VisionParams.fixation must be > 0 s, got %r" % self.fixation)
        if self.field_half_angle_deg > 180:
            raise ConfigError("VisionParams.field_half_angle_deg must be <= 180, got %r" % self.field_half_angle_deg)


@dataclass(frozen=True)
class Sighting:
    """One percept of the robot: where the worker believes the TCP is (base
    frame, m, with the localisation error), the time of the fixation that
    gave it, and how far from the gaze line it was (deg)."""

    t: float
    position: tuple
    eccentricity_deg: float

    def vector(self) -> np.ndarray:
        return np.asarray(self.position, dtype=float)


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    nu, nv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    if nu < 1e-9 or nv < 1e-9:
        return 0.0
    c = float(u.dot(v)) / (nu * nv)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


class Vision:
    """The perception model of one worker: fed the true robot point every
    control step by the runner, it returns the worker's current sighting
    (None while the robot is not in view at the last fixation)."""

    def __init__(self, params: VisionParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng
        self._delay: deque = deque()  # (t, true point) of the last `latency` s
        self._next_fixation = 0.0
        self._current: Sighting | None = None
        self.fixations = 0
        self.in_view = 0

    def _delayed(self, t: float, point: np.ndarray) -> np.ndarray:
        """The true point as it was ``latency`` s before t (the oldest kept
        sample not newer than that)."""
        self._delay.append((t, point.copy()))
        cutoff = t - self.p.latency + 1e-9  # float steps: t - latency may land an ulp short
        while len(self._delay) > 1 and self._delay[1][0] <= cutoff:
            self._delay.popleft()
        return self._delay[0][1]

    def observe(self, t: float, robot_point: np.ndarray, eye: np.ndarray, gaze: np.ndarray) -> Sighting | None:
        """The sighting the worker has at time t; ``robot_point`` is the true
        TCP (seen here only), ``eye`` and ``gaze`` where the worker's eyes
        are and the point they look at."""
        seen = self._delayed(t, np.asarray(robot_point, dtype=float))
        if t + 1e-12 < self._next_fixation:
            return self._current
        self._next_fixation = t + self.p.fixation
        self.fixations += 1
        eye = np.asarray(eye, dtype=float)
        line = seen - eye
        ecc = _angle_deg(np.asarray(gaze, dtype=float) - eye, line)
        if ecc > self.p.field_half_angle_deg:
            self._current = None
            return None
        self.in_view += 1
        self._current = Sighting(t, tuple(self._localise(eye, line, ecc).tolist()), ecc)
        return self._current

    def _localise(self, eye: np.ndarray, line: np.ndarray, ecc: float) -> np.ndarray:
        """The believed position: the line of sight turned by a 2-D Gaussian
        angle (sd per axis grows with eccentricity), its length off by
        depth_sd_rel."""
        p = self.p
        dist = float(np.linalg.norm(line))
        if dist < 1e-9:
            return eye.copy()
        u = line / dist
        sd = math.radians(p.angular_sd_deg + p.eccentricity_gain * ecc)
        z = self.rng.standard_normal(3)
        n = z - u * float(z.dot(u))  # a 2-D Gaussian perpendicular to the line of sight (sd 1 per axis)
        nn = float(np.linalg.norm(n))
        if nn > 1e-12:
            turn = sd * nn
            u = math.cos(turn) * u + math.sin(turn) * n / nn
        d_est = max(0.0, dist * (1.0 + p.depth_sd_rel * float(self.rng.standard_normal())))
        return eye + u * d_est


def _blind(t: float, robot_point: np.ndarray) -> None:
    return None


def eyes_of(vision: "Vision | None", worker) -> "Callable[[float, np.ndarray], Sighting | None]":
    """The one seam between the true state and a worker: a function of (t,
    true TCP) giving that worker's sighting (where it looks and where its eyes
    are come from the worker, the rest from ``vision``). No vision (or no
    worker): the worker sees nothing of the robot."""
    if vision is None or worker is None:
        return _blind
    gaze, eye = worker.gaze_point, worker.eye

    def see(t: float, robot_point: np.ndarray) -> Sighting | None:
        return vision.observe(t, robot_point, eye, gaze())

    return see
