"""The pose sources' error class, apart so that every mocap module can raise it."""

from __future__ import annotations

from cohaptics.errors import CohapticsError


class PoseSourceError(CohapticsError, ValueError):
    """A pose source could not be opened or its input is invalid."""
