"""One rate for the host (issue 25): set cohaptics.timing's RATE_HZ to 125 Hz
and every host loop runs at 8 ms: the live loop, the simulator (its trace,
the emulated device's clock), the MCAP recording, the cell's nodes (robot,
tracker, haptics, recorder) and the node CLI's default. The probe runs in a
fresh interpreter, so the rate is set before anything reads it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = Path(__file__).with_name("rate_probe.py")


def _periods(rate_hz: float) -> dict:
    p = subprocess.run([sys.executable, str(PROBE), str(rate_hz)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_every_host_loop_follows_the_one_rate_at_125_hz():
    found = _periods(125.0)
    loops = {"live", "simulator", "recorder (MCAP)", "cell robot node", "cell tracker node", "cell haptics node",
             "cell recorder node", "cohaptics node --rate default"}
    assert loops <= {k.split(":")[0] for k in found}, sorted(found)
    wrong = {k: v for k, v in found.items() if not v or any(x != pytest.approx(0.008, abs=1e-12) for x in v)}
    assert not wrong, "these loops do not follow cohaptics.timing.RATE_HZ: %s" % wrong


def test_the_firmware_keeps_its_own_period_and_agrees_at_the_default():
    """The firmware's PERIOD_MS is its own constant (not the host's); at the
    default rate the two agree (test_live.test_one_control_period_on_each_side)."""
    from recyglide.app import PERIOD_MS

    from cohaptics.timing import PERIOD_S

    assert PERIOD_S * 1000.0 == PERIOD_MS
