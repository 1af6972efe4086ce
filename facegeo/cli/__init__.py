"""The ``facegeo`` command: a dispatcher over one module per subcommand in this package.

A subcommand module (``facegeo.cli.<name>``) defines ``HELP`` (one line), ``register(parser)`` that adds its arguments,
and ``run(args) -> int``. Its top-level imports stay light; heavy ones go inside ``run``, and only the module of the
command being run is imported beyond its ``HELP`` and ``register``. Shared helpers (model
resolution, landmarks of a photo, output guards) live in :mod:`facegeo.cli._common`. Errors from
:mod:`facegeo.errors` are printed as ``facegeo COMMAND: error: ...`` with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import FacegeoError

# name -> module; listed in the order ``facegeo --help`` shows them.
COMMANDS = {name: f"facegeo.cli.{name}" for name in ("demo", "generate", "render", "show", "flow", "fit", "transfer", "landmarks")}


def build_parser(commands=None) -> argparse.ArgumentParser:
    """The ``facegeo`` parser with the subcommands ``commands`` (default: all of :data:`COMMANDS`)."""
    from .. import __version__

    parser = argparse.ArgumentParser(prog="facegeo", description="3D-aware facial expression transfer toolkit")
    parser.add_argument("--version", action="version", version=f"facegeo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in commands or COMMANDS:
        module = importlib.import_module(COMMANDS[name])
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.register(p)
        p.set_defaults(_run=module.run)
    return parser


def _named_command(argv) -> list[str] | None:
    """``[name]`` when the first positional argument names a command (only its module is loaded)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return [first] if first in COMMANDS else None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_named_command(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except FacegeoError as exc:
        print(f"facegeo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"facegeo {args.command}: interrupted", file=sys.stderr)
        return 130
