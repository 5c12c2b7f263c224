"""Entry point of the console script ``vrimit``: builds the parser from the command modules."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

from vrimit_tui import __version__
from vrimit_tui.cli import commands
from vrimit_tui.errors import VrimitError


def _command_modules() -> list[ModuleType]:
    found = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            found.append(importlib.import_module(f"{commands.__name__}.{info.name}"))
    return found


def build_parser() -> argparse.ArgumentParser:
    """The full ``vrimit`` parser, one sub-command per module in ``cli/commands``."""
    parser = argparse.ArgumentParser(
        prog="vrimit", description="VR hand-tracking teleoperation, demo collection and imitation learning.",
        epilog="Without a COMMAND, vrimit opens the operator app (`vrimit --synthetic` feeds it the built-in "
               "hand); `vrimit app --help` lists its options.",
    )
    parser.add_argument("--version", action="version", version=f"vrimit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _command_modules():
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


DEFAULT_COMMAND = "app"
"""What bare ``vrimit`` runs: the operator app. Its options work without naming it (``vrimit --synthetic``)."""


def _with_default_command(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``argv`` with the default command put in front unless it names a command or asks for top-level help."""
    commands = set()
    for action in parser._subparsers._group_actions if parser._subparsers else ():
        commands.update(getattr(action, "choices", None) or ())
    if argv and (argv[0] in commands or argv[0] in ("-h", "--help", "--version")):
        return argv
    return [DEFAULT_COMMAND, *argv]


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; user errors go to stderr with a non-zero status, never a traceback."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(_with_default_command(parser, argv))
    try:
        return int(args._run(args) or 0)
    except VrimitError as exc:
        print(f"vrimit: error: {exc.message}", file=sys.stderr)
        return exc.exit_status
    except ModuleNotFoundError as exc:
        # An optional package (ray, the HTS SDK) or a broken install: say which, not a traceback.
        package = exc.name or str(exc)
        print(f"vrimit: error: this needs the Python package {package!r}, which is not installed "
              f"(pip install {package.split('.')[0]}, or reinstall vrimit: pip install -e .)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vrimit: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`vrimit demos list | head`): nothing to report. Point stdout at
        # /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
