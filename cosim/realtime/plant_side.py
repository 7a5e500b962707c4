"""The plant side in real time (``dip-rig drive``): the FMU, the drive and two encoders on a bus.

The nodes are the virtual rig's own (cosim.devices.nodes); only their PlantAccess changes. The
plant waits at its start state until the network starts (the controller's NMT START for the
drive), so it does not fall while the other process is still starting; from then on it follows
the wall clock: before each node event the runner calls :meth:`RealTimePlant.tick`, which steps
the FMU to that instant with the virtual master's rule (cosim.plant.stepper), and the fall watch
of virtual episodes (cosim.virtual.watch.EpisodeWatch) judges it on the same grid.

The run ends after the duration of plant time, when the pendulum falls, on the controller's NMT
STOP, when the controller goes silent, or on SIGINT/SIGTERM. Unless the controller stopped the
network, the drive then reports STOPPED in a last heartbeat, which ends the control side too.

Faults (``--fault``, rig.bus.faults) apply to this side's nodes; a ``node=`` of the controller's
side applies there. The side injects the spoof, babble and fuzz frames unless told that another
process does (``inject_faults``). Its summary has every node's, the faults it injected, and
(record ``rpdo1``) the RPDO1 payloads the drive applied, for the run's safety report.

Call sequence: ``run_drive(run, bus, ...)`` once -> :class:`rig.realtime.runner.SideOutcome`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from cosim.plant.fmu_plant import Plant
from cosim.plant.stepper import PlantStepper
from cosim.virtual.episode import (
    EpisodeResult,
    PlantRunConfig,
    config_record,
    episode_result,
    episode_watch,
    provenance,
)
from cosim.virtual.master import RunStats
from rig.bus.config import BusOptions, open_bus
from rig.bus.delay_stage import DelayStage
from rig.bus.faults import with_faults
from rig.bus.frames import Frame
from rig.bus.node import CONTROL_SIDE_NODES, Node
from rig.canopen.protocol import (
    CobId,
    NmtCommand,
    NmtState,
    NodeId,
    decode_nmt,
)
from rig.control.supervision import payloads_text
from rig.logs.events import PLANT_AHEAD, EventLog
from rig.logs.run_meta import realtime_fields
from rig.logs.writer import RunLogWriter
from rig.realtime.clock import RunClock
from rig.realtime.priority import enter_realtime
from rig.realtime.runner import (
    RealTimeRunner,
    RunnerResult,
    SideOutcome,
    open_log,
    stop_on_signals,
)
from rig.rig_config import seconds_to_ns

SETTLE_NS = 2_000_000  # how far behind the wall clock the plant follows it between events


class RealTimePlant:
    """The plant-side nodes' PlantAccess in real time: still until :meth:`begin`, then stepped
    as the virtual master steps it, so that a log of the run re-simulates bit for bit.

    A node that touches the plant finds it at exactly the time of the event it handles (the
    runner's ``event_ns``: a frame's receive time); between events :meth:`tick` follows the
    wall clock in whole plant steps, SETTLE_NS behind it. A frame that reaches this process
    later than that after its rx time finds the plant past it (the plant never steps back):
    it acts where the plant is, ``plant_ahead`` counts it and the log has a ``plant_ahead``
    event. ``event_ns``, ``events`` and ``stop_run`` are to be wired to the runner
    (:meth:`PlantSide.wire`).
    """

    def __init__(self, plant: Plant, run: PlantRunConfig, log: RunLogWriter | None) -> None:
        self.plant, self.run, self.log = plant, run, log
        self.watch = episode_watch(run, None, run.sim.plant_step_ns)
        self.origin_ns: int | None = None  # run-clock time of the plant's t = 0
        self.nodes_started_ns = 0  # run-clock time the plant-side nodes started (their timers)
        self.last_tick_ns = 0  # latest run-clock time the plant was stepped towards
        self.stepper: PlantStepper | None = None
        self.event_ns: Callable[[], int] = lambda: self.last_tick_ns
        self.stop_run: Callable[[str], None] = lambda why: None
        self.events: EventLog | None = None  # the runner's, for plant_ahead events
        self.plant_ahead = 0  # events that found the plant past their time
        self._ahead_of: int | None = None  # the last of them (one count per event)
        self._force = 0.0

    def begin(self, now_ns: int) -> None:
        """Start the plant's clock at run time ``now_ns``."""
        self.origin_ns = self.last_tick_ns = now_ns
        self.stepper = PlantStepper(self.plant, self.run.sim.plant_step_ns, log=self.log,
                                    observer=self.watch, log_offset_ns=now_ns)
        self.stepper.force = self._force
        if self.log is not None:  # at once, so that a killed run's log has it too
            self.log.metadata("plant_start", {"origin_ns": str(now_ns),
                                              "nodes_started_ns": str(self.nodes_started_ns)})

    def tick(self, now_ns: int) -> str | None:
        """The wall clock reads ``now_ns``: step the plant by whole steps up to SETTLE_NS
        before it (a frame received just before now may not have reached this process yet:
        it must find the plant before its rx time); why the run must stop, if it must."""
        return self._advance(now_ns - SETTLE_NS, now_ns, whole_steps=True)

    def to_event_time(self) -> None:
        """Step the plant to exactly the time of the event being handled; if the plant is
        past it already, the event acts where the plant is, which the log says."""
        now = self.event_ns()
        stepper, origin = self.stepper, self.origin_ns
        if stepper is not None and origin is not None and now - origin < stepper.plant_ns \
                and now != self._ahead_of:
            self._plant_ahead(now, stepper.plant_ns + origin - now)
        reason = self._advance(now, now, whole_steps=False)
        if reason is not None:
            self.stop_run(reason)

    def _plant_ahead(self, event_ns: int, ahead_ns: int) -> None:
        """The event at ``event_ns`` reached the plant ``ahead_ns`` after its time (its frame
        was stamped longer ago than SETTLE_NS when this process got it: a stall, or a step of
        CLOCK_REALTIME): counted, and an event in the log (once per event) so that a
        re-simulation delivers the frame where the plant was."""
        self._ahead_of = event_ns
        self.plant_ahead += 1
        if self.events is not None:
            self.events.event(event_ns, "plant", PLANT_AHEAD, {
                "ahead_ns": ahead_ns,
                "detail": f"an event reached the plant {ahead_ns / 1e6:.3f} ms after its "
                          "time: it acted there"})

    def _advance(self, to_ns: int, now_ns: int, *, whole_steps: bool) -> str | None:
        if self.stepper is None or self.origin_ns is None:
            return None  # not begun: the plant waits at its start state
        t = to_ns - self.origin_ns
        if whole_steps:
            self.stepper.advance_to_grid(t)
        else:
            self.stepper.advance(t)
        self.last_tick_ns = max(self.last_tick_ns, now_ns)
        return self.stepper.stop_reason

    # --- PlantAccess, at the time of the event being handled ------------------------------
    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        self.to_event_time()
        return self.plant.state()

    def set_force(self, force_n: float) -> None:
        self.to_event_time()
        self._force = force_n
        if self.stepper is not None:
            self.stepper.force = force_n

    def at_limit(self) -> bool:
        self.to_event_time()
        return self.plant.at_limit()


class PlantSession(Node):
    """Starts the plant on the network's NMT START, ends the run after its duration or on NMT
    STOP, and at the end (unless the controller stopped the network) has the drive say
    STOPPED in a last heartbeat."""

    name = "plant_session"
    accepts = frozenset({int(CobId.NMT)})

    def __init__(self, plant: RealTimePlant, drive: SimulatedDrive) -> None:
        super().__init__()
        self.plant, self.drive = plant, drive
        self.stop_run: Callable[[str], None] = lambda why: None  # the runner's request_stop
        self.duration_ns = seconds_to_ns(plant.run.duration_s, "duration")
        self.network_stopped = False

    def start(self, now_ns: int) -> None:
        # the runner starts every node at this instant: the drive's and encoders' timers
        # keep its grid, which a re-simulation of the log must give them too
        self.plant.nodes_started_ns = now_ns

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        command, target = decode_nmt(frame.data)
        if target not in (0, NodeId.DRIVE):
            return
        if command == NmtCommand.START and self.plant.origin_ns is None:
            self.plant.begin(now_ns)
            self.port.arm_timer(now_ns + self.duration_ns, "end")
        elif command == NmtCommand.STOP:
            self.network_stopped = True
            self.stop_run("the controller stopped the network (NMT stop)")

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.plant.to_event_time()  # the whole duration, to the ns
        self.stop_run("ran its duration")

    def stop(self, now_ns: int) -> None:
        if not self.network_stopped:
            self.drive.send_heartbeat(NmtState.STOPPED)


@dataclass
class PlantSide:
    """The plant-side nodes around one plant; ``session.stop_run`` is to be wired to the
    runner's ``request_stop``."""

    access: RealTimePlant
    session: PlantSession
    drive: SimulatedDrive
    nodes: list[Node]

    def wire(self, runner: RealTimeRunner) -> None:
        """Let the runner's event time and stop request reach the plant and the session."""
        self.access.event_ns = lambda: runner.event_ns
        self.access.events = runner.events
        self.access.stop_run = self.session.stop_run = runner.request_stop

    @classmethod
    def build(cls, plant: Plant, run: PlantRunConfig, log: RunLogWriter | None) -> PlantSide:
        """Around ``plant``, already started at the run's initial state."""
        access = RealTimePlant(plant, run, log)
        drive = SimulatedDrive(run.rig, access)
        session = PlantSession(access, drive)
        encoders = [SimulatedEncoder(run.rig, access, upper=upper, sim=run.sim)
                    for upper in (False, True)]
        return cls(access, session, drive, [session, drive, *encoders])


def plant_result(access: RealTimePlant, runner: RunnerResult,
                 drive: dict[str, object]) -> EpisodeResult:
    """The virtual episode's verdict on the real-time plant (controller summary left empty)."""
    stepper = access.stepper
    reason = stepper.stop_reason if stepper is not None else None
    stats = RunStats(end_ns=stepper.plant_ns if stepper else 0,
                     plant_steps=stepper.steps if stepper else 0, frames=runner.frames,
                     bus_busy_ns=runner.bus_busy_ns, stop_reason=reason,
                     stop_ns=stepper.stop_ns if stepper else None)
    # wall time the plant ran: real_time_factor 1.0 says it kept pace with the wall clock
    wall_ns = access.last_tick_ns - access.origin_ns if access.origin_ns is not None else 0
    return episode_result(access.run, stats, access.watch, wall_ns * 1e-9, {}, drive)


def log_fall(runner: RealTimeRunner, access: RealTimePlant, result: EpisodeResult) -> None:
    """Put a fall on the log's ``/events`` (and so ``/log``) at its run-clock time."""
    stepper, events = access.stepper, runner.events
    if (result.fell and events is not None and stepper is not None
            and stepper.stop_ns is not None and access.origin_ns is not None):
        events.event(access.origin_ns + stepper.stop_ns, "plant", "fall",
                     {"reason": stepper.stop_reason})


def run_drive(run: PlantRunConfig, bus: BusOptions, *, log_path: Path | None = None,
              epoch_ns: int | None = None, clock_offset_ns: int | None = None,
              ready_file: Path | None = None, startup_timeout_s: float = 30.0,
              rt_priority: int = 0, inject_faults: bool = True) -> SideOutcome:
    """Run the plant side until it ends (see the module docstring); writes ``log_path``.

    ``rt_priority`` > 0: first ask for SCHED_FIFO and locked memory (rig.realtime.priority).
    ``inject_faults``: send the injected fault frames (False: another process does).

    ``ready_file`` is written once the bus is open and the FMU loaded, for a launcher that
    must not start the controller before (its NMT START would be missed).
    """
    delay_made_by = bus.delay_made_by(run.rig)
    granted = enter_realtime(rt_priority)
    with Plant(step_ns=run.sim.plant_step_ns) as plant:
        plant.start(run.params, run.initial_state())
        with (open_bus(bus) as can_bus,
              open_log(log_path, state_encoding="ros1", signal_encoding="ros1",
                       frame_id=bus.channel) as log):
            clock = RunClock(epoch_ns, clock_offset_ns)
            side = PlantSide.build(plant, run, log)
            nodes, faults = with_faults(side.nodes, run.rig, inject=inject_faults,
                                        elsewhere=CONTROL_SIDE_NODES)
            runner = RealTimeRunner(
                can_bus, nodes, rig=run.rig, clock=clock, log=log,
                delay_stage=DelayStage(run.rig) if bus.delay_stage else None,
                tick=side.access.tick, remote="the controller",
                startup_timeout_ns=seconds_to_ns(startup_timeout_s, "startup timeout"),
                os_realtime=granted, period_tag="watchdog")  # the drive's, every period
            side.wire(runner)
            if log is not None:
                log.metadata("config", config_record(
                    run, None, run.rig, **realtime_fields(clock, bus, delay_made_by, "drive")))
                log.metadata("provenance", provenance(plant))
            if ready_file is not None:
                ready_file.write_text("ready\n")
            with stop_on_signals(runner):
                outcome = runner.run()
            result = plant_result(side.access, outcome, side.drive.summary())
            log_fall(runner, side.access, result)
            summary = {"side": "drive", "result": result.as_dict(), "runner": outcome.as_dict(),
                       "plant_origin_ns": side.access.origin_ns,
                       "plant_ahead": side.access.plant_ahead,
                       "nodes": {n.name: n.summary() for n in side.nodes},
                       "faults": faults.summary() if faults is not None else None}
            if log is not None:
                log.metadata("rpdo1", {"applied": payloads_text(side.drive.applied)})
                log.close(summary)
        return SideOutcome("drive", outcome.stop_reason, outcome.remote_lost, summary,
                           str(log_path) if log_path else None)
