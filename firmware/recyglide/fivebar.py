# Five-bar kinematics and servo mapping for the RecyGlide contact point.
#
# Frame (mm): origin midway between the two servo axes, x along the forearm,
# y pointing DOWN toward the skin. Servo 1 axis at (-sep/2, 0), servo 2 at
# (+sep/2, 0). Proximal links l1 run from each axis to an elbow, distal links
# l2 from each elbow to the common contact point P below ("inverted" five-bar).
#
# Angle convention: theta_i is the direction of proximal link i, measured from
# +x toward +y (i.e. clockwise as seen with y drawn downwards), so 90 deg
# points straight at the skin. _pose() returns th1 in [0, 2pi) and th2 in
# (-pi, pi]: with the elbows outward each range is then continuous.
#
# Fixed configuration: elbows OUTWARD (for P below the axes, elbow 1 on the
# -x side of the line from axis 1 to P, elbow 2 on the +x side; precisely
# cross(P - B1, E1 - B1) > 0 and cross(P - B2, E2 - B2) < 0) and P strictly
# below the elbow line E1 -> E2 (the assembly mode fk() returns).
# With the default geometry (sep 20, l1 25, l2 50, contact line y = 45) this
# reaches the whole 75 mm stroke x 4 mm depth with 110.3 deg of travel per
# servo (th1 81.3..191.5 deg, th2 -11.5..98.7 deg) and transmission angles
# (angle between proximal and distal link direction at the elbow, 90 deg =
# ideal) of 52.2..116.1 deg. The inward/upper assembly modes either miss the
# workspace or come within a few degrees of a singularity.
#
# Servo model (per servo): pulse_us = 1500 + dir * (theta_ddeg - neutral_ddeg
# + trim_ddeg) * us_per_90deg / 900, clamped to [pulse_min, pulse_max].
# (theta - neutral + trim) is wrapped into [-180, 180) deg. A direction of 0
# in the config is treated as +1; a swapped pulse range is sorted.
#
# All float work happens in ServoMap() (configuration time): it builds a
# lookup table over the contact's whole path (recyglide.grid: the stroke,
# from 10 mm above the contact line to 4 mm past it), solving each point
# once, at once (feeding the watchdog after every row) or in budgeted
# steps (build_step, one per main-loop pass). ServoMap.pulses() is the
# 100 Hz path: integer bilinear interpolation, no allocation.

import math
from array import array

from cohaptics_protocol_core import (
    CONFIG_KEYS,
    POS_MAX,
    DEPTH_MAX,
    FLAG_CLAMPED,
    CFG_S1_PULSE_MIN,
    CFG_S1_PULSE_MAX,
    CFG_S1_TRIM,
    CFG_S1_DIR,
    CFG_S1_NEUTRAL,
    CFG_S2_PULSE_MIN,
    CFG_S2_PULSE_MAX,
    CFG_S2_TRIM,
    CFG_S2_DIR,
    CFG_S2_NEUTRAL,
    CFG_AXIS_SEP,
    CFG_PROXIMAL,
    CFG_DISTAL,
    CFG_CONTACT_Y,
    CFG_HOME_POS,
    CFG_HOME_LIFT,
    CFG_US_PER_90,
)
from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in

const = micropython.const

# The LUT grid (POS_STEP, DEPTH_STEP, N_POS, N_DEPTH): recyglide.grid,
# shared with the viper kernel (recyglide.fast).
from recyglide.grid import DEPTH_BOTTOM, DEPTH_STEP, DEPTH_TOP, DEPTH_UNIT, N_DEPTH, N_POS, POS_STEP  # noqa: E402,F401

DEPTH_SPAN = DEPTH_BOTTOM - DEPTH_TOP  # the grid's depth range, 0.01 mm

# Keep away from singular poses: each elbow must not be within MIN_MU of
# fully stretched or folded, and the two distal links must meet at P at an
# angle within [MIN_GAMMA, 180 - MIN_GAMMA] (else FK is ill-conditioned).
MIN_MU_DEG = 15.0
MIN_GAMMA_DEG = 15.0

_BISECT = const(30)  # clamp search: 2**-30 of the anchor-target distance
_ANCHOR_GRID = const(32)  # joint-space samples per servo when hunting an anchor
_TWO_PI = 2.0 * math.pi
_HALF_STROKE = POS_MAX / 200.0  # mm; stroke position p maps to x = p - this


class Geometry:
    """Linkage dimensions in mm (floats)."""

    def __init__(self, sep, l1, l2, contact_y):
        self.sep = float(sep)
        self.l1 = float(l1)
        self.l2 = float(l2)
        self.contact_y = float(contact_y)

    def __repr__(self):
        return "Geometry(%r, %r, %r, %r)" % (self.sep, self.l1, self.l2, self.contact_y)


_DEFAULTS = {}
_RANGES = {}
for _k in CONFIG_KEYS:
    _DEFAULTS[_k[0]] = _k[4]
    _RANGES[_k[0]] = (_k[2], _k[3])


def cfg_value(cfg, key):
    """Config value for key: default if missing, clamped to the key's range."""
    v = cfg.get(key, _DEFAULTS[key]) if cfg is not None else _DEFAULTS[key]
    lo, hi = _RANGES[key]
    v = int(v)
    return lo if v < lo else hi if v > hi else v


def geometry_from_config(cfg):
    return Geometry(
        cfg_value(cfg, CFG_AXIS_SEP) / 1000.0,
        cfg_value(cfg, CFG_PROXIMAL) / 1000.0,
        cfg_value(cfg, CFG_DISTAL) / 1000.0,
        cfg_value(cfg, CFG_CONTACT_Y) / 1000.0,
    )


def stroke_to_xy(pos_mm, depth_mm, geom):
    """Setpoint (stroke position, depth) in mm -> linkage frame (x, y) mm."""
    return pos_mm - _HALF_STROKE, geom.contact_y + depth_mm


def xy_to_stroke(x, y, geom):
    return x + _HALF_STROKE, y - geom.contact_y


def _setpoint_units(x, y, geom):
    # Linkage point (mm) -> (position 0.01 mm, depth 0.1 mm) inside the box.
    p, d = xy_to_stroke(x, y, geom)
    p = int(math.floor(p * 100.0 + 0.5))
    d = int(math.floor(d * 10.0 + 0.5))
    p = 0 if p < 0 else POS_MAX if p > POS_MAX else p
    return p, 0 if d < 0 else DEPTH_MAX if d > DEPTH_MAX else d


def _acos(c):
    # Rounding can push a cosine just past +-1; acos would raise.
    return math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)


def _elbow(bx, x, y, l1, l2, side):
    # Elbow of the leg on axis (bx, 0) reaching P; side +1 puts it on the -x
    # side of the axis->P line (outward for servo 1), -1 on the +x side.
    dx = x - bx
    r2 = dx * dx + y * y
    if not (r2 > 0.0):  # also rejects NaN
        return None
    r = math.sqrt(r2)
    if r > l1 + l2 or r < abs(l1 - l2):
        return None
    a = (l1 * l1 - l2 * l2 + r2) / (2.0 * r)
    h2 = l1 * l1 - a * a
    h = math.sqrt(h2) if h2 > 0.0 else 0.0
    ux = dx / r
    uy = y / r
    return bx + a * ux - side * h * uy, a * uy + side * h * ux


def _pose(x, y, geom):
    # (th1, th2, e1x, e1y, e2x, e2y) in the fixed configuration, or None.
    b = 0.5 * geom.sep
    e1 = _elbow(-b, x, y, geom.l1, geom.l2, 1.0)
    e2 = _elbow(b, x, y, geom.l1, geom.l2, -1.0)
    if e1 is None or e2 is None:
        return None
    ex = e2[0] - e1[0]
    ey = e2[1] - e1[1]
    if not (ex * ex + ey * ey > 1e-12):
        return None  # coincident elbows: a singularity fk() cannot resolve
    # P must lie strictly below the elbow line (the mode fk() returns).
    cross = ex * (y - e1[1]) - ey * (x - e1[0])
    if not (cross > 0.0):
        return None
    th1 = math.atan2(e1[1], e1[0] + b)
    if th1 < 0.0:
        th1 += _TWO_PI
    th2 = math.atan2(e2[1], e2[0] - b)
    return th1, th2, e1[0], e1[1], e2[0], e2[1]


def fk(th1, th2, geom):
    """Proximal angles (rad) -> contact point (x, y) mm in the fixed
    configuration (P on the skin side of the elbow line), or None."""
    b = 0.5 * geom.sep
    l1 = geom.l1
    e1x = -b + l1 * math.cos(th1)
    e1y = l1 * math.sin(th1)
    e2x = b + l1 * math.cos(th2)
    e2y = l1 * math.sin(th2)
    dx = e2x - e1x
    dy = e2y - e1y
    d2 = dx * dx + dy * dy
    if not (d2 > 1e-12):
        return None
    d = math.sqrt(d2)
    h2 = geom.l2 * geom.l2 - 0.25 * d2
    if h2 < 0.0:
        return None
    h = math.sqrt(h2) / d
    # Midpoint plus h along (-dy, dx): +y when E1 -> E2 points along +x.
    return 0.5 * (e1x + e2x) - h * dy, 0.5 * (e1y + e2y) + h * dx


def transmission_angles(x, y, geom):
    """(mu1, mu2, gamma) in rad for contact point (x, y), or None.
    mu_i: angle between proximal and distal link direction at elbow i
    (0 = stretched, pi = folded, pi/2 ideal). gamma: angle at P between the
    two distal links (0 or pi = direct-kinematics singularity)."""
    p = _pose(x, y, geom)
    return None if p is None else _angles(p, x, y, geom)


def _angles(p, x, y, geom):
    # transmission_angles() from a pose _pose() already returned.
    b = 0.5 * geom.sep
    l1 = geom.l1
    l2 = geom.l2
    e1x, e1y, e2x, e2y = p[2], p[3], p[4], p[5]
    mu1 = _acos(((e1x + b) * (x - e1x) + e1y * (y - e1y)) / (l1 * l2))
    mu2 = _acos(((e2x - b) * (x - e2x) + e2y * (y - e2y)) / (l1 * l2))
    gamma = _acos(((e1x - x) * (e2x - x) + (e1y - y) * (e2y - y)) / (l2 * l2))
    return mu1, mu2, gamma


class _Servo:
    # Calibration of one servo; float helpers used at configuration time.
    def __init__(self, pmin_us, pmax_us, trim, direction, neutral, us90):
        if pmin_us > pmax_us:
            pmin_us, pmax_us = pmax_us, pmin_us
        self.lo_ns = pmin_us * 1000
        self.hi_ns = pmax_us * 1000
        self.trim = trim
        self.dir = -1 if direction < 0 else 1
        self.neutral = neutral
        self.us90 = us90

    def raw_ns(self, th):
        # Unclamped pulse (float ns) for link angle th (rad).
        dev = math.degrees(th) * 10.0 - self.neutral + self.trim
        dev = (dev + 1800.0) % 3600.0 - 1800.0
        return 1500000.0 + self.dir * dev * self.us90 * 1000.0 / 900.0

    def ns(self, th):
        v = self.raw_ns(th)
        v = int(math.floor(v + 0.5))
        return self.lo_ns if v < self.lo_ns else self.hi_ns if v > self.hi_ns else v

    def angle(self, p_ns):
        # Inverse of the servo model (rad); clamped pulses are taken as is.
        ddeg = self.neutral - self.trim + self.dir * (p_ns - 1500000.0) * 900.0 / (self.us90 * 1000.0)
        return math.radians(ddeg / 10.0)


class ServoMap:
    """Setpoint -> servo pulses for one configuration.

    cfg: dict CFG_* key id -> int (missing keys take their defaults, values
    are clamped to the key ranges). Building is float work; pulses() and
    home() are the allocation-free hot path. Servo index i: 0 = servo 1
    (axis at -x), 1 = servo 2; out[i] receives that servo's pulse in ns.

    The table spans the contact's whole path (recyglide.grid): the stroke
    from DEPTH_TOP (10 mm above the contact line, the largest home lift)
    to 4 mm past it, so home and every retreat are table points too.

    build=True builds the whole table now; feed (the hardware watchdog's
    feed) is called after every row: one row is at most N_DEPTH clamp
    searches or _ANCHOR_GRID + 1 anchor samples. build=False leaves it to
    build_step(), which the device calls once per main-loop pass so that a
    rebuild never stalls the loop and its links (issue 22 §3). `work`
    counts the inverse-kinematics solves done, the build's unit of cost."""

    def __init__(self, cfg=None, feed=None, build=True):
        self.geom = geometry_from_config(cfg)
        us90 = cfg_value(cfg, CFG_US_PER_90)
        self.us90 = us90
        self.s1 = _Servo(
            cfg_value(cfg, CFG_S1_PULSE_MIN),
            cfg_value(cfg, CFG_S1_PULSE_MAX),
            cfg_value(cfg, CFG_S1_TRIM),
            cfg_value(cfg, CFG_S1_DIR),
            cfg_value(cfg, CFG_S1_NEUTRAL),
            us90,
        )
        self.s2 = _Servo(
            cfg_value(cfg, CFG_S2_PULSE_MIN),
            cfg_value(cfg, CFG_S2_PULSE_MAX),
            cfg_value(cfg, CFG_S2_TRIM),
            cfg_value(cfg, CFG_S2_DIR),
            cfg_value(cfg, CFG_S2_NEUTRAL),
            us90,
        )
        self._cos_mu = math.cos(math.radians(MIN_MU_DEG))
        self._cos_gamma = math.cos(math.radians(MIN_GAMMA_DEG))
        # Home: the contact lifted home_lift_um above the line at home_pos.
        self.home_pos = cfg_value(cfg, CFG_HOME_POS)
        self.home_depth = -(cfg_value(cfg, CFG_HOME_LIFT) // 10)
        self.work = 0
        self.anchor = None
        self.feasible = False
        # Nodes interleaved: lut[2 * (i * N_DEPTH + j) + s], s = servo index.
        self._lut = array("i", [0] * (2 * N_POS * N_DEPTH))
        # The contact each node's pulses command after clamping, the same
        # layout: position (0.01 mm), depth (0.1 mm, 0 when lifted). STATUS
        # reports it.
        self._at = array("i", [0] * (2 * N_POS * N_DEPTH))
        self._k = 0  # cell of the last pulses() call, for contact()
        self._fp = 0
        self._fd = 0
        self._node_clamped = bytearray(N_POS * N_DEPTH)
        self.clamped_nodes = 0
        # Per cell: 1 if any corner node was clamped (flag for pulses()).
        self._cell_clamped = bytearray((N_POS - 1) * (N_DEPTH - 1))
        self.home_clamped = False
        self.built = False
        self._next = -1  # the build's cursor: -1 the anchor's centre, then anchor rows, then nodes
        self._anchor_row = 0
        self._anchor_d = 0.0
        if build:
            while not self.build_step(None, feed):
                pass

    # --- the build, in steps -----------------------------------------------------
    def build_step(self, budget=None, feed=None):
        """Advance the build; returns True once the table is complete.
        budget: start no new node or anchor row once `budget` more solves
        were done (one node costs at most _BISECT + 2 solves, an anchor row
        2 * (_ANCHOR_GRID + 1)); None: one row of the table (feed called)."""
        if self.built:
            return True
        stop = self.work + (budget if budget is not None else 1 << 28)
        row_end = -1
        while self.work < stop:
            if self._next < 0:
                self._anchor_step()
                if feed is not None:
                    feed()
                if budget is None:
                    return False
                continue
            if row_end < 0:
                row_end = self._next + N_DEPTH - self._next % N_DEPTH
            self._node(self._next)
            self._next += 1
            if self._next >= N_POS * N_DEPTH:
                self._finish()
                if feed is not None:
                    feed()
                return True
            if self._next == row_end:
                if feed is not None:
                    feed()
                if budget is None:
                    return False
                row_end = -1
        return False

    def _anchor_step(self):
        # The clamp's anchor: the setpoint box centre when feasible, else the
        # feasible FK point nearest it over the servo-limited joint box,
        # sampled one joint-space row per step.
        g = self.geom
        cx, cy = stroke_to_xy(_HALF_STROKE, DEPTH_MAX / 20.0, g)
        n = _ANCHOR_GRID
        if self._anchor_row == 0 and self.anchor is None and self.solve(cx, cy) is not None:
            self.anchor = (cx, cy)
            self._anchor_row = n + 1
        if self._anchor_row <= n:
            a1 = self.s1.angle(self.s1.lo_ns)
            b1 = self.s1.angle(self.s1.hi_ns)
            a2 = self.s2.angle(self.s2.lo_ns)
            b2 = self.s2.angle(self.s2.hi_ns)
            t1 = a1 + (b1 - a1) * self._anchor_row / n
            for j in range(n + 1):
                self.work += 1
                p = fk(t1, a2 + (b2 - a2) * j / n, g)
                if p is None or self.solve(p[0], p[1]) is None:
                    continue
                d = (p[0] - cx) ** 2 + (p[1] - cy) ** 2
                if self.anchor is None or d < self._anchor_d:
                    self.anchor = p
                    self._anchor_d = d
            self._anchor_row += 1
        if self._anchor_row > n:
            self.feasible = self.anchor is not None
            self._next = 0

    def _node(self, k):
        i = k // N_DEPTH
        j = k - i * N_DEPTH
        g = self.geom
        p1, p2, c, cx, cy = self.solve_point(i * POS_STEP, DEPTH_TOP + j * DEPTH_STEP)
        lut = self._lut
        at = self._at
        lut[2 * k] = p1
        lut[2 * k + 1] = p2
        at[2 * k], at[2 * k + 1] = _setpoint_units(cx, cy, g)
        if c:
            self._node_clamped[k] = 1
            self.clamped_nodes += 1

    def solve_point(self, pos, depth):
        """(p1_ns, p2_ns, clamped, x, y) for the contact at pos, depth (0.01
        mm, depth < 0 lifted), as the table's nodes are solved. A lifted
        point the servos cannot reach is clamped straight down towards the
        line (when its line point is reachable), so the lifted path keeps
        its position and never dips below the line; others towards the
        anchor."""
        g = self.geom
        x, y = stroke_to_xy(pos / 100.0, depth / 100.0, g)
        anchor = None
        if depth < 0 and self.solve(x, y) is None and self.solve(x, g.contact_y) is not None:
            anchor = (x, g.contact_y)
        return self._solve_clamped(x, y, anchor)

    def _finish(self):
        nc = self._node_clamped
        cc = self._cell_clamped
        for i in range(N_POS - 1):
            for j in range(N_DEPTH - 1):
                k = i * N_DEPTH + j
                if nc[k] | nc[k + 1] | nc[k + N_DEPTH] | nc[k + N_DEPTH + 1]:
                    cc[i * (N_DEPTH - 1) + j] = 1
        self.built = True
        out = array("i", [0, 0])
        self.home_clamped = self.pulses(self.home_pos, self.home_depth, out) != 0

    # --- configuration-time float helpers ------------------------------------
    def solve(self, x, y):
        """Exact pulses (p1_ns, p2_ns) for target (x, y) mm if it lies in the
        reachable, servo-limited, non-singular workspace, else None."""
        self.work += 1
        p = _pose(x, y, self.geom)
        if p is None:
            return None
        tm = _angles(p, x, y, self.geom)  # the pose once, not again inside transmission_angles
        cm = self._cos_mu
        cgm = self._cos_gamma
        if not (-cm <= math.cos(tm[0]) <= cm and -cm <= math.cos(tm[1]) <= cm):
            return None
        if not (-cgm <= math.cos(tm[2]) <= cgm):
            return None
        s1 = self.s1
        s2 = self.s2
        r1 = s1.raw_ns(p[0])
        r2 = s2.raw_ns(p[1])
        if not (s1.lo_ns <= r1 <= s1.hi_ns and s2.lo_ns <= r2 <= s2.hi_ns):
            return None
        return s1.ns(p[0]), s2.ns(p[1])

    def clamp(self, x, y):
        """Move target (x, y) mm into the workspace: unchanged if feasible,
        else the last feasible point on the segment from the anchor (the
        setpoint box centre when feasible) toward the target.
        Returns (x, y, clamped) or None if no pose is feasible at all."""
        if self.solve(x, y) is not None:
            return x, y, False
        c = self._bisect(x, y)
        return None if c is None else (c[0], c[1], True)

    def _bisect(self, x, y, a=None):
        # (x, y, pulses) of the last feasible point from the anchor a (the
        # map's anchor by default) toward an infeasible target, or None
        # without an anchor. pulses is that point's solve() (the same float
        # expression, so the same point), or None if no step was feasible:
        # the caller solves it then.
        if a is None:
            a = self.anchor
        if a is None:
            return None
        ax, ay = a
        if not (x == x and y == y):  # NaN target: fall back to the anchor
            return ax, ay, None
        lo = 0.0
        hi = 1.0
        best = None
        for _ in range(_BISECT):
            t = 0.5 * (lo + hi)
            q = self.solve(ax + t * (x - ax), ay + t * (y - ay))
            if q is not None:
                lo = t
                best = q
            else:
                hi = t
        return ax + lo * (x - ax), ay + lo * (y - ay), best

    def _solve_clamped(self, x, y, anchor=None):
        # (p1_ns, p2_ns, clamped, x, y): pulses and the point they reach.
        # Each point is solved once (the table build is boot-time work).
        p = self.solve(x, y)
        if p is not None:
            return p[0], p[1], False, x, y
        c = self._bisect(x, y, anchor)
        if c is None:
            # Nothing reachable: park both servos mid-range, never out of range.
            s1 = self.s1
            s2 = self.s2
            return (s1.lo_ns + s1.hi_ns) // 2, (s2.lo_ns + s2.hi_ns) // 2, True, x, y
        cx, cy, q = c
        if q is None:
            q = self.solve(cx, cy)
        return q[0], q[1], True, cx, cy

    def line_reachable(self, stroke=POS_MAX):
        """True if every grid node on the contact line (depth 0) from 0 to
        stroke (0.01 mm) is reached without clamping: the linkage closes
        where it must touch the skin."""
        g = self.geom
        i = 0
        while i * POS_STEP <= stroke:
            x, y = stroke_to_xy(i * POS_STEP / 100.0, 0.0, g)
            if self.solve(x, y) is None:
                return False
            i += 1
        x, y = stroke_to_xy(stroke / 100.0, 0.0, g)
        return self.solve(x, y) is not None

    def angles_from_pulses(self, p1_ns, p2_ns):
        """Pulses (ns) -> proximal link angles (th1, th2) rad, linkage frame."""
        return self.s1.angle(p1_ns), self.s2.angle(p2_ns)

    def contact_from_pulses(self, p1_ns, p2_ns):
        """Pulses (ns) -> (pos_mm, depth_mm) via FK, or None."""
        t1, t2 = self.angles_from_pulses(p1_ns, p2_ns)
        p = fk(t1, t2, self.geom)
        if p is None:
            return None
        return xy_to_stroke(p[0], p[1], self.geom)

    def pulse_limits_ns(self, i):
        """(min_ns, max_ns) of servo i (0 = servo 1, 1 = servo 2)."""
        s = self.s2 if i else self.s1
        return s.lo_ns, s.hi_ns

    def max_step_ns(self, slew_deg_s, dt_ms):
        """Largest pulse change per tick (ns) for a slew limit in deg/s and a
        tick of dt_ms; the same for both servos (shared us_per_90deg).
        Allocation-free for key-range inputs; at least 1."""
        v = slew_deg_s * dt_ms * self.us90 // 90  # deg/s*ms*us/deg/1000*1000
        return v if v > 0 else 1

    # --- hot path: integers only, no allocation -------------------------------
    @micropython.native
    def home(self, out):
        """Home's pulses (the contact lifted home_lift_um at home_pos)."""
        self.pulses(self.home_pos, self.home_depth, out)

    @micropython.native
    def home_contact(self, at):
        """Where home puts the contact: at[0] position, at[1] depth 0 (lifted)."""
        at[0] = self.home_pos
        at[1] = 0

    @micropython.native
    def contact(self, at):
        """The contact the last pulses() call commands, after clamping:
        at[0] position (0.01 mm), at[1] depth (0.1 mm). No allocation."""
        lut = self._at
        fp = self._fp
        fd = self._fd
        k = self._k
        k2 = k + (N_DEPTH << 1)
        for s in range(2):
            a = lut[k + s]
            a = a + (lut[k2 + s] - a) * fp // POS_STEP
            b = lut[k + 2 + s]
            b = b + (lut[k2 + 2 + s] - b) * fp // POS_STEP
            at[s] = a + (b - a) * fd // DEPTH_STEP

    @micropython.native
    def pulses(self, pos, depth, out):
        """Write servo pulses (ns) for the contact at pos and depth (both
        0.01 mm; depth < 0 is above the contact line, down to DEPTH_TOP)
        into out[0], out[1]. Out-of-range inputs are clamped. Returns
        FLAG_CLAMPED if the input or the workspace clamped, else 0."""
        flag = 0
        if pos < 0:
            pos = 0
            flag = FLAG_CLAMPED
        elif pos > POS_MAX:
            pos = POS_MAX
            flag = FLAG_CLAMPED
        depth -= DEPTH_TOP  # the grid's rows count from the top
        if depth < 0:
            depth = 0
            flag = FLAG_CLAMPED
        elif depth > DEPTH_SPAN:
            depth = DEPTH_SPAN
            flag = FLAG_CLAMPED
        i = pos // POS_STEP
        if i > N_POS - 2:
            i = N_POS - 2
        fp = pos - i * POS_STEP
        j = depth // DEPTH_STEP
        if j > N_DEPTH - 2:
            j = N_DEPTH - 2
        fd = depth - j * DEPTH_STEP
        if self._cell_clamped[i * (N_DEPTH - 1) + j]:
            flag = FLAG_CLAMPED
        lut = self._lut
        k = (i * N_DEPTH + j) << 1
        k2 = k + (N_DEPTH << 1)  # next position node
        self._k = k
        self._fp = fp
        self._fd = fd
        a = lut[k]
        a = a + (lut[k2] - a) * fp // POS_STEP
        b = lut[k + 2]
        b = b + (lut[k2 + 2] - b) * fp // POS_STEP
        out[0] = a + (b - a) * fd // DEPTH_STEP
        a = lut[k + 1]
        a = a + (lut[k2 + 1] - a) * fp // POS_STEP
        b = lut[k + 3]
        b = b + (lut[k2 + 3] - b) * fp // POS_STEP
        out[1] = a + (b - a) * fd // DEPTH_STEP
        return flag

    plain_pulses = pulses  # the twin of recyglide.fast.pulses (bound below where viper compiles)


# Where the port compiles viper (recyglide.fast), ServoMap.pulses is the
# viper kernel; ServoMap.plain_pulses keeps the twin (tests compare them).
try:
    from recyglide.fast import pulses as _fast_pulses

    ServoMap.pulses = _fast_pulses
except (ImportError, SyntaxError):  # CPython, or a port without a native emitter
    pass
