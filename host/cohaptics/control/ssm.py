"""Speed and separation monitoring (SSM) after ISO/TS 15066 (5.5.4), with
ISO 13855's human approach speed.

The protective separation distance for a robot moving at speed v_r is

    S_p = S_h + S_r + S_s + C + Z_d + Z_r

* S_h = v_h (T_r + T_s): the human's motion while the robot reacts and stops;
* S_r = v_r T_r: the robot's motion during its reaction time;
* S_s = v_r^2 / (2 a_s): its stopping distance at a constant deceleration
  a_s, so T_s = v_r / a_s;
* C: intrusion distance (how far a body part reaches beyond the tracked
  point: the wrist tracker does not see the fingers);
* Z_d, Z_r: position uncertainty of the human (tracker) and the robot.

Hand speed (ISO 13855, 6.2.3 as read for the hand/arm): v_h = 2.0 m/s; if
S_p so computed exceeds 0.5 m, it is recomputed with 1.6 m/s and is then at
least 0.5 m. The distance compared with S_p is the WHOLE-BODY distance (any
robot part to the person) wherever the caller has it (experiment 4 does).

Robot data: T_r and the stop from the UR10/CB3 user manual's safety chapter
(Universal Robots, UR10/CB3 User Manual, version 3.x, "Safety functions":
braking initiates within 24 ms of a detected event; for stop categories 1
and 2 a joint's speed never exceeds a constant-deceleration ramp from its
normal-mode speed limit to 0 in 500 ms). With the cell's TCP speed limit of
0.2 m/s (the paper's) that ramp is a_s = 0.2 / 0.5 = 0.4 m/s^2; T_r = 10 ms
tracker + 10 ms controller period + 24 ms braking onset (docs/ssm.md).

Speed scaling: the largest v_r with S_p(v_r) <= d, the current separation,
solves a quadratic (:func:`allowed_speed`, one per hand-speed branch). When even a standing robot is too
close (d < S_p(0)) the robot stops (a protective stop of SSM, resumed
automatically once d exceeds S_p(0) by ``resume_margin``).

Our choice, documented in docs/ssm.md: the whole TCP speed is limited, not
only its component towards the human (conservative: moving away is slowed
too). The formula is written from the standard's published equation; no
maintained Python library implements it.

:class:`SSMLayer` applies this to any controller's output, so it is both the
controller (the position controller plus the layer) and an outer safety
layer around the APF controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams

__all__ = ["SSMConfig", "separation_terms", "protective_distance", "allowed_speed", "SSMLayer"]


@dataclass(frozen=True)
class SSMConfig(DictParams):
    """SSM parameters, SI units (m, s, m/s, m/s^2); docs/ssm.md gives their sources."""

    v_human: float = 2.0  # ISO 13855: hand/arm approach speed while S_p <= near_limit
    v_human_far: float = 1.6  # ISO 13855: the speed S_p is recomputed with when it exceeds near_limit
    near_limit: float = 0.5  # m, ISO 13855's 500 mm
    t_reaction: float = 0.044  # T_r: 10 ms tracker + 10 ms control period + 24 ms UR braking onset, s
    a_stop: float = 0.4  # TCP deceleration: UR's monitored ramp, the 0.2 m/s limit to 0 in 500 ms, m/s^2
    intrusion: float = 0.10  # C: fingers beyond the wrist tracker, m
    z_human: float = 0.01  # Z_d: tracker uncertainty, m
    z_robot: float = 0.005  # Z_r: robot position uncertainty, m
    resume_margin: float = 0.02  # m above S_p(0) before a stopped robot moves again

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise ConfigError("SSMConfig.%s must be a finite number >= 0, got %r" % (f.name, v))
        if self.a_stop <= 0:
            raise ConfigError("SSMConfig.a_stop must be > 0, got %r" % self.a_stop)


def _terms(v: float, v_h: float, cfg: SSMConfig) -> dict:
    t_s = v / cfg.a_stop
    terms = {
        "S_h": v_h * (cfg.t_reaction + t_s),
        "S_r": v * cfg.t_reaction,
        "S_s": v * v / (2.0 * cfg.a_stop),
        "C": cfg.intrusion,
        "Z_d": cfg.z_human,
        "Z_r": cfg.z_robot,
    }
    terms["S_p"] = sum(terms.values())
    terms["T_s"] = t_s
    terms["v_h"] = v_h
    return terms


def separation_terms(v_robot: float, cfg: SSMConfig) -> dict:
    """Each term of S_p (m) for a robot speed v_robot (m/s), S_p itself and
    the hand speed used (ISO 13855: v_human, or v_human_far when S_p with
    v_human exceeds near_limit; S_p is then at least near_limit)."""
    v = max(0.0, float(v_robot))
    near = _terms(v, cfg.v_human, cfg)
    if near["S_p"] <= cfg.near_limit:
        return near
    far = _terms(v, cfg.v_human_far, cfg)
    far["S_p"] = max(cfg.near_limit, far["S_p"])
    return far


def protective_distance(v_robot: float, cfg: SSMConfig) -> float:
    """S_p (m) for a robot moving at v_robot (m/s)."""
    return separation_terms(v_robot, cfg)["S_p"]


def allowed_speed(d: float, cfg: SSMConfig) -> float:
    """The largest robot speed (m/s) whose S_p does not exceed the separation
    d (m); 0 when d < S_p(0) or d is not finite-positive (unknown = stop).

    S_p(v) = v^2 / (2 a) + v (T_r + v_h / a) + (v_h T_r + C + Z_d + Z_r), with
    v_h of the branch d falls in (below near_limit: v_human)."""
    if d is None or not math.isfinite(d):
        return math.inf if d == math.inf else 0.0
    v_h = cfg.v_human if d < cfg.near_limit else cfg.v_human_far  # S_p >= near_limit on the far branch
    a = 1.0 / (2.0 * cfg.a_stop)
    b = cfg.t_reaction + v_h / cfg.a_stop
    c = v_h * cfg.t_reaction + cfg.intrusion + cfg.z_human + cfg.z_robot - d
    if c > 0:
        return 0.0
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


class SSMLayer:
    """Scales a controller's output so the TCP speed never exceeds
    :func:`allowed_speed` of the current separation; stops the robot inside
    S_p(0) (with hysteresis). Counters: ``stopped_steps``, ``scaled_steps``.
    The output keeps the controller's branch (the display shows its mode);
    ``reason`` says what SSM did."""

    def __init__(self, config: SSMConfig | None = None) -> None:
        self.config = config if config is not None else SSMConfig()
        self.stopped = False
        self.stopped_steps = 0
        self.scaled_steps = 0

    def limit(self, out: Any, d: float) -> Any:
        """The output ``out`` (a ControlOutput) limited for separation d (m)."""
        cfg = self.config
        s0 = protective_distance(0.0, cfg)
        if self.stopped:
            self.stopped = not (math.isfinite(d) and d > s0 + cfg.resume_margin)
        else:
            self.stopped = not (d == math.inf or (math.isfinite(d) and d >= s0))
        if self.stopped:
            self.stopped_steps += 1
            return replace(out, qd=np.zeros(6), v_tcp=np.zeros(3), omega=np.zeros(3),
                           reason="ssm stop: separation %.3f m < S_p(0) = %.3f m" % (d, s0))
        v = float(np.linalg.norm(out.v_tcp))
        vmax = allowed_speed(d, cfg)
        if v <= vmax or v == 0.0:
            return out
        self.scaled_steps += 1
        k = vmax / v
        return replace(out, qd=out.qd * k, v_tcp=out.v_tcp * k, omega=out.omega * k,
                       reason="ssm: speed %.3f -> %.3f m/s (separation %.3f m)" % (v, vmax, d))
