"""Every parameter of the APF controller in one place, with the paper's
defaults where the paper gives them and documented choices where it does not.

Sources: CoHaptics paper (d_AT 0.30 m, d_ACT 0.10 m, theta_OBS 45 deg, 100 Hz,
0.2 m/s collaborative TCP speed); CobotGear (arXiv 2007.10015) for the
controller structure. The paper does not publish d_DCT, k_PC1, k_PC2, tau or
the repulsion gains: the values below are ours, chosen so that in the
kinematic UR10 simulator a 0.2 m/s pick-and-place move is smooth and settles
within 1 mm, and a static hand on the straight A->B path is passed around
without the TCP coming closer than d_ACT (see tests/host/test_apf.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams
from cohaptics.timing import RATE_HZ

__all__ = ["APFConfig"]


@dataclass(frozen=True)
class APFConfig(DictParams):
    """Configuration of :class:`cohaptics.control.apf.APFController`.

    Distances in m, speeds in m/s, angles in degrees (``*_rad`` properties
    convert), times in s.
    """

    # --- behaviour-tree thresholds (paper) -------------------------------------
    rate_hz: float = RATE_HZ  # control rate: run_live's default (the step itself takes dt)
    d_at: float = 0.30  # avoidance threshold: collision controllers inside
    d_act: float = 0.10  # enter Free Drive Control Mode at d <= d_act
    d_dct: float = 0.15  # leave FDCM only at d > d_dct. OUR CHOICE: the paper
    # says only "larger than d_ACT"; 5 cm of hysteresis is about 3 tracker-noise
    # sigmas of a hand at rest and half the avoidance band.
    theta_obs_deg: float = 45.0  # type 1 if theta_C < theta_OBS, else type 2

    # --- position controller v_PC = xdot_G + k1 tanh(k2 e) ----------------------
    v_max: float = 0.2  # TCP translational speed cap, every branch
    k_pc1: float = 0.2  # k_PC1, m/s: saturation speed of the tanh law
    k_pc2: float = 20.0  # k_PC2, 1/m: slope; k1*k2 = 4 1/s near the goal
    # "componentwise" is the paper's tanh(k2 e) taken per axis; "radial" applies
    # tanh to |e| along e/|e| (straight-line approach). Ours is an option only.
    pc_saturation: str = "componentwise"
    a_max: float = 1.0  # m/s^2: ramp of the commanded TCP velocity in the
    # position branch only (start of a move, resuming after a stop). Avoidance
    # and stops are never rate-limited. 0 disables. Not in the paper.

    # --- collision controllers --------------------------------------------------
    tau: float = 7.0  # space attenuation constant, 1/m: w = exp(-tau d)
    # w(0.30) = 0.12, w(0.15) = 0.35, w(0.10) = 0.50
    k_normal: float = 0.5  # normal (radial) repulsion at d_act, m/s; it ramps
    # linearly from 0 at d_at to k_normal at d_act
    k_tangential: float = 0.2  # speed of the term that turns around the hand
    k_brake: float = 0.5  # braking term: -k_brake * v_R (collision I only)
    heading_min_speed: float = 0.005  # below this |v_R| theta_C uses the
    # commanded heading v_PC instead of the measured TCP velocity
    classify_with_goal: bool = True  # OURS: type 1 also when the position
    # controller's velocity v_PC points within theta_OBS of the hand, not only
    # the measured TCP velocity. Without it a TCP sliding round a hand that
    # sits in front of the goal reads as type 2 ("moving away"), loses the
    # tangential term, is pulled back by v_PC and stalls in the APF local
    # minimum. False = the paper's rule on the measured velocity alone.
    tangent_min: float = 0.1  # |goal direction minus its normal part| below
    # this (goal almost straight behind the hand) keeps the previous turning
    # direction instead of a noisy one

    # --- orientation hold --------------------------------------------------------
    k_orient: float = 1.0  # 1/s: omega = k_orient * axis-angle error
    omega_max: float = 0.5  # rad/s cap of the orientation-hold term

    # --- inverse kinematics --------------------------------------------------------
    dls_lambda_max: float = 0.05  # damping at an exact singularity
    dls_eps: float = 0.08  # damping switches on when sigma_min < eps

    # --- tracking validity -----------------------------------------------------------
    protective_release_s: float = 0.0  # valid tracking needed after a protective
    # stop before moving again (the mocap SampleGuard already demands
    # resume_after fresh samples; raise this when feeding raw points)
    allow_empty: bool = False  # a *valid* sample with zero points means "nobody
    # in the cell" only if True; by default it is a protective stop

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError("APFConfig.%s must be finite, got %r" % (f.name, v))
        if not 0.0 < self.d_act < self.d_dct:
            raise ConfigError("APFConfig needs 0 < d_act < d_dct, got d_act=%g d_dct=%g" % (self.d_act, self.d_dct))
        if not self.d_act < self.d_at:
            raise ConfigError("APFConfig needs d_act < d_at, got d_act=%g d_at=%g" % (self.d_act, self.d_at))
        if not 0.0 < self.theta_obs_deg < 180.0:
            raise ConfigError("APFConfig.theta_obs_deg must be in (0, 180), got %g" % self.theta_obs_deg)
        for nm in ("v_max", "k_pc1", "k_pc2", "rate_hz", "dls_eps", "dls_lambda_max"):
            if not getattr(self, nm) > 0.0:
                raise ConfigError("APFConfig.%s must be > 0, got %r" % (nm, getattr(self, nm)))
        for nm in ("a_max", "tau", "k_normal", "k_tangential", "k_brake", "heading_min_speed", "tangent_min",
                   "k_orient", "omega_max", "protective_release_s"):
            if getattr(self, nm) < 0.0:
                raise ConfigError("APFConfig.%s must be >= 0, got %r" % (nm, getattr(self, nm)))
        if self.pc_saturation not in ("componentwise", "radial"):
            raise ConfigError("APFConfig.pc_saturation must be 'componentwise' or 'radial', got %r" % (self.pc_saturation,))

    @property
    def theta_obs_rad(self) -> float:
        return math.radians(self.theta_obs_deg)

    @property
    def dt(self) -> float:
        """Nominal control period 1/rate_hz, s: the live loop's period."""
        return 1.0 / self.rate_hz
