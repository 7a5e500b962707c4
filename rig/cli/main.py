"""The ``dip-rig`` command line: one static table of commands, the composition root.

This package is the only place where ``rig`` (what stays with real hardware) and ``cosim`` (the
simulated plant side) meet. Parsing is a pure function (``parse_args``) kept apart from
``main``; each command module adds its own parsers and names its handlers, and imports what it
needs only when it runs, so ``--help`` is instant. Errors the user can fix (bad options, bad
parameters, a missing bus) print one clear line, never a traceback.

Exit status, every command:

- 0: done. A simulated run that ends with the pendulum down is done too: the fall is its
  result (``simulate`` prints "FELL at ..."; the delay studies expect falls).
- 1: the run or check failed: ``replay --check`` / ``--plant`` differ from the log, a
  real-time side lost the other, ``simulate --realtime`` whose sides did not both finish.
- 2: usage: argparse's own errors, and an option or configuration the rig refuses
  (:class:`ConfigError`: a non-finite or out-of-range number, ``--out`` over an existing file
  without ``--force``, a log path that is not there).
- 1 also: ``bringup`` refused a device (a required object missing, no CST, an SDO abort
  or no answer): nothing was enabled.
- 3: runtime error: any other :class:`RigError` (a corrupt log, the FMU, the bus) or an
  ``OSError`` (a full disk, no permission).
- 130: interrupted (Ctrl-C); 141: stdout closed early (``| head``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version

from rig.cli import bringup, model, paper, realtime, replay, simulate, tune
from rig.errors import ConfigError, RigError

Handler = Callable[[argparse.Namespace], int]

DONE, FAILED, USAGE, RUNTIME_ERROR = 0, 1, 2, 3

# The commands, in the order --help lists them: each module's add_parsers and HANDLERS.
_MODULES = (model, simulate, realtime, tune, replay, paper, bringup)
COMMANDS: Mapping[str, Handler] = {name: fn for m in _MODULES for name, fn in m.HANDLERS.items()}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dip-rig", description="Double inverted pendulum FMU co-simulation rig on CAN.",
        epilog="exit status: 0 done, 1 the run or check failed, 2 usage, 3 runtime error")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for m in _MODULES:
        m.add_parsers(sub)
    return parser


def _version() -> str:
    try:
        return version("dip-rig")
    except PackageNotFoundError:  # pragma: no cover - run from a checkout without install
        return "(not installed)"


def _float_options(parser: argparse.ArgumentParser) -> Iterator[tuple[str, str]]:
    """(dest, option string) of every float option, in every subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _float_options(sub)
        elif action.type is float:
            yield action.dest, (action.option_strings or [action.dest])[-1]


def check_numbers(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """Refuse a NaN or infinite value of any float option (``float()`` takes "nan", "inf"):
    :class:`ConfigError`, one line. Ranges are each option's own, checked where converted."""
    for dest, option in _float_options(parser):
        value = getattr(args, dest, None)
        for v in value if isinstance(value, list | tuple) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{option} must be a finite number, got {v!r}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_numbers(args, parser)
        status = COMMANDS[args.command](args)
        sys.stdout.flush()  # a reader that went away shows here, not at interpreter exit
        return status
    except RigError as exc:  # ConfigError: usage (2), a refused device: 1, the rest: 3
        print(f"dip-rig {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except BrokenPipeError:  # the reader went away (`dip-rig log info x | head`): stop quietly
        # Python would flush stdout again at exit and print the error after all
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # what a shell reports for a program ended by SIGPIPE
    except OSError as exc:  # a full disk, a directory that is not there, no permission
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dip-rig {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return RUNTIME_ERROR
    except KeyboardInterrupt:
        print(f"dip-rig {args.command}: interrupted", file=sys.stderr)
        return 130
