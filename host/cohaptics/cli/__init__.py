"""The ``cohaptics`` command line.

Each subcommand lives in its own module here and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a
callable taking the parsed arguments and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from typing import Sequence

from cohaptics.errors import CohapticsError

# Order is the order shown in --help.
SUBCOMMANDS = (
    "demo", "experiment", "emulate", "scan", "info", "pattern", "render", "config",
    "flash", "calibrate", "run", "analyze", "keys", "cell", "node",
)


def version_line() -> str:
    """E.g. ``cohaptics 0.1.0 (protocol 1.0, bundled firmware 0.2.0)``: the SDK,
    the protocol it speaks and the firmware `cohaptics flash` would deploy."""
    import cohaptics
    import cohaptics_protocol as P
    from recyglide.device import FW_VERSION

    return "cohaptics %s (protocol %d.%d, bundled firmware %s)" % (
        cohaptics.__version__, P.PROTO_MAJOR, P.PROTO_MINOR, ".".join(str(v) for v in FW_VERSION))


_LITERAL = re.compile(r"``([^`]+)``")
_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def plain_text(text: str | None) -> str | None:
    """Help text from docstrings without reST markup: ``x`` and :class:`~a.x` read as x."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if "~" in m.group(0) else m.group(1), text)
    return _LITERAL.sub(r"\1", text)


def _plain_help(parser: argparse.ArgumentParser) -> None:
    # The subcommands use their module docstrings as help: strip the markup
    # once here, for every parser and option, rather than in each module.
    parser.description = plain_text(parser.description)
    parser.epilog = plain_text(parser.epilog)
    for action in parser._actions:
        if isinstance(action.help, str):
            action.help = plain_text(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _plain_help(child)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cohaptics",
        description="CoHaptics: RecyGlide haptic display, APF collision avoidance and the paper's experiments.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'cohaptics COMMAND --help' for examples.",
    )
    parser.add_argument("--version", action="version", version=version_line())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module("cohaptics.cli." + name)
        except ModuleNotFoundError as e:
            if e.name == "cohaptics.cli." + name:
                continue  # subcommand not part of this build
            raise
        module.register(sub)
    _plain_help(parser)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    # A warning at the command line is one line that says what to do (the
    # message), not the source line Python shows by default.
    return "cohaptics: warning: %s\n" % message


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    warnings.formatwarning = _one_line_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CohapticsError as e:
        print("cohaptics %s: error: %s" % (args.command, e), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cohaptics %s: interrupted" % args.command, file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Output piped into e.g. head, which has exited: not an error of ours.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
