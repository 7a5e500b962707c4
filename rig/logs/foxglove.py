"""Foxglove-native topics of a run log, beside the raw ones: the pendulum as a 3-D scene, the
angles in degrees, and one ``foxglove.Log`` line per event.

- ``/plant/tf`` (``foxglove.FrameTransforms``, JSON): frames ``world -> cart -> link1 -> link2
  -> link2_tip``. The cart is translated by ``x`` along the world's x; ``link1`` is rotated by
  ``theta1`` about the cart's y axis, ``link2`` (at ``L1`` along link1's z) by
  ``theta2 - theta1`` (theta2 is absolute), ``link2_tip`` sits ``L2`` along link2's z. z is up;
  a positive angle tips a link towards +x, as in the plant model (a link's tip at
  ``x + L1 sin theta1 (+ L2 sin theta2)``, fmu/src/model.c, docs/PHYSICS.md).
- ``/plant/scene`` (``foxglove.SceneUpdate``, JSON): one message at the plant's start: a track,
  the cart (a cube) and the links (cylinders), each locked to its frame, so the transforms
  alone move them.
- ``/plant/angles`` (``dip_rig/PlantAngles``, JSON, or ROS 1 where the run's signals are):
  ``x_m``, ``theta1_deg``, ``theta2_deg`` and ``joint_deg`` (theta2 - theta1), for plots.
- ``/log`` (``foxglove.Log``, JSON): one message per ``/events`` record (rig.logs.events
  writes both), with a level and a readable line.

``/plant/tf`` and ``/plant/angles`` follow the 1 ms ``/plant/state`` grid at a lower rate
(:data:`VIEW_PERIOD_NS`, 100 Hz by default) so that logging stays cheap; ``/plant/state``
keeps every step. These channels carry ``dip_rig.kind = "foxglove"``: the rig's own readers
(replay, merge, export) pass them by. Schemas: rig.logs.foxglove_schemas, generated from the
definitions foxglove-sdk ships.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from typing import Any, Final

from rig.logs.foxglove_schemas import SCHEMAS
from rig.logs.writer import KIND_KEY, Encoding, McapFileWriter
from rig.plant_params import PlantParams

TOPIC_TF: Final = "/plant/tf"
TOPIC_SCENE: Final = "/plant/scene"
TOPIC_ANGLES: Final = "/plant/angles"
TOPIC_LOG: Final = "/log"
KIND: Final = "foxglove"
#: Time between two ``/plant/tf`` and ``/plant/angles`` messages: 10 ms (100 Hz).
VIEW_PERIOD_NS: Final = 10_000_000
FRAMES: Final = ("world", "cart", "link1", "link2", "link2_tip")

# foxglove.Log levels
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

ANGLES_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "dip_rig/PlantAngles",
    "description": "the plant's angles in degrees and the cart position, for plots",
    "type": "object",
    "properties": {
        "x_m": {"type": "number", "description": "cart position, m"},
        "theta1_deg": {"type": "number", "description": "lower link from vertical, deg"},
        "theta2_deg": {"type": "number", "description": "upper link from vertical, deg"},
        "joint_deg": {"type": "number", "description": "upper joint, theta2 - theta1, deg"},
    },
    "required": ["x_m", "theta1_deg", "theta2_deg", "joint_deg"],
    "additionalProperties": False,
}

#: ``/plant/angles`` as ROS 1 (``angles_encoding="ros1"``): the JSON schema's fields, in its
#: order, as little-endian float64.
ANGLES_ROS1_MSG: Final = (f"# {ANGLES_SCHEMA['description']}\n" + "".join(
    f"float64 {k}  # {v['description']}\n" for k, v in ANGLES_SCHEMA["properties"].items()))
_ANGLES_ROS1: Final = struct.Struct("<4d").pack

_DEG: Final = 180.0 / math.pi
_F = "%.12g"


def _channel(writer: McapFileWriter, topic: str, schema_name: str,
             schema: Mapping[str, Any] | str) -> int:
    """A view channel: JSON with a JSON schema, or ROS 1 when ``schema`` is a definition."""
    if isinstance(schema, str):
        sid = writer.register_schema(schema_name, "ros1msg", schema.encode())
        return writer.register_channel(topic, "ros1", sid, {KIND_KEY: KIND})
    sid = writer.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
    return writer.register_channel(topic, "json", sid, {KIND_KEY: KIND})


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _transform(parent: str, child: str, x: str, z: str, qy: str, qw: str) -> str:
    """One FrameTransform's JSON; its ``%`` fields (sec, nsec, then those among x, z, qy, qw
    that are ``%.12g``) are filled per message, by position."""
    return (f'{{"timestamp":{{"sec":%d,"nsec":%d}},"parent_frame_id":"{parent}",'
            f'"child_frame_id":"{child}","translation":{{"x":{x},"y":0,"z":{z}}},'
            f'"rotation":{{"x":0,"y":{qy},"z":0,"w":{qw}}}}}')


class PlantView:
    """Writes ``/plant/scene`` once, then ``/plant/tf`` and ``/plant/angles`` each time
    :meth:`show` is called with a plant state (the caller keeps the rate: :meth:`show` returns
    the log time of the next state to show).

    ``origin_ns`` is the log time of the plant's t = 0, where the scene is published;
    ``angles_encoding`` that of ``/plant/angles`` (the transforms and the scene are JSON, with
    Foxglove's schemas).
    """

    def __init__(self, writer: McapFileWriter, params: PlantParams, *, origin_ns: int = 0,
                 period_ns: int = VIEW_PERIOD_NS, angles_encoding: Encoding = "json") -> None:
        self._writer = writer
        self.period_ns = period_ns
        self.origin_ns = origin_ns
        self._tf = _channel(writer, TOPIC_TF, "foxglove.FrameTransforms",
                            SCHEMAS["foxglove.FrameTransforms"])
        self._angles_ros1 = angles_encoding == "ros1"
        self._angles = _channel(writer, TOPIC_ANGLES, "dip_rig/PlantAngles",
                                ANGLES_ROS1_MSG if self._angles_ros1 else ANGLES_SCHEMA)
        scene = _channel(writer, TOPIC_SCENE, "foxglove.SceneUpdate",
                         SCHEMAS["foxglove.SceneUpdate"])
        l1, l2 = repr(float(params.L1)), repr(float(params.L2))
        self._tf_fmt = '{"transforms":[' + ",".join((
            _transform("world", "cart", _F, "0", "0", "1"),
            _transform("cart", "link1", "0", "0", _F, _F),
            _transform("link1", "link2", "0", l1, _F, _F),
            _transform("link2", "link2_tip", "0", l2, "0", "1"),
        )) + "]}"
        self._angles_fmt = f'{{"x_m":{_F},"theta1_deg":{_F},"theta2_deg":{_F},"joint_deg":{_F}}}'
        body = json.dumps(scene_update(params, origin_ns), separators=(",", ":")).encode()
        writer.add_message(scene, origin_ns, origin_ns, body)

    def show(self, t_ns: int, state: tuple[float, ...]) -> int:
        """Write the transforms and angles of ``state`` at log time ``t_ns``; returns the log
        time of the next one (``t_ns`` + the period). A non-finite state is left out."""
        x, th1, th2 = state[0], state[1], state[2]
        total = x + th1 + th2
        if total - total == 0.0:
            h1, h2 = 0.5 * th1, 0.5 * (th2 - th1)
            sec, nsec = t_ns // 1_000_000_000, t_ns % 1_000_000_000
            # by position, in the template's order (a dict and %(name)s took 3x as long):
            # world->cart: stamp, x; cart->link1: stamp, qy, qw; link1->link2: stamp, qy, qw;
            # link2->link2_tip: stamp
            body = (self._tf_fmt % (sec, nsec, x, sec, nsec, math.sin(h1), math.cos(h1),
                                    sec, nsec, math.sin(h2), math.cos(h2), sec, nsec)).encode()
            self._writer.add_message(self._tf, t_ns, t_ns, body)
            angles = (x, th1 * _DEG, th2 * _DEG, (th2 - th1) * _DEG)
            body = (_ANGLES_ROS1(*angles) if self._angles_ros1
                    else (self._angles_fmt % angles).encode())
            self._writer.add_message(self._angles, t_ns, t_ns, body)
        return t_ns + self.period_ns


def _pose(z: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": 0.0, "y": 0.0, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(t_ns: int, frame: str, ident: str, **shapes: Any) -> dict[str, Any]:
    return {"timestamp": _stamp(t_ns), "frame_id": frame, "id": ident,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": [], "models": [], **shapes}


def scene_update(params: PlantParams, t_ns: int) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of the rig: track, cart and links, locked to their frames
    (lifetime 0: they stay until replaced)."""
    radius = 0.02
    cart = {"x": 0.3, "y": 0.2, "z": 0.1}
    track_len = 2.0 * params.track_limit + cart["x"]

    def link(length: float, color: dict[str, float]) -> dict[str, Any]:
        return {"pose": _pose(length / 2), "size": {"x": 2 * radius, "y": 2 * radius,
                                                    "z": length},
                "bottom_scale": 1.0, "top_scale": 1.0, "color": color}

    return {"deletions": [], "entities": [
        _entity(t_ns, "world", "track", cubes=[{
            "pose": _pose(-cart["z"] - 0.01), "size": {"x": track_len, "y": 0.05, "z": 0.02},
            "color": _color(0.5, 0.5, 0.5)}]),
        _entity(t_ns, "cart", "cart", cubes=[{
            "pose": _pose(-cart["z"] / 2), "size": cart, "color": _color(0.2, 0.4, 0.8)}]),
        _entity(t_ns, "link1", "link1", cylinders=[link(params.L1, _color(0.9, 0.5, 0.1))]),
        _entity(t_ns, "link2", "link2", cylinders=[link(params.L2, _color(0.2, 0.7, 0.3))]),
    ]}


# -- events as foxglove.Log -----------------------------------------------------------------

def describe(source: str, kind: str, fields: Mapping[str, object]) -> tuple[int, str]:
    """The foxglove.Log level and a readable line for an ``/events`` record."""
    def f(key: str) -> object:
        return fields.get(key, "")

    def can_id() -> str:
        cid = fields.get("can_id")
        return f"0x{cid:03X}" if isinstance(cid, int) else "?"

    if kind == "fall":
        return ERROR, f"{source}: {f('reason') or 'the pendulum fell'}"
    if kind == "emcy":
        code = fields.get("code")
        text = f"0x{code:04X}" if isinstance(code, int) else str(code)
        if code == 0:
            return INFO, f"{source}: EMCY {text} (error reset) from {can_id()}"
        reg = fields.get("register")
        reg_text = f", error register 0x{reg:02X}" if isinstance(reg, int) else ""
        return ERROR, f"{source}: EMCY {text} from {can_id()}{reg_text}"
    if kind == "safe stop":
        emcy = f", EMCY {f('emcy')} sent" if "emcy" in fields else ""
        return ERROR, f"{source}: safe stop: {f('cause')}{emcy}{_periods(fields)}"
    if kind == "lost":
        return WARNING, f"{source}: {f('cause')}{_periods(fields)} (torque was off)"
    if kind == "recovered":
        return INFO, f"{source}: {f('lost')} back"
    if kind == "rejected":
        detail = f": {f('detail')}" if fields.get("detail") else ""
        return WARNING, f"{source} rejected frame {can_id()}: {f('reason')}{detail}"
    if kind == "overrun":
        return WARNING, f"{source}: overrun: {f('detail') or f('count')}"
    if kind == "echo lost":
        return WARNING, (f"{source}: frame {can_id()} sent by {f('sender')}, its echo never "
                         f"came ({f('detail')}): not in /can/frames")
    if source == "faults":  # rig.bus.faults.INJECTOR_NAME
        sender = f" from {fields['sender']}" if fields.get("sender") else ""
        return WARNING, f"fault injected: {kind} ({f('spec')}) on {can_id()}{sender}"
    extra = ", ".join(f"{k}={v}" for k, v in fields.items() if k != "t_ns")
    return INFO, f"{source}: {kind}" + (f" ({extra})" if extra else "")


def _periods(fields: Mapping[str, object]) -> str:
    periods = fields.get("periods")
    return f" after {periods:.1f} control periods" if isinstance(periods, float) else ""


class LogTopic:
    """Writes ``foxglove.Log`` messages on ``/log``; the channel is made on the first one."""

    def __init__(self, writer: McapFileWriter) -> None:
        self._writer = writer
        self._channel: int | None = None

    def write(self, t_ns: int, source: str, kind: str, fields: Mapping[str, object]) -> None:
        if self._channel is None:
            self._channel = _channel(self._writer, TOPIC_LOG, "foxglove.Log",
                                     SCHEMAS["foxglove.Log"])
        level, message = describe(source, kind, fields)
        body = {"timestamp": _stamp(t_ns), "level": level, "message": message,
                "name": source, "file": "", "line": 0}
        self._writer.add_message(self._channel, t_ns, t_ns,
                                 json.dumps(body, separators=(",", ":")).encode())
