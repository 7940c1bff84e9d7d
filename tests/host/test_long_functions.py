"""tools/long_functions.py finds functions over N lines (issue 13 §2)."""

import importlib.util
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "long_functions.py"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("long_functions", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _func(name, lines):
    return "def %s():\n" % name + "    x = 1\n" * (lines - 1)


def test_reports_long_functions_and_methods_only(tmp_path, tool, monkeypatch):
    (tmp_path / "host").mkdir()
    (tmp_path / "firmware").mkdir()
    (tmp_path / "protocol").mkdir()
    (tmp_path / "host" / "a.py").write_text(_func("short", 80) + _func("long", 81)
                                             + "class C:\n" + "\n".join("    " + ln for ln in _func("m", 90).splitlines()))
    (tmp_path / "firmware" / "b.py").write_text(_func("table", 200))
    (tmp_path / "elsewhere.py").write_text(_func("ignored", 300))
    found = tool.long_functions(80, tmp_path)
    assert [(f.path, f.name, f.lines) for f in found] == [
        ("firmware/b.py", "table", 200), ("host/a.py", "C.m", 90), ("host/a.py", "long", 81)]
    monkeypatch.setitem(tool.ALLOW, "firmware/b.py::table", "a data table")
    assert [f.name for f in tool.long_functions(80, tmp_path)] == ["C.m", "long"]


def test_cli_rejects_a_bad_limit(tool, capsys):
    assert tool.main(["--max", "0"]) == 2
    assert "--max must be >= 1" in capsys.readouterr().err


def test_reports_long_parameter_lists_exempt_and_stale_pending(tmp_path, tool, monkeypatch):
    for d in ("host", "firmware", "protocol"):
        (tmp_path / d).mkdir()
    (tmp_path / "host" / "a.py").write_text(
        "def eight(a, b, c, d, e, f, g, h):\n    pass\n"
        "def nine(a, b, c, d, e, f, g, h, *, i):\n    pass\n"
        "def starred(a, b, c, d, e, f, g, *args, **kw):\n    pass\n"
        "class C:\n    def m(self, a, b, c, d, e, f, g, h):\n        pass\n"
        "    def n(self, a, b, c, d, e, f, g, h, i):\n        pass\n")
    (tmp_path / "protocol" / "p.py").write_text("def pack(buf, a, b, c, d, e, f, g, h, i):\n    pass\n")
    monkeypatch.setattr(tool, "EXEMPT_PARAMS", {})
    monkeypatch.setattr(tool, "PENDING_PARAMS", {})
    found = tool.long_parameter_lists(8, tmp_path)
    assert sorted((f.path, f.name, f.lines) for f in found) == [
        ("host/a.py", "C.n", 9), ("host/a.py", "nine", 9), ("host/a.py", "starred", 9), ("protocol/p.py", "pack", 10)]
    monkeypatch.setitem(tool.EXEMPT_PARAMS, "protocol/p.py::pack", "an allocation-free packer")
    monkeypatch.setitem(tool.PENDING_PARAMS, "host/a.py::nine", "another branch")
    monkeypatch.setitem(tool.PENDING_PARAMS, "host/a.py::eight", "folded meanwhile")
    found = tool.long_parameter_lists(8, tmp_path)
    assert sorted((f.name, f.lines) for f in found) == [("C.n", 9), ("eight", -1), ("starred", 9)]
