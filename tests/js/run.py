"""Runs the npm-side checks (this folder's .mjs scripts) from pytest.

The packages are pinned in package.json and package-lock.json (this folder:
the repository's root package.json is the mip manifest). ``.ci/run`` runs
``npm ci`` here before pytest; if node_modules is missing, :func:`node_json`
runs it once itself (npm's registry is the only network use). Without node
the tests skip with the reason; with node, a failing npm is a failure.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
NODE_HINT = "node is not installed: the Foxglove TypeScript reader and client checks need Node.js >= 18"


def node() -> str:
    exe = shutil.which("node")
    if exe is None:
        pytest.skip(NODE_HINT)
    if not (HERE / "node_modules" / "@mcap" / "core").is_dir():
        npm = shutil.which("npm")
        assert npm is not None, "node without npm: install npm, then run `npm ci` in tests/js"
        res = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=HERE, capture_output=True, text=True,
                             timeout=600)
        assert res.returncode == 0, "npm ci in tests/js failed: %s" % (res.stderr.strip().splitlines() or ["?"])[-1]
    return exe


def node_command(script: str, *args: str) -> list:
    """The command line running ``script`` of this folder with node."""
    return [node(), str(HERE / script), *map(str, args)]


def node_json(script: str, *args: str, timeout: float = 300) -> dict:
    """Run ``script`` and return the JSON line it prints last."""
    res = subprocess.run(node_command(script, *args), capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, "node %s failed: %s" % (script, res.stderr.strip()[-2000:])
    return json.loads(res.stdout.strip().splitlines()[-1])
