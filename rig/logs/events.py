"""Discrete events of a run on the ``/events`` topic of its MCAP log.

An event is what a counter alone would lose: which node refused which frame and why, when a
supervisor stopped the drive and how late, which fault the manipulator injected. One JSON
message per event, ``log_time`` = ``publish_time`` = the event's time (integer ns of the
run's clock), with at least ``source`` (the node or layer) and ``kind``; the other fields
depend on the kind. The channel is made on the first event, so a run without any has the same
log layout as before. Each event also gets a ``foxglove.Log`` line on ``/log``
(rig.logs.foxglove), with a level and a readable message, for Foxglove's Log panel.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Final

from rig.logs.foxglove import LogTopic
from rig.logs.writer import KIND_KEY, McapFileWriter

TOPIC_EVENTS: Final = "/events"
#: A frame a real-time runner handled after a timer due later than the frame's rx time
#: (rig.realtime.runner); a re-simulation of the log handles it in the same order.
HANDLED_LATE: Final = "handled_late"
#: A frame a real-time runner took from the bus after its run stopped: no node saw it.
NOT_HANDLED: Final = "not_handled"
#: A timer a real-time runner fired a control period or more late, with its exact lateness
#: (``late_ns``), which a re-simulation gives the node as the runner did.
OVERRUN: Final = "overrun"
#: A node of a real-time plant side acted on the plant as of a time the plant had already
#: passed (cosim.realtime.plant_side): it acted ``ahead_ns`` later, where the plant was, and a
#: re-simulation of the log (cosim.plant.resim) delivers that frame there too.
PLANT_AHEAD: Final = "plant_ahead"

_SCHEMA: Final = {
    "type": "object",
    "title": "dip_rig/Event",
    "properties": {
        "t_ns": {"type": "integer"},
        "source": {"type": "string"},
        "kind": {"type": "string"},
    },
    "required": ["t_ns", "source", "kind"],
}


class EventLog:
    """Writes events onto ``writer``'s ``/events`` channel, and each as a line on ``/log``."""

    def __init__(self, writer: McapFileWriter) -> None:
        self._writer = writer
        self._channel: int | None = None
        self._log = LogTopic(writer)
        self.count = 0

    def event(self, t_ns: int, source: str, kind: str, fields: Mapping[str, object]) -> None:
        """Log one event at ``t_ns`` (ns); ``fields`` must be JSON-able (others become str)."""
        if self._channel is None:
            schema = self._writer.register_schema(
                "dip_rig/Event", "jsonschema", json.dumps(_SCHEMA).encode())
            self._channel = self._writer.register_channel(
                TOPIC_EVENTS, "json", schema, {KIND_KEY: "events"})
        body = {"t_ns": t_ns, "source": source, "kind": kind, **fields}
        self._writer.add_message(self._channel, t_ns, t_ns,
                                 json.dumps(body, separators=(",", ":"), default=str).encode())
        self._log.write(t_ns, source, kind, fields)
        self.count += 1
