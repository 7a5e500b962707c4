"""The co-simulation master in virtual time: one event order for plant, nodes and bus.

Time is an integer count of nanoseconds. Events (frame deliveries, node timers) wait in one
queue (cosim.virtual.event_queue) in (time, sequence) order, and the bus arbitrates when every
event up to the instant of its arbitration has run; the plant FMU steps on its
communication grid and, when a plant-side node acts between grid points (a SYNC that samples
the sensors, a command that changes the force), the master first steps it exactly to that
instant. So a transport delay on the bus reaches the plant to the nanosecond, not rounded to
the plant step.

Call sequence: ``VirtualTimeMaster(...)`` -> ``add_nodes(...)`` -> ``run(end_ns)`` once -> read
``stats``. Before ``run``, ``start_nodes`` and ``run_until`` may run what comes before the
plant (the CANopen bring-up: frames and timers only, the plant held at its start state), and
``add_nodes`` / ``remove_node`` change the nodes between them; ``run`` starts the nodes not
started yet and the plant, at the time it is called.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from cosim.plant.fmu_plant import Plant
from cosim.plant.stepper import PlantStepper, StepObserver
from cosim.sim_config import SimConfig
from cosim.virtual.bus import VirtualCanBus
from cosim.virtual.event_queue import EMPTY, EventQueue
from rig.bus.delivery import Delivery
from rig.bus.frames import Frame
from rig.bus.node import Node
from rig.errors import ConfigError
from rig.logs.events import EventLog
from rig.logs.writer import RunLogWriter
from rig.plant_params import PlantParams
from rig.rig_config import RigConfig

__all__ = ["RunStats", "StepObserver", "VirtualTimeMaster"]


@dataclass
class RunStats:
    """What happened in a run, from the master's point of view."""

    end_ns: int = 0
    plant_steps: int = 0
    frames: int = 0  # delivered to the receivers (the log's /can/frames), not just sent
    bus_busy_ns: int = 0
    max_bus_queue: int = 0
    stop_reason: str | None = None
    stop_ns: int | None = None  # when the stop reason was found (the fall time), ns
    plant_start_ns: int = 0  # when the plant started (after a bring-up), ns


class _Port:
    """One node's NodePort onto the master."""

    __slots__ = ("_bus", "_master", "_name", "_on_timer", "_queue")

    def __init__(self, master: VirtualTimeMaster, node: Node) -> None:
        self._master, self._name = master, node.name
        # the master's own bus and queue: compiled, direct calls (a bound method stored
        # here, or schedule's *args, went through Python's call protocol every frame)
        self._bus, self._queue = master.bus, master._queue
        # what a timer event calls, bound once (not a new bound method per timer armed)
        self._on_timer = node.on_timer

    def send(self, frame: Frame) -> None:
        self._bus.submit(frame, self._name, self._master.now)

    def arm_timer(self, at_ns: int, tag: str) -> None:
        self._queue.push(at_ns, self._on_timer, (tag, at_ns))

    def now_ns(self) -> int:
        return self._master.now

    def timer_late_ns(self) -> int:
        return 0  # virtual time fires every timer at its due time

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        if self._master.log is not None:
            self._master.log.signals(topic, self._master.now, values)

    def recording(self) -> bool:
        return self._master.log is not None

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        self._master.event(source, kind, fields)


class VirtualTimeMaster:
    """Runs plant, nodes and bus together. Plant-side nodes get ``self`` as their PlantAccess."""

    def __init__(self, plant: Plant, rig: RigConfig, sim: SimConfig, *,
                 log: RunLogWriter | None = None, observer: StepObserver | None = None,
                 start_ns: int = 0) -> None:
        self.plant = plant
        self.rig = rig
        self.log = log
        self.events = EventLog(log) if log is not None else None
        self.now = start_ns  # the clock's first reading: nodes may start before the plant
        self._queue = EventQueue()
        self.bus = VirtualCanBus(rig, self._queue)
        self.bus.deliver = self._deliver
        self._nodes: list[Node] = []
        self._unstarted: list[Node] = []
        self._delivery = Delivery(())  # rig.bus.delivery: the one rule of both clocks
        self._step = sim.plant_step_ns
        self._observer = observer
        self._stepper: PlantStepper | None = None  # made when the plant starts (run)
        self._force = 0.0  # set before the plant started
        # The state at _state_ns: the drive and both encoders sample at each SYNC, and the
        # plant cannot move while the clock stands (a force set now acts after now).
        self._state_ns = -1
        self._state: tuple[float, float, float, float, float, float] = (0.0,) * 6
        self.stats = RunStats()

    # --- set-up ---------------------------------------------------------------------------
    def add_nodes(self, nodes: Sequence[Node]) -> None:
        for node in nodes:
            node.attach(_Port(self, node))
            self._nodes.append(node)
            self._unstarted.append(node)
        self._delivery = Delivery(self._nodes)

    def remove_node(self, node: Node) -> None:
        """Stop ``node`` now and deliver nothing more to it (its timers still fire)."""
        if node not in self._unstarted:
            node.stop(self.now)
        self._nodes.remove(node)
        if node in self._unstarted:
            self._unstarted.remove(node)
        self._delivery = Delivery(self._nodes)

    def start_nodes(self) -> None:
        """Start the nodes added since the last start, now."""
        started, self._unstarted = self._unstarted, []
        for node in started:
            node.start(self.now)

    def _start_plant(self) -> PlantStepper:
        if self.now % self._step:
            raise ConfigError(f"the plant must start on its grid: {self.now} ns is not a "
                              f"multiple of the plant step ({self._step} ns)")
        stepper = PlantStepper(self.plant, self._step, log=self.log, observer=self._observer,
                               start_ns=self.now)
        stepper.force = self._force
        self._stepper = stepper
        self._state_ns = -1  # (a bring-up may have sampled the plant at this instant)
        self.stats.plant_start_ns = self.now
        return stepper

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        """Log an event of a node or layer at the current time (no-op without a log)."""
        if self.events is not None:
            self.events.event(self.now, source, kind, fields)

    def schedule(self, at_ns: int, fn: Callable[..., None], *args: Any) -> None:
        """Call ``fn(*args)`` at ``at_ns``, after what was scheduled for then before."""
        self._queue.push(at_ns, fn, args)

    def _advance_plant(self, t_ns: int) -> None:
        """Step the FMU to exactly ``t_ns``: whole grid steps, then the part step to it; before
        the plant starts, nothing (the plant waits at its start state)."""
        stepper = self._stepper
        if stepper is not None:
            stepper.advance(t_ns)

    # --- PlantAccess for the plant-side nodes ----------------------------------------------
    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        now = self.now
        if now != self._state_ns:
            self._advance_plant(now)
            self._state, self._state_ns = self.plant.state(), now
        return self._state

    def restart_plant(self, params: PlantParams, state: Sequence[float]) -> None:
        """Step the plant to now, then start it again from ``state`` ([x, theta1, theta2, dx,
        dtheta1, dtheta2] in m, rad, m/s, rad/s: a re-simulation's restart from logged
        feedback): what the devices sample from now on."""
        self._advance_plant(self.now)
        self.plant.start(params, state)
        self._state_ns = -1

    def set_force(self, force_n: float) -> None:
        self._advance_plant(self.now)
        if self._stepper is None:
            self._force = force_n
        else:
            self._stepper.force = force_n

    def at_limit(self) -> bool:
        self._advance_plant(self.now)
        return self.plant.at_limit()

    # --- the loop ---------------------------------------------------------------------------
    def _deliver(self, frame: Frame, sender: str, tx_ns: int, rx_ns: int) -> None:
        if self.log is not None:
            self.log.frame(frame, tx_ns, rx_ns, sender)
        self._delivery.deliver(frame, sender, rx_ns)

    def run_until(self, done: Callable[[], bool], deadline_ns: int) -> bool:
        """Before the plant starts: run frames and timers until ``done()`` holds (checked
        after each event) or every one due before ``deadline_ns`` ran (the clock then stands
        at the deadline: what is due then is the next run's); whether ``done()`` held. Nodes
        not started yet start first."""
        if self._stepper is not None:
            raise ConfigError("run_until is for what comes before the plant starts")
        self.start_nodes()
        while not done():
            if not self._next_event(deadline_ns):
                self.now = max(self.now, deadline_ns)
                return False
        return True

    def _next_event(self, before_ns: int) -> bool:
        """Run the next arbitration or event due before ``before_ns``; whether there was."""
        queue, bus = self._queue, self.bus
        t = queue.next_ns()
        if t == EMPTY:
            t = before_ns
        a = bus.arbitrate_at
        if a is not None and a < t:  # every event up to and at instant a has run
            if a >= before_ns:
                return False
            self.now = a
            bus.arbitrate(a)
            return True
        if t >= before_ns:
            return False
        event = queue.pop()
        self.now = t
        event.fn(*event.args)
        return True

    def run(self, end_ns: int) -> RunStats:
        """Start the nodes not started yet and the plant, now; run until ``end_ns`` (or
        until the stop check says so); returns the stats."""
        self.start_nodes()
        stepper = self._stepper or self._start_plant()
        busy_before = self.bus.busy_ns
        queue, stats, bus = self._queue, self.stats, self.bus
        step, deliver = self._step, bus.deliver
        # Ends at end_ns, or at a stop reason: the observer runs only in the grid steps of the
        # advance below (an event at t finds the plant on t's grid already). Not `while
        # stop_reason is None`: compiled, mypyc would trust that narrowing after advance too.
        while True:
            t = queue.next_ns()
            if t == EMPTY:
                t = end_ns + 1
            a = bus.arbitrate_at
            if a is not None and a < t:  # every event up to and at instant a has run
                if a > end_ns:
                    break
                self.now = a
                bus.arbitrate(a)
                continue
            if t > end_ns:
                break
            if t >= stepper.next_grid:
                # stepper.advance_to_grid(t), inlined; called on the object, not through a
                # local bound method (compiled, that went through Python's call protocol)
                stepper.advance(t - t % step)
                if stepper.stop_reason is not None:
                    break
            event = queue.pop()
            self.now = t
            if event.fn is deliver:  # a frame off the bus (most events): a direct call
                args = event.args
                self._deliver(cast(Frame, args[0]), cast(str, args[1]), cast(int, args[2]),
                              cast(int, args[3]))
            else:
                fn = event.fn  # the attribute read natively (event.fn(...) looked it up by name)
                fn(*event.args)
        if stepper.stop_reason is None:
            self._advance_plant(end_ns)
        self.now = stepper.plant_ns
        for node in self._nodes:
            node.stop(self.now)
        stats.end_ns = stepper.plant_ns
        stats.plant_steps = stepper.steps
        stats.stop_reason = stepper.stop_reason
        stats.stop_ns = stepper.stop_ns
        # frames delivered (and logged): one still in flight at the end is in bus.frames only
        in_flight = sum(1 for event in self._queue if event.fn == self._deliver)
        stats.frames = self.bus.frames - in_flight
        stats.bus_busy_ns = self.bus.busy_ns - busy_before  # the plant's run
        stats.max_bus_queue = self.bus.max_queue
        return stats
