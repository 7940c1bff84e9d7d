"""ISO/TS 15066 speed and separation monitoring: S_p against hand-computed
cases, the speed scaling, and the layer on a real controller output."""

import math

import numpy as np
import pytest

from cohaptics.control import APFController, Goal
from cohaptics.control.ssm import SSMConfig, SSMLayer, allowed_speed, protective_distance, separation_terms
from cohaptics.errors import ConfigError
from cohaptics.robot import SimRobot
from cohaptics.sim.scenarios import TOOL_DOWN, sim_apf_config

# hand-computed cases on round figures: v_h 1.6 m/s on both ISO 13855 branches, T_r 0.1 s, a 1 m/s^2,
# C 0.10 m, Z_d 0.01 m, Z_r 0.005 m
CFG = SSMConfig(v_human=1.6, v_human_far=1.6, t_reaction=0.10, a_stop=1.0)


def test_protective_distance_hand_computed():
    # v = 0: S_h = 1.6 * 0.1 = 0.16; + C + Z = 0.115 -> 0.275 m
    assert protective_distance(0.0, CFG) == pytest.approx(0.275)
    # v = 0.2: T_s = 0.2; S_h = 1.6 * 0.3 = 0.48, S_r = 0.02, S_s = 0.04 / 2 = 0.02 -> 0.635 m
    t = separation_terms(0.2, CFG)
    assert (t["S_h"], t["S_r"], t["S_s"], t["T_s"]) == pytest.approx((0.48, 0.02, 0.02, 0.2))
    assert t["S_p"] == pytest.approx(0.635)
    # v = 1: S_h = 1.6 * 1.1 = 1.76, S_r = 0.1, S_s = 0.5 -> 2.475 m
    assert protective_distance(1.0, CFG) == pytest.approx(2.475)
    # another parameter set: v_h 2.0, T_r 0.05, a 2, no C / Z, v = 0.5:
    # T_s = 0.25, S_h = 2 * 0.3 = 0.6, S_r = 0.025, S_s = 0.25 / 4 = 0.0625 -> 0.6875
    c2 = SSMConfig(v_human=2.0, v_human_far=2.0, t_reaction=0.05, a_stop=2.0, intrusion=0.0, z_human=0.0,
                   z_robot=0.0)
    assert protective_distance(0.5, c2) == pytest.approx(0.6875)
    # ISO 13855: above 0.5 m with 2.0 m/s, recomputed with 1.6 m/s: 1.6 * 0.3 + 0.025 + 0.0625
    assert protective_distance(0.5, c2.replace(v_human_far=1.6)) == pytest.approx(0.5675)


def test_shipped_figures_iso_13855_and_ur10_stop():
    cfg = SSMConfig()  # v_h 2.0 / 1.6 m/s around 0.5 m; T_r 44 ms; a_s 0.4 m/s^2 (0.2 m/s to 0 in 0.5 s)
    assert protective_distance(0.0, cfg) == pytest.approx(2.0 * 0.044 + 0.115)  # 0.203 m
    t = separation_terms(0.2, cfg)  # T_s 0.5 s: with 2.0 m/s S_p is 1.26 m > 0.5 m, so 1.6 m/s
    assert t["T_s"] == pytest.approx(0.5) and t["v_h"] == 1.6
    assert t["S_p"] == pytest.approx(1.6 * 0.544 + 0.2 * 0.044 + 0.05 + 0.115)
    for d in (0.25, 0.45, 0.6, 1.0, 1.5):  # both branches invert
        assert protective_distance(allowed_speed(d, cfg), cfg) == pytest.approx(d)
    assert separation_terms(allowed_speed(0.45, cfg), cfg)["v_h"] == 2.0


def test_allowed_speed_inverts_the_distance():
    assert allowed_speed(0.635, CFG) == pytest.approx(0.2)
    assert allowed_speed(2.475, CFG) == pytest.approx(1.0)
    assert allowed_speed(0.275, CFG) == pytest.approx(0.0, abs=1e-12)
    assert allowed_speed(0.27, CFG) == 0.0  # inside S_p(0): stop
    assert allowed_speed(math.nan, CFG) == 0.0  # unknown separation: stop, never "far"
    assert allowed_speed(math.inf, CFG) == math.inf  # nobody in the cell
    for d in (0.3, 0.5, 1.0, 3.0):
        assert protective_distance(allowed_speed(d, CFG), CFG) == pytest.approx(d)


def test_config_is_validated():
    with pytest.raises(ConfigError, match="a_stop"):
        SSMConfig(a_stop=0.0)
    with pytest.raises(ConfigError, match="v_human"):
        SSMConfig(v_human=-1.0)


def _apf_output():
    robot = SimRobot()
    ctrl = APFController(sim_apf_config(allow_empty=True), robot.kinematics)
    st = robot.read_state()
    goal = Goal(st.tcp_position + np.array([0.0, 0.5, 0.0]), None, TOOL_DOWN)
    for _ in range(60):  # past the acceleration ramp
        out = ctrl.step(robot.read_state(), np.zeros((0, 3)), goal, 0.01)
        robot.apply(out.qd, 0.01)
    assert np.linalg.norm(out.v_tcp) > 0.05
    return out


def test_layer_scales_and_stops_with_hysteresis():
    out = _apf_output()
    v = float(np.linalg.norm(out.v_tcp))
    layer = SSMLayer(CFG)
    far = layer.limit(out, 5.0)
    assert far is out  # no limit needed
    d = protective_distance(v / 2, CFG)
    half = layer.limit(out, d)
    assert np.linalg.norm(half.v_tcp) == pytest.approx(v / 2)
    np.testing.assert_allclose(half.qd, out.qd / 2)
    assert "ssm" in half.reason and layer.scaled_steps == 1
    stop = layer.limit(out, 0.25)
    assert not np.any(stop.qd) and layer.stopped and layer.stopped_steps == 1
    still = layer.limit(out, 0.285)  # above S_p(0) but within the resume margin: still stopped
    assert not np.any(still.qd) and layer.stopped
    moving = layer.limit(out, 0.30)
    assert np.any(moving.qd) and not layer.stopped
    assert not np.any(layer.limit(out, math.nan).qd)  # unknown separation stops
