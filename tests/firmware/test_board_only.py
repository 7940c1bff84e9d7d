"""Issue 13 §4: the board gets only what runs on it. The firmware imports
the protocol's device core, never the host extras, and the helpers only
tests use live in tests/mp/fw_helpers.py, not in the board files."""

import re

from conftest import FIRMWARE
from recyglide import fivebar, patterns

HOST_IMPORT = re.compile(r"^\s*(import cohaptics_protocol\b(?!_)|from cohaptics_protocol import )", re.M)


def test_no_firmware_file_imports_the_host_protocol_module():
    files = sorted((FIRMWARE / "recyglide").glob("*.py")) + [FIRMWARE / "main.py"]
    assert len(files) > 10
    assert [p.name for p in files if HOST_IMPORT.search(p.read_text())] == []


def test_test_only_helpers_are_not_in_the_board_files():
    assert not hasattr(fivebar, "ik") and not hasattr(fivebar.ServoMap, "lut_checksum")
    left = [n for n in ("define", "abort", "default_loops", "length_ms") if hasattr(patterns.PatternBank, n)]
    assert left == []
    # what the firmware itself calls stays
    assert callable(fivebar.transmission_angles) and callable(patterns.PatternBank.check)
