"""Five-bar kinematics and servo mapping (firmware/recyglide/fivebar.py),
checked under CPython and under the MicroPython unix port."""

import math
import shutil
import subprocess
import sys
from array import array
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

import cohaptics_protocol as P
from recyglide import fivebar as fb

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "mp"))
from fw_helpers import ik, lut_checksum  # noqa: E402 (test-only helpers, not on the board)

FIVEBAR = ROOT / "firmware" / "recyglide" / "fivebar.py"
DEFAULT = fb.geometry_from_config({})
KEY_RANGE = {k[0]: (k[2], k[3]) for k in P.CONFIG_KEYS}


def grid(pos_step=25, depth_step=1):
    """Setpoint grid in protocol units (0.01 mm, 0.1 mm)."""
    for pos in range(0, P.POS_MAX + 1, pos_step):
        for depth in range(0, P.DEPTH_MAX + 1, depth_step):
            yield pos, depth


def target(pos, depth, geom=DEFAULT):
    return fb.stroke_to_xy(pos / 100.0, depth / 10.0, geom)


def lut_values(sm):
    return list(sm._lut)


def contact_error(sm, pos, depth, out):
    sm.pulses(pos, depth * fb.DEPTH_UNIT, out)  # the table's depth is in 0.01 mm
    got = sm.contact_from_pulses(out[0], out[1])
    assert got is not None
    return math.hypot(got[0] - pos / 100.0, got[1] - depth / 10.0)


# --- geometry of the default linkage ---------------------------------------------


def test_default_workspace_reachable_with_design_travel_and_transmission():
    th1, th2, mus, gammas = [], [], [], []
    for pos, depth in grid(25, 1):
        x, y = target(pos, depth)
        a = ik(x, y, DEFAULT)
        assert a is not None, (pos, depth)
        th1.append(math.degrees(a[0]))
        th2.append(math.degrees(a[1]))
        mu1, mu2, gamma = fb.transmission_angles(x, y, DEFAULT)
        mus += [math.degrees(mu1), math.degrees(mu2)]
        gammas.append(math.degrees(gamma))
    # design §2: ~110 deg travel per side, transmission ~52..116 deg
    assert max(th1) - min(th1) == pytest.approx(110.3, abs=0.5)
    assert max(th2) - min(th2) == pytest.approx(110.3, abs=0.5)
    assert min(mus) == pytest.approx(52.2, abs=0.5)
    assert max(mus) == pytest.approx(116.1, abs=0.5)
    # elbows outward: servo 1 link points to -x side, servo 2 to +x side
    assert 80 < min(th1) and max(th1) < 195
    assert -15 < min(th2) and max(th2) < 100
    # P well away from the direct-kinematics singularity
    assert 50 < min(gammas) and max(gammas) < 90


def test_default_servo_map_needs_no_clamping_and_stays_in_servo_range():
    sm = fb.ServoMap({})
    assert sm.feasible and sm.clamped_nodes == 0 and not sm.home_clamped
    out = array("i", [0, 0])
    for pos, depth in grid(125, 5):
        assert sm.pulses(pos, depth * fb.DEPTH_UNIT, out) == 0
    # default neutral centres the 110 deg (117 deg with home lift) travel in
    # the +-90 deg that 500..2500 us give: at least 25 deg of margin each end
    # down to the default lift, 10 deg up to the table's top (10 mm lifted)
    margin_ns = int(25 * 1000000 / 90)
    for i, v in enumerate(lut_values(sm)):
        lo, hi = sm.pulse_limits_ns(i % 2)
        lifted = fb.DEPTH_TOP + (i // 2 % fb.N_DEPTH) * fb.DEPTH_STEP < -300
        m = int(10 * 1000000 / 90) if lifted else margin_ns
        assert lo + m < v < hi - m
    sm.home(out)
    assert all(500000 + margin_ns < v < 2500000 - margin_ns for v in out)


def test_home_is_lifted_contact_at_home_pos():
    cfg = {P.CFG_HOME_POS: 3000, P.CFG_HOME_LIFT: 2500}
    sm = fb.ServoMap(cfg)
    out = array("i", [0, 0])
    sm.home(out)
    pos, depth = sm.contact_from_pulses(out[0], out[1])
    assert pos == pytest.approx(30.0, abs=0.01)
    assert depth == pytest.approx(-2.5, abs=0.01)


# --- IK / FK ------------------------------------------------------------------------


def test_ik_fk_round_trip_whole_workspace():
    worst = 0.0
    for pos, depth in grid(10, 1):
        x, y = target(pos, depth)
        a = ik(x, y, DEFAULT)
        p = fb.fk(a[0], a[1], DEFAULT)
        worst = max(worst, math.hypot(p[0] - x, p[1] - y))
    assert worst < 0.01


@settings(max_examples=300, deadline=None)
@given(
    sep=st.floats(2, 80), l1=st.floats(5, 100), l2=st.floats(5, 150),
    x=st.floats(-200, 200), y=st.floats(-50, 250),
)
def test_ik_fk_round_trip_any_geometry(sep, l1, l2, x, y):
    g = fb.Geometry(sep, l1, l2, 45)
    a = ik(x, y, g)
    if a is None:
        return
    assert 0 <= a[0] < 2 * math.pi and -math.pi <= a[1] <= math.pi
    p = fb.fk(a[0], a[1], g)
    assert p is not None
    assert math.hypot(p[0] - x, p[1] - y) < 1e-6 * (1 + l1 + l2)


def test_ik_rejects_unreachable_points():
    assert ik(0, 80, DEFAULT) is None  # beyond l1 + l2 from both axes
    assert ik(200, 45, DEFAULT) is None
    assert ik(0, 0, DEFAULT) is None  # closer than l2 - l1
    assert ik(0, -25, DEFAULT) is None  # legs reach, but P above the elbow line
    assert ik(float("nan"), 45, DEFAULT) is None
    assert fb.fk(math.pi, 0.0, fb.Geometry(20, 25, 20, 45)) is None  # elbows 70 mm apart > 2 * l2


# --- lookup table --------------------------------------------------------------------


def test_lut_within_0p1mm_of_exact_ik_fine_offgrid():
    sm = fb.ServoMap({})
    out = array("i", [0, 0])
    worst = 0.0
    for pos in list(range(0, P.POS_MAX + 1, 7)) + [P.POS_MAX]:
        for depth in range(0, P.DEPTH_MAX + 1):
            worst = max(worst, contact_error(sm, pos, depth, out))
    assert worst < 0.1


def test_lut_matches_exact_pulses_at_nodes():
    sm = fb.ServoMap({})
    out = array("i", [0, 0])
    for pos in range(0, P.POS_MAX + 1, fb.POS_STEP):
        for depth in range(fb.DEPTH_TOP, fb.DEPTH_BOTTOM + 1, fb.DEPTH_STEP):  # 0.01 mm, lifted too
            sm.pulses(pos, depth, out)
            assert tuple(out) == sm.solve(*fb.stroke_to_xy(pos / 100.0, depth / 100.0, DEFAULT))


@settings(max_examples=200, deadline=None)
@given(pos=st.integers(0, P.POS_MAX), depth=st.integers(0, P.DEPTH_MAX),
       trim1=st.integers(-300, 300), trim2=st.integers(-300, 300))
def test_lut_accuracy_random_points_with_trim(pos, depth, trim1, trim2):
    sm = _cached_map(trim1 // 100 * 100, trim2 // 100 * 100)
    assert contact_error(sm, pos, depth, array("i", [0, 0])) < 0.1


_MAPS = {}


def _cached_map(t1, t2):
    if (t1, t2) not in _MAPS:
        _MAPS[(t1, t2)] = fb.ServoMap({P.CFG_S1_TRIM: t1, P.CFG_S2_TRIM: t2})
    return _MAPS[(t1, t2)]


def test_hot_path_products_stay_small_ints():
    # pulses() multiplies node differences by fractions < step: bounded by the
    # widest possible pulse range for every config.
    lo = KEY_RANGE[P.CFG_S1_PULSE_MIN][0] * 1000
    hi = KEY_RANGE[P.CFG_S1_PULSE_MAX][1] * 1000
    assert (hi - lo) * max(fb.POS_STEP, fb.DEPTH_STEP) < 2**30
    assert fb.POS_MAX * 2 < 2**30


# --- clamping --------------------------------------------------------------------------


@pytest.mark.parametrize("pos,depth,expect", [  # the table's units: 0.01 mm both
    (-1, 0, (0, 0)), (-10**9, -10**9, (0, fb.DEPTH_TOP)), (P.POS_MAX + 1, 200, (P.POS_MAX, 200)),
    (10**12, 10**12, (P.POS_MAX, fb.DEPTH_BOTTOM)), (3000, fb.DEPTH_TOP - 1, (3000, fb.DEPTH_TOP)),
    (3000, fb.DEPTH_BOTTOM + 1, (3000, fb.DEPTH_BOTTOM)),
])
def test_out_of_range_setpoints_are_clamped_and_flagged(pos, depth, expect):
    sm = fb.ServoMap({})
    out = array("i", [0, 0])
    ref = array("i", [0, 0])
    assert sm.pulses(pos, depth, out) == P.FLAG_CLAMPED
    assert sm.pulses(expect[0], expect[1], ref) == 0
    assert list(out) == list(ref)


BAD_CONFIGS = [
    {P.CFG_CONTACT_Y: 200000},  # stroke far beyond reach
    {P.CFG_CONTACT_Y: 5000},  # contact line inside the folded radius
    {P.CFG_AXIS_SEP: 80000, P.CFG_PROXIMAL: 5000, P.CFG_DISTAL: 5000},  # no pose at all
    {P.CFG_PROXIMAL: 100000, P.CFG_DISTAL: 5000},
    {P.CFG_PROXIMAL: 5000, P.CFG_DISTAL: 150000, P.CFG_AXIS_SEP: 2000},
    {P.CFG_S1_PULSE_MIN: 1400, P.CFG_S1_PULSE_MAX: 1600},  # tiny servo range
    {P.CFG_S1_PULSE_MIN: 2500, P.CFG_S1_PULSE_MAX: 500},  # swapped range
    {P.CFG_S2_PULSE_MIN: 1500, P.CFG_S2_PULSE_MAX: 1500},  # zero range
    {P.CFG_S1_NEUTRAL: -1800, P.CFG_S2_NEUTRAL: 1800, P.CFG_US_PER_90: 300},
    {P.CFG_S1_DIR: 0, P.CFG_S2_DIR: -1, P.CFG_S1_TRIM: 300, P.CFG_US_PER_90: 2000},
    {P.CFG_AXIS_SEP: -5, P.CFG_DISTAL: 10**9},  # out of key range: clamped to it
]


def check_map_safe(sm):
    out = array("i", [0, 0])
    lim = [sm.pulse_limits_ns(0), sm.pulse_limits_ns(1)]
    for i, v in enumerate(lut_values(sm)):
        assert lim[i % 2][0] <= v <= lim[i % 2][1]
    for pos, depth in list(grid(250, 5)) + [(-50, -5), (9000, 99)]:
        sm.pulses(pos, depth, out)
        assert lim[0][0] <= out[0] <= lim[0][1] and lim[1][0] <= out[1] <= lim[1][1]
        c = sm.contact_from_pulses(out[0], out[1])
        if c is not None:
            assert not (math.isnan(c[0]) or math.isnan(c[1]))
    sm.home(out)
    assert lim[0][0] <= out[0] <= lim[0][1] and lim[1][0] <= out[1] <= lim[1][1]


@pytest.mark.parametrize("cfg", BAD_CONFIGS)
def test_unreachable_configs_are_clamped_safely(cfg):
    sm = fb.ServoMap(cfg)
    check_map_safe(sm)
    if sm.feasible:
        # every clamped node is a genuine feasible pose
        for pos, depth in grid(fb.POS_STEP, 10):
            x, y = target(pos, depth, sm.geom)
            c = sm.clamp(x, y)
            assert sm.solve(c[0], c[1]) is not None
    else:
        assert sm.clamped_nodes == fb.N_POS * fb.N_DEPTH
        assert sm.clamp(0, 45) is None


def test_no_pose_config_parks_servos_mid_range():
    sm = fb.ServoMap(BAD_CONFIGS[2])
    assert not sm.feasible
    out = array("i", [0, 0])
    assert sm.pulses(100, 10, out) == P.FLAG_CLAMPED
    assert list(out) == [1500000, 1500000]


def test_stroke_beyond_reach_is_flagged():
    sm = fb.ServoMap({P.CFG_CONTACT_Y: 200000})
    assert sm.feasible and sm.clamped_nodes == fb.N_POS * fb.N_DEPTH
    assert sm.pulses(3750, 20, array("i", [0, 0])) == P.FLAG_CLAMPED


cfg_values = st.fixed_dictionaries({
    k: st.integers(KEY_RANGE[k][0], KEY_RANGE[k][1])
    for k in (P.CFG_S1_PULSE_MIN, P.CFG_S1_PULSE_MAX, P.CFG_S1_TRIM, P.CFG_S1_DIR, P.CFG_S1_NEUTRAL,
              P.CFG_S2_PULSE_MIN, P.CFG_S2_PULSE_MAX, P.CFG_S2_TRIM, P.CFG_S2_DIR, P.CFG_S2_NEUTRAL,
              P.CFG_AXIS_SEP, P.CFG_PROXIMAL, P.CFG_DISTAL, P.CFG_CONTACT_Y, P.CFG_HOME_POS,
              P.CFG_HOME_LIFT, P.CFG_US_PER_90)
})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=cfg_values)
def test_random_configs_never_give_out_of_range_pulses(cfg):
    check_map_safe(fb.ServoMap(cfg))


@settings(max_examples=200, deadline=None)
@given(x=st.floats(allow_nan=True, allow_infinity=False, width=32),
       y=st.floats(allow_nan=True, allow_infinity=False, width=32))
def test_clamp_any_target_lands_in_workspace(x, y):
    sm = _cached_map(0, 0)
    cx, cy, clamped = sm.clamp(x, y)
    assert sm.solve(cx, cy) is not None
    assert clamped == (sm.solve(x, y) is None)


def test_clamp_keeps_direction_toward_target():
    sm = _cached_map(0, 0)
    cx, cy, clamped = sm.clamp(1000.0, 47.0)  # far along +x
    assert clamped and cx > 37.5
    assert sm.solve(cx + 0.01, cy) is None  # it is on the boundary


# --- calibration ---------------------------------------------------------------------------


def expected_ns(theta_rad, cfg, servo):
    keys = ((P.CFG_S1_PULSE_MIN, P.CFG_S1_PULSE_MAX, P.CFG_S1_TRIM, P.CFG_S1_DIR, P.CFG_S1_NEUTRAL),
            (P.CFG_S2_PULSE_MIN, P.CFG_S2_PULSE_MAX, P.CFG_S2_TRIM, P.CFG_S2_DIR, P.CFG_S2_NEUTRAL))[servo]
    v = [fb.cfg_value(cfg, k) for k in keys]
    us90 = fb.cfg_value(cfg, P.CFG_US_PER_90)
    dev = (math.degrees(theta_rad) * 10 - v[4] + v[2] + 1800) % 3600 - 1800
    us = 1500 + (v[3] if v[3] else 1) * dev * us90 / 900
    return min(max(us, min(v[0], v[1])), max(v[0], v[1])) * 1000


@pytest.mark.parametrize("cfg", [
    {},
    {P.CFG_S1_TRIM: 150, P.CFG_S2_TRIM: -220},
    {P.CFG_S1_DIR: -1, P.CFG_S1_NEUTRAL: 1300},
    {P.CFG_US_PER_90: 800, P.CFG_S2_NEUTRAL: 450},
    {P.CFG_S1_PULSE_MIN: 1000, P.CFG_S1_PULSE_MAX: 2000, P.CFG_S2_PULSE_MIN: 900},
])
def test_pulses_follow_documented_servo_model(cfg):
    sm = fb.ServoMap(cfg)
    for pos, depth in grid(fb.POS_STEP * 3, 10):
        x, y = target(pos, depth)
        exact = sm.solve(x, y)
        if exact is None:
            continue
        th = ik(x, y, sm.geom)
        assert exact[0] == pytest.approx(expected_ns(th[0], cfg, 0), abs=1)
        assert exact[1] == pytest.approx(expected_ns(th[1], cfg, 1), abs=1)
        t1, t2 = sm.angles_from_pulses(*exact)
        assert t1 == pytest.approx(th[0], abs=1e-5) and t2 == pytest.approx(th[1], abs=1e-5)


def test_trim_shifts_pulses_and_keeps_contact():
    base = fb.ServoMap({})
    trim = fb.ServoMap({P.CFG_S1_TRIM: 90, P.CFG_S2_TRIM: -180})
    a, b = array("i", [0, 0]), array("i", [0, 0])
    for pos, depth in grid(375, 10):
        base.pulses(pos, depth * fb.DEPTH_UNIT, a)
        trim.pulses(pos, depth * fb.DEPTH_UNIT, b)
        assert b[0] - a[0] == pytest.approx(100000, abs=2)  # 9 deg at 1000 us / 90 deg
        assert b[1] - a[1] == pytest.approx(-200000, abs=2)
        c = trim.contact_from_pulses(b[0], b[1])
        assert c == pytest.approx((pos / 100, depth / 10), abs=0.1)


def test_trim_cancels_neutral():
    a = fb.ServoMap({})
    b = fb.ServoMap({P.CFG_S1_NEUTRAL: 1500, P.CFG_S1_TRIM: 100, P.CFG_S2_NEUTRAL: 300, P.CFG_S2_TRIM: -100})
    assert lut_values(a) == lut_values(b)


def test_direction_mirrors_pulses_about_1500():
    a = fb.ServoMap({})
    b = fb.ServoMap({P.CFG_S1_DIR: -1, P.CFG_S2_DIR: -1})
    for va, vb in zip(lut_values(a), lut_values(b)):
        assert va + vb == pytest.approx(3000000, abs=1)
    # and the mirrored map still drives the same contact point
    out = array("i", [0, 0])
    b.pulses(1234, 170, out)
    assert b.contact_from_pulses(out[0], out[1]) == pytest.approx((12.34, 1.7), abs=0.1)


def test_direction_zero_means_plus_one():
    assert lut_values(fb.ServoMap({P.CFG_S1_DIR: 0})) == lut_values(fb.ServoMap({P.CFG_S1_DIR: 1}))


def test_narrow_pulse_range_clamps_workspace_not_pulses():
    cfg = {P.CFG_S1_PULSE_MIN: 1000, P.CFG_S1_PULSE_MAX: 1900}
    sm = fb.ServoMap(cfg)
    assert sm.pulse_limits_ns(0) == (1000000, 1900000)
    assert sm.pulse_limits_ns(1) == (500000, 2500000)
    assert 0 < sm.clamped_nodes < fb.N_POS * fb.N_DEPTH
    out = array("i", [0, 0])
    flags = set()
    for pos, depth in grid(125, 10):
        flags.add(sm.pulses(pos, depth * fb.DEPTH_UNIT, out))
        assert 1000000 <= out[0] <= 1900000
    assert flags == {0, P.FLAG_CLAMPED}
    # mid-stroke is still exact
    assert sm.pulses(3750, 200, out) == 0
    assert sm.contact_from_pulses(out[0], out[1]) == pytest.approx((37.5, 2.0), abs=0.1)


def test_swapped_pulse_range_is_sorted():
    sm = fb.ServoMap({P.CFG_S2_PULSE_MIN: 2400, P.CFG_S2_PULSE_MAX: 600})
    assert sm.pulse_limits_ns(1) == (600000, 2400000)


def test_max_step_ns():
    sm = fb.ServoMap({})
    assert sm.max_step_ns(600, 10) == 66666  # 6 deg per 10 ms tick, 1000 us / 90 deg
    assert sm.max_step_ns(900, 10) == 100000
    assert fb.ServoMap({P.CFG_US_PER_90: 500}).max_step_ns(900, 10) == 50000
    assert sm.max_step_ns(10, 0) == 1  # never a zero step that would freeze the servo


# --- MicroPython ----------------------------------------------------------------------------

MP_PRELUDE = """
import math
from array import array
import cohaptics_protocol as P
from recyglide import fivebar as fb
from fw_helpers import ik, lut_checksum
"""


def test_mpy_cross_compiles(tmp_path):
    exe = shutil.which("mpy-cross", path=str(Path(sys.executable).parent))
    assert exe, "mpy-cross missing"
    for march in ("xtensawin", "x64"):  # native hot path: ESP32 and the unix port
        out = tmp_path / ("fivebar-%s.mpy" % march)
        subprocess.run([exe, "-march=" + march, "-o", str(out), str(FIVEBAR)], check=True, capture_output=True)
        assert out.stat().st_size > 0


def test_mp_ik_fk_round_trip(mp):
    res = mp(MP_PRELUDE + """
g = fb.geometry_from_config({})
worst = 0.0
n = 0
for pos in range(0, P.POS_MAX + 1, 25):
    for depth in range(0, P.DEPTH_MAX + 1, 2):
        x, y = fb.stroke_to_xy(pos / 100.0, depth / 10.0, g)
        a = ik(x, y, g)
        p = fb.fk(a[0], a[1], g)
        e = math.sqrt((p[0] - x) ** 2 + (p[1] - y) ** 2)
        if e > worst:
            worst = e
        n += 1
print(n, '%.9f' % worst)
""")
    n, worst = res.split()
    assert int(n) == 301 * 21
    assert float(worst) < 0.01


def test_mp_lut_accuracy_and_clamping(mp):
    res = mp(MP_PRELUDE + """
sm = fb.ServoMap({})
out = array('i', [0, 0])
worst = 0.0
for pos in range(0, P.POS_MAX + 1, 37):
    for depth in range(0, P.DEPTH_MAX + 1, 3):
        sm.pulses(pos, depth * 10, out)  # the table's depth: 0.01 mm
        c = sm.contact_from_pulses(out[0], out[1])
        e = math.sqrt((c[0] - pos / 100.0) ** 2 + (c[1] - depth / 10.0) ** 2)
        if e > worst:
            worst = e
print('%.6f' % worst)
bad = fb.ServoMap({P.CFG_CONTACT_Y: 200000, P.CFG_S1_PULSE_MIN: 1400})
lo1, hi1 = bad.pulse_limits_ns(0)
lo2, hi2 = bad.pulse_limits_ns(1)
ok = True
for pos in (-100, 0, 3000, 7500, 99999):
    for depth in (-1003, 0, 400, 770):
        f = bad.pulses(pos, depth, out)
        ok = ok and f == P.FLAG_CLAMPED and lo1 <= out[0] <= hi1 and lo2 <= out[1] <= hi2
print(ok)
""")
    worst, ok = res.split()
    assert float(worst) < 0.1
    assert ok == "True"


def test_mp_pulses_do_not_allocate(mp):
    res = mp(MP_PRELUDE + """
import micropython

def run(sm, out):
    f = 0
    s = 0
    micropython.heap_lock()
    try:
        for n in range(10000):
            f |= sm.pulses(n - 1000, (n % 50) - 5, out)
            s += out[0] & 0xffff
        sm.home(out)
        s += sm.max_step_ns(600, 10)
    finally:
        micropython.heap_unlock()
    return f, s

out = array('i', [0, 0])
for cfg in ({}, {P.CFG_S1_PULSE_MIN: 1200, P.CFG_S1_PULSE_MAX: 1700},
            {P.CFG_AXIS_SEP: 80000, P.CFG_PROXIMAL: 5000, P.CFG_DISTAL: 5000}):
    print(run(fb.ServoMap(cfg), out)[0])
""")
    assert res.split() == [str(P.FLAG_CLAMPED)] * 3


@pytest.mark.parametrize("cfg", [{}, {P.CFG_S1_PULSE_MIN: 1200, P.CFG_S2_TRIM: 77, P.CFG_HOME_POS: 5000},
                                 {P.CFG_CONTACT_Y: 200000}])
def test_mp_and_cpython_build_identical_luts(mp, cfg):
    res = mp(MP_PRELUDE + "sm = fb.ServoMap(%r)\nprint(lut_checksum(sm), sm.clamped_nodes)\n" % (cfg,))
    sm = fb.ServoMap(cfg)
    assert res.split() == [str(lut_checksum(sm)), str(sm.clamped_nodes)]
