"""What a CAN node is, and the only things it may see: frames, a clock, timers.

Nodes are written once and run on every bus: the virtual-time master (cosim.virtual.master) and the
real-time runner (rig.realtime.runner) both implement :class:`NodePort`. A node never learns which.

Call sequence, enforced by both runners::

    node.attach(port)            # once, before anything else
    node.start(now_ns)           # once; may send frames and arm timers
    deliver_frame(node, frame, now_ns)  # each received frame whose key is in node.accepts
    node.on_timer(tag, now_ns)   # when a timer armed with port.arm_timer fires
    node.stop(now_ns)            # once, at the end of the run (no frames after it)

All times are integer nanoseconds on the run's clock. :func:`deliver_frame` is the template the
runners call: it refuses remote (RTR) frames, calls ``on_frame``, and turns a
:class:`~rig.errors.ProtocolError` from it (a malformed or forged frame) into a rejection that
is counted by reason, logged as an event and answered by ``on_rejected``. No frame ends a
run. Any other exception from a handler is a bug: it ends the run, the runner logs the error
and stops every node.

Acceptance keys: a standard (11-bit) frame's key is its ID, an extended (29-bit) frame's is
``can_id | EXTENDED`` (see :func:`frame_key`), so the two ID spaces never match each other.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Final, Protocol

from mypy_extensions import mypyc_attr

from rig.bus.frames import Frame
from rig.errors import ProtocolError

#: Added to a 29-bit ID in acceptance keys: no 11-bit ID has this bit.
EXTENDED: Final = 1 << 31
#: The names of the plant side's device nodes (the simulated drive and encoders of
#: cosim.devices, ``dip-rig drive``'s process), for the controller side that does not run them.
PLANT_SIDE_NODES = frozenset({"drive", "encoder_lower", "encoder_upper"})
#: The nodes of the control side (rig.realtime.control_side): the controller and the NMT master.
CONTROL_SIDE_NODES = frozenset({"controller", "nmt_master"})
_DEFAULT_NAME: Final = "node"
_NO_KEYS: Final[frozenset[int]] = frozenset()


def frame_key(frame: Frame) -> int:
    """The acceptance key of a frame: the ID, with :data:`EXTENDED` set for a 29-bit one."""
    return frame.can_id | EXTENDED if frame.is_extended else frame.can_id


class NodePort(Protocol):
    """A node's view of the world."""

    def send(self, frame: Frame) -> None:
        """Queue a frame for transmission now."""

    def arm_timer(self, at_ns: int, tag: str) -> None:
        """Call ``on_timer(tag, ...)`` at ``at_ns`` (ns, not before the current time)."""

    def now_ns(self) -> int:
        """Current time on the run's clock, ns."""

    def timer_late_ns(self) -> int:
        """How much later than its due time the timer being handled fired, ns, for whatever
        reason: 0 in virtual time; in real time 0 unless it was a control period or more
        (an overrun, which the log keeps so that a replay sees the same). A periodic producer
        skips the cycles it missed rather than sending them all at once."""

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        """Log decoded signals under ``topic`` at the current time."""

    def recording(self) -> bool:
        """Whether ``record`` keeps anything (a log is open): a node need not build the
        signals of a run that keeps none."""

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        """Log a discrete event (a rejected frame, a safe stop, an injected fault) now."""


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class Node:
    """Base class. Subclasses set ``name`` and ``accepts`` and override the handlers they need.

    They set them either as class attributes (a str, frozensets) or on the instance, not both:
    compiled (rig.compiled), the instance's slots are what the runners read, and an instance
    assignment in a class that has its own class attribute of that name goes elsewhere.

    ``accepts`` is the set of acceptance keys (:func:`frame_key`: 11-bit IDs as they are) the
    node wants (its receive filter); the runner delivers nothing else, which is both the CAN
    controller's acceptance filter and the hot path's shortcut. ``remote_ok`` is the subset on
    which remote (RTR) frames are answered rather than refused (none by default: the rig's
    PDOs are synchronous, CiA 301 RTR-requested PDOs are not supported).
    """

    name: str = _DEFAULT_NAME
    accepts: frozenset[int] = _NO_KEYS
    remote_ok: frozenset[int] = _NO_KEYS

    def __init__(self) -> None:
        # Compiled, these three are slots of the instance, which the class attributes of a
        # plain-Python subclass (``name = "x"``) do not reach: copy those in (Node's own
        # defaults are left, so that a value a subclass set before calling this stays).
        cls = type(self)
        name = _class_value(cls, "name", str)
        if name is not None and name is not _DEFAULT_NAME:
            self.name = name
        accepts = _class_value(cls, "accepts", frozenset)
        if accepts is not None and accepts is not _NO_KEYS:
            self.accepts = accepts
        remote_ok = _class_value(cls, "remote_ok", frozenset)
        if remote_ok is not None and remote_ok is not _NO_KEYS:
            self.remote_ok = remote_ok
        self._port: NodePort | None = None
        #: Frames refused, by reason (``ProtocolError.reason``, or "remote frame").
        self.rejected: dict[str, int] = {}

    @property
    def port(self) -> NodePort:
        if self._port is None:
            raise RuntimeError(f"node {self.name} used before attach()")
        return self._port

    def attach(self, port: NodePort) -> None:
        self._port = port

    def start(self, now_ns: int) -> None:
        """Called once at the start of the run."""

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        """A frame with a key in ``accepts`` arrived. Raise ProtocolError to refuse it."""

    def reject(self, frame: Frame, reason: str, now_ns: int,
               error: ProtocolError | None = None) -> None:
        """Refuse ``frame``: count it under ``reason``, log an event, call ``on_rejected``."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.port.event(self.name, "rejected", {
            "reason": reason, "can_id": frame.can_id, "extended": frame.is_extended,
            "remote": frame.is_remote, "data": frame.data.hex(),
            "detail": str(error) if error is not None else ""})
        self.on_rejected(frame, reason, error, now_ns)

    def on_rejected(self, frame: Frame, reason: str, error: ProtocolError | None,
                    now_ns: int) -> None:
        """Answer a refused frame as the protocol says (e.g. an EMCY); default: nothing."""

    def on_timer(self, tag: str, now_ns: int) -> None:
        """A timer armed with ``port.arm_timer`` fired."""

    def stop(self, now_ns: int) -> None:
        """Called once at the end of the run."""

    def summary(self) -> dict[str, object]:
        """Counters worth reporting after the run (by default the frames refused)."""
        return {"rejected": dict(self.rejected)}


def deliver_frame(node: Node, frame: Frame, now_ns: int) -> None:
    """What the runners do with each frame ``node`` accepts: a remote frame it does not
    answer is refused, any other goes to ``on_frame`` (of the node an :class:`Interposed`
    runs), and a ProtocolError from there refuses it. A function, not only the method:
    compiled, a call of it is direct (a method of Node, which plain-Python classes extend,
    is called through Python's protocol: one call fewer per frame and receiver)."""
    while isinstance(node, Interposed):
        node = node.inner
    if frame.is_remote and frame_key(frame) not in node.remote_ok:
        node.reject(frame, "remote frame", now_ns)
        return
    try:
        node.on_frame(frame, now_ns)
    except ProtocolError as exc:
        node.reject(frame, exc.reason, now_ns, exc)


def _class_value(cls: type, attr: str, kind: type) -> Any:
    """``cls.attr`` if a class attribute sets it (of type ``kind``, else TypeError), None if
    it is a compiled class's slot (a descriptor)."""
    value = getattr(cls, attr)
    if hasattr(type(value), "__get__"):
        return None
    if not isinstance(value, kind):
        raise TypeError(f"{cls.__name__}.{attr} must be a {kind.__name__}, "
                        f"not {type(value).__name__}")
    return value


#: What a layer between a node and the bus does with a frame the node sends: given the frame
#: and the port it would have gone through, it may send it, change it, hold it or drop it.
SendHook = Callable[[Frame, NodePort], None]


class _HookedPort:
    """A node's port with a :data:`SendHook` in its send path."""

    __slots__ = ("_hook", "_inner")

    def __init__(self, inner: NodePort, hook: SendHook) -> None:
        self._inner, self._hook = inner, hook

    def send(self, frame: Frame) -> None:
        self._hook(frame, self._inner)

    def arm_timer(self, at_ns: int, tag: str) -> None:
        self._inner.arm_timer(at_ns, tag)

    def now_ns(self) -> int:
        return self._inner.now_ns()

    def timer_late_ns(self) -> int:
        return self._inner.timer_late_ns()

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        self._inner.record(topic, values)

    def recording(self) -> bool:
        return self._inner.recording()

    def event(self, source: str, kind: str, fields: Mapping[str, object]) -> None:
        self._inner.event(source, kind, fields)


class Interposed(Node):
    """Runs ``inner`` unchanged, but what it sends goes through ``hook`` (a fault layer, a
    re-simulation's tap); its name, filters and summary are ``inner``'s."""

    def __init__(self, inner: Node, hook: SendHook) -> None:
        super().__init__()
        self.inner, self._hook = inner, hook
        self.name, self.accepts, self.remote_ok = inner.name, inner.accepts, inner.remote_ok

    def attach(self, port: NodePort) -> None:
        super().attach(port)
        self.inner.attach(_HookedPort(port, self._hook))

    def start(self, now_ns: int) -> None:
        self.inner.start(now_ns)

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.inner.on_timer(tag, now_ns)

    def stop(self, now_ns: int) -> None:
        self.inner.stop(now_ns)

    def summary(self) -> dict[str, object]:
        return self.inner.summary()
