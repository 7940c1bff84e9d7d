"""The import graph of the whole tree: no cycles and no upward imports.

Every import statement counts, at module level or inside a function (a lazy
import is still a dependency, only a later one), ``if TYPE_CHECKING`` ones
too. Importing ``a.b.c`` also runs the ``a.b`` package's ``__init__``, so a
module depends on every package above what it imports (except its own).

Two rules over that graph:

* no module reaches itself (a cycle, inside a package or across them);
* each module belongs to one unit of :data:`LAYERS` and imports only from
  units in lower layers: never upward, never sideways into a peer.

Plug-ins that sit above what they plug into are named in tables, not
imported (``cohaptics.device.connect.TRANSPORT_PROVIDERS``,
``cohaptics.mocap.vendors``); the graph does not see those, by design.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple

import pytest

from conftest import ROOT

# Bottom to top. A unit is a package or a module; a module belongs to the
# longest unit its name starts with.
LAYERS: Tuple[Tuple[str, ...], ...] = (
    # the stand-in for cryptolib.aes on CPython; the root package (only the
    # version), where an undeclared cohaptics module falls: it then fails
    # the rule below until it is given its layer here
    ("cohaptics_cpython_aes", "cohaptics"),
    ("cohaptics_protocol_core",),  # every constant and check; the only protocol file on a board
    ("cohaptics_protocol", "recyglide"),  # the host codec extras; the firmware (on the core alone)
    ("cohaptics.firmware", "cohaptics.errors"),  # the board's main.py; the SDK's error types
    ("cohaptics.extras", "cohaptics.timing", "cohaptics.numeric", "cohaptics.params", "cohaptics.firmware_files",
     "cohaptics.freshness"),
    ("cohaptics.ble", "cohaptics.robot", "cohaptics.mocap", "cohaptics.telemetry"),
    ("cohaptics.device", "cohaptics.control", "cohaptics.publisher",
     "cohaptics.uremu"),  # uremu: the emulated UR controller, on the robot kinematics
    ("cohaptics.emu", "cohaptics.patterns", "cohaptics.liveview", "cohaptics.lsl",
     "cohaptics.cycle"),  # cycle: the one control cycle and pacer, below the loops that run it
    ("cohaptics.record",),  # recordings hold the live view's channels, written through liveview.channels
    ("cohaptics.sim",),
    ("cohaptics.live", "cohaptics.cell"),  # the two loops that run a cell: peers, neither uses the other
    ("cohaptics.cli",),
    ("cohaptics.__main__",),
)


SOURCES = ((ROOT / "host", ""), (ROOT / "protocol", ""), (ROOT / "firmware", "cohaptics.firmware"))


def _modules() -> Dict[str, Path]:
    """Every project module by its import name."""
    mods: Dict[str, Path] = {}
    for p in sorted((ROOT / "host" / "cohaptics").rglob("*.py")):
        mods[_dotted(p.relative_to(ROOT / "host").with_suffix("").parts)] = p
    for p in sorted((ROOT / "protocol").glob("*.py")):
        mods[p.stem] = p
    for p in sorted((ROOT / "firmware" / "recyglide").glob("*.py")):
        mods[_dotted(("recyglide",) + p.relative_to(ROOT / "firmware" / "recyglide").with_suffix("").parts)] = p
    for p in sorted((ROOT / "firmware").glob("*.py")):
        mods[_dotted(("cohaptics", "firmware", p.stem))] = p
    return mods


def _dotted(parts: Tuple[str, ...]) -> str:
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(name: str, path: Path, mods: Dict[str, Path]) -> Iterator[str]:
    """The project modules one file imports, anywhere in it."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            subs = [base + "." + a.name for a in node.names if base + "." + a.name in mods]
            yield from subs
            if len(subs) < len(node.names) or not subs:
                yield base


def _graph() -> Dict[str, Set[str]]:
    mods = _modules()
    graph: Dict[str, Set[str]] = {}
    for name, path in mods.items():
        own = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}  # its own packages
        deps: Set[str] = set()
        for target in _imported(name, path, mods):
            parts = target.split(".")
            for k in range(1, len(parts) + 1):
                dep = ".".join(parts[:k])
                if dep in mods and dep != name and (dep not in own or k == len(parts)):
                    deps.add(dep)
        graph[name] = deps
    return graph


def _unit(module: str) -> str:
    units = [u for layer in LAYERS for u in layer if module == u or module.startswith(u + ".")]
    return max(units, key=len) if units else ""


RANK = {u: k for k, layer in enumerate(LAYERS) for u in layer}


def _cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    out: List[List[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


@pytest.fixture(scope="module")
def graph() -> Dict[str, Set[str]]:
    return _graph()


def test_every_module_has_a_layer(graph):
    assert sorted(m for m in graph if not _unit(m)) == []


def test_no_import_cycles(graph):
    assert _cycles(graph) == []


def test_no_upward_or_sideways_imports(graph):
    bad = []
    for module, deps in sorted(graph.items()):
        for dep in sorted(deps):
            a, b = _unit(module), _unit(dep)
            if a != b and RANK[b] >= RANK[a]:
                bad.append("%s -> %s (%s is not below %s)" % (module, dep, b, a))
    assert bad == []


def test_the_checks_can_fail():
    # The three rules catch what they are for, on graphs made to break them.
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert RANK[_unit("cohaptics.device.connect")] < RANK[_unit("cohaptics.emu.transports")]
    assert _unit("cohaptics.firmware_files") == "cohaptics.firmware_files"  # not cohaptics.firmware
    assert _unit("cohaptics.nothing_declared.x") == "cohaptics"


def test_function_level_and_relative_imports_are_seen(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from . import b\n\ndef f():\n    from .c import x\n    import cohaptics.device.client\n")
    mods = {"pkg.m": f, "pkg.b": f, "pkg.c": f, "cohaptics.device.client": f}
    assert sorted(_imported("pkg.m", f, mods)) == ["cohaptics.device.client", "pkg.b", "pkg.c"]
