"""Options and conversions that several commands share (plant, controller, rig, log path).

The rig options include the simulation's (``--encoder-noise``): every command that takes the
rig's takes it, and the ones that simulate read it with :func:`sim_config`.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

LOG_DIR = Path(__file__).resolve().parents[2] / "logs"


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from exc


def gains_arg(text: str) -> tuple[float, ...]:
    """argparse type: six comma-separated state-feedback gains k1,...,k6 (SI units)."""
    try:
        gains = tuple(float(g) for g in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"gains must be numbers: {text!r}") from exc
    if len(gains) != 6:
        raise argparse.ArgumentTypeError(f"need six gains k1,...,k6, got {len(gains)}")
    return gains


def can_id_arg(text: str) -> int:
    """argparse type: a CAN identifier, decimal or 0x-hex, up to 29 bits."""
    try:
        value = int(text.strip(), 0)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CAN ID (0x201 or 513)") from exc
    if not 0 <= value <= 0x1FFF_FFFF:
        raise argparse.ArgumentTypeError(f"CAN ID {text} does not fit 29 bits")
    return value


def add_plant_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param", action="append", type=_param, default=[], metavar="NAME=VALUE",
                   help="override a plant parameter (FMU names: Mc, m1, m2, L1, L2, l1, l2, "
                        "J1, J2, f, b1, b2, g, track_limit); repeatable")


def add_fall_angle_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fall-angle", type=float, default=30.0, metavar="DEG",
                   help="either link beyond this is a fall, which ends the run (default 30); "
                        "a fault run that must go on after the drive stopped: a large value, "
                        "with --param track_limit=... for the cart")


def plant_params(args: argparse.Namespace) -> Any:
    from rig.plant_params import PlantParams

    return PlantParams().with_values(**dict(args.param)).validated()


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("controller (default: LQR)")
    g.add_argument("--lqr", action="store_true", help="LQR gains (the default)")
    g.add_argument("--zeta", type=float, help="pole placement: damping factor of the dominant pair")
    g.add_argument("--wn", type=float, help="pole placement: natural frequency, rad/s")
    g.add_argument("--max-force", type=float, default=100.0, help="output saturation, N")
    g.add_argument("--reenable", action="store_true",
                   help="after a safe stop, enable the drive again (fault reset included) once "
                        "the feedback is back (default: stay stopped)")


def add_rig_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("rig")
    g.add_argument("--delay", type=float, default=0.0, metavar="SECONDS",
                   help="added latency on the command path (controller -> drive)")
    g.add_argument("--feedback-delay", type=float, default=0.0, metavar="SECONDS",
                   help="added latency on the feedback path (sensors -> controller)")
    g.add_argument("--period", type=float, default=0.005, metavar="SECONDS",
                   help="control period (SYNC interval)")
    g.add_argument("--bitrate", type=int, default=500_000, help="CAN bit rate, bit/s")
    g.add_argument("--seed", type=int, default=0, help="seed for noise and jitter")
    g.add_argument("--jitter", type=float, default=0.0, metavar="SECONDS",
                   help="uniform random extra latency per frame, 0..SECONDS (seeded)")
    g.add_argument("--encoder-noise", type=float, default=0.0, metavar="COUNTS",
                   help="std dev of angle encoder noise, counts (seeded)")
    s = p.add_argument_group("supervision (in control periods; a loaded or slow host may "
                             "need more than the defaults)")
    s.add_argument("--feedback-timeout", type=int, default=2, metavar="PERIODS",
                   help="the controller quick-stops the drive when no complete feedback set "
                        "came for this many periods (default 2)")
    s.add_argument("--rpdo-timeout", type=int, default=3, metavar="PERIODS",
                   help="the drive quick-stops when no command (RPDO1) came for this many "
                        "periods (default 3)")
    s.add_argument("--sync-timeout", type=int, default=3, metavar="PERIODS",
                   help="the drive quick-stops when no SYNC came for this many periods "
                        "(default 3)")
    from rig.cli.faults import add_fault_argument
    add_fault_argument(g)


def controller_config(args: argparse.Namespace, params: Any) -> Any:
    from rig.control.design import lqr_gains, place_gains
    from rig.control.linear_model import LinearModel

    model = LinearModel.upright(params)
    if (args.zeta is None) != (args.wn is None):
        raise ConfigError("pole placement needs both --zeta and --wn")
    if args.zeta is not None:
        if args.lqr:
            raise ConfigError("choose either --lqr or --zeta/--wn, not both")
        gains = place_gains(model, args.zeta, args.wn)
    else:
        gains = lqr_gains(model)
    return dataclasses.replace(gains.controller(args.max_force), reenable=args.reenable)


def rig_config(args: argparse.Namespace) -> Any:
    from rig.cli.faults import fault_specs
    from rig.rig_config import RigConfig, seconds_to_ns

    return RigConfig(control_period_ns=seconds_to_ns(args.period, "--period"),
                     bitrate=args.bitrate, seed=args.seed,
                     feedback_timeout_periods=args.feedback_timeout,
                     rpdo_timeout_periods=args.rpdo_timeout,
                     sync_timeout_periods=args.sync_timeout,
                     latency_jitter_ns=seconds_to_ns(args.jitter, "--jitter"),
                     faults=fault_specs(args)).with_delay(
                         command_s=args.delay, feedback_s=args.feedback_delay)


def sim_config(args: argparse.Namespace) -> Any:
    """The simulation's settings among the rig options (cosim.sim_config.SimConfig)."""
    from cosim.sim_config import SimConfig

    return SimConfig(encoder_noise_counts=args.encoder_noise)


def default_log_path(prefix: str = "run") -> Path:
    LOG_DIR.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = LOG_DIR / f"{prefix}-{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = LOG_DIR / f"{prefix}-{stamp}-{n}.mcap"
    return path


def add_force_argument(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--force``: the command may overwrite its output file (see :func:`refuse_existing`)."""
    p.add_argument("--force", action="store_true",
                   help="overwrite the output file if it exists (default: refuse)")


def refuse_existing(*paths: Path | None, force: bool) -> None:
    """Refuse to overwrite an existing output file unless ``--force``: ConfigError, one line."""
    for path in paths:
        if path is not None and not force and (path.exists() or path.is_symlink()):
            raise ConfigError(f"{path} exists; give --force to overwrite it")


def add_rt_priority_argument(p: Any, side: str = "control") -> None:
    """``--rt-priority``: what a real-time side asks of the OS (rig.realtime.priority); the
    drive side's default is one above the control side's."""
    from rig.realtime.priority import DEFAULT_PRIORITY, drive_priority

    default = drive_priority(DEFAULT_PRIORITY) if side == "drive" else DEFAULT_PRIORITY
    more = (" (one above the control side's: it stands for hardware)" if side == "drive" else
            "; with two processes the drive side gets N+1" if side == "both" else "")
    p.add_argument("--rt-priority", type=int, default=default, metavar="N",
                   help=f"ask for SCHED_FIFO priority N (1-99) and locked memory for the run "
                        f"(granted to root; default {default}{more}; 0: an ordinary process)")
