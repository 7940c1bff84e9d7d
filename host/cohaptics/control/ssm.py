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

Speed scaling: the largest v_r with S_p(v_r) <= d, the current separation,
solves a quadratic (:func:`allowed_speed`). When even a standing robot is too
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

    v_human: float = 1.6  # ISO 13855 approach speed of the hand/arm (2.0 m/s within 0.5 m in one reading)
    t_reaction: float = 0.10  # T_r: tracker + controller period + robot reaction, s
    a_stop: float = 1.0  # TCP deceleration of a stop (UR10 category-2 stop, our choice), m/s^2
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


def separation_terms(v_robot: float, cfg: SSMConfig) -> dict:
    """Each term of S_p (m) for a robot speed v_robot (m/s), and S_p itself."""
    v = max(0.0, float(v_robot))
    t_s = v / cfg.a_stop
    terms = {
        "S_h": cfg.v_human * (cfg.t_reaction + t_s),
        "S_r": v * cfg.t_reaction,
        "S_s": v * v / (2.0 * cfg.a_stop),
        "C": cfg.intrusion,
        "Z_d": cfg.z_human,
        "Z_r": cfg.z_robot,
    }
    terms["S_p"] = sum(terms.values())
    terms["T_s"] = t_s
    return terms


def protective_distance(v_robot: float, cfg: SSMConfig) -> float:
    """S_p (m) for a robot moving at v_robot (m/s)."""
    return separation_terms(v_robot, cfg)["S_p"]


def allowed_speed(d: float, cfg: SSMConfig) -> float:
    """The largest robot speed (m/s) whose S_p does not exceed the separation
    d (m); 0 when d < S_p(0) or d is not finite-positive (unknown = stop).

    S_p(v) = v^2 / (2 a) + v (T_r + v_h / a) + (v_h T_r + C + Z_d + Z_r)."""
    if d is None or not math.isfinite(d):
        return math.inf if d == math.inf else 0.0
    a = 1.0 / (2.0 * cfg.a_stop)
    b = cfg.t_reaction + cfg.v_human / cfg.a_stop
    c = cfg.v_human * cfg.t_reaction + cfg.intrusion + cfg.z_human + cfg.z_robot - d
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
