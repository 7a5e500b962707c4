"""``replay --plant`` on a log without plant states: what a recorder on the controller alone
sees (here made from virtual-time runs, whose frames the real plant produced), re-simulated
from its commands, and its feedback compared with the feedback the simulated drive and
encoders send. A log whose feedback was edited (with the mcap library) must fail, naming
the signal."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from rig_run import CONTROLLER

from cosim.plant.feedback_resim import DEFAULT_TOLERANCE, resimulate_feedback
from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.bus.frames import FOREIGN, TimedFrame
from rig.cli.main import main
from rig.logs.reader import read_frames, read_metadata
from rig.logs.writer import RunLogWriter
from rig.rig_config import FEEDBACK_IDS, RigConfig

POSITIONS = ("drive.position", "encoder_lower.position", "encoder_upper.position")
SPEEDS = ("drive.velocity", "encoder_lower.speed", "encoder_upper.speed")


def controller_view(src: Path, dst: Path, keep: Any = lambda tf: True,
                    add: Sequence[TimedFrame] = ()) -> None:
    """What a recorder on the controller alone would have logged of the run at ``src``
    (with the frames ``keep`` keeps, and ``add``): every frame it received, its own with
    both times, the others as foreign (tx unknown); the controller's configuration; no plant
    states, plant or episode."""
    config = read_metadata(src)["config"]
    frames = sorted([*filter(keep, read_frames(src)), *add], key=lambda tf: tf.rx_ns)
    with RunLogWriter(dst) as log:
        log.metadata("config", {"rig": config["rig"], "controller": config["controller"],
                                "clock": config["clock"], "side": "control"})
        for tf in frames:
            if tf.sender == "controller":
                log.frame(tf.frame, tf.tx_ns, tf.rx_ns, tf.sender)
            else:
                log.frame(tf.frame, tf.rx_ns, tf.rx_ns, FOREIGN)
        log.close({"side": "control"})


def edit_frame(src: Path, dst: Path, can_id: int, index: int, data: bytes) -> None:
    """``src`` copied with the mcap library, the ``index``-th frame of ``can_id`` given
    ``data``."""
    seen = 0
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start(reader.get_header().profile, "test")
        summary = reader.get_summary()
        assert summary is not None
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data)
                   for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding,
                                                 schemas.get(c.schema_id, 0), c.metadata)
                    for cid, c in summary.channels.items()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            body = message.data
            if channel.topic == "/can/frames":
                frame = json.loads(body)
                if frame["id"] == can_id:
                    if seen == index:
                        frame["data"] = list(data) + [0] * (8 - len(data))
                        body = json.dumps(frame).encode()
                    seen += 1
            writer.add_message(channels[message.channel_id], message.log_time, body,
                               message.publish_time, message.sequence)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()


def _nth(src: Path, can_id: int, sender: str, n: int) -> TimedFrame:
    return [tf for tf in read_frames(src) if tf.frame.can_id == can_id
            and tf.sender == sender][n]


@pytest.fixture(scope="module")
def controller_log(rig_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("controller") / "control.mcap"
    controller_view(rig_log, path)
    return path


def test_a_controller_only_log_re_simulates_to_a_count(controller_log: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    assert main(["replay", "--plant", str(controller_log)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("OK no /plant/state in the log")
    assert "the rig's default parameters" in out and "encoder_upper.speed" in out
    report = resimulate_feedback(controller_log)
    by_name = {s.name: s for s in report.signals}
    # 2 s at 5 ms: 399 feedback sets (the first SYNC comes at 5 ms), 20 of them restarts
    assert (report.feedback_sets, report.restarts) == (379, 20)
    assert all(s.compared == 379 for s in report.signals)
    assert all(by_name[n].max_error <= 1 for n in POSITIONS)
    assert all(by_name[n].max_error <= 8 for n in SPEEDS)
    assert by_name["drive.torque"].max_error == 0 and by_name["drive.state"].max_error == 0
    assert not any(report.missing.values()) and not any(report.extra.values())


@pytest.mark.parametrize("cfg", [
    EpisodeConfig(controller=CONTROLLER, duration_s=3.0, rig=RigConfig(seed=3).with_delay(
        0.02)),
    EpisodeConfig(controller=CONTROLLER, duration_s=3.0, rig=RigConfig().with_delay(0.04)),
    EpisodeConfig(controller=CONTROLLER, duration_s=3.0, theta1_deg=8.0, theta2_deg=-5.0,
                  rig=RigConfig().with_delay(0.008, 0.012)),
], ids=["20ms-held", "40ms-falls", "8+12ms-from-8-and-minus-5-deg"])
def test_the_default_tolerances_are_four_times_what_rounding_gives(
        cfg: EpisodeConfig, tmp_path: Path) -> None:
    """The floor the defaults (DEFAULT_TOLERANCE) are four times: the same FMU and
    parameters, only the restarts' rounding."""
    with Plant() as plant:
        run_episode(cfg, plant=plant, log_path=tmp_path / "run.mcap")
        controller_view(tmp_path / "run.mcap", tmp_path / "control.mcap")
        report = resimulate_feedback(tmp_path / "control.mcap", plant=plant)
    by_name = {s.name: s for s in report.signals}
    assert report.ok and report.feedback_sets > 30
    assert all(by_name[n].max_error <= 1 for n in POSITIONS)
    assert all(by_name[n].max_error <= 8 for n in SPEEDS)
    assert {n: DEFAULT_TOLERANCE[n] for n in (*POSITIONS, *SPEEDS)} == {
        **dict.fromkeys(POSITIONS, 4), **dict.fromkeys(SPEEDS, 32)}


def test_an_edited_feedback_frame_fails_naming_its_signal(
        rig_log: Path, controller_log: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    edited = tmp_path / "edited.mcap"
    n = 205  # not one of the restarts (every 20th feedback set from the first)
    original = _nth(rig_log, 0x182, "encoder_lower", n)
    position = int.from_bytes(original.frame.data[:4], "little", signed=True)
    data = (position + 50).to_bytes(4, "little", signed=True) + original.frame.data[4:]
    edit_frame(controller_log, edited, 0x182, n, data)
    assert main(["replay", "--plant", str(edited)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("DIFFERENT ")
    sampled = original.tx_ns  # the encoder sampled at the SYNC it answered
    assert f"differs: encoder_lower.position; first at t={sampled / 1e9:.3f} s" in out
    assert "encoder_lower.position   max |error| 50 counts" in out
    assert main(["replay", "--plant", str(edited), "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["first_divergence_s"] == sampled / 1e9
    assert result["signals"]["encoder_lower.position"]["beyond"] == 1
    # a tolerance that allows it passes (the tolerance decides)
    assert main(["replay", "--plant", str(edited),
                 "--feedback-tolerance", "encoder_lower.position=50"]) == 0


def test_a_drive_in_another_state_fails(rig_log: Path, controller_log: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    edited = tmp_path / "fault.mcap"
    original = _nth(rig_log, 0x181, "drive", 301)
    edit_frame(controller_log, edited, 0x181, 301, b"\x08\x00" + original.frame.data[2:])
    assert main(["replay", "--plant", str(edited)]) == 1  # statusword 0x0008: Fault
    out = capsys.readouterr().out
    assert "drive.state              1 of 379 in another state" in out
    assert f"differs: drive.state; first at t={original.tx_ns / 1e9:.3f} s" in out


def test_a_longer_horizon_lets_the_rounding_grow(controller_log: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Restarted every 0.5 s, half a count grows e^(10.4 * 0.5) = 180 times: beyond the
    default tolerances; the report says by how much."""
    assert main(["replay", "--plant", str(controller_log), "--horizon", "0.5", "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["restarts"] == 4
    worst = result["signals"]["encoder_upper.position"]
    assert worst["max_error"] > DEFAULT_TOLERANCE["encoder_upper.position"]
    assert worst["first_beyond_s"] > 0.1  # not before the default horizon's growth


def test_a_feedback_frame_the_drive_did_not_send_is_a_difference(
        rig_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A stranger's frame on the drive's TPDO2 just after the drive's own."""
    real = _nth(rig_log, 0x281, "drive", 150)
    stranger = real._replace(tx_ns=real.rx_ns + 1000, rx_ns=real.rx_ns + 1000)
    controller_view(rig_log, tmp_path / "spoofed.mcap", add=[stranger])
    assert main(["replay", "--plant", str(tmp_path / "spoofed.mcap")]) == 1
    out = capsys.readouterr().out
    assert "logged feedback frames the simulated devices did not send: {'0x281': 1}" in out
    assert (f"differs: feedback the devices did not send; first at "
            f"t={stranger.rx_ns / 1e9:.3f} s") in out
    assert "max |error| 0 " in out  # the drive's own frames still line up


def test_feedback_the_log_lacks_is_a_difference(rig_log: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """The drive stopped answering SYNC before the log ended (here: its TPDOs cut from 1 s)."""
    controller_view(rig_log, tmp_path / "cut.mcap",
                    keep=lambda tf: tf.sender != "drive" or tf.rx_ns < 1_000_000_000)
    assert main(["replay", "--plant", str(tmp_path / "cut.mcap")]) == 1
    out = capsys.readouterr().out
    assert "feedback frames the simulated devices sent that the log lacks: {'0x181': " in out
    assert out.endswith("feedback the log lacks; first at t=1.000 s\n")


def test_a_log_without_feedback_or_a_horizon_within_a_period_is_refused(
        rig_log: Path, controller_log: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    controller_view(rig_log, tmp_path / "none.mcap",
                    keep=lambda tf: tf.frame.can_id not in FEEDBACK_IDS)
    assert main(["replay", "--plant", str(tmp_path / "none.mcap")]) == 3
    assert "holds no feedback frames" in capsys.readouterr().err
    assert main(["replay", "--plant", str(controller_log), "--horizon", "0.005"]) == 2
    assert "longer than a control period" in capsys.readouterr().err
    assert main(["replay", "--plant", str(controller_log), "--feedback-tolerance",
                 "encoder.speed=3"]) == 2
    assert "no signal ['encoder.speed']" in capsys.readouterr().err
