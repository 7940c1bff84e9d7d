# The servo lookup table's grid over the contact's whole path, defined once
# for fivebar (which builds and reads the table) and recyglide.fast (its
# viper reader), so neither imports the other.
#
# Both axes in 0.01 mm: position 0..POS_MAX along the stroke, depth from
# DEPTH_TOP (the largest home_lift_um, 10 mm above the contact line) to
# DEPTH_BOTTOM (the protocol's deepest setpoint, 4 mm past it). Negative
# depths are the lifted path (home, retreat); a setpoint's depth (0.1 mm
# units) is DEPTH_UNIT of these.
#
# LUT grid step: 1.25 mm along the stroke, 1 mm in depth (61 x 15 nodes).
# Bilinear error with the default geometry is ~0.01 mm at the contact.
# Hot-path products are |node difference| * step <= 2.2e6 ns * 125 < 2**30
# for ANY config, since every node lies inside the 400..2600 us key range.

from cohaptics_protocol_core import CFG_HOME_LIFT, CONFIG_BY_KEY, DEPTH_MAX, POS_MAX
from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in

const = micropython.const

DEPTH_UNIT = const(10)  # a setpoint's 0.1 mm in the grid's 0.01 mm
POS_STEP = const(125)  # 0.01 mm units
DEPTH_STEP = const(100)  # 0.01 mm units
DEPTH_TOP = -(CONFIG_BY_KEY[CFG_HOME_LIFT][3] // 10)  # home_lift_um's maximum, in 0.01 mm above the line
DEPTH_BOTTOM = DEPTH_MAX * DEPTH_UNIT
N_POS = (POS_MAX + POS_STEP - 1) // POS_STEP + 1
N_DEPTH = (DEPTH_BOTTOM - DEPTH_TOP + DEPTH_STEP - 1) // DEPTH_STEP + 1
