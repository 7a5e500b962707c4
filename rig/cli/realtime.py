"""The real-time commands: ``dip-rig drive``, ``dip-rig control``, ``dip-rig vcan up|down``, and
what ``dip-rig simulate --realtime`` runs.

The two sides take the same rig and bus options (they must agree: the launcher passes the
same ones to both). A side that stops because the other went silent says so on stderr and
exits 1; a requested stop (duration, NMT STOP, Ctrl-C, SIGTERM) exits 0.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from rig.bus.config import add_bus_arguments, bus_options
from rig.cli.args import (
    add_controller_arguments,
    add_fall_angle_argument,
    add_force_argument,
    add_plant_arguments,
    add_rig_arguments,
    add_rt_priority_argument,
    can_id_arg,
    controller_config,
    default_log_path,
    gains_arg,
    plant_params,
    refuse_existing,
    rig_config,
    sim_config,
)
from rig.cli.faults import add_injection_argument
from rig.cli.summary import print_summary
from rig.errors import ConfigError


def _side_arguments(p: argparse.ArgumentParser, side: str) -> None:
    g = p.add_argument_group("run")
    g.add_argument("--out", type=Path, help=f"MCAP log (default: logs/{side}-<time>.mcap)")
    g.add_argument("--no-log", action="store_true", help="do not write a log")
    add_force_argument(g)
    g.add_argument("--epoch-ns", type=int, metavar="NS",
                   help="CLOCK_MONOTONIC ns to count the run clock from (default: the start); "
                        "give both sides the same one to share a clock")
    g.add_argument("--clock-offset-ns", type=int, metavar="NS",
                   help="CLOCK_REALTIME - CLOCK_MONOTONIC ns for converting bus timestamps "
                        "(default: measured at the start); give both sides the same one so "
                        "that they agree on every frame's rx time")
    g.add_argument("--wait", type=float, default=30.0, metavar="SECONDS",
                   help="how long to wait for the other side to appear (default 30)")
    g.add_argument("--json", action="store_true", help="print a JSON summary")
    add_rt_priority_argument(g, side)
    add_injection_argument(g)


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("drive", help="the plant side in real time: FMU, drive and encoders on "
                                     "a CAN bus")
    add_plant_arguments(p)
    add_rig_arguments(p)
    add_bus_arguments(p, bitrate=False)
    p.add_argument("--duration", type=float, default=10.0, metavar="SECONDS",
                   help="plant time to run, from the controller's NMT START")
    p.add_argument("--theta1", type=float, default=3.0, metavar="DEG", help="lower link tilt")
    p.add_argument("--theta2", type=float, default=3.0, metavar="DEG", help="upper link tilt")
    add_fall_angle_argument(p)
    p.add_argument("--ready-file", type=Path, help="write this file once the bus is open")
    _side_arguments(p, "drive")

    p = sub.add_parser("control", help="the controller side in real time on a CAN bus")
    add_plant_arguments(p)
    add_controller_arguments(p)
    p.add_argument("--gains", type=gains_arg, metavar="K1,...,K6",
                   help="explicit gains (u = -K x, SI units) instead of a design")
    p.add_argument("--description", default="", help="what the explicit gains are")
    add_rig_arguments(p)
    add_bus_arguments(p, bitrate=False)
    p.add_argument("--duration", type=float, metavar="SECONDS",
                   help="stop after this long (default: when the drive side ends, or Ctrl-C)")
    b = p.add_argument_group("CANopen bring-up (as dip-rig bringup, before the loop)")
    b.add_argument("--no-bringup", action="store_true",
                   help="skip it: the drive and encoders were configured by hand (then the "
                        "rig's scaling is used as it is, 0x6076 included)")
    b.add_argument("--eds", type=Path, metavar="FILE",
                   help="the drive's EDS (default: the rig's rig/canopen/drive.eds)")
    b.add_argument("--encoder-eds", type=Path, metavar="FILE",
                   help="the encoders' EDS (default: rig/canopen/encoder.eds)")
    b.add_argument("--sdo-timeout", type=float, default=0.5, metavar="SECONDS")
    _side_arguments(p, "control")

    p = sub.add_parser("vcan", help="create or delete a vcan whose delay netem makes (root)")
    actions = p.add_subparsers(dest="vcan_action", required=True, metavar="ACTION")
    up = actions.add_parser("up", help="create the vcan (echo=1), add the delay, verify it")
    up.add_argument("--channel", default="vcan0")
    up.add_argument("--delay", type=float, default=0.0, metavar="SECONDS",
                    help="latency on the command path (the command IDs)")
    up.add_argument("--feedback-delay", type=float, default=0.0, metavar="SECONDS",
                    help="latency on every other ID")
    up.add_argument("--jitter", type=float, default=0.0, metavar="SECONDS",
                    help="uniform random extra latency per frame on the delayed paths, "
                         "0..SECONDS (as the rig's --jitter)")
    up.add_argument("--command-id", type=can_id_arg, action="append", metavar="ID",
                    help="a command-path CAN ID (repeatable; default 0x201, the drive's RPDO1)")
    up.add_argument("--no-verify", action="store_true", help="skip the probe frames")
    up.add_argument("--json", action="store_true", help="print the status as JSON")
    down = actions.add_parser("down", help="delete the vcan and its qdiscs")
    down.add_argument("--channel", default="vcan0")



def _log_path(args: argparse.Namespace, side: str) -> Path | None:
    if args.no_log:
        return None
    refuse_existing(args.out, force=args.force)
    return args.out or default_log_path(side)


def _finish(outcome: Any, args: argparse.Namespace, line: str) -> int:
    if args.json:
        print(json.dumps(outcome.summary, indent=2, default=str))
    else:
        print(line)
        if outcome.log_path:
            print(f"Log: {outcome.log_path}")
    if outcome.remote_lost:
        print(f"dip-rig {outcome.side}: stopped: {outcome.stop_reason}", file=sys.stderr)
        return 1
    return 0


def _pacing_line(runner: dict[str, Any]) -> str:
    p = runner["pacing"]
    rx = p["rx_handling"]["median_s"]
    text = f"load {p['load'] * 100:.1f} %, rx handling p50 {rx * 1e3:.3f} ms"
    if "period_jitter" in p:
        j, late = p["period_jitter"], p["lateness"]
        by = p.get("overrun_causes") or {}
        causes = f" ({', '.join(f'{n} {c}' for c, n in sorted(by.items()))})" if by else ""
        text = (f"{p.get('timer', 'sync')} period jitter p50 {j['median_s'] * 1e3:.3f} ms, p99 "
                f"{j['p99_s'] * 1e3:.3f} ms, max {j['max_s'] * 1e3:.3f} ms; lateness p99 "
                f"{late['p99_s'] * 1e3:.3f} ms; {p['overruns']} overruns{causes}; " + text)
    return text


def _drive(args: argparse.Namespace) -> int:
    from cosim.realtime.plant_side import run_drive
    from cosim.virtual.episode import PlantRunConfig

    run = PlantRunConfig(rig=rig_config(args), sim=sim_config(args), params=plant_params(args),
                         duration_s=args.duration, theta1_deg=args.theta1,
                         theta2_deg=args.theta2, fall_angle_deg=args.fall_angle)
    outcome = run_drive(run, bus_options(args), log_path=_log_path(args, "drive"),
                        epoch_ns=args.epoch_ns, clock_offset_ns=args.clock_offset_ns,
                        ready_file=args.ready_file,
                        startup_timeout_s=args.wait, rt_priority=args.rt_priority,
                        inject_faults=not args.no_fault_injection)
    r = outcome.summary["result"]
    verdict = ("held upright" if r["stabilized"] else f"FELL ({r['stop_reason']})" if r["fell"]
               else "not held to the end")
    return _finish(outcome, args, f"Drive side: {verdict} over {r['sim_time_s']:.2f} s of plant "
                                  f"time ({outcome.stop_reason}); "
                                  f"{_pacing_line(outcome.summary['runner'])}")


def _control(args: argparse.Namespace) -> int:
    from rig.realtime.control_side import run_control
    from rig.rig_config import ControllerConfig, finite_non_negative

    # a rig option every side takes; the simulated encoders' only, still refused when bad
    finite_non_negative(args.encoder_noise, "encoder noise")

    if args.gains is not None:
        if args.lqr or args.zeta is not None or args.wn is not None:
            raise ConfigError("choose either --gains or a design (--lqr, --zeta/--wn)")
        controller = ControllerConfig(gains=args.gains, max_force_n=args.max_force,
                                      description=args.description or "explicit gains",
                                      reenable=args.reenable)
    else:
        controller = controller_config(args, plant_params(args))
    bringup = None
    if not args.no_bringup:
        from rig.realtime.control_side import BringupOptions

        for path in (args.eds, args.encoder_eds):
            if path is not None and not path.is_file():
                raise ConfigError(f"EDS file {path} does not exist")
        progress = None if args.json else (lambda line: print(f"bring-up: {line}", flush=True))
        bringup = BringupOptions(eds=args.eds, encoder_eds=args.encoder_eds,
                                 sdo_timeout_s=args.sdo_timeout, progress=progress)
    elif args.eds is not None or args.encoder_eds is not None:
        raise ConfigError("--eds and --encoder-eds are for the bring-up: drop --no-bringup")
    outcome = run_control(rig_config(args), controller, bus_options(args),
                          log_path=_log_path(args, "control"), epoch_ns=args.epoch_ns,
                          clock_offset_ns=args.clock_offset_ns,
                          duration_s=args.duration, startup_timeout_s=args.wait,
                          bringup=bringup, rt_priority=args.rt_priority,
                          inject_faults=not args.no_fault_injection)
    c = outcome.summary["controller"]
    return _finish(outcome, args, f"Control side: {c['sync_cycles']} cycles, {c['commands']} "
                                  f"commands ({outcome.stop_reason}); "
                                  f"{_pacing_line(outcome.summary['runner'])}")


def _vcan(args: argparse.Namespace) -> int:
    from rig.bus.vcan import DEFAULT_COMMAND_IDS, vcan_down, vcan_up

    if args.vcan_action == "down":
        existed = vcan_down(args.channel)
        print(f"{args.channel}: {'deleted' if existed else 'there was none'}")
        return 0
    status = vcan_up(args.channel, command_delay_s=args.delay,
                     feedback_delay_s=args.feedback_delay,
                     command_ids=tuple(args.command_id or DEFAULT_COMMAND_IDS),
                     jitter_s=args.jitter, verify=not args.no_verify)
    if args.json:
        print(json.dumps({"channel": status.channel, "echo": status.echo,
                          "command_delay_s": status.command_delay_s,
                          "feedback_delay_s": status.feedback_delay_s,
                          "command_ids": list(status.command_ids), "qdisc": status.qdisc,
                          "probes": [{"can_id": p.can_id, "path": p.path,
                                      "expected_s": p.expected_s, "median_s": p.median_s,
                                      "p99_s": p.p99_s} for p in status.probes]}, indent=2))
        return 0
    ids = ", ".join(f"0x{i:03X}" for i in status.command_ids)
    print(f"{status.channel} ready (echo=1): command path ({ids}) "
          f"{status.command_delay_s * 1e3:g} ms, feedback path "
          f"{status.feedback_delay_s * 1e3:g} ms, made by netem")
    for probe in status.probes:
        print(f"  probe {probe.describe()}")
    return 0


def simulate_realtime(args: argparse.Namespace, cfg: Any, log_path: Path | None) -> int:
    """``dip-rig simulate --realtime``: both sides as processes, or in this one
    (``--one-process``, and always on python-can's virtual bus)."""
    bus = bus_options(args)
    if bus.interface == "virtual" or args.one_process:
        from cosim.realtime.episode import run_realtime_episode

        result, runner = run_realtime_episode(cfg, bus, log_path=log_path,
                                              rt_priority=args.rt_priority)
        summary = {**result.as_dict(), "realtime": {"delay_made_by": bus.delay_made_by(cfg.rig),
                                                    "both": runner.as_dict()}}
        _report(summary, cfg, args, [])
        return 130 if runner.interrupted else 0
    from rig.cli.launcher import run_realtime_processes, side_paths

    if log_path is not None:  # the sides' own logs go beside it
        refuse_existing(*side_paths(log_path).values(), force=args.force)
    with tempfile.TemporaryDirectory() as tmp:
        out = log_path or Path(tmp) / "run.mcap"
        run = run_realtime_processes(cfg, bus, out, startup_timeout_s=args.wait,
                                     rt_priority=args.rt_priority,
                                     bringup=not args.no_bringup)
        summary = dict(run.summary)
        if log_path is None:
            summary["log_path"] = None
        if not run.ok:
            return _failed(run, args, keep_log=log_path is not None)
        _report(summary, cfg, args, run.notes)
        return 130 if run.interrupted else 0


def _report(summary: dict[str, Any], cfg: Any, args: argparse.Namespace,
            notes: list[str]) -> None:
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
        return
    print_summary(summary, cfg)
    rt = summary["realtime"]
    print(f"Real time, delay made by {rt['delay_made_by']}:")
    for side in ("drive", "control", "both"):
        if rt.get(side):
            print(f"  {side}: {_pacing_line(rt[side])}")
    command = (summary.get("loop_delay") or {}).get("command")
    if command and command["count"]:
        print(f"  command frames: configured {cfg.rig.command_delay_ns / 1e6:.3f} ms, measured "
              f"median {command['median_s'] * 1e3:.3f} ms, p99 {command['p99_s'] * 1e3:.3f} ms")
    for note in notes:
        print(f"  note: {note}")


def _failed(run: Any, args: argparse.Namespace, *, keep_log: bool) -> int:
    if args.json:
        print(json.dumps(run.summary, indent=2, default=str))
    for note in run.notes:
        print(f"dip-rig simulate: {note}", file=sys.stderr)
    if run.merged_log is not None and keep_log:  # with --no-log it was a temporary file
        print(f"Log (what the sides wrote): {run.merged_log}", file=sys.stderr)
    return 130 if run.interrupted else 1


HANDLERS = {"drive": _drive, "control": _control, "vcan": _vcan}
