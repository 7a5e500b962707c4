"""Closed-loop re-simulation: rebuild a node from its run's log, feed it the frames it received
there, at their recorded rx times, and check that it sends, bit for bit and to the ns, the
frames it sent there.

The node runs against :class:`CapturePort`, a :class:`rig.bus.node.NodePort` on a virtual clock:
it takes the node's frames instead of sending them and fires its timers at their exact armed
times. Nothing else of the rig runs: the log stands in for the bus and every other node.

Order of events, as in the virtual-time master: time first; at one instant, timers that are
due fire before a frame arrives (a node arms its timers a whole period ahead, long before the
bus schedules a delivery), and frames arrive in log order. Frames a node sends at one instant
contend for the bus, which sends the lowest ID first, so the log may hold them in another
order than the node queued them: both sides are compared sorted by (tx time, ID, data).

What counts as a difference: a recorded frame the node did not send, or sent with other data
or at another time; or a frame the node sent that the log lacks, unless it was sent so close
to the log's end that it could still have been on the bus (within the longest tx -> rx time
the log records).

A wall-clock log (a real-time run) is re-simulated the same way, at the recorded rx times, as
the real-time runner handled them (rig.realtime.runner). Its tx times are when the process really
queued each frame, some handling time after the event that caused it, which no re-simulation
repeats: there each CAN ID's frames are compared in order, bit for bit, and the lag of the
recorded tx times behind the re-simulated ones is reported, not judged. A frame its runner
took from the socket only after a timer due later than the frame's rx time had fired (the
kernel stamps before it delivers), or only after the run stopped, is named by an event in the
log (``handled_late``, ``not_handled``), and is replayed as it was handled.
"""

from __future__ import annotations

import heapq
import json
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace

from rig.bus.delivery import Delivery
from rig.bus.frames import Frame, TimedFrame
from rig.bus.node import PLANT_SIDE_NODES, Node
from rig.canopen.protocol import CobId
from rig.errors import ConfigError, LogFormatError
from rig.logs.events import HANDLED_LATE, NOT_HANDLED, OVERRUN
from rig.logs.reader import read_events, read_frames, read_metadata
from rig.rig_config import ControllerConfig

PathLike = str | os.PathLike[str]


class CapturePort:
    """A NodePort on a virtual clock that keeps what the node sends (``sent``)."""

    def __init__(self, sender: str, late: LateTimers | None = None) -> None:
        self.sender = sender
        self.now = 0
        self.sent: list[TimedFrame] = []
        self._timers: list[tuple[int, int, str]] = []
        self._seq = 0
        #: (tag, due ns) -> how late the runner fired that timer (its overrun events)
        self.late: LateTimers = late or {}
        self._late_now = 0

    def send(self, frame: Frame) -> None:
        self.sent.append(TimedFrame(frame, self.now, self.now, self.sender))

    def arm_timer(self, at_ns: int, tag: str) -> None:
        if at_ns < self.now:
            raise ConfigError(f"node {self.sender} armed timer {tag!r} in the past "
                              f"({at_ns} ns < now {self.now} ns)")
        self._seq += 1
        heapq.heappush(self._timers, (at_ns, self._seq, tag))

    def now_ns(self) -> int:
        return self.now

    def timer_late_ns(self) -> int:
        return self._late_now

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        """Signals are not compared: the frames carry what the node decided."""

    def recording(self) -> bool:
        return False

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        """Events are not compared either."""

    def fire_timers(self, node: Node, until_ns: int) -> None:
        """Fire every timer due at or before ``until_ns`` (ns), in time then arming order."""
        timers = self._timers
        while timers and timers[0][0] <= until_ns:
            at, _, tag = heapq.heappop(timers)
            self.now = at
            self._late_now = self.late.get((tag, at), 0)
            node.on_timer(tag, at)
            self._late_now = 0


def _canonical(tf: TimedFrame) -> tuple[int, int, bool, bool, bytes]:
    f = tf.frame
    return (tf.tx_ns, f.can_id, f.is_extended, f.is_remote, f.data)


def describe_frame(tf: TimedFrame) -> str:
    """``t=0.021110000 s 0x201 DRIVE_RPDO1 [4] 0f 00 a5 ff``: tx time, ID, name, data."""
    f = tf.frame
    try:
        name = " " + CobId(f.can_id).name if not f.is_extended else ""
    except ValueError:
        name = ""
    ident = f"0x{f.can_id:08X}" if f.is_extended else f"0x{f.can_id:03X}"
    data = "remote" if f.is_remote else (f.data.hex(" ") or "-")
    return f"t={tf.tx_ns / 1e9:.9f} s {ident}{name} [{len(f.data)}] {data}"


@dataclass(frozen=True)
class FrameDifference:
    """The first place where the node's frames and the recorded ones part.

    ``index`` counts the node's frames in (tx time, ID) order (in a wall-clock log: the
    frames of that CAN ID in tx order); ``t_ns`` is the earlier tx time of the two.
    ``expected`` is None when the node sent a frame the log lacks, ``got`` when the node did
    not send a recorded frame.
    """

    index: int
    t_ns: int
    expected: TimedFrame | None
    got: TimedFrame | None

    def describe(self) -> str:
        exp = describe_frame(self.expected) if self.expected else "nothing"
        got = describe_frame(self.got) if self.got else "nothing"
        return (f"frame #{self.index} at t={self.t_ns / 1e9:.9f} s: recorded {exp}; "
                f"re-simulated {got}")


@dataclass(frozen=True)
class CheckReport:
    """Counts of one re-simulation. ``differing`` counts positions (in the compared order)
    whose frames differ: exact when only data or times changed, an upper bound once a frame
    is missing (the rest no longer line up)."""

    node: str
    fed: int  # recorded frames delivered to the node
    recorded: int  # frames the log says the node sent
    produced: int  # frames the re-simulated node sent
    in_flight: int  # produced ones too close to the log's end to be in it
    end_ns: int
    differing: int
    first_difference: FrameDifference | None
    by_id: dict[int, int] = field(default_factory=dict)  # recorded frames per CAN ID
    # wall-clock logs: recorded minus re-simulated tx time of the matched frames, ns
    tx_lag_ns: tuple[int, int] | None = None  # (median, max)

    @property
    def ok(self) -> bool:
        return self.first_difference is None

    def describe(self) -> str:
        ids = ", ".join(f"0x{cid:03X}: {n}" for cid, n in sorted(self.by_id.items()))
        head = (f"{self.node}: fed {self.fed} recorded frames over {self.end_ns / 1e9:.3f} s; "
                f"it sent {self.produced} frames, the log has {self.recorded}")
        if self.ok:
            same = "identical" if self.tx_lag_ns is None else "identical in data and order"
            lag = "" if self.tx_lag_ns is None else (
                f"; wall clock: the recorded tx times lag the re-simulated ones by median "
                f"{self.tx_lag_ns[0] / 1e6:.3f} ms, max {self.tx_lag_ns[1] / 1e6:.3f} ms "
                "(handling time)")
            return (f"{head}: all {self.recorded} {same} (by ID {ids}); "
                    f"{self.in_flight} sent at the log's end, still on the bus{lag}")
        assert self.first_difference is not None
        return (f"{head}: {self.differing} differ; first difference: "
                f"{self.first_difference.describe()}")


def _end_of_log(path: PathLike, last_rx_ns: int) -> int:
    # The run's end: the summary's last log time (a plant state), else the last frame.
    summary = read_metadata(path).get("summary", {})
    try:
        return max(last_rx_ns, int(summary.get("log.last_ns", 0)))
    except ValueError as exc:
        raise LogFormatError(f"{os.fspath(path)}: summary log.last_ns is not an integer") \
            from exc


#: (CAN ID, extended, data, rx ns) of a frame a real-time runner did not handle in rx order
#: -> the due time (ns) of the last timer it fired before the frame, or None: never handled.
OutOfOrder = Mapping[tuple[int, bool, bytes, int], int | None]


#: (timer tag, due ns) -> how late a real-time runner fired that timer (ns).
LateTimers = Mapping[tuple[str, int], int]


def runner_order(path: PathLike, node_name: str) -> tuple[
        dict[tuple[int, bool, bytes, int], int | None], dict[tuple[str, int], int]]:
    """How a real-time runner handled ``node_name``'s events otherwise than a virtual clock
    would, from its /events in one pass: the frames it handled otherwise than in rx order with
    its timers (``handled_late`` and ``not_handled`` events, :data:`OutOfOrder`), and the
    timers it fired late enough to tell the node (``overrun`` events: what
    NodePort.timer_late_ns said then, :data:`LateTimers`)."""
    handled: dict[tuple[int, bool, bytes, int], int | None] = {}
    late: dict[tuple[str, int], int] = {}
    for t_ns, ev in read_events(path):
        kind = ev.get("kind")
        if kind == OVERRUN:
            if ev.get("node") == node_name and "late_ns" in ev and "timer" in ev:
                late[(str(ev["timer"]), t_ns)] = int(ev["late_ns"])
            continue
        if kind not in (HANDLED_LATE, NOT_HANDLED) or node_name not in ev.get("nodes", ()):
            continue
        try:
            key = (int(ev["can_id"]), bool(ev["extended"]), bytes.fromhex(ev["data"]), t_ns)
            handled[key] = t_ns + int(ev["timer_after_ns"]) if kind == HANDLED_LATE else None
        except (KeyError, TypeError, ValueError) as exc:
            raise LogFormatError(f"{os.fspath(path)}: a {kind} event at {t_ns} ns lacks a "
                                 f"field: {exc}") from exc
    return handled, late


def resimulate_node(node: Node, frames: Iterable[TimedFrame], path: PathLike = "",
               start_ns: int | None = None, handled: OutOfOrder | None = None,
               late: LateTimers | None = None) -> tuple[
        CapturePort, list[TimedFrame], int, int, int]:
    """Run ``node`` on ``frames`` (in log order), started at ``start_ns`` (default: when the
    first frame was queued); returns its port, the recorded frames of the node, the number
    fed, the last rx time and the longest tx -> rx time seen (ns).

    A frame in ``handled`` goes as its runner handled it: after the node's timers due up to
    the one the runner fired before it, though its rx time is earlier, or not at all. A timer
    in ``late`` (:func:`runner_order`) fires as late as its runner said it did."""
    port = CapturePort(node.name, late)
    node.attach(port)
    recorded: list[TimedFrame] = []
    fed = last_rx = longest = 0
    started = False
    delivery, name = Delivery([node]), node.name  # rig.bus.delivery, as the runners
    for tf in frames:
        if tf.rx_ns < last_rx:
            raise LogFormatError(f"{os.fspath(path)}: frames are not in rx order ({tf.rx_ns} ns "
                                 f"after {last_rx} ns): not a log the rig wrote")
        last_rx = tf.rx_ns
        longest = max(longest, tf.rx_ns - tf.tx_ns)
        if not started:
            if start_ns is not None and tf.rx_ns < start_ns:
                continue  # on the bus before the node ran
            # Every node starts with the run, when the first frame was queued (t = 0 in
            # virtual time; an epoch time for a wall-clock log).
            port.now = tf.tx_ns if start_ns is None else start_ns
            node.start(port.now)
            started = True
        if tf.sender == name:
            recorded.append(tf)
        elif receivers := delivery.receivers(tf.frame):
            until: int | None = tf.rx_ns
            if handled:
                f = tf.frame
                until = handled.get((f.can_id, f.is_extended, f.data, tf.rx_ns), tf.rx_ns)
            if until is None:
                continue  # its runner never handled it
            port.fire_timers(node, until)
            port.now = tf.rx_ns
            delivery.deliver_to(receivers, tf.frame, tf.sender, tf.rx_ns)
            fed += 1
    if not started:
        raise LogFormatError(f"{os.fspath(path)} holds no frames")
    return port, recorded, fed, last_rx, longest


def _first_missing(recorded: list[TimedFrame], produced: list[TimedFrame]
                   ) -> tuple[FrameDifference | None, int, int]:
    """Whether every frame of ``recorded`` is in ``produced`` (both in canonical order): the
    first that is not, how many are not, how many of ``produced`` are in neither."""
    first: FrameDifference | None = None
    missing = j = 0
    for i, e in enumerate(recorded):
        key = _canonical(e)
        while j < len(produced) and _canonical(produced[j]) < key:
            j += 1
        if j < len(produced) and _canonical(produced[j]) == key:
            j += 1
            continue
        missing += 1
        if first is None:
            got = produced[j] if j < len(produced) else None
            first = FrameDifference(i, e.tx_ns, e, got)
    return first, missing, len(produced) - (len(recorded) - missing)


def runner_stopped_ns(path: PathLike, node_name: str) -> int | None:
    """When the real-time runner that ran ``node_name`` stopped handling events (run ns, on
    the log's clock), from the log's summary; None when the log does not say."""
    from rig.logs.reader import read_metadata

    meta = read_metadata(path)
    side = "drive" if node_name in PLANT_SIDE_NODES else "control"
    # a merged log keeps each side's records as "<side>.<name>", its times shifted onto the
    # earliest side's epoch; a side's own or a one-process log has its own "summary"
    for prefix, key in ((f"{side}.", "runner"), ("", "runner"), ("", "realtime")):
        text = meta.get(f"{prefix}summary", {}).get(key)
        try:
            value = json.loads(text).get("stopped_ns") if text else None
        except (ValueError, AttributeError):
            value = None
        if isinstance(value, int):
            epoch = meta.get(f"{prefix}config", {}).get("clock.epoch_monotonic_ns", "0")
            base = meta.get("config", {}).get("clock.epoch_monotonic_ns", "0")
            return value + int(epoch or 0) - int(base or 0)
    return None


def check_node(path: PathLike, node: Node, *, wall_clock: bool) -> CheckReport:
    """Re-simulate ``node`` (freshly built, not attached) on the log at ``path``, whose run
    was paced by the wall clock or not (:attr:`LoggedConfig.wall_clock`).

    The log's last ``2 x`` (longest recorded tx -> rx time) are its tail: a frame sent then
    may still have been on the bus when the log ended (queueing and jitter can make it later
    than any recorded one), so recorded tail frames must be among the node's, and the node's
    tail frames the log lacks count as in flight.
    """
    frames = list(read_frames(path))
    if wall_clock:  # logged as each process saw them; handled in time order
        frames.sort(key=lambda tf: tf.rx_ns)
    # The node started with its first frame, which it sends as it starts: its process started
    # on its own (after the other side, say), or after a bring-up (a virtual-time run's).
    start = min((tf.tx_ns for tf in frames if tf.sender == node.name), default=None)
    handled, late = runner_order(path, node.name) if wall_clock else (None, None)
    port, recorded, fed, last_rx, longest = resimulate_node(node, frames, path, start, handled,
                                                            late)
    # A wall-clock run's nodes stop when its runner does (the other side's end, say): at the
    # event that stopped it, as its summary says (older logs: the node's own last frame).
    end = (max((tf.tx_ns for tf in recorded), default=last_rx) if wall_clock
           else _end_of_log(path, last_rx))
    stopped = runner_stopped_ns(path, node.name) if wall_clock else None
    if stopped is not None:
        end = min(end, stopped)
    port.fire_timers(node, end)
    port.now = max(port.now, end)
    node.stop(port.now)
    cut = end - 2 * longest
    if wall_clock:
        return _check_in_order(node.name, recorded, port.sent, fed, end, cut)
    expected = sorted(recorded, key=_canonical)
    got = sorted(port.sent, key=_canonical)
    exp_head = [tf for tf in expected if tf.tx_ns <= cut]
    got_head = [tf for tf in got if tf.tx_ns <= cut]
    first: FrameDifference | None = None
    differing = 0
    for i, (e, g) in enumerate(zip(exp_head, got_head, strict=False)):
        if _canonical(e) != _canonical(g):
            differing += 1
            first = first or FrameDifference(i, min(e.tx_ns, g.tx_ns), e, g)
    n, m = len(exp_head), len(got_head)
    differing += abs(n - m)
    if first is None and n > m:
        first = FrameDifference(m, exp_head[m].tx_ns, exp_head[m], None)
    elif first is None and m > n:
        first = FrameDifference(n, got_head[n].tx_ns, None, got_head[n])
    tail_first, tail_missing, in_flight = _first_missing(expected[n:], got[m:])
    if tail_first is not None:
        differing += tail_missing
        first = first or replace(tail_first, index=tail_first.index + n)
    by_id: dict[int, int] = {}
    for tf in expected:
        by_id[tf.frame.can_id] = by_id.get(tf.frame.can_id, 0) + 1
    return CheckReport(node=node.name, fed=fed, recorded=len(expected), produced=len(got),
                       in_flight=in_flight, end_ns=end, differing=differing,
                       first_difference=first, by_id=by_id)


def _check_in_order(node: str, recorded: list[TimedFrame], sent: list[TimedFrame], fed: int,
                    end: int, cut: int) -> CheckReport:
    """Each CAN ID's frames in tx order, recorded against re-simulated, bit for bit; only
    frames after ``cut`` may be missing on either side (in flight at the end)."""
    def by_id(frames: list[TimedFrame]) -> dict[int, list[TimedFrame]]:
        out: dict[int, list[TimedFrame]] = {}
        for tf in sorted(frames, key=lambda tf: tf.tx_ns):
            out.setdefault(tf.frame.can_id, []).append(tf)
        return out

    expected, got = by_id(recorded), by_id(sent)
    first: FrameDifference | None = None
    differing = in_flight = 0
    lags: list[int] = []
    for can_id in sorted(set(expected) | set(got)):
        exp, res = expected.get(can_id, []), got.get(can_id, [])
        for i in range(max(len(exp), len(res))):
            e = exp[i] if i < len(exp) else None
            g = res[i] if i < len(res) else None
            if e is not None and g is not None and e.frame == g.frame:
                lags.append(e.tx_ns - g.tx_ns)
                continue
            if e is None and g is not None and g.tx_ns > cut:
                in_flight += 1
                continue
            if g is None and e is not None and e.tx_ns > cut:
                continue  # the re-simulation's timers ended a little earlier
            differing += 1
            t = min(tf.tx_ns for tf in (e, g) if tf is not None)
            if first is None or t < first.t_ns:
                first = FrameDifference(i, t, e, g)
    lags.sort()
    return CheckReport(
        node=node, fed=fed, recorded=len(recorded), produced=len(sent), in_flight=in_flight,
        end_ns=end, differing=differing, first_difference=first,
        by_id={cid: len(frames) for cid, frames in expected.items()},
        tx_lag_ns=(lags[len(lags) // 2], lags[-1]) if lags else None)


def scaled_gains(controller: ControllerConfig, factor: float) -> ControllerConfig:
    """The same controller with every gain times ``factor``."""
    return replace(controller, gains=tuple(g * factor for g in controller.gains))


def check_controller(
    path: PathLike,
    change: Callable[[ControllerConfig], ControllerConfig] | None = None,
) -> CheckReport:
    """Rebuild the controller node from the log's ``config`` metadata (``change`` may alter
    its configuration first, e.g. ``lambda c: scaled_gains(c, 1.01)``) and check it."""
    from rig.control.controller import ControllerNode
    from rig.logs.run_config import read_logged_config

    logged = read_logged_config(path)
    logged.require_whole_run()
    controller = logged.require_controller()
    controller = controller if change is None else change(controller)
    return check_node(path, ControllerNode(logged.rig, controller), wall_clock=logged.wall_clock)
