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
