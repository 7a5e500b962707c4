"""The real-time runner: the rig's nodes on a python-can bus, paced by the wall clock.

The nodes are the ones virtual time runs (rig.bus.node), behind the same NodePort: ``send`` goes to
the bus, timers wait in a heap and fire when the run clock (rig.realtime.clock) reaches them, frames
arrive when the bus delivers them. One process, one bus object, any number of nodes.

Frame times, and why the bus echoes. The bus is opened with ``receive_own_messages``, so every
frame sent here comes back once the bus has delivered it (a vcan with ``echo=1`` loops it back
after netem; the software delay stage holds the echo as it holds every receiver's copy). A
frame's ``tx_ns`` is when its node queued it; its ``rx_ns`` is the bus's receive timestamp of
that echo on the run clock: on SocketCAN the kernel stamps one buffer once, and every socket,
the sender's and the other process's, reads the same timestamp (checked on vcan in
tests/vcan). So each process logs exactly the frames its own nodes sent, with both times, and
the logs of the two sides hold every frame once (rig.logs.merge joins them).

Event times. Nodes handle each event as of its own time (``event_ns``), as in virtual time: a
timer at its due time, a frame at its receive time (which may lie before that of a timer
handled just before it: handlers that touch no plant do not care, and a plant never steps
back). A plant behind the nodes steps to that time when a node touches it
(cosim.realtime.plant_side), so a command takes effect, and a SYNC samples the sensors, at the
instant the bus delivered it, not when this process got round to it: the loop's delay is the
bus's, and a log's frames re-simulate the run (rig.replay.check, cosim.plant.resim). ``tick``
is called when the bus had nothing to deliver: the wall clock's time, for what must follow it
between events. With a delay stage every frame goes through it, so that frames are handled in
time order with the ones it held. Frames are handled in rx order with the timers, except one
that reaches the process after a timer due later than its rx time already fired: the log
then says so (a ``handled_late`` event), and a re-simulation keeps the order handled.

An echo is told from another process's frame by its ID and data matching a frame sent here
and not yet echoed (python-can's ``is_rx`` cannot tell: on a vcan every frame is local). That
is exact on CAN, where each ID has one sender. Frames go to the local nodes that accept them,
except their own sender, as on a bus.

Lost echoes. A frame whose echo never comes (a full receive queue dropped it, the adapter
never got it onto the wire) has no rx time, and no local node got it: ``/can/frames`` holds
what the bus delivered, at its rx time, which replays, merges and delay measurements rely
on, so it is not put there. It is not lost from the log either: an ``echo lost`` event on
``/events`` at its tx time holds the whole frame and its sender, and ``unconfirmed`` counts
it. An echo is known lost when the echo of a later frame of its ID comes first (within
_MATCH_WINDOW frames), when more than _MAX_PENDING frames of one ID wait for theirs, and at
the end, after the echoes in flight were collected. Among frames of one ID with the same data
(SYNC, heartbeats) a lost echo cannot be told from a late one: the echoes pair with the sends
in order, and the loss shows at the end, named as the last of them.

Call sequence: ``RealTimeRunner(bus, nodes, ...)`` -> ``run(end_ns)`` once -> the result.
It stops at ``end_ns``, on :meth:`RealTimeRunner.request_stop` (a signal handler, a node's
helper), when ``tick`` returns a reason, when the other side (``remote``) stays silent, or when
a handler raises (the nodes are stopped, then the error propagates). At the end every node's
``stop`` runs (it may still send: the NMT master stops the network there), then the echoes
still on their way are collected for the log, for at most the largest delay plus 0.1 s.
"""

from __future__ import annotations

import gc
import heapq
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.bus.delay_stage import DelayStage
from rig.bus.delivery import Delivery
from rig.bus.frame_io import Received, frame_io
from rig.bus.frames import FOREIGN, Frame
from rig.bus.node import Node
from rig.bus.wire_timing import transmission_table
from rig.errors import ConfigError
from rig.logs.events import HANDLED_LATE, NOT_HANDLED, OVERRUN, EventLog
from rig.logs.writer import RunLogWriter
from rig.realtime.clock import RunClock
from rig.realtime.pacing import Pacing
from rig.rig_config import NS, RigConfig

if TYPE_CHECKING:
    import can

MAX_IDLE_NS = 20_000_000  # wake at least this often: stop requests, plant, silence checks
HOUSEKEEPING_NS = NS  # flush the log (bounds a SIGKILL's loss), re-measure the clock offset
_HOUSEKEEPING_ROOM_NS = 2_000_000  # ... only when the next event is at least this far away
_MATCH_WINDOW = 8  # an echo may skip this many frames of its ID that the bus lost
_MAX_PENDING = 1024  # a bus that never echoes: stop waiting for echoes beyond this
_SPANS_KEPT = 64  # waits and housekeeping remembered: a stall's whole lateness, and more

#: Called with the wall-clock run time whenever the bus had nothing to deliver; a returned
#: string stops the run.
Tick = Callable[[int], str | None]


@dataclass
class RunnerResult:
    """What one runner saw. Times in run-clock ns; ``pacing`` as rig.realtime.pacing reports it."""

    stop_reason: str
    remote_lost: bool  # it stopped because the other side went silent or never came
    interrupted: bool  # SIGINT or SIGTERM stopped it
    started_ns: int
    ended_ns: int
    stopped_ns: int | None  # run time of the event that stopped it (no event handled later)
    frames: int  # every frame this process received: own echoes and the other side's
    sent: int
    logged: int  # sent frames logged with their echo's rx time
    unconfirmed: int  # sent frames whose echo never came back
    handled_late: int  # frames handled after a timer due later than their rx time
    foreign: int  # frames from another process
    error_frames: int
    bus_busy_ns: int  # nominal wire time of those frames at the rig's bit rate
    pacing: dict[str, object]
    clock_offset_drift_ns: int
    os_realtime: dict[str, str]  # what rig.realtime.priority granted the process
    #: other Python threads alive when the loop began: each may hold the interpreter for up
    #: to its switch interval (5 ms) whenever it runs
    other_threads: list[str]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SideOutcome:
    """How one side's process ended: why, whether the other side was lost, its log summary."""

    side: str
    stop_reason: str
    remote_lost: bool
    summary: dict[str, Any]
    log_path: str | None


class _Port:
    """One node's NodePort onto the runner."""

    __slots__ = ("_name", "_node", "_runner")

    def __init__(self, runner: RealTimeRunner, node: Node) -> None:
        self._runner, self._node, self._name = runner, node, node.name

    def send(self, frame: Frame) -> None:
        self._runner.send(frame, self._name)

    def arm_timer(self, at_ns: int, tag: str) -> None:
        self._runner.arm(at_ns, self._node, tag)

    def now_ns(self) -> int:
        return self._runner.clock.now_ns()

    def timer_late_ns(self) -> int:
        return self._runner.timer_late_ns

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        log = self._runner.log
        if log is not None:  # at the time of the event being handled
            log.signals(topic, self._runner.event_ns, values)

    def recording(self) -> bool:
        return self._runner.log is not None

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        events = self._runner.events
        if events is not None:
            events.event(self._runner.event_ns, source, kind, fields)


class RealTimeRunner:
    """Runs ``nodes`` on ``bus`` in real time.

    ``remote`` names the other side (e.g. "the drive side") when it runs in another process:
    the run stops when no frame has come from it for ``silence_timeout_ns``, or none at all in
    ``startup_timeout_ns``. ``period_tag`` is the timer tag whose pacing is the control period
    (reported by rig.realtime.pacing).
    ``tick`` steps whatever must follow the wall clock (the plant). ``os_realtime``: what
    the process was granted by rig.realtime.priority.enter_realtime, for the result.
    """

    def __init__(self, bus: can.BusABC, nodes: Sequence[Node], *, rig: RigConfig,
                 clock: RunClock, log: RunLogWriter | None = None,
                 delay_stage: DelayStage[Frame] | None = None, tick: Tick | None = None,
                 remote: str | None = None, startup_timeout_ns: int = 30 * NS,
                 silence_timeout_ns: int = NS // 2, period_tag: str | None = None,
                 os_realtime: Mapping[str, str] | None = None) -> None:
        names = [node.name for node in nodes]
        if len(set(names)) != len(names):
            raise ConfigError(f"node names must be unique on one runner, got {names}")
        self.bus, self.rig, self.clock, self.log = bus, rig, clock, log
        self._io = frame_io(bus)
        self._granted = dict(os_realtime or {})
        self.events = EventLog(log) if log is not None else None
        self._stage, self._tick, self.remote = delay_stage, tick, remote
        self._startup_ns, self._silence_ns = startup_timeout_ns, silence_timeout_ns
        self.pacing = Pacing(period_tag, rig.control_period_ns)
        self.event_ns = 0  # run time of the event being handled
        self._last_due = -1  # due time of the last timer fired, ns (handled_late)
        # the loop's last waits and housekeeping, (begin, end, kind): where a late timer's
        # time went (_overrun)
        self._spans: deque[tuple[int, int, str]] = deque(maxlen=_SPANS_KEPT)
        self._other_threads: list[str] = []
        #: how late the timer being handled fired (NodePort.timer_late_ns), ns
        self.timer_late_ns = 0
        self.clock_ns = 0  # the run clock as last read, ns
        self._nodes = list(nodes)
        for node in self._nodes:
            node.attach(_Port(self, node))
        self._delivery = Delivery(self._nodes)  # rig.bus.delivery: the one rule of both clocks
        self._timers: list[tuple[int, int, Node, str]] = []
        self._seq = 0
        self._pending: dict[int, deque[tuple[int, str, Frame]]] = {}  # (tx, sender, frame)
        self._wire = transmission_table(rig.bitrate)
        self._stop: str | None = None
        self._stopped_ns: int | None = None
        self._remote_lost = False
        self._interrupted = False
        self._last_remote: int | None = None
        self._started = 0
        self.frames = self.sent = self.logged = self.lost = self.foreign = 0
        self.error_frames = self.bus_busy_ns = self.handled_late = 0

    # --- for the ports and the process around the runner ---------------------------------
    def request_stop(self, reason: str, *, interrupted: bool = False,
                     at_ns: int | None = None) -> None:
        """End the run at the next wake-up (within MAX_IDLE_NS); the first reason is kept.
        ``interrupted``: a signal asked for it. ``at_ns``: when the run stopped in run time
        (default: the event being handled, as a node's request comes from it); events after
        it are not handled, which a re-simulation of the log needs to know."""
        if self._stop is None:
            self._stop = reason
            self._interrupted = interrupted
            self._stopped_ns = self.event_ns if at_ns is None else at_ns

    def send(self, frame: Frame, sender: str) -> None:
        # when the runner last read the clock: the wake-up (or the end of the timers) whose
        # handling sends it; the true send is later by that handling's time, well under a ms
        # (a clock read per frame is a system call, 50 us in User-Mode Linux)
        tx = self.clock_ns
        self._io.send(frame)
        self.sent += 1
        queue = self._pending.get(frame.can_id)
        if queue is None:
            queue = self._pending[frame.can_id] = deque()
        queue.append((tx, sender, frame))
        if len(queue) > _MAX_PENDING:
            self._echo_lost(*queue.popleft(), f"more than {_MAX_PENDING} frames of its ID "
                                              "waited for their echoes")

    def arm(self, at_ns: int, node: Node, tag: str) -> None:
        self._seq += 1
        heapq.heappush(self._timers, (at_ns, self._seq, node, tag))

    # --- the loop -----------------------------------------------------------------------
    def run(self, end_ns: int | None = None) -> RunnerResult:
        """Run until ``end_ns`` (run-clock ns) or another stop; the result."""
        clock, io, stage, tick, timers = self.clock, self._io, self._stage, self._tick, \
            self._timers
        # What exists now lives through the run: keep it out of the collector's way (a full
        # collection over the imported world stalls the loop by milliseconds).
        gc.freeze()
        self._other_threads = [t.name for t in threading.enumerate()
                               if t is not threading.current_thread()]
        now = self._started = self.event_ns = self.clock_ns = clock.now_ns()
        for node in self._nodes:
            node.start(now)
        next_housekeeping = now + HOUSEKEEPING_NS
        idle = 0
        woke_idle = True
        early: deque[tuple[int, Frame]] = deque()  # (rx, frame) taken before a due timer
        failed = True
        try:
            while self._stop is None:
                worked = False
                # What fell due by now, in event-time order: frames the delay stage releases
                # before a timer's due time, then the timer (at one instant: timers first).
                if stage is not None:
                    self._drain(now)
                while self._stop is None:
                    due = timers[0][0] if timers and timers[0][0] <= now else None
                    if stage is not None:
                        for release, held in stage.due(now if due is None else due - 1):
                            self._arrive(held, release, now, deliver=True)
                            worked = True
                    elif due is not None:
                        # frames the bus received before the timer's due time go first, in
                        # that order, however late this wake-up: the log then re-simulates
                        self._take_waiting(early)
                        while early and early[0][0] < due:
                            rx, frame = early.popleft()
                            self._arrive(frame, rx, now, deliver=True)
                            worked = True
                    if due is None or self._stop is not None:
                        break
                    _, _, node, tag = heapq.heappop(timers)
                    overrun = self.pacing.fired(tag, due, now)
                    if overrun:
                        self._overrun(node, tag, due, now)
                    self.event_ns = self._last_due = due
                    # only what the log keeps (an overrun's late_ns), so that a replay sees it
                    self.timer_late_ns = now - due if overrun else 0
                    node.on_timer(tag, due)  # the due time: periodic timers keep their grid
                    self.timer_late_ns = 0
                    worked = True
                while early and self._stop is None:  # taken with the timers, due after them
                    rx, frame = early.popleft()
                    self._arrive(frame, rx, now, deliver=True)
                    worked = True
                if tick is not None and woke_idle:  # all that was due ran: follow the clock
                    self._stopped_by(tick(now))
                if end_ns is not None and now >= end_ns:
                    self.request_stop("ran its duration", at_ns=now)
                self._check_remote(now)
                if self._stop is not None:
                    break
                if worked:
                    now = self.clock_ns = clock.now_ns()
                wake = self._wake(now, end_ns)
                # (with room before the next event; a second overdue, anyway: a short control
                # period may never leave the room)
                if now >= next_housekeeping and (wake - now >= _HOUSEKEEPING_ROOM_NS
                                                 or now >= next_housekeeping + HOUSEKEEPING_NS):
                    begun = now
                    self._housekeeping()
                    next_housekeeping = now + HOUSEKEEPING_NS
                    now = self.clock_ns = clock.now_ns()
                    self._spans.append((begun, now, "housekeeping"))
                # one wait per wake-up, then every frame that is there: a frame's own time is
                # its kernel receive time, so the clock is read once for all of them
                ready = io.wait(max(wake - now, 0) * 1e-9)
                after = self.clock_ns = clock.now_ns()
                idle += after - now
                self._spans.append((now, after, "wait"))
                woke_idle = not ready
                if ready:
                    if stage is None:  # handled at the top, in time order with due timers
                        self._take_waiting(early)
                    else:  # the stage orders them
                        for received in io.take():
                            self._on_received(received, after, deliver=True)
                    now = self.clock_ns = clock.now_ns()
                else:
                    now = after
            while early:  # taken off the bus with a timer that stopped the run: logged only
                rx, frame = early.popleft()
                self._arrive(frame, rx, now, deliver=False)
            failed = False
        finally:
            try:
                end = self.clock_ns = clock.now_ns()
                for node in self._nodes:
                    node.stop(end)
                if not failed:
                    self._collect_echoes(end)
                    for queue in self._pending.values():
                        while queue:
                            self._echo_lost(*queue.popleft(), "no echo by the end of the run")
            finally:
                gc.unfreeze()
        ended = clock.now_ns()
        wall = ended - self._started
        unconfirmed = self.lost + sum(len(q) for q in self._pending.values())
        return RunnerResult(
            stop_reason=self._stop or "stopped", remote_lost=self._remote_lost,
            interrupted=self._interrupted,
            started_ns=self._started, ended_ns=ended, stopped_ns=self._stopped_ns,
            frames=self.frames, sent=self.sent,
            logged=self.logged, unconfirmed=unconfirmed, handled_late=self.handled_late,
            foreign=self.foreign,
            error_frames=self.error_frames, bus_busy_ns=self.bus_busy_ns,
            pacing=self.pacing.summary(wall, wall - idle),
            clock_offset_drift_ns=clock.offset_drift_ns, os_realtime=self._granted,
            other_threads=self._other_threads)

    def _wake(self, now: int, end_ns: int | None) -> int:
        wake = now + MAX_IDLE_NS
        if self._timers and self._timers[0][0] < wake:
            wake = self._timers[0][0]
        if self._stage is not None:
            release = self._stage.next_release_ns
            if release is not None and release < wake:
                wake = release
        if end_ns is not None and end_ns < wake:
            wake = end_ns
        return wake

    def _overrun(self, node: Node, tag: str, due: int, now: int) -> None:
        """A timer fired a period or more late: counted by cause, and an event in the log.

        The cause is where the time between its due time and now went. A wait never runs
        past the next timer, so time in a wait after it fell due is the system's: it did not
        run the process when the wait ended, or woke it late (``waited_ms``, cause ``woke
        late``). The rest was spent outside a wait (``busy_ms``, cause ``busy`` when it is the
        larger part): the process's own work (handlers, logging; ``housekeeping_ms`` of it the
        log flush and clock check), or being preempted, or faulting pages, while at it."""
        late = now - due
        spent = {"wait": 0, "housekeeping": 0}
        for begin, end, kind in reversed(self._spans):
            if end <= due:
                break
            spent[kind] += min(end, now) - max(begin, due)
        waited = spent["wait"]
        cause = "woke late" if 2 * waited >= late else "busy"
        self.pacing.overrun(cause)
        if self.events is not None:
            self.events.event(due, "runner", OVERRUN, {
                "timer": tag, "node": node.name, "late_ms": late / 1e6,
                "detail": f"{tag} timer {late / 1e6:.2f} ms late ({cause}: "
                          f"{waited / 1e6:.2f} ms in a wait, {(late - waited) / 1e6:.2f} ms "
                          f"of work)",
                "periods": late / self.pacing.period_ns, "late_ns": late, "cause": cause,
                "waited_ms": waited / 1e6, "busy_ms": (late - waited) / 1e6,
                "housekeeping_ms": spent["housekeeping"] / 1e6})

    def _stopped_by(self, reason: str | None) -> None:
        if reason is not None:
            self.request_stop(reason, at_ns=self.clock_ns)

    def _housekeeping(self) -> None:
        if self.log is not None:
            self.log.flush()
        self.clock.refresh()

    def _check_remote(self, now: int) -> None:
        if self.remote is None or self._stop is not None:
            return
        if self._last_remote is None:
            if now - self._started > self._startup_ns:
                self._remote_lost = True
                self.request_stop(f"never heard from {self.remote} in "
                                  f"{self._startup_ns * 1e-9:g} s: is it running on this bus?",
                                  at_ns=now)
        elif now - self._last_remote > self._silence_ns:
            self._remote_lost = True
            self.request_stop(f"{self.remote} went silent: no frame from it for "
                              f"{(now - self._last_remote) * 1e-9:.2f} s (it stopped or died)",
                              at_ns=now)

    # --- frames ---------------------------------------------------------------------------
    def _on_received(self, received: Received, now: int, *, deliver: bool) -> None:
        frame, timestamp_s, error = received
        if error:
            self.error_frames += 1
            return
        rx = self.clock.from_timestamp(timestamp_s)
        if self._stage is not None:  # every frame, to be handled in time order with the held
            self._stage.hold(frame.can_id, rx, frame, always=True)
            return
        self._arrive(frame, rx, now, deliver=deliver)

    def _take_waiting(self, into: deque[tuple[int, Frame]]) -> None:
        """Append (rx, frame) of every frame waiting on the bus to ``into``, oldest first."""
        for frame, timestamp_s, error in self._io.take():
            if error:
                self.error_frames += 1
            else:
                into.append((self.clock.from_timestamp(timestamp_s), frame))

    def _drain(self, now: int) -> None:
        """Take in every frame the bus holds already (some may be older than those due)."""
        for received in self._io.take():
            self._on_received(received, now, deliver=True)

    def _arrive(self, frame: Frame, rx: int, now: int, *, deliver: bool) -> None:
        """A frame the bus delivered at ``rx`` (run ns), handled at ``now``."""
        self.frames += 1
        self.bus_busy_ns += self._wire[len(frame.data), frame.is_extended]
        self.pacing.handled(now - rx)
        own = self._own_echo(frame)
        if own is None:  # logged too: a log of one side (say, against a real drive) then
            self.foreign += 1  # holds what its nodes saw, and replays on its own
            self._last_remote = now
            sender = FOREIGN
            if self.log is not None:
                seen = rx if rx > 0 else 0
                self.log.frame(frame, seen, seen, FOREIGN)
        else:
            tx, sender = own
            if self.log is not None:
                self.log.frame(frame, tx, rx if rx > 0 else 0, sender)
            self.logged += 1
        receivers = self._delivery.receivers(frame)
        if not receivers:
            return
        if not deliver:  # after the run: its nodes never see it
            self._log_out_of_order(frame, rx, sender, receivers, NOT_HANDLED, {
                "detail": f"frame 0x{frame.can_id:X} came after the run stopped"})
            return
        self.event_ns = rx  # the handlers act as of the frame's rx time
        if rx < self._last_due:
            self.handled_late += 1
            self._log_out_of_order(frame, rx, sender, receivers, HANDLED_LATE, {
                "timer_after_ns": self._last_due - rx,
                "detail": f"frame 0x{frame.can_id:X} stamped "
                          f"{(self._last_due - rx) / 1e6:.3f} ms before the timer it followed"})
        self._delivery.deliver_to(receivers, frame, sender, rx)

    def _log_out_of_order(self, frame: Frame, rx: int, sender: str, receivers: Sequence[Node],
                          kind: str, fields: dict[str, object]) -> None:
        """A frame not handled in rx order with the timers: one the bus stamped before a
        timer that already fired (it reached this process too late; ``timer_after_ns``: from
        its rx to that timer's due time, which a merge shifts alike), or one taken after the
        run stopped. Time order alone would replay it otherwise, so the log says what was done
        (rig.replay.check reads it back)."""
        nodes = [n.name for n in receivers if n.name != sender]
        if self.events is not None and nodes:
            self.events.event(rx, "runner", kind, {
                "can_id": frame.can_id, "extended": frame.is_extended,
                "data": frame.data.hex(), "nodes": nodes, **fields})

    def _own_echo(self, frame: Frame) -> tuple[int, str] | None:
        """(tx_ns, sender) when ``frame`` is the echo of one sent here, else None."""
        queue = self._pending.get(frame.can_id)
        if not queue:
            return None
        data = frame.data
        for i, (tx, sender, sent) in enumerate(queue):
            if i >= _MATCH_WINDOW:
                break
            if sent.data == data:
                for _ in range(i):  # frames of this ID sent before it that never came back
                    self._echo_lost(*queue.popleft(), "the echo of a later frame of its ID "
                                                      "came first")
                queue.popleft()
                return tx, sender
        return None

    def _echo_lost(self, tx: int, sender: str, frame: Frame, why: str) -> None:
        """Count a frame sent here whose echo will not come, and log it as an event at its
        tx time (module docstring: lost echoes)."""
        self.lost += 1
        if self.events is not None:
            self.events.event(tx, "runner", "echo lost", {
                "can_id": frame.can_id, "data": frame.data.hex(),
                "is_extended": frame.is_extended, "is_remote": frame.is_remote,
                "sender": sender, "detail": why})

    def _collect_echoes(self, end: int) -> None:
        """Log the echoes of frames still in flight at the end (no node sees them)."""
        deadline = end + self.rig.max_latency_ns + self.rig.latency_jitter_ns + NS // 10
        now = end
        while now < deadline and any(self._pending.values()):
            if self._stage is not None:
                for release, held in self._stage.due(now):
                    self._arrive(held, release, now, deliver=False)
            wake = deadline
            if self._stage is not None and self._stage.next_release_ns is not None:
                wake = min(wake, self._stage.next_release_ns)
            ready = self._io.wait(max(wake - now, 0) * 1e-9)
            now = self.clock.now_ns()
            if ready:
                for received in self._io.take():
                    self._on_received(received, now, deliver=False)


def open_log(path: Path | None, **options: Any) -> AbstractContextManager[RunLogWriter | None]:
    """The run's log at ``path`` (RunLogWriter ``options``), or no log: None in the block."""
    return RunLogWriter(path, **options) if path is not None else nullcontext(None)


@contextmanager
def stop_on_signals(runner: RealTimeRunner) -> Iterator[None]:
    """While in the block, SIGINT and SIGTERM end the run cleanly instead of killing it.

    A no-op outside the main thread (Python delivers signals to the main thread only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        runner.request_stop(f"stopped by {signal.Signals(signum).name}", interrupted=True,
                            at_ns=runner.clock_ns)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)

