"""The ``dip-rig`` command line: one static table of commands, the composition root.

This package is the only place where ``rig`` (what stays with real hardware) and ``cosim`` (the
simulated plant side) meet. Parsing is a pure function (``parse_args``) kept apart from
``main``; each command module adds its own parsers and names its handlers, and imports what it
needs only when it runs, so ``--help`` is instant. Errors the user can fix (bad options, bad
parameters, a missing bus) print one clear line and exit 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Mapping, Sequence

from rig.cli import bringup, model, paper, realtime, replay, simulate, tune
from rig.errors import RigError

Handler = Callable[[argparse.Namespace], int]

# The commands, in the order --help lists them: each module's add_parsers and HANDLERS.
_MODULES = (model, simulate, realtime, tune, replay, paper, bringup)
COMMANDS: Mapping[str, Handler] = {name: fn for m in _MODULES for name, fn in m.HANDLERS.items()}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dip-rig", description="Double inverted pendulum FMU co-simulation rig on CAN.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for m in _MODULES:
        m.add_parsers(sub)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        status = COMMANDS[args.command](args)
        sys.stdout.flush()  # a reader that went away shows here, not at interpreter exit
        return status
    except RigError as exc:
        print(f"dip-rig {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`dip-rig log info x | head`): stop quietly
        # Python would flush stdout again at exit and print the error after all
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # what a shell reports for a program ended by SIGPIPE
    except OSError as exc:  # a full disk, a directory that is not there, no permission
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dip-rig {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dip-rig {args.command}: interrupted", file=sys.stderr)
        return 130
