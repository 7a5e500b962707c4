"""The Foxglove topics of a run log (rig.logs.foxglove): their schemas are foxglove-sdk's, every
message validates, the transforms put the links where the plant state says they are, and
every ``/events`` record has its ``foxglove.Log`` line."""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from foxglove_reference import sdk_schemas
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory
from rig_run import CONTROLLER

from cosim.plant.fmu_plant import Plant
from cosim.realtime.episode import run_realtime_episode
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from rig.bus.config import BusOptions
from rig.logs import foxglove as fx
from rig.logs.foxglove_schemas import SCHEMAS
from rig.logs.reader import read_metadata, read_topic
from rig.plant_params import PlantParams
from rig.rig_config import RigConfig

PARAMS = PlantParams()
FAULTS = ("malformed:p=0.01,at=0.5", "silence:node=controller,at=1")


@pytest.fixture(scope="module")
def faulty_log(tmp_path_factory: pytest.TempPathFactory, fmu_paths: dict[int, Path]
               ) -> Iterator[tuple[EpisodeResult, Path]]:
    """A run with injected faults that ends in a fall: EMCY, safe stops, losses, rejections."""
    path = tmp_path_factory.mktemp("foxglove") / "faulty.mcap"
    cfg = EpisodeConfig(controller=CONTROLLER, rig=replace(RigConfig(), seed=3, faults=FAULTS),
                        duration_s=3.0)
    with Plant(fmu_paths[2]) as plant:
        yield run_episode(cfg, plant=plant, log_path=path, measure_delay=False), path


def messages(path: Path, topic: str) -> list[tuple[str, bytes, int, Any]]:
    """(schema name, schema data, log time, message as a dict) of each message on ``topic``:
    JSON parsed, ROS 1 decoded by mcap_ros1 (Foxglove's decoder) from the logged definition."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        ros1 = any(c.topic == topic and c.message_encoding == "ros1"
                   for c in summary.channels.values())
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        if ros1:
            return [(s.name, s.data, m.log_time, {k: getattr(d, k) for k in d.__slots__})
                    for s, _, m, d in reader.iter_decoded_messages(topics=[topic],
                                                                   log_time_order=True)]
        return [(s.name, s.data, m.log_time, json.loads(m.data))
                for s, _, m in reader.iter_messages(topics=[topic], log_time_order=True)]


def strict(schema: Any) -> Any:
    """``schema`` with no unknown keys allowed anywhere: a misspelt field fails validation."""
    if isinstance(schema, dict):
        out = {k: strict(v) for k, v in schema.items()}
        if schema.get("type") == "object":
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [strict(v) for v in schema]
    return schema


# -- schemas ----------------------------------------------------------------------------------

def test_the_embedded_schemas_are_the_foxglove_sdks() -> None:
    pytest.importorskip("foxglove.messages", reason="foxglove-sdk is not installed")
    assert sdk_schemas() == SCHEMAS


def test_the_sdk_reference_is_not_trivially_empty() -> None:
    """The descriptor decoding finds what Foxglove documents (guards the reference itself)."""
    pytest.importorskip("foxglove.messages", reason="foxglove-sdk is not installed")
    ref = sdk_schemas()
    tf = ref["foxglove.FrameTransforms"]["properties"]["transforms"]["items"]["properties"]
    assert list(tf) == ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                        "rotation"]
    assert list(tf["rotation"]["properties"]) == ["x", "y", "z", "w"]
    level = ref["foxglove.Log"]["properties"]["level"]["oneOf"]
    assert [(v["title"], v["const"]) for v in level] == [
        ("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]


@pytest.mark.parametrize("which", ["normal", "faulty"])
def test_every_foxglove_message_validates_against_its_schema(
        which: str, rig_run_log: tuple[EpisodeResult, Path],
        faulty_log: tuple[EpisodeResult, Path]) -> None:
    path = (rig_run_log if which == "normal" else faulty_log)[1]
    expect = {fx.TOPIC_TF: "foxglove.FrameTransforms", fx.TOPIC_SCENE: "foxglove.SceneUpdate",
              fx.TOPIC_LOG: "foxglove.Log", fx.TOPIC_ANGLES: "dip_rig/PlantAngles"}
    for topic, name in expect.items():
        msgs = messages(path, topic)
        if topic == fx.TOPIC_LOG and which == "normal":
            assert msgs == []  # no events, no log lines, no channel
            continue
        assert msgs, topic
        schema = SCHEMAS[name] if name in SCHEMAS else fx.ANGLES_SCHEMA
        validator = Draft202012Validator(strict(schema))
        for schema_name, schema_data, _, msg in msgs:
            assert schema_name == name
            if topic == fx.TOPIC_ANGLES:  # ROS 1 in the rig's runs, decoded by mcap_ros1 from
                assert schema_data == fx.ANGLES_ROS1_MSG.encode()  # the logged definition
            else:
                assert json.loads(schema_data) == schema
            validator.validate(msg)  # the same fields as the JSON schema's, all numbers


# -- geometry -----------------------------------------------------------------------------------

Vec = tuple[float, float, float]


def rotate(q: dict[str, float], v: Vec) -> Vec:
    """``v`` rotated by the unit quaternion ``q`` (q v q*)."""
    qx, qy, qz, w = q["x"], q["y"], q["z"], q["w"]
    tx, ty, tz = 2 * (qy * v[2] - qz * v[1]), 2 * (qz * v[0] - qx * v[2]), \
        2 * (qx * v[1] - qy * v[0])
    return (v[0] + w * tx + qy * tz - qz * ty, v[1] + w * ty + qz * tx - qx * tz,
            v[2] + w * tz + qx * ty - qy * tx)


def qmul(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    return {"w": a["w"] * b["w"] - a["x"] * b["x"] - a["y"] * b["y"] - a["z"] * b["z"],
            "x": a["w"] * b["x"] + a["x"] * b["w"] + a["y"] * b["z"] - a["z"] * b["y"],
            "y": a["w"] * b["y"] - a["x"] * b["z"] + a["y"] * b["w"] + a["z"] * b["x"],
            "z": a["w"] * b["z"] + a["x"] * b["y"] - a["y"] * b["x"] + a["z"] * b["w"]}


def world_origins(transforms: list[dict[str, Any]]) -> dict[str, Vec]:
    """Each frame's origin in ``world``, composing the parent -> child transforms."""
    pose: dict[str, tuple[Vec, dict[str, float]]] = {
        "world": ((0.0, 0.0, 0.0), {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})}
    pending = list(transforms)
    while pending:
        tf = next(t for t in pending if t["parent_frame_id"] in pose)
        pending.remove(tf)
        p, q = pose[tf["parent_frame_id"]]
        tr = tf["translation"]
        d = rotate(q, (tr["x"], tr["y"], tr["z"]))
        pose[tf["child_frame_id"]] = ((p[0] + d[0], p[1] + d[1], p[2] + d[2]),
                                      qmul(q, tf["rotation"]))
    return {name: p for name, (p, _) in pose.items()}


def check_tips(path: Path, origin_ns: int, end_ns: int) -> int:
    """Check ``/plant/tf`` of the log at ``path`` against its ``/plant/state``; returns how
    many transforms were checked against a logged state."""
    states = {t: m for t, m in read_topic(path, "/plant/state")}
    tfs = messages(path, fx.TOPIC_TF)
    # 100 Hz: the start state, then every 10th state of the 1 ms grid
    assert [t for *_, t, _ in tfs] == list(range(origin_ns, end_ns + 1, fx.VIEW_PERIOD_NS))
    l1, l2 = PARAMS.L1, PARAMS.L2
    checked = 0
    for *_, t, msg in tfs:
        assert all(tf["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
                   for tf in msg["transforms"])
        assert [(tf["parent_frame_id"], tf["child_frame_id"]) for tf in msg["transforms"]] == \
            list(zip(fx.FRAMES, fx.FRAMES[1:], strict=False))
        if t == origin_ns:  # the start state, logged by no /plant/state message
            continue
        s = states[t]
        x, th1, th2 = s["x"], s["theta1"], s["theta2"]
        at = world_origins(msg["transforms"])
        expect = {  # independently: a tip at x + L sin(theta), L cos(theta) up (docs/PHYSICS.md)
            "cart": (x, 0.0, 0.0),
            "link2": (x + l1 * math.sin(th1), 0.0, l1 * math.cos(th1)),
            "link2_tip": (x + l1 * math.sin(th1) + l2 * math.sin(th2), 0.0,
                          l1 * math.cos(th1) + l2 * math.cos(th2)),
        }
        for frame, want in expect.items():
            assert at[frame] == pytest.approx(want, abs=1e-9), (t, frame)
        checked += 1
    assert checked == len(tfs) - 1
    return checked


def test_the_transforms_put_the_link_tips_where_the_state_says(
        rig_run_log: tuple[EpisodeResult, Path]) -> None:
    result, path = rig_run_log
    assert check_tips(path, 0, round(result.sim_time_s * 1e9)) == 200


def test_the_angles_topic_is_the_state_in_degrees(rig_run_log: tuple[EpisodeResult, Path]
                                                  ) -> None:
    path = rig_run_log[1]
    states = {t: m for t, m in read_topic(path, "/plant/state")}
    angles = messages(path, fx.TOPIC_ANGLES)
    assert angles[0][3] == {"x_m": 0, "theta1_deg": pytest.approx(3, rel=1e-15),
                            "theta2_deg": pytest.approx(3, rel=1e-15), "joint_deg": 0}
    for *_, t, a in angles[1:]:
        s = states[t]
        # exact doubles on both topics (ROS 1): the same numbers, to the last ulp of the
        # conversion to degrees
        assert a["x_m"] == s["x"]
        assert a["theta1_deg"] == pytest.approx(math.degrees(s["theta1"]), rel=2e-16)
        assert a["theta2_deg"] == pytest.approx(math.degrees(s["theta2"]), rel=2e-16)
        assert a["joint_deg"] == pytest.approx(math.degrees(s["theta2"] - s["theta1"]),
                                               rel=2e-16)


def test_a_positive_angle_tips_the_links_towards_plus_x(plant: Plant) -> None:
    """The sign convention the transforms assume, checked on the FMU itself: with no force and
    no friction the horizontal centre of mass stays put only if a link's centre of mass is at
    x + l sin(theta); from a positive tilt the lower link falls towards +x, the cart to -x."""
    plant.start(PARAMS, (0.0, math.radians(3), math.radians(3), 0.0, 0.0, 0.0))

    def com_x(s: tuple[float, ...]) -> float:
        x, th1, th2 = s[0], s[1], s[2]
        p = PARAMS
        return (p.Mc * x + p.m1 * (x + p.l1 * math.sin(th1))
                + p.m2 * (x + p.L1 * math.sin(th1) + p.l2 * math.sin(th2))) / (p.Mc + p.m1 + p.m2)

    start = com_x(plant.state())
    for _ in range(400):
        plant.step(0.0)
    s = plant.state()
    assert s[1] > math.radians(10) and s[0] < -0.01  # (the upper link folds back)
    assert com_x(s) == pytest.approx(start, abs=1e-7)


# -- events as log lines ------------------------------------------------------------------------

def check_log_lines(path: Path) -> set[str]:
    """Each ``/events`` record has its ``foxglove.Log`` line, the same time and source, and
    nothing else is on ``/log``; returns the kinds of event seen."""
    events = [(t, m) for t, m in read_topic(path, "/events")]
    logs = messages(path, fx.TOPIC_LOG)
    assert len(logs) == len(events)
    expected: Counter[tuple[Any, ...]] = Counter()
    kinds = set()
    for t, event in events:
        assert t == event["t_ns"]
        level, text = fx.describe(event["source"], event["kind"],
                                  {k: v for k, v in event.items() if k not in ("source", "kind")})
        expected[(t, (t // 10**9, t % 10**9), event["source"], level, text)] += 1
        kinds.add(event["kind"] if event["source"] != "faults" else "fault injected")
    got = Counter((t, (line["timestamp"]["sec"], line["timestamp"]["nsec"]), line["name"],
                   line["level"], line["message"]) for *_, t, line in logs)
    assert got == expected
    return kinds


def test_every_event_has_its_log_line(faulty_log: tuple[EpisodeResult, Path]) -> None:
    result, path = faulty_log
    assert result.fell
    kinds = check_log_lines(path)
    assert {"fall", "emcy", "safe stop", "lost", "rejected", "fault injected"} <= kinds
    logs = messages(path, fx.TOPIC_LOG)
    fall = [line for *_, line in logs if line["name"] == "plant"]
    assert len(fall) == 1 and fall[0]["level"] == fx.ERROR and "fell" in fall[0]["message"]
    assert fall[0]["timestamp"]["sec"] * 10**9 + fall[0]["timestamp"]["nsec"] == round(
        result.fall_time_s * 1e9)


@pytest.mark.realtime
def test_a_real_time_log_has_the_same_foxglove_topics(tmp_path: Path) -> None:
    """One-process real time on python-can's virtual bus: the view starts at the plant's
    start on the run clock; with no feedback the pendulum falls, and the fall is a log line."""
    path = tmp_path / "rt.mcap"
    cfg = EpisodeConfig(controller=replace(CONTROLLER, gains=(0.0,) * 6), duration_s=3.0)
    bus = BusOptions(interface="virtual", channel=f"fox-{os.getpid()}-{time.monotonic_ns()}")
    result, _ = run_realtime_episode(cfg, bus, log_path=path)
    assert result.fell
    origin = int(read_metadata(path)["plant_start"]["origin_ns"])
    end = max(t for t, _ in read_topic(path, "/plant/state"))
    assert check_tips(path, origin, end - (end - origin) % fx.VIEW_PERIOD_NS) > 30
    assert messages(path, fx.TOPIC_SCENE)[0][2] == origin
    assert "fall" in check_log_lines(path)


@pytest.mark.parametrize(("source", "kind", "fields", "level", "text"), [
    ("drive", "lost", {"cause": "controller heartbeat lost", "periods": 50.0}, fx.WARNING,
     "drive: controller heartbeat lost after 50.0 control periods (torque was off)"),
    ("drive", "recovered", {"lost": "controller heartbeat"}, fx.INFO,
     "drive: controller heartbeat back"),
    ("controller", "emcy", {"can_id": 0x81, "code": 0, "register": 0}, fx.INFO,
     "controller: EMCY 0x0000 (error reset) from 0x081"),
    ("runner", "overrun", {"count": 3}, fx.WARNING, "runner: overrun: 3"),
    ("x", "odd", {"a": 1}, fx.INFO, "x: odd (a=1)"),
])
def test_describe_gives_a_level_and_a_readable_line(source: str, kind: str,
                                                    fields: dict[str, object], level: int,
                                                    text: str) -> None:
    assert fx.describe(source, kind, fields) == (level, text)
