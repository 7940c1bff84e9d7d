"""No function in host/, firmware/ or protocol/ is over 80 lines (issue 13
§2): the tree itself checked with tools/long_functions.py's own check."""

import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "long_functions.py"


def _tool():
    spec = importlib.util.spec_from_file_location("long_functions", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_no_function_over_80_lines():
    tool = _tool()
    found = tool.long_functions(80)
    assert not found, "split these (or name a data table in ALLOW):\n" + "\n".join(
        "%5d  %s::%s" % (f.lines, f.path, f.name) for f in found)
