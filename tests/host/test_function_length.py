"""No function in host/, firmware/ or protocol/ is over 80 lines (issue 13
§2) or takes more than 8 parameters (issue 25): the tree itself checked
with tools/long_functions.py's own checks."""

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


def test_no_function_over_8_parameters():
    """Issue 25: small objects instead of long argument lists. Exempt: the
    allocation-free packers (EXEMPT_PARAMS, each with its reason); pending:
    files other branches were changing (PENDING_PARAMS, which must shrink)."""
    tool = _tool()
    found = tool.long_parameter_lists(8)
    assert not found, "take a small object instead (or name the reason in EXEMPT_PARAMS):\n" + "\n".join(
        "%5s  %s::%s" % ("stale" if f.lines < 0 else f.lines, f.path, f.name) for f in found)
    assert all(reason for reason in tool.EXEMPT_PARAMS.values())


def test_the_longest_host_parameter_lists_were_folded():
    """The lists issue 25 names (run_live 16, _robot_loop 22, _run_steps 19,
    apf._command 14) are at most 8 now, and none of them is exempt."""
    tool = _tool()
    counts = {"%s::%s" % (rel, name): tool.parameter_count(node) for rel, name, node in tool._functions(tool.ROOT)}
    for key in ("host/cohaptics/live.py::run_live", "host/cohaptics/sim/runner.py::_robot_loop",
                "host/cohaptics/sim/runner.py::_run_steps", "host/cohaptics/control/apf.py::_command",
                "host/cohaptics/control/apf.py::_avoid", "host/cohaptics/cell/robot.py::RobotNode.__init__"):
        assert counts[key] <= 8, key
        assert key not in tool.EXEMPT_PARAMS and key not in tool.PENDING_PARAMS
