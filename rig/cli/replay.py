"""``dip-rig replay`` and ``dip-rig log``: the commands that read run logs.

``replay LOG`` puts the frames back onto a bus; ``replay --check LOG`` re-simulates the
controller against the recorded feedback, ``replay --plant LOG`` the plant against the
recorded commands (exit status 1 when they differ from the log). ``log info|export|recover``
describe, convert and repair logs. A missing path is one line on stderr and exit status 2
(usage), a corrupt or foreign file one line and exit status 3 (rig.cli.main lists them).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from rig.bus.config import add_bus_arguments, bus_options
from rig.cli.args import (
    add_force_argument,
    add_plant_arguments,
    can_id_arg,
    gains_arg,
    refuse_existing,
)
from rig.errors import BusError, ConfigError

DIFFERENT = 1  # exit status of a re-simulation that does not reproduce the log


# -- option types -------------------------------------------------------------------------

def _id_list(text: str) -> list[int]:
    return [can_id_arg(part) for part in text.split(",") if part.strip()]


def _remap(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        old, sep, new = part.partition(":")
        if not sep:
            raise argparse.ArgumentTypeError(f"expected OLD:NEW, got {part!r}")
        out.append((can_id_arg(old), can_id_arg(new)))
    return out


def _signal_tolerance(text: str) -> tuple[str, int]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected SIGNAL=N, got {text!r}")
    try:
        n = int(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a whole number") from exc
    if n < 0:
        raise argparse.ArgumentTypeError(f"{name}: a tolerance must not be negative")
    return name.strip(), n


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("replay", help="put a log's frames back onto a bus, or re-simulate "
                                      "its controller (--check) or plant (--plant)")
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="a dip-rig run log")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="re-simulate the controller on the recorded feedback and check it "
                           "sends the recorded commands bit for bit")
    mode.add_argument("--plant", action="store_true",
                      help="re-simulate the plant FMU on the recorded commands and compare "
                           "with the recorded plant state; a log without one (a "
                           "controller's own log): compare the feedback the simulated drive "
                           "and encoders send with the logged feedback")
    g = p.add_argument_group("replay onto a bus")
    g.add_argument("--rate", type=float, default=1.0,
                   help="1 = real time (default), 2 = twice as fast, 0 = as fast as possible")
    g.add_argument("--start", type=float, default=0.0, metavar="SECONDS",
                   help="start this far after the log's first frame")
    g.add_argument("--end", type=float, metavar="SECONDS",
                   help="stop this far after the log's first frame")
    g.add_argument("--loop", type=int, default=1, metavar="N", help="replay N times")
    g.add_argument("--filter", type=_id_list, action="append", default=[], metavar="IDS",
                   help="only these CAN IDs (comma-separated, as logged; repeatable)")
    g.add_argument("--remap", type=_remap, action="append", default=[], metavar="OLD:NEW",
                   help="send the frames of ID OLD with ID NEW (repeatable)")
    g.add_argument("--virtual-time", action="store_true",
                   help="no wall clock: send at once, each frame stamped with its due time "
                        "(the virtual interface keeps it), timing error 0 by construction")
    add_bus_arguments(p)  # socketcan on vcan0 by default
    g = p.add_argument_group("--check: change the controller to see the check fail")
    gains = g.add_mutually_exclusive_group()
    gains.add_argument("--gains", type=gains_arg, metavar="K1,...,K6", help="other gains")
    gains.add_argument("--scale-gains", type=float, metavar="FACTOR",
                       help="every gain times FACTOR")
    add_plant_arguments(p)  # --param: with --plant, a plant other than the log's
    g = p.add_argument_group("--plant")
    g.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMU version (default 2)")
    g.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest state deviation that passes, SI units (default 1e-9)")
    g.add_argument("--horizon", type=float, default=0.1, metavar="SECONDS",
                   help="a log without plant states: restart the plant from the logged "
                        "feedback this often (default 0.1)")
    g.add_argument("--feedback-tolerance", type=_signal_tolerance, action="append",
                   default=[], metavar="SIGNAL=N",
                   help="a log without plant states: the largest difference that passes for "
                        "a feedback signal (named as the report names it, e.g. "
                        "encoder_upper.speed=60), in its raw units; repeatable")
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser("log", help="inspect, export or recover a run log")
    logs = p.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    q = logs.add_parser("info", help="duration, channels, nodes, configuration, delays, "
                                     "bus load")
    q.add_argument("log", type=Path, metavar="LOG.mcap")
    q.add_argument("--bitrate", type=int, default=500_000,
                   help="bit/s for the bus load when the log does not say (default 500000)")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q = logs.add_parser("export", help="frames to .log (candump), .asc, .blf; "
                                       "signals decoded with the DBC to .csv")
    q.add_argument("log", type=Path, metavar="LOG.mcap")
    q.add_argument("out", type=Path, metavar="OUT.{log,asc,blf,csv}")
    q.add_argument("--logged-signals", action="store_true",
                   help=".csv: the signal topics the nodes logged instead of the DBC decoding")
    q.add_argument("--dbc", type=Path,
                   help=".csv: another DBC than the rig's for the log's scaling")
    add_force_argument(q)
    q = logs.add_parser("merge", help="one log from the logs of a real-time run's sides "
                                      "(each frame once, every other topic kept)")
    q.add_argument("sides", type=Path, nargs="+", metavar="SIDE.mcap")
    q.add_argument("--out", type=Path, required=True, metavar="MERGED.mcap")
    add_force_argument(q)
    q = logs.add_parser("recover", help="a complete, indexed log from a truncated one")
    q.add_argument("broken", type=Path, metavar="BROKEN.mcap")
    q.add_argument("fixed", type=Path, metavar="FIXED.mcap")
    add_force_argument(q)



def _readable(path: Path) -> Path:
    if not path.exists():
        raise ConfigError(f"{path}: no such file")
    if not path.is_file():
        raise ConfigError(f"{path}: not a file")
    if not os.access(path, os.R_OK):
        raise ConfigError(f"{path}: not readable")
    return path


# -- replay --------------------------------------------------------------------------------

def _replay(args: argparse.Namespace) -> int:
    log = _readable(args.log)
    if args.check:
        return _check(args, log)
    if args.plant:
        return _plant(args, log)
    from rig.replay.player import ReplayOptions, VirtualClock, WallClock, replay

    ids = frozenset(i for group in args.filter for i in group) if args.filter else None
    remap = dict(pair for group in args.remap for pair in group)
    opts = ReplayOptions(rate=args.rate, start_s=args.start, end_s=args.end, loop=args.loop,
                         ids=ids, remap=remap)
    from rig.logs.reader import check_log
    check_log(log)  # a bad file fails before a bus is opened
    bus = _open_bus(args)
    try:
        report = replay(log, bus, opts, clock=VirtualClock() if args.virtual_time else WallClock())
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps({"frames": report.frames, "loops": report.loops,
                          "skipped": report.skipped, "duration_s": report.duration_s,
                          "clock": report.clock, "rate": report.rate,
                          "error": report.error.as_dict() if report.error else None}, indent=2))
    else:
        print(f"{log} -> {args.interface} {args.channel}: {report.describe()}")
    return 0


def _open_bus(args: argparse.Namespace) -> Any:
    options = bus_options(args)
    if options.delay_stage:
        raise ConfigError("--delay-stage does not apply to a replay: the recorded rx times "
                          "hold the run's delays already")
    if options.interface != "virtual":
        from rig.bus.config import open_bus
        return open_bus(options)
    import can

    # Not the shared opener: a virtual bus that received its own frames would keep them all,
    # and in virtual time it must keep each frame's timestamp (its due time) for receivers.
    try:
        return can.Bus(interface="virtual", channel=options.channel,
                       preserve_timestamps=args.virtual_time)
    except can.CanError as exc:
        raise BusError(f"cannot open virtual bus {options.channel!r}: {exc}") from exc


def _check(args: argparse.Namespace, log: Path) -> int:
    from dataclasses import replace

    from rig.replay.check import check_controller, scaled_gains
    from rig.rig_config import ControllerConfig

    def change(c: ControllerConfig) -> ControllerConfig:
        if args.gains is not None:
            return replace(c, gains=args.gains)
        if args.scale_gains is not None:
            return scaled_gains(c, args.scale_gains)
        return c

    report = check_controller(log, change)
    if args.json:
        d = report.first_difference
        print(json.dumps({"ok": report.ok, "recorded": report.recorded,
                          "produced": report.produced, "in_flight": report.in_flight,
                          "differing": report.differing,
                          "first_difference": d.describe() if d else None}, indent=2))
    else:
        print(("OK " if report.ok else "DIFFERENT ") + report.describe())
    return 0 if report.ok else DIFFERENT


def _plant(args: argparse.Namespace, log: Path) -> int:
    from cosim.plant.fmu_plant import Plant
    from cosim.plant.resim import resimulate_plant
    from cosim.sim_config import sim_config_of
    from rig.logs.reader import topics
    from rig.logs.run_config import read_logged_config
    from rig.logs.writer import TOPIC_STATE

    if not topics(log).get(TOPIC_STATE):
        return _plant_feedback(args, log)
    logged = read_logged_config(log)
    params = (logged.require_plant()[0].with_values(**dict(args.param)).validated()
              if args.param else None)
    with Plant(fmi_version=args.fmi, step_ns=sim_config_of(logged).plant_step_ns) as plant:
        report = resimulate_plant(log, plant=plant, params=params)
    ok = report.max_state_deviation <= args.tolerance and report.max_force_deviation_n == 0
    if args.json:
        print(json.dumps({"ok": ok, "states": report.states,
                          "max_deviation": report.max_deviation,
                          "max_force_deviation_n": report.max_force_deviation_n,
                          "worst_t_s": report.worst_t_ns * 1e-9,
                          "fmu_matches_log": report.fmu_matches_log}, indent=2))
    else:
        print(("OK " if ok else "DIFFERENT ") + report.describe()
              + f" (tolerance {args.tolerance:g})")
    return 0 if ok else DIFFERENT


def _plant_feedback(args: argparse.Namespace, log: Path) -> int:
    """``replay --plant`` on a log without plant states (cosim.plant.feedback_resim)."""
    from cosim.plant.feedback_resim import resimulate_feedback
    from cosim.plant.fmu_plant import Plant
    from cosim.sim_config import sim_config_of
    from rig.logs.run_config import read_logged_config
    from rig.plant_params import PlantParams
    from rig.rig_config import seconds_to_ns

    logged = read_logged_config(log)
    params = ((logged.params or PlantParams()).with_values(**dict(args.param)).validated()
              if args.param else None)
    with Plant(fmi_version=args.fmi, step_ns=sim_config_of(logged).plant_step_ns) as plant:
        report = resimulate_feedback(log, plant=plant, params=params,
                                     horizon_ns=seconds_to_ns(args.horizon, "--horizon"),
                                     tolerance=dict(args.feedback_tolerance))
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print(("OK " if report.ok else "DIFFERENT ") + report.describe())
    return 0 if report.ok else DIFFERENT


# -- log -----------------------------------------------------------------------------------

def _log(args: argparse.Namespace) -> int:
    if args.log_command == "info":
        return _info(args)
    if args.log_command == "export":
        return _export(args)
    if args.log_command == "merge":
        return _merge(args)
    return _recover(args)


def _info(args: argparse.Namespace) -> int:
    from rig.logs.info import log_info

    info = log_info(_readable(args.log), bitrate=args.bitrate)
    if args.json:
        print(json.dumps(info.as_dict(), indent=2, default=str))
        return 0
    print(f"{info.path}: {info.size_bytes} bytes, {info.state}")
    print(f"Duration: {info.duration_ns * 1e-9:.6f} s "
          f"({info.first_ns * 1e-9:.6f} .. {info.last_ns * 1e-9:.6f} s)")
    print("Channels:")
    for topic, ch in info.channels.items():
        print(f"  {topic:24s} {info.counts.get(topic, 0):8d} messages  "
              f"{ch.message_encoding}/{ch.schema_name}")
    print("Nodes seen (frames sent): " + ", ".join(
        f"{name or '(none)'} {n}" for name, n in sorted(info.senders.items())))
    print("Frames by ID: " + ", ".join(
        f"0x{cid:03X} {n}" for cid, n in sorted(info.frames_by_id.items())))
    config = info.metadata.get("config")
    if config:
        print("Configuration:")
        for key, value in config.items():
            print(f"  {key}: {value}")
    prov = info.metadata.get("provenance")
    if prov:
        print("Provenance: " + ", ".join(f"{k}={v}" for k, v in prov.items()))
    d = info.delays
    print("Measured delays (median / p99 / max, ms):")
    for name, stats in (("loop (SYNC -> command at drive)", d.loop),
                        ("command path (RPDO1 tx -> rx)", d.command),
                        ("feedback path (TPDO tx -> rx)", d.feedback)):
        if stats.count:
            print(f"  {name:33s} {stats.median_s * 1e3:8.3f} {stats.p99_s * 1e3:8.3f} "
                  f"{stats.max_s * 1e3:8.3f}  ({stats.count} frames)")
        else:
            print(f"  {name:33s} no frames")
    where = "from the log" if info.bitrate_from_log else "assumed, --bitrate"
    print(f"Bus load: {info.bus_load * 100:.2f} % at {info.bitrate} bit/s ({where}; "
          "worst-case bit stuffing)")
    return 0


def _export(args: argparse.Namespace) -> int:
    log = _readable(args.log)
    refuse_existing(args.out, force=args.force)
    suffix = args.out.suffix.lower()
    if suffix == ".csv":
        if args.logged_signals:
            from rig.logs.export import export_signals_csv
            rows = export_signals_csv(log, args.out)
            print(f"{args.out}: {rows} rows of logged signals")
        else:
            from rig.logs.dbc_export import export_dbc_csv
            rows = export_dbc_csv(log, args.out, args.dbc)
            used = args.dbc or "the rig's DBC for the log's scaling"
            print(f"{args.out}: {rows} frames decoded with {used}")
        return 0
    if args.logged_signals or args.dbc:
        raise ConfigError("--logged-signals and --dbc are for a .csv export")
    from rig.logs.export import export_frames
    from rig.logs.reader import check_log

    check_log(log)  # a bad file fails before python-can creates the output
    frames = export_frames(log, args.out)
    print(f"{args.out}: {frames} frames")
    return 0


def _merge(args: argparse.Namespace) -> int:
    from rig.logs.merge import merge_logs
    from rig.logs.reader import topics

    sides = [_readable(p) for p in args.sides]
    if any(p.resolve() == args.out.resolve() for p in sides):
        raise ConfigError(f"{args.out} is one of the logs to merge")
    refuse_existing(args.out, force=args.force)
    read = merge_logs(sides, args.out)
    counts = topics(args.out)
    print(f"{args.out}: {counts.get('/can/frames', 0)} frames from "
          + ", ".join(f"{s.side} ({s.frames}{'' if s.complete else ', cut short'})"
                      for s in read)
          + "; topics: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


def _recover(args: argparse.Namespace) -> int:
    from rig.logs.reader import recover

    broken = _readable(args.broken)
    refuse_existing(args.fixed, force=args.force)
    report = recover(broken, args.fixed)
    notes = []
    if report.chunks_lost:
        notes.append(f"{report.chunks_lost} damaged chunks left out")
    if report.bytes_lost:
        notes.append(f"{report.bytes_lost} bytes of "
                     + ("a cut-off chunk " if not report.source_complete else "")
                     + ("and damaged chunks " if report.chunks_lost else "") + "lost")
    elif not report.source_complete:
        notes.append("the source's writer did not finish it; nothing was lost")
    note = "; ".join(notes) or "the source was already complete and undamaged"
    print(f"{report.destination}: {report.messages} messages ({report.frames} frames, "
          f"{report.chunks} chunks, {report.metadata_records} metadata records) from "
          f"{report.source}; {note}")
    return 0


HANDLERS = {"replay": _replay, "log": _log}
