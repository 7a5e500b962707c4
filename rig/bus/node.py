"""What a CAN node is, and the only things it may see: frames, a clock, timers.

Nodes are written once and run on every bus: the virtual-time master (cosim.virtual.master) and the
real-time runner (rig.realtime.runner) both implement :class:`NodePort`. A node never learns which.

Call sequence, enforced by both runners::

    node.attach(port)            # once, before anything else
    node.start(now_ns)           # once; may send frames and arm timers
    node.on_frame(frame, now_ns) # for each received frame whose ID is in node.accepts
    node.on_timer(tag, now_ns)   # when a timer armed with port.arm_timer fires
    node.stop(now_ns)            # once, at the end of the run (no frames after it)

All times are integer nanoseconds on the run's clock. A handler that raises ends the run: the
runner logs the error and stops every node.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from rig.bus.frames import Frame


class NodePort(Protocol):
    """A node's view of the world."""

    def send(self, frame: Frame) -> None:
        """Queue a frame for transmission now."""

    def arm_timer(self, at_ns: int, tag: str) -> None:
        """Call ``on_timer(tag, ...)`` at ``at_ns`` (ns, not before the current time)."""

    def now_ns(self) -> int:
        """Current time on the run's clock, ns."""

    def record(self, topic: str, values: Mapping[str, float]) -> None:
        """Log decoded signals under ``topic`` at the current time."""


class Node:
    """Base class. Subclasses set ``name`` and ``accepts`` and override the handlers they need.

    ``accepts`` is the set of CAN IDs the node wants (its receive filter); the runner delivers
    nothing else, which is both the CAN controller's acceptance filter and the hot path's
    shortcut.
    """

    name: str = "node"
    accepts: frozenset[int] = frozenset()

    def __init__(self) -> None:
        self._port: NodePort | None = None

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
        """A frame with an ID in ``accepts`` arrived."""

    def on_timer(self, tag: str, now_ns: int) -> None:
        """A timer armed with ``port.arm_timer`` fired."""

    def stop(self, now_ns: int) -> None:
        """Called once at the end of the run."""

    def summary(self) -> dict[str, object]:
        """Counters worth reporting after the run."""
        return {}
