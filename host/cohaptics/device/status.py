"""What a RecyGlide reports: :class:`Status` events and :class:`Capabilities`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import cohaptics_protocol as P

__all__ = ["Status", "Capabilities", "slot_name", "OP_NAMES"]

OP_NAMES = {getattr(P, n): n[3:] for n in dir(P)
            if n.startswith("OP_") and n not in ("OP_AUTH_FIRST", "OP_AUTH_LAST")}


def slot_name(slot: int) -> str:
    """'near', 'user-9', 'none' ... for a slot number."""
    if slot == P.SLOT_NONE:
        return "none"
    if slot in P.SLOT_NAMES:
        return P.SLOT_NAMES[slot]
    return "user-%d" % slot


@dataclass(frozen=True)
class Status:
    """One status event from the device.

    Attributes:
        seq: sequence number of the last frame the device accepted (for a
            ``get_status()`` reply: that request's own number).
        state: ``"idle"``, ``"active"`` (setpoints arriving) or ``"safe"``
            (the link watchdog tripped: contact home, motors off).
        position_mm, depth_mm: where the device is commanding the contact:
            the last setpoint after clamping (see ``clamped``), or home
            (depth 0) after STOP or link loss, never a stale request.
        m1, m2: motor intensities of the playing pattern or direct vibration, %.
        slot: pattern slot playing (0: none).
        frame_errors, envelope_errors: bad frames / corrupt serial envelopes since boot.
        battery: percent, or None if the board cannot tell.
        uptime_ms: time since the device booted.
        received: host clock (``loop.time()``) when the event arrived.
    """

    seq: int
    state: str
    state_code: int
    flags: int
    position_mm: float
    depth_mm: float
    m1: int
    m2: int
    slot: int
    frame_errors: int
    envelope_errors: int
    battery: Optional[int]
    uptime_ms: int
    received: float = field(default=0.0, compare=False)

    @classmethod
    def from_event(cls, ev: dict, received: float = 0.0) -> "Status":
        code = ev["state"]
        bat = ev["battery"]
        return cls(
            seq=ev["seq"], state=P.STATE_NAMES.get(code, "state-%d" % code), state_code=code,
            flags=ev["flags"], position_mm=ev["position"] / 100.0, depth_mm=ev["depth"] / 10.0,
            m1=ev["m1"], m2=ev["m2"], slot=ev["slot"], frame_errors=ev["frame_errors"],
            envelope_errors=ev["envelope_errors"], battery=None if bat == P.BATTERY_UNKNOWN else bat,
            uptime_ms=ev["uptime_ms"], received=received,
        )

    @property
    def link_lost(self) -> bool:
        """The link watchdog has tripped at least once since boot."""
        return bool(self.flags & P.FLAG_LINK_LOST)

    @property
    def clamped(self) -> bool:
        """The last setpoint was moved into the reachable workspace."""
        return bool(self.flags & P.FLAG_CLAMPED)

    @property
    def config_defaulted(self) -> bool:
        """The saved config was missing or corrupt at boot: defaults in use."""
        return bool(self.flags & P.FLAG_CONFIG_DEFAULTED)

    @property
    def envelope_fault(self) -> bool:
        """The factory envelope file was unreadable at boot: depth held at 0."""
        return bool(self.flags & P.FLAG_ENVELOPE_FAULT)

    @property
    def slot_name(self) -> str:
        return slot_name(self.slot)

    def __str__(self) -> str:
        return ("%-6s pos %5.2f mm depth %4.1f mm  m1 %3d%% m2 %3d%%  slot %-12s seq %3d  up %d ms"
                % (self.state, self.position_mm, self.depth_mm, self.m1, self.m2, self.slot_name,
                   self.seq, self.uptime_ms))


@dataclass(frozen=True)
class Capabilities:
    """The device's capability record (decoded by length: fields an older
    firmware lacks are None)."""

    proto_major: int
    proto_minor: int
    firmware: tuple
    flags: int
    n_slots: Optional[int] = None
    user_slot_first: Optional[int] = None
    max_segments: Optional[int] = None
    stroke_mm: Optional[float] = None
    depth_max_mm: Optional[float] = None
    motors: Optional[int] = None
    servos: Optional[int] = None

    @classmethod
    def from_record(cls, rec: dict) -> "Capabilities":
        stroke = rec.get("stroke")
        depth = rec.get("depth_max")
        return cls(
            proto_major=rec["proto_major"], proto_minor=rec["proto_minor"],
            firmware=(rec["fw_major"], rec["fw_minor"], rec["fw_patch"]), flags=rec["flags"],
            n_slots=rec.get("n_slots"), user_slot_first=rec.get("user_slot_first"),
            max_segments=rec.get("max_segments"),
            stroke_mm=None if stroke is None else stroke / 100.0,
            depth_max_mm=None if depth is None else depth / 10.0,
            motors=rec.get("motors"), servos=rec.get("servos"),
        )

    @property
    def protocol(self) -> str:
        return "%d.%d" % (self.proto_major, self.proto_minor)

    @property
    def firmware_version(self) -> str:
        return "%d.%d.%d" % self.firmware

    @property
    def persist(self) -> bool:
        return bool(self.flags & P.CAP_PERSIST)

    @property
    def battery(self) -> bool:
        return bool(self.flags & P.CAP_BATTERY)

    @property
    def auth(self) -> bool:
        return bool(self.flags & P.CAP_AUTH)

    @property
    def auth_required(self) -> bool:
        return bool(self.flags & P.CAP_AUTH_REQUIRED)

    @property
    def user_slots(self) -> range:
        first = self.user_slot_first if self.user_slot_first is not None else P.USER_SLOT_FIRST
        n = self.n_slots if self.n_slots is not None else P.N_SLOTS
        return range(first, n)

    def as_dict(self) -> dict[str, Any]:
        return {
            "protocol": self.protocol, "firmware": self.firmware_version, "flags": self.flags,
            "persist": self.persist, "battery": self.battery, "auth": self.auth,
            "n_slots": self.n_slots, "user_slots": [self.user_slots.start, self.user_slots.stop - 1],
            "max_segments": self.max_segments, "stroke_mm": self.stroke_mm,
            "depth_max_mm": self.depth_max_mm, "motors": self.motors, "servos": self.servos,
        }
