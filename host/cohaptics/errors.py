"""Exceptions the SDK raises. Each message is one line: what was wrong and
what to do. The CLI prints them without a traceback."""

from __future__ import annotations


class CohapticsError(Exception):
    """Base class for every error the SDK reports to a user."""


class DeviceNotFoundError(CohapticsError):
    pass


class ProtocolMismatchError(CohapticsError):
    pass


class DeviceTimeoutError(CohapticsError):
    pass


class DeviceDisconnectedError(CohapticsError):
    pass


class DeviceRejectedError(CohapticsError):
    """The device answered a command with an error event."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code


class PatternFileError(CohapticsError):
    pass


class ConfigError(CohapticsError):
    pass
