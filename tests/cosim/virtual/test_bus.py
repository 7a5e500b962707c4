"""The virtual bus's arbitration order: the lowest ID first, frames of one ID in the order
they were queued (a stable sort of the queue by ID is the reference)."""

from __future__ import annotations

import random

from cosim.virtual.bus import VirtualCanBus
from cosim.virtual.event_queue import EventQueue
from rig.bus.frames import Frame
from rig.rig_config import RigConfig


def test_waiting_frames_win_the_bus_lowest_id_first_then_first_queued() -> None:
    rng = random.Random(3)
    events = EventQueue()  # where the bus puts each delivery, at its due time
    bus = VirtualCanBus(RigConfig(), events)
    queued = [Frame(rng.choice((0x080, 0x181, 0x182, 0x201, 0x701)), bytes([k]))
              for k in range(40)]
    for frame in queued[:30]:  # queued while the bus is idle at t = 0
        bus.submit(frame, "node", 0)
    arbitrations = 0
    while bus.arbitrate_at is not None:
        if arbitrations == 5:  # more frames join the queue while it drains
            for frame in queued[30:]:
                bus.submit(frame, "node", bus.arbitrate_at)
        bus.arbitrate(bus.arbitrate_at)
        arbitrations += 1
    # (due, frame) in the order the bus scheduled them
    deliveries = [(e.at_ns, e.args[0]) for e in sorted(events, key=lambda e: e.seq)]
    first_five = sorted(queued[:30], key=lambda f: f.can_id)[:5]  # stable: ties keep order
    rest = sorted([f for f in queued[:30] if f not in first_five] + queued[30:],
                  key=lambda f: f.can_id)
    assert [frame for _, frame in deliveries] == first_five + rest
    due = [at for at, _ in deliveries]
    assert due == sorted(due) and len(set(due)) == 40  # one frame on the wire at a time
