"""Is the worker being cued? One rule for the live loop and the simulator.

A robot beside a worker is only as safe as the worker's awareness of it, so
the SDK must not report "connected" while the haptic display is in fact
doing nothing. :func:`judge_cues` turns what the host has observed into a
:class:`CueHealth`; :meth:`cohaptics.device.Device.cue_health` applies it to
a live device, the simulator to its emulated one.
"""

from __future__ import annotations

import enum
from typing import Optional

import cohaptics_protocol as P

__all__ = ["CueHealth", "judge_cues", "STALE_PERIODS", "MIN_STALE_S"]

STALE_PERIODS = 3  # statuses missed before the device counts as silent
MIN_STALE_S = 0.15  # floor for short status periods: scheduling jitter is not a loss


class CueHealth(enum.Enum):
    """Whether the device is rendering what the host sends."""

    OK = "cues confirmed"
    NOT_CONNECTED = "device not connected"
    NOT_AUTHENTICATED = "no authenticated session"
    NO_STATUS = "no status from the device"
    SAFE_STATE = "device in its safe state"
    REJECTED = "setpoints rejected"

    @property
    def cued(self) -> bool:
        return self is CueHealth.OK

    def __str__(self) -> str:
        return self.value


def stale_after(status_period_s: float) -> float:
    """Seconds without a status after which the device counts as silent."""
    return max(MIN_STALE_S, STALE_PERIODS * status_period_s)


def judge_cues(*, connected: bool, needs_session: bool, in_session: bool, status_flags: Optional[int],
               status_state: Optional[int], status_age_s: Optional[float], status_period_s: float,
               reject_age_s: Optional[float]) -> CueHealth:
    """The health of the cues from the host's observations.

    Args:
        connected: the link is up and the session (if any) established.
        needs_session: the device requires authentication.
        in_session: the host holds a live session with it.
        status_flags, status_state: of the newest status (None: none yet).
        status_age_s: seconds since that status arrived.
        status_period_s: the device's status period.
        reject_age_s: seconds since the device last rejected a setpoint
            (None: not since the session began).
    """
    if not connected:
        return CueHealth.NOT_CONNECTED
    if needs_session and not in_session:
        return CueHealth.NOT_AUTHENTICATED
    window = stale_after(status_period_s)
    if status_flags is None or status_age_s is None or status_age_s > window:
        return CueHealth.NO_STATUS
    if needs_session and not status_flags & P.FLAG_AUTHENTICATED:
        return CueHealth.NOT_AUTHENTICATED
    if status_state == P.STATE_SAFE:
        return CueHealth.SAFE_STATE
    if reject_age_s is not None and reject_age_s <= window:
        return CueHealth.REJECTED
    return CueHealth.OK
