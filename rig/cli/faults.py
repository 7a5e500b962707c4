"""``--fault SPEC`` (repeatable) for the commands that run nodes: simulate, drive, control."""

from __future__ import annotations

import argparse
from typing import Any


def add_fault_argument(p: Any) -> None:
    """Add ``--fault`` to a parser or argument group."""
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a bus fault, KIND[:KEY=VALUE,...]; kinds: drop, delay, corrupt, "
                        "duplicate, malformed, silence, spoof, babble, fuzz (see "
                        "rig.bus.faults); e.g. drop:id=0x201,p=0.1  silence:node=controller,"
                        "at=2,for=0.5  spoof:id=0x201,rate=50; repeatable")


def add_injection_argument(p: Any) -> None:
    """Add ``--no-fault-injection`` (for ``drive`` and ``control``: one of two processes)."""
    p.add_argument("--no-fault-injection", action="store_true",
                   help="with --fault: leave the injected frames (spoof, babble, fuzz) to the "
                        "other process on the bus (dip-rig simulate --realtime gives it to "
                        "the control side, so they are sent once)")


def fault_specs(args: argparse.Namespace) -> tuple[str, ...]:
    """The ``--fault`` specs, each checked (ConfigError with a one-line reason if bad)."""
    from rig.bus.faults import parse_fault

    specs = tuple(getattr(args, "fault", None) or ())
    for text in specs:
        parse_fault(text)
    return specs
