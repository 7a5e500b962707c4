"""``dip-rig simulate``: one closed-loop episode on the rig, logged to MCAP."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rig.cli.args import (
    add_controller_arguments,
    add_fall_angle_argument,
    add_force_argument,
    add_plant_arguments,
    add_rig_arguments,
    add_rt_priority_argument,
    controller_config,
    default_log_path,
    plant_params,
    refuse_existing,
    rig_config,
    sim_config,
)
from rig.cli.summary import print_summary


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("simulate", help="one closed-loop episode on the rig (virtual time)")
    add_plant_arguments(p)
    add_controller_arguments(p)
    add_rig_arguments(p)
    p.add_argument("--duration", type=float, default=10.0, metavar="SECONDS")
    p.add_argument("--theta1", type=float, default=3.0, metavar="DEG", help="lower link tilt")
    p.add_argument("--theta2", type=float, default=3.0, metavar="DEG", help="upper link tilt")
    add_fall_angle_argument(p)
    p.add_argument("--out", type=Path, help="MCAP log path (default: logs/run-<time>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not write a log")
    add_force_argument(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--realtime", action="store_true",
                   help="run in real time on a CAN bus (the bus options below): the drive and "
                        "control sides as two processes, or one on python-can's virtual bus")
    p.add_argument("--one-process", action="store_true",
                   help="with --realtime: both sides in this process, on one bus; every frame "
                        "still crosses the bus (netem delays it on a vcan), and a machine with "
                        "one slow CPU (User-Mode Linux) keeps up better; the only way on "
                        "python-can's virtual bus")
    p.add_argument("--no-bringup", action="store_true",
                   help="skip the CANopen bring-up before the loop (as dip-rig control does it: "
                        "SDO configuration of the drive and encoders, logged with the run): "
                        "the devices run on their defaults, which are what it writes; the "
                        "loop then starts at t = 0 (with --one-process there is none)")
    add_rt_priority_argument(p, "both")
    p.add_argument("--wait", type=float, default=60.0, metavar="SECONDS",
                   help="with --realtime: how long a side may take to start")
    from rig.bus.config import add_bus_arguments
    add_bus_arguments(p, bitrate=False)












def _simulate(args: argparse.Namespace) -> int:
    from cosim.virtual.episode import EpisodeConfig, run_episode

    params = plant_params(args)
    cfg = EpisodeConfig(controller=controller_config(args, params), rig=rig_config(args),
                        sim=sim_config(args), params=params, duration_s=args.duration,
                        theta1_deg=args.theta1, theta2_deg=args.theta2,
                        fall_angle_deg=args.fall_angle)
    if not args.no_log:
        refuse_existing(args.out, force=args.force)
    log_path = None if args.no_log else (args.out or default_log_path())
    if args.realtime:
        from rig.cli.realtime import simulate_realtime
        return simulate_realtime(args, cfg, log_path)
    progress = None
    bar = None
    if sys.stderr.isatty() and not args.json and args.duration >= 5:
        from tqdm import tqdm
        bar = tqdm(total=round(args.duration, 1), unit="sim s", leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s")

        def progress(t: float) -> None:
            bar.update(round(t - bar.n, 1))
    bringup = None
    if not args.no_bringup:
        from cosim.virtual.bringup import VirtualBringup
        bringup = VirtualBringup()
    try:
        result = run_episode(cfg, log_path=log_path, on_progress=progress, bringup=bringup)
    finally:
        if bar is not None:
            bar.close()
    summary = result.as_dict()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_summary(summary, cfg)
    return 0


HANDLERS = {"simulate": _simulate}
