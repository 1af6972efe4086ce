"""The ``facegeo`` command: a dispatcher over one module per subcommand in this package.

A subcommand module (``facegeo.cli.<name>``) defines ``HELP`` (one line), ``register(parser)`` that adds its arguments,
and ``run(args) -> int``. Its top-level imports stay light; heavy ones go inside ``run``, and only the module of the
command being run is imported beyond its ``HELP`` and ``register``. Shared helpers (model
resolution, landmarks of a photo, output guards) live in :mod:`facegeo.cli._common`. Errors from
:mod:`facegeo.errors` and operating-system errors (a folder that cannot be written, a full disk)
are printed as ``facegeo COMMAND: error: ...`` naming the path, with exit status 2 and no
traceback. Interrupts end a command with a message and without half-written outputs (every output
goes through :func:`facegeo.fileio.atomic_open`, whose temporaries go with the interrupt): SIGINT
(Ctrl-C) with exit status 130, SIGTERM with 143 (128 + the signal number, as shells report it).
Warnings of the library (a degenerate fit, a reference beyond the measured pose range) are
printed as ``facegeo COMMAND: warning: ...``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import warnings

from ..errors import FacegeoError

# name -> module; listed in the order ``facegeo --help`` shows them.
COMMANDS = {name: f"facegeo.cli.{name}" for name in ("demo", "generate", "render", "show", "flow", "fit", "transfer",
                                                   "landmarks", "batch", "track", "morph", "stitch")}
COMMANDS["edit-video"] = "facegeo.cli.edit_video"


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


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so it unwinds (and cleans up) like Ctrl-C."""


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def os_error_message(exc: OSError) -> str:
    """``exc`` as one line naming its path(s): ``cannot write out/a.png: Permission denied``."""
    reason = exc.strerror or str(exc)
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    if not paths:
        return reason
    return f"{' -> '.join(os.fsdecode(p) if isinstance(p, bytes) else str(p) for p in paths)}: {reason}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_named_command(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:   # not the main thread: leave SIGTERM alone
        previous = None
    try:
        with warnings.catch_warnings():
            warnings.showwarning = lambda message, *_a, **_k: print(f"facegeo {args.command}: warning: {message}",
                                                                    file=sys.stderr)
            return int(args._run(args) or 0)
    except FacegeoError as exc:
        print(f"facegeo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"facegeo {args.command}: error: {os_error_message(exc)}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"facegeo {args.command}: terminated (SIGTERM); no output was left half-written", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"facegeo {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
