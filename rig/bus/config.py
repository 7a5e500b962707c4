"""Which CAN bus a real-time command runs on, and who makes the configured delay.

One set of options for every command (``add_bus_arguments``): any python-can interface and
channel (``socketcan`` on ``vcan0`` by default), the bit rate (passed to adapters that take
one; a vcan and the virtual interface ignore it), and ``--delay-stage``, the software delay
stage (rig.bus.delay_stage) for buses that cannot delay frames by themselves.

Who makes the delay, as the log's metadata says: "kernel netem" on socketcan without the
stage (``dip-rig vcan up --delay`` puts netem on the vcan), "software delay stage" with it,
"none" when no delay is configured. Any other interface with a delay and no stage is refused:
it would silently run without the delay.
"""

from __future__ import annotations

import argparse
import errno
import shutil
import subprocess
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from rig.errors import BusError, ConfigError
from rig.rig_config import RigConfig

if TYPE_CHECKING:
    import can

DelayMaker = Literal["kernel netem", "software delay stage", "none"]


@dataclass(frozen=True)
class BusOptions:
    """A python-can bus: ``interface`` and ``channel`` as python-can names them, bit/s."""

    interface: str = "socketcan"
    channel: str = "vcan0"
    bitrate: int = 500_000
    delay_stage: bool = False

    def delay_made_by(self, rig: RigConfig) -> DelayMaker:
        """Who makes ``rig``'s delays on this bus; ConfigError when nobody would."""
        if not rig.max_latency_ns:
            return "none"
        if self.delay_stage:
            return "software delay stage"
        if self.interface == "socketcan":
            return "kernel netem"
        raise ConfigError(f"the {self.interface} interface cannot delay frames by itself: add "
                          "--delay-stage (or use socketcan on a vcan with 'dip-rig vcan up')")

    def as_metadata(self) -> dict[str, str]:
        return {"bus.interface": self.interface, "bus.channel": self.channel,
                "bus.bitrate": str(self.bitrate), "bus.delay_stage": str(self.delay_stage)}


def add_bus_arguments(p: argparse.ArgumentParser, *, bitrate: bool = True) -> None:
    """The bus options. ``bitrate=False`` where the command has the rig's --bitrate already
    (add_rig_arguments): the bus then takes that one."""
    g = p.add_argument_group("bus (python-can)")
    g.add_argument("--interface", default="socketcan",
                   help="python-can interface: socketcan (default), virtual, pcan, kvaser, ...")
    g.add_argument("--channel", default="vcan0", help="python-can channel (default vcan0)")
    if bitrate:
        g.add_argument("--bitrate", type=int, default=500_000, help="CAN bit rate, bit/s")
    g.add_argument("--delay-stage", action="store_true",
                   help="make --delay in software (hold frames on delayed IDs until their rx "
                        "time), for buses that cannot delay by themselves")


def bus_options(args: argparse.Namespace) -> BusOptions:
    if args.bitrate <= 0:
        raise ConfigError(f"--bitrate must be positive, got {args.bitrate}")
    return BusOptions(interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                      delay_stage=args.delay_stage)


def open_bus(options: BusOptions) -> can.BusABC:
    """The bus, opened to receive its own frames back (the runner logs them on their echo).

    Raises :class:`BusError` with what to do when it cannot be opened.
    """
    import can  # heavy (0.5-0.7 s in UML): only here

    where = f"{options.interface} channel {options.channel}"
    try:
        return can.Bus(interface=options.interface, channel=options.channel,
                       bitrate=options.bitrate, receive_own_messages=True)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusError(f"python-can cannot open the {options.interface} interface here: "
                       f"{exc}") from exc
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            raise BusError("this kernel has no CAN support: use --interface virtual "
                           "--delay-stage, or run in User-Mode Linux (tests/uml)") from exc
        if exc.errno == errno.ENODEV:
            raise BusError(f"there is no CAN interface {options.channel}: create it with "
                           f"'dip-rig vcan up --channel {options.channel}' (as root)") from exc
        raise BusError(f"cannot open {where}: {exc}") from exc
    except (can.CanError, ValueError) as exc:
        raise BusError(f"cannot open {where}: {exc}") from exc


def qdisc_of(channel: str) -> str:
    """``tc qdisc show`` of a link, for the log ('' where tc is missing or fails)."""
    if shutil.which("tc") is None:
        return ""
    try:
        done = subprocess.run(["tc", "qdisc", "show", "dev", channel], capture_output=True,
                              text=True, timeout=5, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return done.stdout.strip() if done.returncode == 0 else ""
