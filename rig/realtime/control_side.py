"""The controller side in real time (``dip-rig control``): the ControllerNode on a bus.

The controller is the virtual rig's own node (rig.control.controller): it paces the loop with its
SYNC timer, which the runner fires on the wall clock and whose jitter it reports. Beside it,
:class:`NetworkMaster` does the NMT master's duties that a run across processes needs: start a
device that boots after the network was started, stop the network when the run ends, and end
the run when the drive reports it has stopped.

Before the loop, unless told not to (``bringup=None``), the controller is the CANopen master
of rig.canopen.bringup on the same bus object: it resets the devices' communication, waits for
their boot-up (as long as it waits for the drive side to appear), checks and configures them
over SDO, and leaves them Pre-operational; the library's notifier thread is stopped then, and
the loop's own NMT start (ControllerNode.start) starts them. The drive's 0x6076 is adopted
(the run's scaling: rig.canopen.bringup.check_scaling). A bring-up that fails sends NMT stop
to all nodes (the simulated drive side ends its run on it; a real drive stays Stopped, nothing
enabled) and raises the one-line BringupError.

The run ends after ``duration_s`` (if given), when the drive side reports STOPPED or goes
silent, or on SIGINT/SIGTERM.

Faults (``--fault``, rig.bus.faults) apply to this side's nodes; a ``node=`` of the plant side
(rig.bus.node.PLANT_SIDE_NODES) applies there. The side injects the spoof, babble and fuzz
frames unless told that another process does (``inject_faults``). Its summary has the faults it
injected, and (record ``rpdo1``) the RPDO1 payloads the controller sent.

Call sequence: ``run_control(rig, controller, bus, ...)`` once -> :class:`SideOutcome`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.bus.config import BusOptions, open_bus
from rig.bus.delay_stage import DelayStage
from rig.bus.faults import with_faults
from rig.bus.frames import FOREIGN, Frame
from rig.bus.node import PLANT_SIDE_NODES, Node
from rig.canopen.protocol import (
    HEARTBEAT_BASE,
    SDO_RX_BASE,
    CobId,
    NmtCommand,
    NmtState,
    NodeId,
    decode_heartbeat_state,
    encode_nmt,
)
from rig.control.controller import ControllerNode
from rig.control.supervision import payloads_text
from rig.logs.run_meta import library_versions, realtime_fields
from rig.logs.writer import RunLogWriter
from rig.realtime.clock import RunClock
from rig.realtime.priority import enter_realtime
from rig.realtime.runner import RealTimeRunner, SideOutcome, open_log, stop_on_signals
from rig.rig_config import ControllerConfig, RigConfig, seconds_to_ns

if TYPE_CHECKING:
    import can

    from rig.canopen.bringup import BringupReport

_DEVICES = (NodeId.DRIVE, NodeId.ENC_LOWER, NodeId.ENC_UPPER)


@dataclass(frozen=True)
class BringupOptions:
    """The bring-up before the loop: EDS files (None: the rig's), timeouts (a boot timeout of
    None: the side's startup timeout, as the drive side may still be starting)."""

    eds: Path | None = None
    encoder_eds: Path | None = None
    boot_timeout_s: float | None = None
    sdo_timeout_s: float = 0.5
    progress: Callable[[str], None] | None = None


class BringupRecorder:
    """A python-can listener that logs the bring-up's frames, as the runner logs the loop's:
    at their receive time on the run clock (the bus's timestamp), the master's own (NMT and
    SDO requests: IDs only a master sends, and this process is the master) as sent by
    ``bringup``, every other as foreign. Runs on the canopen notifier's thread while the main
    thread waits on SDO answers: the log has no other writer then."""

    SENDER = "bringup"

    def __init__(self, log: RunLogWriter, clock: RunClock) -> None:
        self._log, self._clock = log, clock
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        frame = Frame.from_message(msg)
        rx = max(self._clock.from_timestamp(msg.timestamp), 0)
        own = not frame.is_extended and (frame.can_id == CobId.NMT
                                         or SDO_RX_BASE < frame.can_id < SDO_RX_BASE + 0x80)
        self._log.frame(frame, rx, rx, self.SENDER if own else FOREIGN)
        self.frames += 1

    __call__ = on_message_received  # the rest of python-can's Listener interface
    def on_error(self, exc: Exception) -> None:
        """The notifier reports a bus error: the bring-up's SDO timeout says what failed."""

    def stop(self) -> None:
        """Nothing to release: the log is the run's."""


def bring_up_devices(can_bus: can.BusABC, rig: RigConfig, options: BringupOptions,
                     startup_timeout_s: float, recorder: BringupRecorder | None = None
                     ) -> tuple[BringupReport, float]:
    """The bring-up on ``can_bus`` (left open, its notifier stopped); the report and its
    seconds. On failure NMT stop goes to all nodes before the error propagates."""
    from rig.canopen.bringup import bring_up_on_bus, default_eds, role_of

    eds = {nid: (options.eds if role_of(nid) == "drive" else options.encoder_eds)
           or default_eds(nid) for nid in _DEVICES}
    began = time.monotonic()
    try:
        report = bring_up_on_bus(
            can_bus, rig, node_ids=_DEVICES, eds=eds, start=False,
            boot_timeout_s=startup_timeout_s if options.boot_timeout_s is None
            else options.boot_timeout_s,
            sdo_timeout_s=options.sdo_timeout_s, progress=options.progress,
            listeners=() if recorder is None else (recorder,))
    except BaseException:
        _stop_network(can_bus)
        raise
    return report, time.monotonic() - began


def _stop_network(can_bus: can.BusABC) -> None:
    """NMT stop to all nodes, best effort (the bus may be what failed)."""
    import can

    try:
        can_bus.send(Frame(int(CobId.NMT), encode_nmt(NmtCommand.STOP, 0)).to_message())
    except (can.CanError, OSError, ValueError):
        pass


class NetworkMaster(Node):
    """NMT duties beside the controller: START a device on its boot-up heartbeat, STOP the
    network in :meth:`stop`, end the run when the drive's heartbeat says STOPPED."""

    name = "nmt_master"
    accepts = frozenset(HEARTBEAT_BASE + int(node) for node in _DEVICES)

    def __init__(self) -> None:
        super().__init__()
        self.stop_run: Callable[[str], None] = lambda why: None  # the runner's request_stop
        self.late_starts = 0

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        node_id = frame.can_id - HEARTBEAT_BASE
        state = decode_heartbeat_state(frame.data)
        if state == NmtState.BOOT_UP:
            self.late_starts += 1
            self.port.send(Frame(int(CobId.NMT), encode_nmt(NmtCommand.START, node_id)))
        elif state == NmtState.STOPPED and node_id == NodeId.DRIVE:
            self.stop_run("the drive side ended its run (drive heartbeat: stopped)")

    def stop(self, now_ns: int) -> None:
        self.port.send(Frame(int(CobId.NMT), encode_nmt(NmtCommand.STOP, 0)))


def run_control(rig: RigConfig, controller: ControllerConfig, bus: BusOptions, *,
                log_path: Path | None = None, epoch_ns: int | None = None,
                clock_offset_ns: int | None = None,
                duration_s: float | None = None, startup_timeout_s: float = 30.0,
                bringup: BringupOptions | None = None, rt_priority: int = 0,
                inject_faults: bool = True) -> SideOutcome:
    """Run the controller side until it ends (see the module docstring); writes ``log_path``.

    ``bringup``: bring the devices up over SDO first (None: they were configured by hand).
    ``rt_priority`` > 0: first ask for SCHED_FIFO and locked memory (rig.realtime.priority).
    ``inject_faults``: send the injected fault frames (False: another process does).
    """
    delay_made_by = bus.delay_made_by(rig)
    granted = enter_realtime(rt_priority)
    end_after = None if duration_s is None else seconds_to_ns(duration_s, "duration")
    clock = RunClock(epoch_ns, clock_offset_ns)
    # what takes long (tc, package metadata) before the bring-up: the drive side counts the
    # silence between its last SDO request and the loop's first frame
    fields, versions = realtime_fields(clock, bus, delay_made_by, "control"), library_versions()
    brought_up: dict[str, Any] | None = None
    with (open_bus(bus) as can_bus,
          open_log(log_path, frame_id=bus.channel, signal_encoding="ros1") as log):
        if bringup is not None:  # its frames logged too: nothing on the wire goes unlogged
            recorder = None if log is None else BringupRecorder(log, clock)
            report, seconds = bring_up_devices(can_bus, rig, bringup, startup_timeout_s,
                                               recorder)
            if report.scaling is not None:
                rig = dataclasses.replace(rig, scaling=report.scaling)
            brought_up = {**report.as_dict(), "seconds": seconds,
                          "frames_logged": 0 if recorder is None else recorder.frames}
        node = ControllerNode(rig, controller)
        master = NetworkMaster()
        nodes, faults = with_faults([node, master], rig, elsewhere=PLANT_SIDE_NODES,
                                    inject=inject_faults)
        runner = RealTimeRunner(
            can_bus, nodes, rig=rig, clock=clock, log=log,
            delay_stage=DelayStage(rig) if bus.delay_stage else None,
            remote="the drive side",
            startup_timeout_ns=seconds_to_ns(startup_timeout_s, "startup timeout"),
            period_tag="sync", os_realtime=granted)
        master.stop_run = runner.request_stop
        if log is not None:
            log.metadata("config", {"rig": rig.as_json(),
                                    "controller": controller.as_json(), **fields})
            log.metadata("provenance", versions)
        with stop_on_signals(runner):
            outcome = runner.run(None if end_after is None else clock.now_ns() + end_after)
        summary = {"side": "control", "controller": node.summary(),
                   "runner": outcome.as_dict(), "late_starts": master.late_starts,
                   "bringup": brought_up,
                   "nodes": {n.name: n.summary() for n in (node, master)},
                   "faults": faults.summary() if faults is not None else None}
        if log is not None:
            log.metadata("rpdo1", {"sent": payloads_text(node.sent)})
            log.close(summary)
    return SideOutcome("control", outcome.stop_reason, outcome.remote_lost, summary,
                       str(log_path) if log_path else None)
