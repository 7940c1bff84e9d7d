"""Haptic renderer: robot-hand distance and controller mode -> RecyGlide setpoint.

Distance: the rendering window ``[window_near, window_far]`` maps linearly
onto the contact stroke, ``d >= window_far`` -> 0 mm (no cue) and
``d <= window_near`` -> the full 75 mm (experiments 2 and 3: 0.40 -> 0.20 m).
Beyond the window there is no cue at all: contact at rest (position 0, rest
depth) and slot SLIDE, i.e. motors off, whatever the mode.

Mode (design section 2, paper section "Haptic Display"):

=================  =======================  ==========================
controller branch  distance (mode = None)   vibration slot
=================  =======================  ==========================
position           d > d_AT                 SLOT_SLIDE (slide only)
collision I / II   d_ACT < d <= d_AT        SLOT_NEAR (one motor 40 %)
fdcm               d <= d_ACT               SLOT_CRITICAL (both 70 %)
protective_stop    d unknown                ``protective_slot`` alert
=================  =======================  ==========================

Passing the controller's branch (rather than letting the renderer compare d
with the thresholds) keeps the display consistent with the FDCM hysteresis.
A protective stop (tracking invalid) is *not* rendered as "far away": the
contact stays where it was and the protective alert plays.

Experiment 1: ``RenderConfig.experiment1(d_sr)`` renders ``[0, d_SR]`` onto
the full stroke, slide only, no feedback when ``d > d_SR``; the four ranges
of the paper are :data:`EXPERIMENT1_RANGES`.

Many displays (one per tracked point): :class:`HapticRenderers` renders n
of them and packs their n SETPOINT frames in one vectorised pass, with
exactly the setpoints and frames of n single renderers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

import cohaptics_protocol as proto

from cohaptics.errors import ConfigError
from cohaptics.params import DictParams

from .apf import Branch

__all__ = ["RenderConfig", "Setpoint", "HapticRenderer", "HapticRenderers", "EXPERIMENT1_RANGES"]

EXPERIMENT1_RANGES = (0.05, 0.10, 0.15, 0.20)  # d_SR of cases 1..4, m

STROKE_MM = proto.POS_MAX / 100.0  # 75 mm
DEPTH_MAX_MM = proto.DEPTH_MAX / 10.0  # 4 mm

_BRANCH_SLOT = {
    Branch.POSITION: proto.SLOT_SLIDE,
    Branch.COLLISION_I: proto.SLOT_NEAR,
    Branch.COLLISION_II: proto.SLOT_NEAR,
    Branch.FDCM: proto.SLOT_CRITICAL,
}

# The distance -> mode rule, when the controller gives no mode: the first
# threshold (a RenderConfig field) the distance is within, innermost first;
# beyond them all, POSITION. The scalar and the vectorised renderer both
# read this table (mode_of_distance, slots_of_distances).
_DISTANCE_MODES = (("d_act", Branch.FDCM), ("d_at", Branch.COLLISION_I))


def mode_of_distance(config: "RenderConfig", d: float) -> Branch:
    """The display mode distance ``d`` (m) implies (_DISTANCE_MODES)."""
    for name, branch in _DISTANCE_MODES:
        if d <= getattr(config, name):
            return branch
    return Branch.POSITION


def slots_of_distances(config: "RenderConfig", d: np.ndarray) -> np.ndarray:
    """The vibration slot of each distance's mode (_DISTANCE_MODES), in one
    pass per threshold (NaN: POSITION's slot, as ``nan <= x`` is False)."""
    slot = np.full(d.shape, _BRANCH_SLOT[Branch.POSITION])
    for name, branch in reversed(_DISTANCE_MODES):
        slot = np.where(d <= getattr(config, name), _BRANCH_SLOT[branch], slot)
    return slot


@dataclass(frozen=True)
class RenderConfig(DictParams):
    """Rendering window (m), stroke and depth (mm), mode thresholds (m).

    window_far: no cue at or beyond this distance; window_near: full stroke
    at or below it. depth_mm: contact depth while a cue is rendered;
    rest_depth_mm: depth with no cue. d_at / d_act: thresholds used only when
    no controller mode is given (keep them equal to the APFConfig's).
    vibration False: slide only (experiment 1). protective_slot: alert slot
    played during a protective stop.
    """

    window_far: float = 0.40
    window_near: float = 0.20
    stroke_mm: float = STROKE_MM
    depth_mm: float = 2.0
    rest_depth_mm: float = 0.0
    d_at: float = 0.30
    d_act: float = 0.10
    vibration: bool = True
    protective_slot: int = proto.SLOT_DOUBLE_PULSE

    def __post_init__(self) -> None:
        for nm in ("window_far", "window_near", "stroke_mm", "depth_mm", "rest_depth_mm", "d_at", "d_act"):
            v = getattr(self, nm)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError("RenderConfig.%s must be a finite number, got %r" % (nm, v))
        if not 0.0 <= self.window_near < self.window_far:
            raise ConfigError("RenderConfig needs 0 <= window_near < window_far, got %g, %g"
                              % (self.window_near, self.window_far))
        if not 0.0 < self.stroke_mm <= STROKE_MM:
            raise ConfigError("RenderConfig.stroke_mm must be in (0, %g], got %g" % (STROKE_MM, self.stroke_mm))
        for nm in ("depth_mm", "rest_depth_mm"):
            if not 0.0 <= getattr(self, nm) <= DEPTH_MAX_MM:
                raise ConfigError("RenderConfig.%s must be in [0, %g] mm, got %g" % (nm, DEPTH_MAX_MM, getattr(self, nm)))
        if not 0.0 < self.d_act < self.d_at:
            raise ConfigError("RenderConfig needs 0 < d_act < d_at, got %g, %g" % (self.d_act, self.d_at))
        if not 1 <= self.protective_slot < proto.N_SLOTS:
            raise ConfigError("RenderConfig.protective_slot must be a slot 1..%d, got %r"
                              % (proto.N_SLOTS - 1, self.protective_slot))

    @classmethod
    def experiment1(cls, d_sr: float, **kw: Any) -> "RenderConfig":
        """Experiment 1: ``[0, d_sr]`` on the full stroke, slide only."""
        if not (isinstance(d_sr, (int, float)) and d_sr > 0):
            raise ConfigError("experiment-1 rendering range d_SR must be > 0 m, got %r" % (d_sr,))
        kw.setdefault("vibration", False)
        return cls(window_far=float(d_sr), window_near=0.0, **kw)

    @classmethod
    def experiment1_case(cls, case: int, **kw: Any) -> "RenderConfig":
        """Experiment 1 case 1..4 (5, 10, 15, 20 cm)."""
        if case not in (1, 2, 3, 4):
            raise ConfigError("experiment-1 case must be 1, 2, 3 or 4, got %r" % (case,))
        return cls.experiment1(EXPERIMENT1_RANGES[case - 1], **kw)

    @classmethod
    def from_apf(cls, apf_config: Any, **kw: Any) -> "RenderConfig":
        """Same d_AT / d_ACT as an APFConfig."""
        return cls(d_at=apf_config.d_at, d_act=apf_config.d_act, **kw)


@dataclass(frozen=True)
class Setpoint:
    """One RecyGlide setpoint: contact position along the stroke (mm, 0 = no
    cue), contact depth (mm), vibration slot (``cohaptics_protocol.SLOT_*``,
    or VIB_OFF). cue: whether a distance cue is rendered (inside the window)."""

    position_mm: float
    depth_mm: float
    slot: int
    cue: bool = False

    @property
    def position_units(self) -> int:
        """Position in protocol units (0.01 mm), clamped to 0..POS_MAX."""
        return min(proto.POS_MAX, max(0, int(round(self.position_mm * 100.0))))

    @property
    def depth_units(self) -> int:
        """Depth in protocol units (0.1 mm), clamped to 0..DEPTH_MAX."""
        return min(proto.DEPTH_MAX, max(0, int(round(self.depth_mm * 10.0))))

    def frame(self, seq: int) -> bytes:
        """The protocol's SETPOINT frame for this setpoint (seq taken mod 256)."""
        vib = self.slot if self.slot else proto.VIB_OFF
        return proto.encode_setpoint(int(seq) & 0xFF, self.position_units, self.depth_units, vib)


_new = object.__new__


def _setpoint(position_mm: float, depth_mm: float, slot: int, cue: bool) -> Setpoint:
    """Setpoint(position_mm, depth_mm, slot, cue) without the frozen
    dataclass __init__ (one object.__setattr__ per field): the renderer makes
    one per step and per worker. test_renderer checks it equals the
    constructor's."""
    sp = _new(Setpoint)
    sp.__dict__.update(position_mm=position_mm, depth_mm=depth_mm, slot=slot, cue=cue)
    return sp


def _branch(mode: Branch | str | None) -> Branch | None:
    """The controller branch a mode names (None: from the distance)."""
    if mode is None or isinstance(mode, Branch):
        return mode
    try:
        return Branch(mode)
    except ValueError:
        raise ValueError("unknown controller mode %r: use one of %s"
                         % (mode, ", ".join(b.value for b in Branch))) from None


class HapticRenderer:
    """Turns (d_RO, controller mode) into :class:`Setpoint` s.

    Holds one piece of state: the last rendered position, kept during a
    protective stop so the display does not pretend the robot went away.
    """

    def __init__(self, config: RenderConfig | None = None) -> None:
        self.config = config if config is not None else RenderConfig()
        self._last = Setpoint(0.0, self.config.rest_depth_mm, proto.SLOT_SLIDE, False)

    @property
    def last(self) -> Setpoint:
        return self._last

    def position_mm(self, d_ro: float) -> float:
        """Contact position for a distance: the window mapped onto the stroke."""
        c = self.config
        frac = (c.window_far - d_ro) / (c.window_far - c.window_near)
        return c.stroke_mm * min(1.0, max(0.0, frac))

    def render(self, d_ro: float | None, mode: Branch | str | None = None) -> Setpoint:
        """Setpoint for distance ``d_ro`` (m) and the controller's branch
        (``None``: the mode follows from d with the configured thresholds)."""
        c = self.config
        branch = _branch(mode)
        try:
            d = float(d_ro)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            d = math.nan
        if branch is Branch.PROTECTIVE_STOP or math.isnan(d):
            last = self._last
            sp = _setpoint(last.position_mm, last.depth_mm, c.protective_slot, last.cue)
        elif d >= c.window_far:
            sp = _setpoint(0.0, c.rest_depth_mm, proto.SLOT_SLIDE, False)
        else:
            if branch is None:
                branch = mode_of_distance(c, d)
            slot = _BRANCH_SLOT[branch] if c.vibration else proto.SLOT_SLIDE
            sp = _setpoint(self.position_mm(d), c.depth_mm, slot, True)
        self._last = sp
        return sp

    def render_output(self, out: Any) -> Setpoint:
        """Setpoint for a :class:`cohaptics.control.apf.ControlOutput`."""
        return self.render(out.d_ro, out.branch)

    def frame(self, seq: int) -> bytes:
        """SETPOINT frame of the last rendered setpoint."""
        return self._last.frame(seq)


def _setpoint_dtype() -> np.dtype:
    """A numpy record laid out as the codec's SETPOINT frame (op, seq, then
    the fields of its struct format), derived from the codec's COMMANDS
    table so the layout has one source; HapticRenderers checks a frame built
    with it against ``encode_setpoint``."""
    _, names, fmt = proto.COMMANDS[proto.OP_SETPOINT]
    codes = {"B": "u1", "H": "<u2"}
    if fmt[0] != "<" or any(ch not in codes for ch in fmt[1:]):
        raise RuntimeError("SETPOINT layout %r has fields HapticRenderers cannot pack: update _setpoint_dtype" % fmt)
    return np.dtype([("op", "u1"), ("seq", "u1")] + [(nm, codes[ch]) for nm, ch in zip(names, fmt[1:])])


_SP_DTYPE = _setpoint_dtype()
_SP_BYTES = np.dtype(("V", _SP_DTYPE.itemsize))
_FEW_RENDERERS = 6


class HapticRenderers:
    """``n`` :class:`HapticRenderer` s (one RecyGlide per tracked point)
    rendered in one vectorised pass: ``render(d, modes)`` gives exactly the
    setpoints that ``[r.render(d[j], modes[j]) for j, r in enumerate(rs)]``
    gives (test_renderer_batch), at a cost that barely grows with ``n``.
    """

    def __init__(self, n: int, config: RenderConfig | None = None) -> None:
        if not (isinstance(n, int) and n >= 0):
            raise ValueError("HapticRenderers needs a count n >= 0, got %r" % (n,))
        self.config = config if config is not None else RenderConfig()
        c = self.config
        self.n = n
        # A few displays: the single renderers themselves beat numpy's fixed
        # cost (crossover ~6, callgrind Ir of the scaling cell, issue 15).
        self._singles = [HapticRenderer(c) for _ in range(n)] if n <= _FEW_RENDERERS else None
        self._pos = np.zeros(n)
        self._depth = np.full(n, float(c.rest_depth_mm))
        self._slot = np.full(n, proto.SLOT_SLIDE, dtype=np.int64)
        self._cue = np.zeros(n, dtype=bool)
        # The codec's own checks, once, on every slot frames() can send and
        # on the packed layout (a codec change must not pass silently).
        for slot in {proto.SLOT_SLIDE, proto.SLOT_NEAR, proto.SLOT_CRITICAL, c.protective_slot}:
            proto.encode_setpoint(0, proto.POS_MAX, proto.DEPTH_MAX, slot)
        self._rec = np.zeros(n, dtype=_SP_DTYPE)  # reused by frames(); tolist() copies out
        self._rec["op"] = proto.OP_SETPOINT
        probe = np.array([(proto.OP_SETPOINT, 7, 0x1234, 5, proto.SLOT_NEAR)], dtype=_SP_DTYPE).tobytes()
        if probe != proto.encode_setpoint(7, 0x1234, 5, proto.SLOT_NEAR):
            raise RuntimeError("HapticRenderers' SETPOINT layout no longer matches the codec")

    def _mode_list(self, modes: Sequence[Any]) -> list[Branch | None]:
        """n branches or None, all checked before anything is rendered."""
        if len(modes) != self.n:
            raise ValueError("render needs %d modes, got %d" % (self.n, len(modes)))
        return [_branch(m) for m in modes]

    def _codes(self, modes: list[Branch | None]) -> tuple[np.ndarray, np.ndarray]:
        """(protective, slot given or -1) per point."""
        prot = np.array([m is Branch.PROTECTIVE_STOP for m in modes], dtype=bool).reshape(self.n)
        code = np.array([-1 if m is None or m is Branch.PROTECTIVE_STOP else _BRANCH_SLOT[m] for m in modes],
                        dtype=np.int64).reshape(self.n)
        return prot, code

    def render(self, distances: Any, modes: Sequence[Any] | Branch | str | None = None) -> list[Setpoint]:
        """Setpoints for ``distances`` (n,) and per-point modes (a sequence
        of n branches or None, or one for all)."""
        self.update(distances, modes)
        return self.last

    def update(self, distances: Any, modes: Sequence[Any] | Branch | str | None = None) -> None:
        """:meth:`render` without building the n Setpoint objects (read
        :meth:`frames` or :attr:`last` after)."""
        try:
            d = np.asarray(distances, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError("distances must be %d numbers" % self.n) from None
        if d.shape[0] != self.n:
            raise ValueError("render needs %d distances, got %d" % (self.n, d.shape[0]))
        one = modes is None or isinstance(modes, (Branch, str))  # one mode for all: no per-point list
        ms = [_branch(modes)] * self.n if one else self._mode_list(modes)
        if self._singles is not None:
            for r, dj, m in zip(self._singles, d.tolist(), ms):
                r.render(dj, m)
        elif one:
            m = ms[0] if ms else None
            prot = np.full(self.n, m is Branch.PROTECTIVE_STOP)
            code = np.full(self.n, -1 if m is None or m is Branch.PROTECTIVE_STOP else _BRANCH_SLOT[m], dtype=np.int64)
            self._apply(d, prot, code)
        else:
            self._apply(d, *self._codes(ms))

    def render_output(self, out: Any) -> None:
        """Render a ControlOutput for the tracked points it measured, as the
        per-point loop ``r_j.render(out.distances[j], out.branch if j ==
        out.nearest else None)`` does: the nearest point gets the branch,
        the others their distance's mode. When the output carries no
        distances for these n points (tracking invalid) every display plays
        the protective alert. Read :attr:`last` or :meth:`frames` after."""
        d = np.asarray(out.distances, dtype=float).reshape(-1)
        if self._singles is not None:
            if d.shape[0] != self.n:
                d = np.full(self.n, math.nan)
            for j, r in enumerate(self._singles):
                r.render(d[j], out.branch if j == out.nearest else None)
            return
        i = out.nearest
        if d.shape[0] != self.n:
            self._apply(np.full(self.n, math.nan))
        elif not 0 <= i < self.n:
            self._apply(d)
        else:
            # Every point by its distance, then the nearest one's branch on
            # top (scalar writes: no per-point mode array).
            kept = self._pos[i], self._depth[i], self._cue[i]
            self._apply(d)
            di, c = float(d[i]), self.config
            if out.branch is Branch.PROTECTIVE_STOP:
                self._pos[i], self._depth[i], self._cue[i] = kept
                self._slot[i] = c.protective_slot
            elif c.vibration and di < c.window_far:  # nan is already protective (nan < x is False)
                self._slot[i] = _BRANCH_SLOT[Branch(out.branch)]

    def _apply(self, d: np.ndarray, prot: np.ndarray | None = None, code: np.ndarray | None = None) -> None:
        """Update the state from distances, protective flags and given slots
        (-1: none given) with exactly HapticRenderer.render's rules."""
        c = self.config
        stop = np.isnan(d)
        if prot is not None:
            stop |= prot
        far = d >= c.window_far
        # No errstate needed: nan and inf distances raise no warning here.
        # Beyond the window frac <= 0, so the position is already 0.0.
        frac = (c.window_far - d) / (c.window_far - c.window_near)
        pos = c.stroke_mm * np.minimum(np.maximum(frac, 0.0), 1.0)
        if c.vibration:
            slot = slots_of_distances(c, d)
            if code is not None:
                slot = np.where(code >= 0, code, slot)
            slot[far] = proto.SLOT_SLIDE
        else:
            slot = np.full(self.n, proto.SLOT_SLIDE)
        depth = np.where(far, c.rest_depth_mm, c.depth_mm)
        if stop.any():  # a protective display keeps its contact and plays the alert
            keep = ~stop
            self._pos = np.where(keep, pos, self._pos)
            self._depth = np.where(keep, depth, self._depth)
            self._slot = np.where(keep, slot, c.protective_slot)
            self._cue = np.where(keep, ~far, self._cue)
        else:
            self._pos, self._depth, self._slot, self._cue = pos, depth, slot, ~far

    @property
    def last(self) -> list[Setpoint]:
        """The last rendered setpoints, one per point."""
        if self._singles is not None:
            return [r.last for r in self._singles]
        return [_setpoint(p, dp, s, q) for p, dp, s, q in
                zip(self._pos.tolist(), self._depth.tolist(), self._slot.tolist(), self._cue.tolist())]

    def frames(self, seq: int) -> list[bytes]:
        """SETPOINT frames of the last rendered setpoints (as
        ``Setpoint.frame``), packed in one pass: the units are clamped as
        ``Setpoint.position_units`` / ``depth_units`` clamp them and every
        slot this bank can play was checked by the codec at construction."""
        if self._singles is not None:
            return [r.frame(seq) for r in self._singles]
        rec = self._rec
        rec["seq"] = int(seq) & 0xFF
        rec["position"] = np.clip(np.round(self._pos * 100.0), 0, proto.POS_MAX)
        rec["depth"] = np.clip(np.round(self._depth * 10.0), 0, proto.DEPTH_MAX)
        rec["vib"] = self._slot  # never 0 (VIB_OFF): every slot here is a pattern, checked above
        return rec.view(_SP_BYTES).tolist()  # one bytes object per record
