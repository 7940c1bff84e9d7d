"""Where the firmware's sources are on this machine, as deployed to a board.

Used by ``cohaptics flash`` (copies them to a board) and by the emulators
(run them under the MicroPython unix port): a low module, so the command
line does not reach into the emulation package for a path.
"""

from __future__ import annotations

import os

__all__ = ["firmware_paths"]


def firmware_paths() -> tuple[str, str]:
    """(directory holding the recyglide package, directory holding
    cohaptics_protocol): the sources, as deployed to a board."""
    import cohaptics_protocol
    import recyglide

    return (os.path.dirname(os.path.dirname(os.path.abspath(recyglide.__file__))),
            os.path.dirname(os.path.abspath(cohaptics_protocol.__file__)))
