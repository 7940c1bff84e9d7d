"""List functions longer than N lines, or with more than P parameters, in
host/, firmware/ and protocol/.

    python tools/long_functions.py                  # over 80 lines or 8 parameters, exit 1 if any
    python tools/long_functions.py --max 60 --max-params 6

Issue 13 wants no function over about 80 lines except data tables; those
are named in ALLOW with the reason. A function's length is from its ``def``
line (decorators excluded) to its last line, docstring and comments
included, nested functions counted in their parent too.

Issue 25 wants no function with more than 8 parameters (small objects
instead of long argument lists): every named parameter counts, positional
or keyword-only, plus ``*args`` and ``**kwargs``; ``self`` / ``cls`` do not.
The exemptions are in EXEMPT_PARAMS, each with its reason; PENDING_PARAMS
names the ones left to branches working on those files, and shrinks: an
entry that no longer exceeds the limit is reported too, so it is removed.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path
from typing import Iterator, NamedTuple

ROOT = Path(__file__).resolve().parent.parent
TREES = ("host", "firmware", "protocol")

# "path::qualified.name": why it may be long (data tables only).
ALLOW: dict[str, str] = {}

_PACKER = ("allocation-free packer on the device's 100 Hz path: one positional argument per "
           "field, so the status frame is written into a preallocated buffer without building "
           "an object (heap_lock)")
# "path::qualified.name": why it may take more than the limit of parameters.
# Compiled kernels that take arrays belong here too; none takes more than 8 today.
EXEMPT_PARAMS: dict[str, str] = {
    "protocol/cohaptics_protocol_core.py::pack_status_into": _PACKER,
    "protocol/cohaptics_protocol_core.py::pack_sealed_status_into": _PACKER,
    "firmware/recyglide/auth.py::Auth.seal_status": _PACKER + "; it seals through pack_sealed_status_into",
}

# "path::qualified.name": over the limit, in a file another branch was
# changing when the limit came in (issue 25); to be folded there.
PENDING_PARAMS: dict[str, str] = {
    "host/cohaptics/emu/peripheral.py::VirtualPeripheral.__init__": "branch layers (emu)",
    "host/cohaptics/emu/peripheral.py::MicroPythonPeripheral.__init__": "branch layers (emu)",
    "host/cohaptics/sim/scenarios.py::ViaPointTracker.__init__": "branch science (scenarios)",
    "host/cohaptics/robot/rtde.py::URRTDEBackend.__init__": "branch urrtde (robot/rtde.py)",
    "host/cohaptics/mocap/sources.py::UdpPoseSource.__init__": "branch poseage (mocap/)",
    "host/cohaptics/mocap/sources.py::SimulatedHandSource.__init__": "branch poseage (mocap/)",
    "host/cohaptics/cell/haptics.py::HapticsNode.__init__": "branch busv2 (the haptics node)",
}


class Long(NamedTuple):
    path: str
    name: str
    lines: int


def _walk(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.AST]]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = prefix + node.name
            if not isinstance(node, ast.ClassDef):
                yield name, node
            yield from _walk(node, name + ".")
        else:
            yield from _walk(node, prefix)


def _functions(root: Path) -> Iterator[tuple[str, str, ast.AST]]:
    """(path, qualified name, node) of every function in the trees."""
    for top in TREES:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
            for name, node in _walk(tree):
                yield rel, name, node


def long_functions(max_lines: int = 80, root: Path = ROOT) -> list[Long]:
    """Every function over ``max_lines`` lines not in ALLOW, longest first."""
    found = []
    for rel, name, node in _functions(root):
        n = node.end_lineno - node.lineno + 1  # type: ignore[attr-defined]
        if n > max_lines and "%s::%s" % (rel, name) not in ALLOW:
            found.append(Long(rel, name, n))
    return sorted(found, key=lambda f: -f.lines)


def parameter_count(node: ast.AST) -> int:
    """Named parameters of a def (self / cls not counted), *args and **kwargs."""
    a = node.args  # type: ignore[attr-defined]
    names = [p.arg for p in a.posonlyargs + a.args + a.kwonlyargs]
    if names and names[0] in ("self", "cls"):
        names = names[1:]
    return len(names) + (a.vararg is not None) + (a.kwarg is not None)


def long_parameter_lists(max_params: int = 8, root: Path = ROOT) -> list[Long]:
    """Every function with more than ``max_params`` parameters that is not
    exempt or pending, and every pending entry that is no longer over the
    limit (``lines`` -1: remove it from PENDING_PARAMS); most first."""
    found, pending_seen = [], set()
    for rel, name, node in _functions(root):
        key = "%s::%s" % (rel, name)
        n = parameter_count(node)
        if n > max_params and key in PENDING_PARAMS:
            pending_seen.add(key)
        elif n > max_params and key not in EXEMPT_PARAMS:
            found.append(Long(rel, name, n))
    for key in sorted(set(PENDING_PARAMS) - pending_seen):
        rel, name = key.split("::")
        found.append(Long(rel, name, -1))
    return sorted(found, key=lambda f: -f.lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max", type=int, default=80, help="longest allowed function, lines (default 80)")
    ap.add_argument("--max-params", type=int, default=8, help="most parameters allowed (default 8)")
    args = ap.parse_args(argv)
    for flag, value in (("--max", args.max), ("--max-params", args.max_params)):
        if value < 1:
            print("long_functions: %s must be >= 1, got %d" % (flag, value), file=sys.stderr)
            return 2
    found = long_functions(args.max)
    for f in found:
        print("%5d  %s::%s" % (f.lines, f.path, f.name))
    print("%d function(s) over %d lines" % (len(found), args.max))
    many = long_parameter_lists(args.max_params)
    for f in many:
        print("%5s  %s::%s" % ("stale" if f.lines < 0 else f.lines, f.path, f.name))
    print("%d function(s) over %d parameters (or stale PENDING_PARAMS entries)" % (len(many), args.max_params))
    return 1 if found or many else 0


if __name__ == "__main__":
    sys.exit(main())
