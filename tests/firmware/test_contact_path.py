"""The contact's whole path stays inside the envelope (issue 22 §1).

At every 10 ms tick the forward kinematics of the pulses the firmware
commands is taken in the frame of the config in force at that tick
(tests/mp/contact_path.py), through the moves of the issue's table, and
through random sequences of allowed setpoints and every transition that
moves the servos (STOP, the link watchdog, config changes of contact_y,
trims, pulse ranges, home position and lift, speeds, a reboot), under
CPython and the MicroPython unix port. Bounds: the depth cap + 0.3 mm past
the contact line, inside the stroke (within the table's interpolation,
STROKE_TOL), no servo faster than its limit, and every run still reaches a
final setpoint. tools/soak_contact_path.py runs the same for 100k+ moves.
"""

import sys

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cohaptics_protocol as P
from conftest import ROOT, run_micropython

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import contact_path as C  # noqa: E402

CAP_MM = P.DEPTH_MAX / 10.0  # the default envelope's depth cap
DEPTH_TOL = 0.3  # mm past the cap the issue allows
STROKE_TOL = 0.05  # mm: the table's bilinear interpolation (~0.01 mm), with room
# Deepest point past the contact line of each move of the table,
# measured with this probe on the code before issue 22 (default config).
BEFORE = {"watchdog": 15.95, "stop": 15.95, "setpoint_75_4_to_0_0": 15.95, "setpoint_0_0_to_75_4": 12.37,
          "setpoint_0_4_to_75_0": 15.95, "slew_3000": 15.55}


def _within(deepest, outside, overspeed, off):
    assert deepest <= CAP_MM + DEPTH_TOL, "%.3f mm past the contact line" % deepest
    assert outside <= STROKE_TOL, "%.3f mm outside the stroke" % outside
    assert overspeed <= 1.0 + 1e-9, "a servo stepped %.3f x its limit" % overspeed
    assert off <= 0.1, "the final setpoint was missed by %.3f mm" % off


# --- the six moves of the table ---------------------------------------------


def test_link_watchdog_from_75_4_lifts_before_travelling():
    assert C.named_move("watchdog") <= CAP_MM + DEPTH_TOL


def test_stop_from_75_4_lifts_before_travelling():
    assert C.named_move("stop") <= CAP_MM + DEPTH_TOL


def test_setpoint_75_4_to_0_0_stays_on_the_segment():
    assert C.named_move("setpoint_75_4_to_0_0") <= CAP_MM + DEPTH_TOL


def test_setpoint_0_0_to_75_4_stays_on_the_segment():
    assert C.named_move("setpoint_0_0_to_75_4") <= CAP_MM + DEPTH_TOL


def test_setpoint_0_4_to_75_0_stays_on_the_segment():
    assert C.named_move("setpoint_0_4_to_75_0") <= CAP_MM + DEPTH_TOL


def test_fastest_slew_75_4_to_0_0_stays_on_the_segment():
    assert C.named_move("slew_3000") <= CAP_MM + DEPTH_TOL


def test_the_probe_sees_the_dip_of_per_joint_slew(monkeypatch):
    # A check that can fail: the old motion (each servo slewed on its own
    # towards its target) dips as the issue measured, and the probe says so.
    from recyglide import device

    def per_joint(self, dt):
        step = self.joint_ns_ms * dt
        for i in range(2):
            p, t = self.pulse[i], self.target[i]
            self.pulse[i] = p + step if t > p + step else p - step if t < p - step else t

    monkeypatch.setattr(device.Device, "_move", per_joint)
    assert C.named_move("stop") > 10.0
    assert C.named_move("setpoint_0_0_to_75_4") > 10.0


def test_named_moves_identical_under_micropython():
    out = run_micropython("import contact_path as C\nprint([round(C.named_move(n), 3) for n in C.NAMED])")
    assert out.strip() == str([round(C.named_move(n), 3) for n in C.NAMED])


# --- random sequences of every transition ---------------------------------------------

_setpoint = st.tuples(st.just("sp"), st.integers(0, P.POS_MAX), st.integers(0, P.DEPTH_MAX), st.integers(1, 80))
_config = st.sampled_from(C.CONFIG_RANGES).flatmap(
    lambda r: st.tuples(st.just("cfg"), st.just(r[0]), st.integers(r[1], r[2]), st.integers(1, 80)))
_action = st.one_of(_setpoint, _setpoint, _setpoint, st.tuples(st.just("stop"), st.integers(1, 80)),
                    st.just(("silent",)), _config, st.just(("reboot",)))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions=st.lists(_action, min_size=1, max_size=40))
def test_every_tick_of_random_moves_stays_inside_the_envelope(actions):
    p = C.run_actions(actions)
    off = C.arrival(p)
    _within(p.deepest, p.outside, p.overspeed, off)


SEEDS = (1, 2)
MP_SEED = 1
N_MOVES = 400
_RUNS = {}


def _cpython_run(seed):
    if seed not in _RUNS:
        _RUNS[seed] = C.random_run(seed, N_MOVES)
    return _RUNS[seed]


@pytest.mark.parametrize("seed", SEEDS)
def test_seeded_random_moves_cpython(seed):
    deepest, outside, overspeed, off, ticks, moves = _cpython_run(seed)
    _within(deepest, outside, overspeed, off)
    assert moves >= N_MOVES and ticks > 10 * N_MOVES


def test_seeded_random_moves_micropython_same_as_cpython():
    out = run_micropython("import contact_path as C\nprint(C.random_run(%d, %d))" % (MP_SEED, N_MOVES), timeout=600)
    row = eval(out.strip())  # a tuple of numbers the port printed
    _within(*row[:4])
    assert row == pytest.approx(_cpython_run(MP_SEED), abs=1e-6)


def test_soak_tool_runs_and_reports():
    import subprocess

    out = subprocess.run([sys.executable, str(ROOT / "tools" / "soak_contact_path.py"), "--moves", "40", "--per-run",
                          "40"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1].startswith("PASS: ")
