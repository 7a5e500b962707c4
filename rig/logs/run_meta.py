"""Metadata records shared by every run log: library versions, and for real-time runs the
clock, the bus and who made the delay (so a log says how its times are to be read)."""

from __future__ import annotations

import platform
from functools import cache
from importlib.metadata import version

from rig.bus.config import BusOptions, DelayMaker, qdisc_of
from rig.realtime.clock import RunClock

REALTIME_CLOCK = "wall (CLOCK_MONOTONIC ns since clock.epoch_monotonic_ns)"
#: ``config`` field of a virtual-time run: its start as Unix time, ns (log times stay run
#: time from 0, so a run's log is the same run to run but for this field).
START_EPOCH_KEY = "clock.start_epoch_ns"


def library_versions() -> dict[str, str]:
    """Python and the versions of the libraries a run depends on, for provenance records."""
    return dict(_versions())


@cache
def _versions() -> tuple[tuple[str, str], ...]:
    # Read once a process: the versions of what it imported (a later pip install does not
    # change the modules it runs). importlib.metadata parses each package's METADATA with the
    # email parser: 1.8 ms for the five, each time a run's log was opened.
    libs = {name: version(name) for name in ("dip-rig", "fmpy", "python-can", "mcap", "numpy")}
    return (("python", platform.python_version()),
            *((f"version.{k}", v) for k, v in libs.items()))


def start_epoch_ns(metadata: dict[str, dict[str, str]]) -> int | None:
    """When the run's clock read 0, as Unix time in ns: a virtual-time run's recorded start,
    a real-time run's CLOCK_MONOTONIC epoch plus its CLOCK_REALTIME offset; None for a log
    that says neither (a python-can log: its times are Unix times already)."""
    config = metadata.get("config", {})
    try:
        if START_EPOCH_KEY in config:
            return int(config[START_EPOCH_KEY])
        if "clock.epoch_monotonic_ns" in config and "clock.realtime_offset_ns" in config:
            return int(config["clock.epoch_monotonic_ns"]) + int(
                config["clock.realtime_offset_ns"])
    except ValueError:
        return None
    return None


def realtime_fields(clock: RunClock, bus: BusOptions, delay_made_by: DelayMaker,
                    side: str) -> dict[str, str]:
    """The ``config`` record's fields of a real-time run on ``side`` ("drive", "control",
    "both" in one process, "merged")."""
    fields = {"clock": REALTIME_CLOCK, "clock.epoch_monotonic_ns": str(clock.epoch_ns),
              "clock.realtime_offset_ns": str(clock.offset_ns), "delay_made_by": delay_made_by,
              "side": side, **bus.as_metadata()}
    if bus.interface == "socketcan":
        fields["bus.qdisc"] = qdisc_of(bus.channel)
    return fields
