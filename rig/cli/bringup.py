"""``dip-rig bringup``: the rig's CANopen master configures drive and encoders, then starts them.

The work is rig.canopen.bringup's; this module parses, opens the bus through the ``canopen``
library and prints. ``--dry-run`` prints the SDO writes from the EDS files without a bus.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rig.bus.config import add_bus_arguments, bus_options
from rig.errors import ConfigError


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("bringup", help="CANopen bring-up: check and configure drive and encoders "
                                       "(SDO), then NMT start")
    add_bus_arguments(p)
    p.add_argument("--nodes", default="1,2,3",
                   help="node ids to bring up (default 1,2,3: drive, lower and upper encoder)")
    p.add_argument("--eds", type=Path, metavar="FILE",
                   help="the drive's EDS (default: the rig's rig/canopen/drive.eds)")
    p.add_argument("--encoder-eds", type=Path, metavar="FILE",
                   help="the encoders' EDS (default: rig/canopen/encoder.eds)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the SDO writes the EDS files and the rig call for; no bus")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--wait-boot", action="store_true",
                   help="wait for the nodes' own boot-up (power-on) instead of resetting their "
                        "communication")
    p.add_argument("--boot-timeout", type=float, default=2.0, metavar="SECONDS")
    p.add_argument("--sdo-timeout", type=float, default=0.5, metavar="SECONDS")


def _nodes(text: str) -> list[int]:
    try:
        ids = [int(part, 0) for part in text.split(",") if part.strip()]
    except ValueError as exc:
        raise ConfigError(f"--nodes: expected node ids like 1,2,3, got {text!r}") from exc
    if not ids or any(not 1 <= i <= 127 for i in ids):
        raise ConfigError(f"--nodes: node ids must be 1..127, got {text!r}")
    return ids


def _bringup(args: argparse.Namespace) -> int:
    from rig.canopen.bringup import bring_up, default_eds, role_of
    from rig.rig_config import RigConfig

    ids = _nodes(args.nodes)
    eds = {i: (args.eds if role_of(i) == "drive" else args.encoder_eds) or default_eds(i)
           for i in ids}
    for path in eds.values():
        if not Path(path).is_file():
            raise ConfigError(f"EDS file {path} does not exist")
    rig = RigConfig()
    progress = None if args.json else print
    if args.dry_run:
        report = bring_up(None, rig, node_ids=ids, eds=eds, dry_run=True)
    else:
        from rig.bus.config import open_bus
        from rig.canopen.bringup import bring_up_on_bus

        with open_bus(bus_options(args)) as bus:
            report = bring_up_on_bus(bus, rig, node_ids=ids, eds=eds, progress=progress,
                                     boot_timeout_s=args.boot_timeout,
                                     sdo_timeout_s=args.sdo_timeout, wait_boot=args.wait_boot)
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
        return 0
    for device in report.devices:
        if args.dry_run:
            for w in device.written:
                print(f"node {w['node_id']}: write 0x{w['index']:04X}:{w['subindex']:02X} = "
                      f"0x{w['value']:X}  {w['what']}")
        for name in device.missing:
            print(f"node {device.node_id}: optional object {name} not in the EDS")
    if not args.dry_run:
        print("bring-up done: " + ", ".join(f"node {d.node_id} ({d.role})"
                                            for d in report.devices) + " operational")
    return 0


HANDLERS = {"bringup": _bringup}
