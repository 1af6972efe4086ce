"""The ``facegeo`` command. Each subcommand lives in the module of its stage.

A subcommand module defines ``HELP`` (one line), ``register(parser)`` that adds its arguments,
and ``run(args) -> int``. Its top-level imports stay light; heavy ones go inside ``run``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from .errors import FacegeoError

# name -> module; listed in the order ``facegeo --help`` shows them.
COMMANDS = {
    "demo": "facegeo.demo",
    "generate": "facegeo.synth.cli",
    "render": "facegeo.render.cli",
    "show": "facegeo.inspect",
    "flow": "facegeo.flow.cli",
    "fit": "facegeo.fit.cli",
    "transfer": "facegeo.apps.transfer_cli",
}


def _available():
    for name, module in COMMANDS.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            yield name, importlib.import_module(module)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="facegeo", description="3D-aware facial expression transfer toolkit")
    parser.add_argument("--version", action="version", version=f"facegeo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in _available():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.register(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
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


if __name__ == "__main__":
    sys.exit(main())
