"""List functions longer than N lines in host/, firmware/ and protocol/.

    python tools/long_functions.py            # over 80 lines, exit 1 if any
    python tools/long_functions.py --max 60

Issue 13 wants no function over about 80 lines except data tables; those
are named in ALLOW with the reason. A function's length is from its ``def``
line (decorators excluded) to its last line, docstring and comments
included, nested functions counted in their parent too.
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


def long_functions(max_lines: int = 80, root: Path = ROOT) -> list[Long]:
    """Every function over ``max_lines`` lines not in ALLOW, longest first."""
    found = []
    for top in TREES:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
            for name, node in _walk(tree):
                n = node.end_lineno - node.lineno + 1  # type: ignore[attr-defined]
                if n > max_lines and "%s::%s" % (rel, name) not in ALLOW:
                    found.append(Long(rel, name, n))
    return sorted(found, key=lambda f: -f.lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max", type=int, default=80, help="longest allowed function, lines (default 80)")
    args = ap.parse_args(argv)
    if args.max < 1:
        print("long_functions: --max must be >= 1, got %d" % args.max, file=sys.stderr)
        return 2
    found = long_functions(args.max)
    for f in found:
        print("%5d  %s::%s" % (f.lines, f.path, f.name))
    print("%d function(s) over %d lines" % (len(found), args.max))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
