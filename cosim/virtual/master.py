"""The co-simulation master in virtual time: one event order for plant, nodes and bus.

Time is an integer count of nanoseconds. Events (frame deliveries, node timers, bus
arbitration) wait in one heap ordered by (time, order, sequence); the plant FMU steps on its
communication grid and, when a plant-side node acts between grid points (a SYNC that samples
the sensors, a command that changes the force), the master first steps it exactly to that
instant. So a transport delay on the bus reaches the plant to the nanosecond, not rounded to
the plant step.

Call sequence: ``VirtualTimeMaster(...)`` -> ``run(end_ns)`` once -> read ``stats``.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cosim.plant.fmu_plant import Plant
from cosim.plant.stepper import PlantStepper, StepObserver
from cosim.virtual.bus import VirtualCanBus
from rig.bus.delivery import Delivery
from rig.bus.frames import Frame
from rig.bus.node import Node
from rig.logs.events import EventLog
from rig.logs.writer import RunLogWriter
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


class _Port:
    """One node's NodePort onto the master."""

    __slots__ = ("_master", "_name", "_node", "_submit")

    def __init__(self, master: VirtualTimeMaster, node: Node) -> None:
        self._master, self._node, self._name = master, node, node.name
        self._submit = master.bus.submit

    def send(self, frame: Frame) -> None:
        self._submit(frame, self._name, self._master.now)

    def arm_timer(self, at_ns: int, tag: str) -> None:
        self._master.schedule(at_ns, 0, self._node.on_timer, tag, at_ns)

    def now_ns(self) -> int:
        return self._master.now

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        if self._master.log is not None:
            self._master.log.signals(topic, self._master.now, values)

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        self._master.event(source, kind, fields)


class VirtualTimeMaster:
    """Runs plant, nodes and bus together. Plant-side nodes get ``self`` as their PlantAccess."""

    def __init__(self, plant: Plant, rig: RigConfig, *, log: RunLogWriter | None = None,
                 observer: StepObserver | None = None) -> None:
        self.plant = plant
        self.rig = rig
        self.log = log
        self.events = EventLog(log) if log is not None else None
        self.now = 0
        self._queue: list[tuple[int, int, int, Callable[..., None], tuple[Any, ...]]] = []
        self._seq = 0
        self.bus = VirtualCanBus(rig, self.schedule)
        self.bus.deliver = self._deliver
        self._nodes: list[Node] = []
        self._delivery = Delivery(())  # rig.bus.delivery: the one rule of both clocks
        self._step = rig.plant_step_ns
        self._stepper = PlantStepper(plant, self._step, log=log, observer=observer)
        # Steps the FMU to exactly t_ns: whole grid steps, then the part step to t_ns.
        self._advance_plant = self._stepper.advance
        self.stats = RunStats()

    # --- set-up ---------------------------------------------------------------------------
    def add_nodes(self, nodes: Sequence[Node]) -> None:
        for node in nodes:
            node.attach(_Port(self, node))
            self._nodes.append(node)
        self._delivery = Delivery(self._nodes)

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        """Log an event of a node or layer at the current time (no-op without a log)."""
        if self.events is not None:
            self.events.event(self.now, source, kind, fields)

    def schedule(self, at_ns: int, order: int, fn: Callable[..., None], *args: Any) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (at_ns, order, self._seq, fn, args))

    # --- PlantAccess for the plant-side nodes ----------------------------------------------
    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        self._advance_plant(self.now)
        return self.plant.state()

    def set_force(self, force_n: float) -> None:
        self._advance_plant(self.now)
        self._stepper.force = force_n

    def at_limit(self) -> bool:
        self._advance_plant(self.now)
        return self.plant.at_limit()

    # --- the loop ---------------------------------------------------------------------------
    def _deliver(self, frame: Frame, sender: str, tx_ns: int, rx_ns: int) -> None:
        if self.log is not None:
            self.log.frame(frame, tx_ns, rx_ns, sender)
        self._delivery.deliver(frame, sender, rx_ns)

    def run(self, end_ns: int) -> RunStats:
        """Run until ``end_ns`` (or until the stop check says so); returns the stats."""
        for node in self._nodes:
            node.start(self.now)
        queue, stats, stepper, bus = self._queue, self.stats, self._stepper, self.bus
        pop, step, advance = heapq.heappop, self._step, stepper.advance
        # Ends at end_ns, or at a stop reason: the observer runs only in the grid steps of the
        # advance below (an event at t finds the plant on t's grid already). Not `while
        # stop_reason is None`: compiled, mypyc would trust that narrowing after advance too.
        while True:
            t = queue[0][0] if queue else end_ns + 1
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
                advance(t - t % step)  # stepper.advance_to_grid(t), inlined
                if stepper.stop_reason is not None:
                    break
            _, _, _, fn, args = pop(queue)
            self.now = t
            fn(*args)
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
        in_flight = sum(1 for event in self._queue if event[3] == self._deliver)
        stats.frames = self.bus.frames - in_flight
        stats.bus_busy_ns = self.bus.busy_ns
        stats.max_bus_queue = self.bus.max_queue
        return stats
