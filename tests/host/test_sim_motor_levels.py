"""The paper's vibration levels reach the motors: with the default start
thresholds (20 %) the emulated RecyGlide (the firmware's own code) drives
one motor at 40 % duty in the near mode and both at 70 % in FDCM, as the
renderer, PROTOCOL.md and the README say (issue 16: they were 52 % / 76 %)."""

import pytest

import cohaptics_protocol as P
from cohaptics.control import Branch, HapticRenderer, RenderConfig
from cohaptics.sim.runner import InProcessDevice


@pytest.mark.parametrize("d,branch,duty", [(0.25, Branch.COLLISION_I, (40, 0)), (0.08, Branch.FDCM, (70, 70)),
                                           (0.35, Branch.POSITION, (0, 0))])
def test_mode_levels_are_the_motor_duty(d, branch, duty):
    dev = InProcessDevice()
    assert dev.emu.device.thr1 == 20 and dev.emu.device.thr2 == 20  # the defaults
    sp = HapticRenderer(RenderConfig()).render(d, branch)
    for seq in range(30):
        dev.send(sp.frame(seq))
        dev.advance(10)
    pc = dev.rendered()
    assert (pc.m1, pc.m2) == duty
    assert not dev.errors
    assert sp.slot == {Branch.COLLISION_I: P.SLOT_NEAR, Branch.FDCM: P.SLOT_CRITICAL,
                       Branch.POSITION: P.SLOT_SLIDE}[branch]
