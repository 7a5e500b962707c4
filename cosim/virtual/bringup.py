"""The CANopen bring-up (rig.canopen.bringup, with the ``canopen`` library's RemoteNode and SDO
client) before a virtual-time episode, on the virtual bus.

The library's SDO client sends a request and then waits on its response queue; in real time its
notifier thread fills that queue. Virtual time has one thread, so here the waiting runs the
simulation: :class:`VirtualNetwork` is a ``canopen.Network`` whose ``send_message`` puts the
frame on the virtual bus and, for an SDO request, runs the discrete-event loop until the
server's answer has been delivered (the client then finds it in its queue at once) or the SDO
timeout has passed in virtual time. It is also the bring-up's :class:`BringupClock`: the
boot-up wait and the mode display's polling run the loop too. Virtual time advances by what
the bus models (arbitration, each frame's wire time, latency), the devices answering as they
do in any run; the plant is not started yet and waits at its start state.

The loop then starts on the devices' timer grid: the next common multiple of the heartbeat
period and the control period after the bring-up (the devices armed their heartbeat and their
supervision tick at power-on, t = 0). So a run's frames from its first SYNC on are those of a
run without bring-up, shifted by the loop's start (checked in tests/cosim/virtual/
test_bringup.py); only the frames before the first SYNC differ (the heartbeats then say
Pre-operational, not boot-up).

Call sequence: ``bring_up_virtual(master, rig, options)`` after the devices were added to the
master, before the controller is added and ``master.run``; returns the report and the loop's
start (ns), where the master's clock then stands.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen

from cosim.virtual.master import VirtualTimeMaster
from rig.bus.frames import Frame
from rig.bus.node import Node
from rig.canopen.bringup import BringupReport, bring_up, default_eds
from rig.canopen.protocol import EMCY_BASE, HEARTBEAT_BASE, SDO_RX_BASE, SDO_TX_BASE, NodeId
from rig.rig_config import NS, RigConfig

_ABORT = 0x80  # SDO client command specifier 4 (abort transfer), bits 7..5
DEVICES = (NodeId.DRIVE, NodeId.ENC_LOWER, NodeId.ENC_UPPER)


@dataclass(frozen=True)
class VirtualBringup:
    """What the bring-up before a virtual-time episode uses: the devices' EDS files (None:
    the rig's) and its timeouts (virtual seconds)."""

    eds: Path | None = None
    encoder_eds: Path | None = None
    boot_timeout_s: float = 2.0
    sdo_timeout_s: float = 0.5


class _NetworkNode(Node):
    """The network's place on the bus: sends its frames, hands it the ones its remote
    nodes subscribe to (SDO answers, heartbeats, EMCY)."""

    name = "bringup"

    def __init__(self, network: VirtualNetwork, node_ids: Sequence[int]) -> None:
        super().__init__()
        self._network = network
        self.accepts = frozenset(base + n for n in node_ids
                                 for base in (SDO_TX_BASE, HEARTBEAT_BASE, EMCY_BASE))
        self.answers = 0  # SDO answers delivered

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        if SDO_TX_BASE < frame.can_id < SDO_TX_BASE + 0x80:
            self.answers += 1
        self._network.notify(frame.can_id, bytearray(frame.data), now_ns / NS)


class VirtualNetwork(canopen.Network):
    """A ``canopen.Network`` on the virtual-time master, and the bring-up's clock on it."""

    def __init__(self, master: VirtualTimeMaster, node_ids: Sequence[int]) -> None:
        super().__init__()
        self._master = master
        self.endpoint = _NetworkNode(self, node_ids)
        master.add_nodes([self.endpoint])
        self._sdo_timeout_ns = NS // 2

    # --- canopen.Network: "may be overridden ... to integrate with a custom backend" -------
    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.endpoint.port.send(Frame(can_id, bytes(data), can_id > 0x7FF, remote))
        if SDO_RX_BASE < can_id < SDO_RX_BASE + 0x80 and data and data[0] & 0xE0 != _ABORT:
            before = self.endpoint.answers  # a request: the server's answer, or the timeout
            self._master.run_until(lambda: self.endpoint.answers > before,
                                   self._master.now + self._sdo_timeout_ns)

    def check(self) -> None:
        """No notifier thread that could have failed."""

    # --- BringupClock ------------------------------------------------------------------------
    def monotonic(self) -> float:
        return self._master.now / NS

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return self._master.run_until(event.is_set, self._after(timeout_s))

    def sleep(self, seconds: float) -> None:
        self._master.run_until(lambda: False, self._after(seconds))

    def sdo_client_timeout(self, timeout_s: float) -> float:
        # the answer is in the client's queue before it reads, or never: it need not wait
        self._sdo_timeout_ns = round(timeout_s * NS)
        return 0.0

    def _after(self, seconds: float) -> int:
        return self._master.now + max(0, round(seconds * NS))


def loop_start_ns(rig: RigConfig, after_ns: int) -> int:
    """The first instant at or after ``after_ns`` on the devices' timer grid (a common
    multiple of the heartbeat period and the control period, hence of the plant step, which
    divides the control period: cosim.sim_config), ns."""
    grid = math.lcm(rig.heartbeat_period_ns, rig.control_period_ns)
    return -(-after_ns // grid) * grid


def bring_up_virtual(master: VirtualTimeMaster, rig: RigConfig, options: VirtualBringup,
                     node_ids: Sequence[int] = DEVICES) -> tuple[BringupReport, int]:
    """Power the devices on the master up (now), bring them up over SDO, leave them
    Pre-operational and the clock at the loop's start; the report and that start (ns).
    Raises :class:`rig.canopen.bringup.BringupError` as the bring-up does."""
    eds: dict[int, Any] = {nid: (options.eds if nid == NodeId.DRIVE else options.encoder_eds)
                           or default_eds(nid) for nid in node_ids}
    network = VirtualNetwork(master, node_ids)
    master.start_nodes()
    try:
        report = bring_up(network, rig, node_ids=node_ids, eds=eds, start=False,
                          boot_timeout_s=options.boot_timeout_s,
                          sdo_timeout_s=options.sdo_timeout_s, clock=network)
    finally:
        master.remove_node(network.endpoint)
    start = loop_start_ns(rig, master.now)
    master.run_until(lambda: False, start)
    return report, start
