"""``dip-rig simulate --realtime``: the two sides as two processes, started, watched, stopped.

The drive side starts first (it loads the FMU and opens the bus, then writes a ready file);
then the control side, whose NMT START starts the plant. Both get the launcher's CLOCK_MONOTONIC
epoch and realtime offset, so their logs share one run clock and both sides put every frame at
the same rx time. Each ends by itself: the drive after the duration
(its STOPPED heartbeat ends the controller), either when the other goes silent. The launcher
only steps in when one is stuck: it sends SIGTERM (the process still stops cleanly and closes
its log), then SIGKILL. SIGINT or SIGTERM to the launcher is passed on to both as SIGTERM.
At the end the side logs are merged into one (rig.logs.merge) and judged.

Call sequence: ``run_realtime_processes(cfg, bus, out)`` once -> :class:`RealtimeRun`.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.bus.config import BusOptions, open_bus
from rig.errors import ConfigError, LogFormatError, RigError
from rig.logs.reader import read_frames, read_metadata
from rig.plant_params import PlantParams
from rig.realtime.clock import realtime_offset_ns
from rig.realtime.priority import DEFAULT_PRIORITY, drive_priority
from rig.rig_config import NS, RigConfig

if TYPE_CHECKING:
    from cosim.sim_config import SimConfig
    from cosim.virtual.episode import EpisodeConfig

GRACE_S = 5.0  # a side whose partner ended gets this long to notice and stop by itself
INTERRUPT_GRACE_S = 1.0  # after Ctrl-C, the sides get this long to stop on their own SIGINT
_POLL_S = 0.02


@dataclass
class RealtimeRun:
    """What a two-process run produced: the merged verdict, the logs, the exit codes."""

    summary: dict[str, Any]
    merged_log: Path | None
    side_logs: dict[str, Path]
    exit_codes: dict[str, int]
    interrupted: bool = False  # SIGINT or SIGTERM ended it early
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(rc == 0 for rc in self.exit_codes.values()) and self.merged_log is not None


def side_paths(out: Path) -> dict[str, Path]:
    """Where the sides' own logs go, beside the merged log ``out``."""
    return {side: out.with_name(f"{out.stem}.{side}{out.suffix or '.mcap'}")
            for side in ("drive", "control")}


# --- the command lines (rig.cli.realtime parses them; tests check the round trip) ----------
def _seconds(ns: int) -> str:
    return repr(ns / NS)


def _round_trip(argv: list[str], config: object, build: Any, what: str) -> list[str]:
    """``argv`` when add_rig_arguments parses it and ``build`` makes ``config`` of it again;
    ConfigError naming ``what`` the options can say when they cannot say ``config``."""
    from rig.cli.args import add_rig_arguments

    parser = argparse.ArgumentParser()
    add_rig_arguments(parser)
    if build(parser.parse_args(argv)) != config:
        raise ConfigError("this configuration has settings the command line cannot pass to "
                          f"the side processes (only {what})")
    return argv


def rig_argv(rig: RigConfig) -> list[str]:
    """Options that rebuild ``rig`` through add_rig_arguments; ConfigError for what they
    cannot say."""
    from rig.cli.args import rig_config

    return _round_trip(["--period", _seconds(rig.control_period_ns),
                        "--delay", _seconds(rig.command_delay_ns),
                        "--feedback-delay", _seconds(rig.feedback_delay_ns),
                        "--bitrate", str(rig.bitrate), "--seed", str(rig.seed),
                        "--jitter", _seconds(rig.latency_jitter_ns),
                        "--feedback-timeout", str(rig.feedback_timeout_periods),
                        "--rpdo-timeout", str(rig.rpdo_timeout_periods),
                        "--sync-timeout", str(rig.sync_timeout_periods),
                        *(arg for spec in rig.faults for arg in ("--fault", spec))],
                       rig, rig_config,
                       "period, delays, bit rate, seed, jitter, supervision and faults")


def sim_argv(sim: SimConfig) -> list[str]:
    """Options that rebuild ``sim`` (the drive side's) through add_rig_arguments."""
    from rig.cli.args import sim_config

    return _round_trip(["--encoder-noise", repr(sim.encoder_noise_counts)], sim, sim_config,
                       "the encoder noise of the simulation")


def bus_argv(bus: BusOptions) -> list[str]:
    return ["--interface", bus.interface, "--channel", bus.channel,
            *(["--delay-stage"] if bus.delay_stage else [])]


def plant_argv(params: PlantParams) -> list[str]:
    default = PlantParams().as_dict()
    return [a for name, value in params.as_dict().items() if value != default[name]
            for a in ("--param", f"{name}={value!r}")]


def _clock_argv(clock: tuple[int, int]) -> list[str]:
    return ["--epoch-ns", str(clock[0]), "--clock-offset-ns", str(clock[1])]


def drive_argv(cfg: EpisodeConfig, bus: BusOptions, *, log: Path, clock: tuple[int, int],
               ready_file: Path, startup_timeout_s: float,
               rt_priority: int = drive_priority(DEFAULT_PRIORITY)) -> list[str]:
    return ["drive", *rig_argv(cfg.rig), *sim_argv(cfg.sim), *plant_argv(cfg.params),
            *bus_argv(bus),
            "--duration", repr(cfg.duration_s), "--theta1", repr(cfg.theta1_deg),
            "--theta2", repr(cfg.theta2_deg), "--fall-angle", repr(cfg.fall_angle_deg),
            "--out", str(log), *_clock_argv(clock),
            "--ready-file", str(ready_file), "--wait", repr(startup_timeout_s), "--force",
            "--rt-priority", str(rt_priority)]


def control_argv(cfg: EpisodeConfig, bus: BusOptions, *, log: Path, clock: tuple[int, int],
                 startup_timeout_s: float, rt_priority: int = DEFAULT_PRIORITY,
                 bringup: bool = True) -> list[str]:
    c = cfg.controller
    return ["control", *rig_argv(cfg.rig), *bus_argv(bus),
            "--gains", ",".join(repr(g) for g in c.gains), "--max-force", repr(c.max_force_n),
            "--description", c.description, *(["--reenable"] if c.reenable else []),
            "--out", str(log), *_clock_argv(clock),
            "--wait", repr(startup_timeout_s), "--force", "--rt-priority", str(rt_priority),
            *([] if bringup else ["--no-bringup"]),
            # the drive side sends the injected fault frames: once, not from both
            *(["--no-fault-injection"] if cfg.rig.faults else [])]


# --- supervision ---------------------------------------------------------------------------
class _Interrupts:
    """SIGINT/SIGTERM to the launcher, while it supervises.

    SIGTERM is passed on to both sides at once. SIGINT from a terminal (Ctrl-C) reaches the
    sides too, as they share its process group, and they stop by themselves: it is passed on
    only to a side still running after INTERRUPT_GRACE_S (a second signal while a side closes
    its log would cut the log short).
    """

    def __init__(self, procs: dict[str, subprocess.Popen[bytes]], notes: list[str]) -> None:
        self.procs, self.notes = procs, notes
        self.signal: int | None = None
        self.at = 0.0

    def __call__(self, signum: int, _frame: object) -> None:
        if self.signal is None:
            self.notes.append(f"{signal.Signals(signum).name}: stopping both sides")
            self.signal, self.at = signum, time.monotonic()
        if signum == signal.SIGTERM:
            self.forward()

    def forward(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()

    def poll(self) -> bool:
        """Whether the run is being interrupted; passes a late SIGINT on."""
        if self.signal == signal.SIGINT and time.monotonic() - self.at > INTERRUPT_GRACE_S:
            self.forward()
        return self.signal is not None

    @contextmanager
    def installed(self) -> Iterator[_Interrupts]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        old = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for sig, previous in old.items():
                signal.signal(sig, previous)


def _stop(proc: subprocess.Popen[bytes], name: str, notes: list[str]) -> None:
    """SIGTERM, then SIGKILL after GRACE_S: a side that did not end by itself."""
    if proc.poll() is not None:
        return
    notes.append(f"the {name} side did not stop by itself: sent SIGTERM")
    proc.terminate()
    try:
        proc.wait(GRACE_S)
    except subprocess.TimeoutExpired:
        notes.append(f"the {name} side ignored SIGTERM: killed it")
        proc.kill()
        proc.wait()


def _describe_exit(name: str, rc: int) -> str | None:
    if rc == 0:
        return None
    if rc < 0:
        return f"the {name} process was killed by {signal.Signals(-rc).name}"
    return f"the {name} process ended with exit status {rc}"


def _supervise(argvs: dict[str, list[str]], ready_file: Path, startup_timeout_s: float,
               run_s: float, notes: list[str]) -> tuple[dict[str, int], bool]:
    """Run both sides to their end; their exit codes and whether a signal interrupted it."""
    cli = [sys.executable, "-m", "rig.cli"]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with _Interrupts(procs, notes).installed() as interrupts:
        try:
            # Their summaries go to their logs; stderr stays shared for their messages.
            null = subprocess.DEVNULL
            procs["drive"] = subprocess.Popen([*cli, *argvs["drive"]], stdin=null, stdout=null)
            deadline = time.monotonic() + startup_timeout_s
            while not ready_file.exists():
                if procs["drive"].poll() is not None or interrupts.poll():
                    break
                if time.monotonic() > deadline:
                    notes.append("the drive side was not ready within "
                                 f"{startup_timeout_s:.0f} s")
                    break
                time.sleep(_POLL_S)
            if not ready_file.exists() or interrupts.poll():
                _stop(procs["drive"], "drive", notes)
                return {"drive": procs["drive"].returncode}, interrupts.poll()
            procs["control"] = subprocess.Popen([*cli, *argvs["control"]], stdin=null, stdout=null)
            deadline = time.monotonic() + startup_timeout_s + run_s
            partner_gone: float | None = None
            while any(p.poll() is None for p in procs.values()):
                interrupts.poll()
                now = time.monotonic()
                if partner_gone is None and any(p.poll() is not None for p in procs.values()):
                    partner_gone = now
                if (partner_gone is not None and now - partner_gone > GRACE_S) or now > deadline:
                    for name in ("control", "drive"):
                        if name in procs:
                            _stop(procs[name], name, notes)
                time.sleep(_POLL_S)
        finally:  # whatever went wrong here, no side is left running
            for name, proc in procs.items():
                if proc.poll() is None:
                    _stop(proc, name, notes)
    return {name: proc.returncode for name, proc in procs.items()}, interrupts.signal is not None


def _side_summary(path: Path) -> dict[str, Any] | None:
    """A side log's summary record, JSON values decoded; None when the side never closed it."""
    try:
        record = read_metadata(path).get("summary")
    except (LogFormatError, OSError):
        return None
    if record is None or "side" not in record:
        return None
    out: dict[str, Any] = {}
    for key, text in record.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


def sides_safety(drive: dict[str, Any], control: dict[str, Any], logs: dict[str, Path]
                 ) -> dict[str, object]:
    """The run's safety report (rig.control.supervision) from both sides' summaries and the
    RPDO1 payloads their logs recorded; ``forged_commands`` None when a side left none."""
    from rig.bus.faults import combined_summary
    from rig.control.supervision import payloads_from_text, safety_report

    payloads = {}
    for side, key in (("drive", "applied"), ("control", "sent")):
        try:
            text = read_metadata(logs[side]).get("rpdo1", {}).get(key)
        except (LogFormatError, OSError):
            text = None
        payloads[key] = payloads_from_text(text) if text is not None else None
    summaries = {**drive.get("nodes", {}), **control.get("nodes", {})}
    applied, sent = payloads["applied"], payloads["sent"]
    report = safety_report(summaries, applied or Counter(), sent or Counter(),
                           combined_summary(drive.get("faults"), control.get("faults")))
    if applied is None or sent is None:
        report["forged_commands"] = None
    return report


def run_realtime_processes(cfg: EpisodeConfig, bus: BusOptions, out: Path, *,
                           startup_timeout_s: float = 60.0,
                           rt_priority: int = DEFAULT_PRIORITY,
                           bringup: bool = True) -> RealtimeRun:
    """Run ``cfg`` on ``bus`` as two processes; merge their logs into ``out``. The sides ask
    for SCHED_FIFO and locked memory, the control side ``rt_priority``, the drive side one
    above (rig.realtime.priority.drive_priority; 0: ordinary processes); ``bringup``:
    the control side brings the devices up over SDO first."""
    from rig.logs.loop_delay import measure_loop_delays
    from rig.logs.merge import merge_logs

    delay_made_by = bus.delay_made_by(cfg.rig)
    if bus.interface == "virtual":
        raise ConfigError("python-can's virtual interface connects one process only: run "
                          "both sides in one (dip-rig simulate --realtime does that for it)")
    with open_bus(bus):  # fail here, with the bus's own message, rather than in a child
        pass
    out.parent.mkdir(parents=True, exist_ok=True)
    logs = side_paths(out)
    ready = out.with_name(f"{out.stem}.ready")
    # an earlier run's side logs must not pass for this run's (a side that never started)
    for stale in (ready, *logs.values()):
        stale.unlink(missing_ok=True)
    # one run clock for both sides, and one conversion of bus timestamps onto it
    clock = (time.monotonic_ns(), realtime_offset_ns())
    argvs = {"drive": drive_argv(cfg, bus, log=logs["drive"], clock=clock, ready_file=ready,
                                 startup_timeout_s=startup_timeout_s,
                                 rt_priority=drive_priority(rt_priority)),
             "control": control_argv(cfg, bus, log=logs["control"], clock=clock,
                                     startup_timeout_s=startup_timeout_s,
                                     rt_priority=rt_priority, bringup=bringup)}
    notes: list[str] = []
    try:
        codes, interrupted = _supervise(argvs, ready, startup_timeout_s, cfg.duration_s + 10.0,
                                        notes)
    finally:
        ready.unlink(missing_ok=True)
    notes.extend(n for name, rc in codes.items() if (n := _describe_exit(name, rc)))
    sides = {name: _side_summary(path) for name, path in logs.items()}
    for name, summary in sides.items():
        if summary is None and name in codes:
            notes.append(f"the {name} side's log has no summary (it was cut short); "
                         "what it wrote up to then is merged")
    present = [p for p in logs.values() if p.exists()]
    merged: Path | None = None
    verdict: dict[str, Any] = {}
    drive, control = sides.get("drive") or {}, sides.get("control") or {}
    verdict.update(drive.get("result", {}))
    verdict["controller"] = control.get("controller", {})
    verdict["safety"] = sides_safety(drive, control, logs)
    verdict["realtime"] = {
        "delay_made_by": delay_made_by, "exit_codes": codes,
        "drive": drive.get("runner"), "control": control.get("runner"),
        "side_logs": {k: str(v) for k, v in logs.items()},
        "plant_origin_ns": drive.get("plant_origin_ns"), "notes": notes}
    if present:
        try:
            merge_logs(present, out, {**verdict, "log_path": str(out)})
            merged = out
            verdict["loop_delay"] = measure_loop_delays(read_frames(out)).as_dict()
            verdict["log_path"] = str(out)
        except RigError as exc:
            notes.append(f"the side logs could not be merged: {exc}")
    return RealtimeRun(verdict, merged, logs, codes, interrupted, notes)
