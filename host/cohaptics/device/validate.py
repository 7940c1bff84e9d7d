"""The host's argument rules, written once.

Every range here is the codec's own check (``cohaptics_protocol``'s
``encode_command``, ``check_config``), the same one the firmware applies:
this module only turns the codec's error code into a sentence that names the
field, the value and the allowed range. The device checks again (it must);
nothing else on the host does. Pattern files (:mod:`cohaptics.patterns`),
:class:`~cohaptics.device.Device` and the CLI all call these functions, each
passing the error class its callers expect.
"""

from __future__ import annotations

from typing import Any, Iterable, List, Optional, Tuple, Type, Union

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, ConfigError

__all__ = [
    "DeviceArgumentError", "VibSpec", "LOOPS_MAX", "DURATION_MAX_MS", "Segment",
    "config_key", "check_config_value", "device_id_bytes", "vib_byte", "slot_number", "check_user_slot",
    "loops_byte", "check_loops",
    "check_scale", "check_vibrate", "check_segments", "setpoint_units", "frame_units",
]

VibSpec = Union[int, str, None]
Segment = Tuple[int, int, int, int, int]
LOOPS_MAX = P.LOOPS_DEFAULT - 1  # 0xFF on the wire means "the slot's default"
DURATION_MAX_MS = 0xFFFF  # u16 on the wire
_SLOT_BY_NAME = {v: k for k, v in P.SLOT_NAMES.items()}
_SEG_FIELDS = "(duration_ms, m1_start, m1_end, m2_start, m2_end)"
_LEVELS = ("m1 start", "m1 end", "m2 start", "m2 end")


class DeviceArgumentError(CohapticsError, ValueError):
    """An argument the protocol cannot carry (caught before anything is sent)."""


def _codec_error(op: int, *args: Any) -> int:
    """The codec's verdict on a command's fields: 0 or an ERR_* code."""
    try:
        P.encode_command(op, 0, *args)
    except P.ProtocolError as e:
        return e.code
    return 0


def _whole(v: Any) -> bool:
    """An integer (numpy's too), not a bool or a float that happens to be whole."""
    return hasattr(type(v), "__index__") and not isinstance(v, bool)


def config_key(name_or_key: Union[str, int]) -> int:
    """Config key number for a name (``"status_period_ms"``) or number."""
    if isinstance(name_or_key, str):
        row = P.CONFIG_BY_NAME.get(name_or_key)
        if row is None:
            raise ConfigError("unknown config key %r; known keys: %s"
                              % (name_or_key, ", ".join(r[1] for r in P.CONFIG_KEYS)))
        return row[0]
    if name_or_key not in P.CONFIG_BY_KEY:
        raise ConfigError("unknown config key number %r (valid: 1..%d)" % (name_or_key, len(P.CONFIG_KEYS)))
    return int(name_or_key)


def check_config_value(key: int, value: Any) -> int:
    """The value as an int if the codec accepts it for ``key``, else ConfigError."""
    row = P.CONFIG_BY_KEY[key]
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise ConfigError("%s needs an integer, got %r" % (row[1], value)) from None
    if P.check_config(key, v):
        extra = " and not 0" if key in (P.CFG_S1_DIR, P.CFG_S2_DIR) else ""
        raise ConfigError("%s %d is out of range %d..%d%s" % (row[1], v, row[2], row[3], extra))
    return v


def device_id_bytes(value: Union[bytes, str, None]) -> Optional[bytes]:
    """A pinned device id: 4 bytes, 8 hex digits or None."""
    if value is None or isinstance(value, bytes):
        if value is not None and len(value) != P.DEVICE_ID_LEN:
            raise DeviceArgumentError("device_id must be %d bytes, got %d" % (P.DEVICE_ID_LEN, len(value)))
        return value
    try:
        raw = bytes.fromhex(value)
    except ValueError:
        raw = b""
    if len(raw) != P.DEVICE_ID_LEN:
        raise DeviceArgumentError("device id must be %d hex digits, got %r" % (2 * P.DEVICE_ID_LEN, value))
    return raw


def vib_byte(vib: VibSpec) -> int:
    """Setpoint vibration byte for a slot number or name, ``"off"``/None or ``"keep"``."""
    if vib is None or vib == "off":
        return P.VIB_OFF
    if vib == "keep":
        return P.VIB_KEEP
    if isinstance(vib, str):
        if vib in _SLOT_BY_NAME:
            return _SLOT_BY_NAME[vib]
        if not (vib.startswith("user-") and vib[5:].isdigit()):
            raise DeviceArgumentError("unknown vibration %r: use off, keep, a slot 1..%d or one of %s"
                                      % (vib, P.N_SLOTS - 1, ", ".join(P.SLOT_NAMES.values())))
        vib = int(vib[5:])
    v = int(vib)
    if _codec_error(P.OP_SETPOINT, 0, 0, v):
        raise DeviceArgumentError("vibration slot must be 1..%d (or off/keep), got %r" % (P.N_SLOTS - 1, vib))
    return v


def slot_number(slot: Union[int, str]) -> int:
    """Pattern slot number for a number, a built-in name or ``user-N``."""
    if isinstance(slot, str):
        if slot in _SLOT_BY_NAME:
            return _SLOT_BY_NAME[slot]
        s = slot[5:] if slot.startswith("user-") else slot
        if not s.isdigit():
            raise DeviceArgumentError("unknown pattern %r: built-ins are %s, user slots %d..%d"
                                      % (slot, ", ".join(P.SLOT_NAMES.values()), P.USER_SLOT_FIRST,
                                         P.USER_SLOT_LAST))
        slot = int(s)
    if _codec_error(P.OP_PLAY, int(slot), 100, 1):
        raise DeviceArgumentError("pattern slot must be 1..%d, got %r" % (P.N_SLOTS - 1, slot))
    return int(slot)


def check_user_slot(slot: int, label: str = "slot", users: Optional[range] = None) -> int:
    """A slot a pattern may be uploaded into (the codec's DEFINE rule, or
    the device's advertised ``users`` range when it narrows it)."""
    users = users or range(P.USER_SLOT_FIRST, P.USER_SLOT_LAST + 1)
    code = _codec_error(P.OP_DEFINE, slot, 1, 0, 1, ((1, 0, 0, 0, 0),)) if _whole(slot) else P.ERR_BAD_SLOT
    if code or slot not in users:
        kind = "is built in (read-only)" if code == P.ERR_READ_ONLY else "is not a user slot"
        raise DeviceArgumentError("%s %r %s: upload into a user slot %d..%d"
                                  % (label, slot, kind, users.start, users.stop - 1))
    return int(slot)


def check_loops(loops: Any, label: str = "loops", error: Type[Exception] = DeviceArgumentError) -> int:
    """Passes of a pattern, 0 (forever) .. LOOPS_MAX; 0xFF is the wire's
    'slot default' marker, so a caller cannot ask for it by number."""
    if not _whole(loops) or loops == P.LOOPS_DEFAULT or _codec_error(P.OP_PLAY, 1, 100, loops):
        raise error("%s %r is out of range 0..%d (0 = forever): use a whole number in range"
                    % (label, loops, LOOPS_MAX))
    return int(loops)


def loops_byte(loops: Optional[int], label: str = "loops") -> int:
    """The PLAY/DEFINE loops byte: None means the slot's default."""
    return P.LOOPS_DEFAULT if loops is None else check_loops(loops, label)


def check_scale(scale: Any, label: str = "scale", low: int = 0) -> int:
    """Intensity scale, ``low`` .. SCALE_MAX % (the CLI passes low=1: 0 plays nothing)."""
    if not _whole(scale) or scale < low or _codec_error(P.OP_PLAY, 1, scale, 1):
        hint = " (0 plays nothing; 'cohaptics pattern stop' stops)" if scale == 0 and low > 0 else ""
        raise DeviceArgumentError("%s must be %d..%d %%, got %r%s" % (label, low, P.SCALE_MAX, scale, hint))
    return int(scale)


def check_vibrate(m1: Any, m2: Any, duration_ms: Any) -> Tuple[int, int, int]:
    """VIBRATE's fields: intensities 0..INTENSITY_MAX %, duration 0..65535 ms."""
    for label, v in (("m1", m1), ("m2", m2)):
        if not _whole(v) or _codec_error(P.OP_VIBRATE, v, 0, 0):
            raise DeviceArgumentError("%s must be 0..%d %%, got %r" % (label, P.INTENSITY_MAX, v))
    if not _whole(duration_ms) or _codec_error(P.OP_VIBRATE, 0, 0, duration_ms):
        raise DeviceArgumentError("duration_ms must be 0..65535, got %r" % (duration_ms,))
    return int(m1), int(m2), int(duration_ms)


def _segment_problem(vals: tuple) -> Optional[str]:
    """Why the codec refuses one segment (None: it accepts it); the codec
    gives one code for every field, so each field is probed alone to name it."""
    if len(vals) != 5:
        return "expected 5 values %s, got %d" % (_SEG_FIELDS, len(vals))
    for v in vals:
        if not _whole(v):
            return "%r is not a whole number: use integers" % (v,)
    vals = tuple(int(v) for v in vals)
    if not _codec_error(P.OP_DEFINE, P.USER_SLOT_FIRST, 1, 0, 0, (vals,)):
        return None
    if _codec_error(P.OP_DEFINE, P.USER_SLOT_FIRST, 1, 0, 0, ((vals[0], 0, 0, 0, 0),)):
        hint = "split longer segments" if vals[0] > DURATION_MAX_MS else "give at least 1 ms, or remove the segment"
        return "duration %d ms is out of range 1..%d: %s" % (vals[0], DURATION_MAX_MS, hint)
    for i, (label, v) in enumerate(zip(_LEVELS, vals[1:])):
        probe = [1, 0, 0, 0, 0]
        probe[i + 1] = v
        if _codec_error(P.OP_DEFINE, P.USER_SLOT_FIRST, 1, 0, 0, (tuple(probe),)):
            return "%s %d %% is out of range 0..%d %%" % (label, v, P.INTENSITY_MAX)
    return "refused by the protocol"  # pragma: no cover - every field is probed above


def check_segments(segments: Iterable[Any], where: str = "", error: Type[Exception] = DeviceArgumentError,
                   limit: int = P.MAX_SEGMENTS) -> List[Segment]:
    """The segments as tuples of ints if the codec accepts each, else
    ``error`` naming the first bad one (``where``: a prefix such as the
    pattern's name). More than ``limit`` segments is refused too."""
    prefix = where + ": " if where else ""
    try:
        raw = list(segments)
    except TypeError:
        raise error("%ssegments must be a list of %s" % (prefix, _SEG_FIELDS)) from None
    if not raw:
        raise error("%shas no segments: add at least one" % (where + " " if where else "a pattern "))
    if len(raw) > limit:
        raise error("%s has %d segments; the device holds at most %d: shorten it or split it into several "
                    "patterns" % (where or "the pattern", len(raw), limit))
    out = []
    for i, s in enumerate(raw):
        try:
            vals = tuple(s)
        except TypeError:
            raise error("%ssegments[%d]: expected %s, got %r" % (prefix, i, _SEG_FIELDS, s)) from None
        why = _segment_problem(vals)
        if why is not None:
            raise error("%ssegments[%d]: %s" % (prefix, i, why))
        out.append(tuple(int(v) for v in vals))
    return out


def setpoint_units(position_mm: Any, depth_mm: Any, vib: VibSpec) -> Tuple[int, int, int]:
    """(position, depth, vib) in protocol units for millimetres and a vibration spec."""
    try:
        pos = int(round(float(position_mm) * 100.0))
        dep = int(round(float(depth_mm) * 10.0))
    except (TypeError, ValueError, OverflowError):
        raise DeviceArgumentError("setpoint needs numbers, got %r, %r" % (position_mm, depth_mm)) from None
    v = vib_byte(vib)
    if _codec_error(P.OP_SETPOINT, pos, dep, v):  # one check on the 100 Hz path; name the field only on failure
        if _codec_error(P.OP_SETPOINT, pos, 0, v):
            raise DeviceArgumentError("position must be 0..%g mm, got %r" % (P.POS_MAX / 100.0, position_mm))
        raise DeviceArgumentError("depth must be 0..%g mm, got %r" % (P.DEPTH_MAX / 10.0, depth_mm))
    return pos, dep, v


def frame_units(setpoint: Any) -> Tuple[int, int, int]:
    """(position, depth, vib) of a renderer Setpoint, which is already in
    protocol units (its slot 0 means vibration off)."""
    try:
        units = (int(setpoint.position_units), int(setpoint.depth_units), int(setpoint.slot or P.VIB_OFF))
    except (AttributeError, TypeError, ValueError):
        raise DeviceArgumentError("expected a renderer Setpoint (position_units, depth_units, slot), got %r"
                                  % (setpoint,)) from None
    code = _codec_error(P.OP_SETPOINT, *units)
    if code:
        raise DeviceArgumentError("setpoint %r not sent: %s" % (units, P.ERROR_NAMES.get(code, code)))
    return units
