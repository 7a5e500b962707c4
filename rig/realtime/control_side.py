"""The controller side in real time (``dip-rig control``): the ControllerNode on a bus.

The controller is the virtual rig's own node (rig.control.controller): it paces the loop with its
SYNC timer, which the runner fires on the wall clock and whose jitter it reports. Beside it,
:class:`NetworkMaster` does the NMT master's duties that a run across processes needs: start a
device that boots after the network was started, stop the network when the run ends, and end
the run when the drive reports it has stopped.

The run ends after ``duration_s`` (if given), when the drive side reports STOPPED or goes
silent, or on SIGINT/SIGTERM.

Call sequence: ``run_control(rig, controller, bus, ...)`` once -> :class:`SideOutcome`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from rig.bus.config import BusOptions, open_bus
from rig.bus.delay_stage import DelayStage
from rig.bus.faults import with_faults
from rig.bus.frames import Frame
from rig.bus.node import Node
from rig.canopen.protocol import (
    HEARTBEAT_BASE,
    CobId,
    NmtCommand,
    NmtState,
    NodeId,
    decode_heartbeat,
    encode_nmt,
)
from rig.control.controller import ControllerNode
from rig.logs.run_meta import library_versions, realtime_fields
from rig.realtime.clock import RunClock
from rig.realtime.runner import RealTimeRunner, SideOutcome, open_log, stop_on_signals
from rig.rig_config import ControllerConfig, RigConfig, seconds_to_ns

_DEVICES = (NodeId.DRIVE, NodeId.ENC_LOWER, NodeId.ENC_UPPER)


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
        state = decode_heartbeat(frame.data)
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
                duration_s: float | None = None, startup_timeout_s: float = 30.0
                ) -> SideOutcome:
    """Run the controller side until it ends (see the module docstring); writes ``log_path``."""
    delay_made_by = bus.delay_made_by(rig)
    end_after = None if duration_s is None else seconds_to_ns(duration_s, "duration")
    clock = RunClock(epoch_ns, clock_offset_ns)
    node = ControllerNode(rig, controller)
    master = NetworkMaster()
    with open_bus(bus) as can_bus, open_log(log_path, frame_id=bus.channel) as log:
        nodes, _faults = with_faults([node, master], rig)  # --fault: rig.bus.faults
        runner = RealTimeRunner(
            can_bus, nodes, rig=rig, clock=clock, log=log,
            delay_stage=DelayStage(rig) if bus.delay_stage else None, remote="the drive side",
            startup_timeout_ns=seconds_to_ns(startup_timeout_s, "startup timeout"),
            period_tag="sync")
        master.stop_run = runner.request_stop
        if log is not None:
            log.metadata("config", {"rig": rig.as_json(), "controller": controller.as_json(),
                                    **realtime_fields(clock, bus, delay_made_by, "control")})
            log.metadata("provenance", library_versions())
        with stop_on_signals(runner):
            outcome = runner.run(None if end_after is None else clock.now_ns() + end_after)
        summary = {"side": "control", "controller": node.summary(), "runner": outcome.as_dict(),
                   "late_starts": master.late_starts}
        if log is not None:
            log.close(summary)
    return SideOutcome("control", outcome.stop_reason, outcome.remote_lost, summary,
                       str(log_path) if log_path else None)
