"""The two real-time sides as they run against each other (here in two threads on python-can's
virtual bus, each with its own bus object, runner and log): each side's log holds every frame
it saw, the controller's alone replays, and the merged log keeps every frame once."""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest
from rig_run import CONTROLLER

from cosim.plant.feedback_resim import resimulate_feedback
from cosim.realtime.plant_side import run_drive
from cosim.virtual.episode import PlantRunConfig
from rig.bus.config import BusOptions
from rig.bus.frames import FOREIGN
from rig.cli.launcher import sides_safety
from rig.cli.main import main
from rig.logs.merge import merge_logs
from rig.logs.reader import read_frames, read_topic
from rig.plant_params import PlantParams
from rig.realtime.clock import realtime_offset_ns
from rig.realtime.control_side import run_control
from rig.replay.check import check_controller
from rig.rig_config import RigConfig

RIG = RigConfig().with_delay(command_s=0.004)
DURATION_S = 2.0


@pytest.fixture(scope="module")
def side_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("sides")
    bus = BusOptions(interface="virtual", channel=f"sides-{time.monotonic_ns()}",
                     delay_stage=True)
    epoch, offset = time.monotonic_ns(), realtime_offset_ns()
    logs = {"drive": out / "drive.mcap", "control": out / "control.mcap"}
    drive = threading.Thread(target=run_drive, args=(
        PlantRunConfig(rig=RIG, duration_s=DURATION_S), bus),
        kwargs={"log_path": logs["drive"], "epoch_ns": epoch, "clock_offset_ns": offset})
    drive.start()
    time.sleep(0.5)  # the drive's bus and FMU are up before the controller's NMT start
    run_control(RIG, CONTROLLER, bus, log_path=logs["control"], epoch_ns=epoch,
                clock_offset_ns=offset, duration_s=DURATION_S)
    drive.join(30)
    assert not drive.is_alive()
    return logs


def _frames(path: Path, within: tuple[int, int] | None = None
            ) -> Counter[tuple[int, int, bytes]]:
    """(rx, ID, data) of the log's frames (received within ``within``, ns, if given)."""
    lo, hi = within or (0, 2**63)
    return Counter((tf.rx_ns, tf.frame.can_id, tf.frame.data) for tf in read_frames(path)
                   if lo <= tf.rx_ns <= hi)


def _both_running(logs: dict[str, Path]) -> tuple[int, int]:
    """While both sides ran: from the later first frame to the earlier last one, ns."""
    spans = [[tf.rx_ns for tf in read_frames(path)] for path in logs.values()]
    return max(min(rx) for rx in spans), min(max(rx) for rx in spans)


@pytest.mark.realtime
def test_each_side_logs_every_frame_it_saw(side_logs: dict[str, Path]) -> None:
    drive, control = (list(read_frames(side_logs[s])) for s in ("drive", "control"))
    # the same frames, seen by both: a side's own with its sender, the other's as foreign
    span = _both_running(side_logs)
    assert _frames(side_logs["drive"], span) == _frames(side_logs["control"], span)
    assert {tf.sender for tf in control if tf.frame.can_id == 0x181} == {FOREIGN}
    assert {tf.sender for tf in drive if tf.frame.can_id == 0x181} == {"drive"}
    assert all(tf.tx_ns == tf.rx_ns for tf in control if tf.sender == FOREIGN)
    assert len(control) > 6 * DURATION_S / 0.005 * 0.9  # SYNC, 4 TPDOs, RPDO each cycle


@pytest.mark.realtime
def test_the_controllers_own_log_replays(side_logs: dict[str, Path]) -> None:
    check = check_controller(side_logs["control"])
    assert check.ok, check.describe()
    assert check.by_id[0x201] > 0.9 * DURATION_S / 0.005


@pytest.mark.realtime
def test_the_controllers_own_log_re_simulates_the_plant(side_logs: dict[str, Path],
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    """No plant states in it: the feedback the re-simulated plant gives is compared with the
    drive side's, as the controller received it."""
    assert main(["replay", "--plant", str(side_logs["control"])]) == 0
    assert capsys.readouterr().out.startswith("OK no /plant/state in the log")
    report = resimulate_feedback(side_logs["control"])
    assert report.feedback_sets > 0.8 * DURATION_S / 0.005
    assert max(s.max_error for s in report.signals if s.name.endswith("position")) <= 1


@pytest.mark.realtime
def test_the_merged_log_keeps_each_frame_once_with_its_sender(side_logs: dict[str, Path],
                                                              tmp_path: Path) -> None:
    merged = tmp_path / "merged.mcap"
    merge_logs([side_logs["drive"], side_logs["control"]], merged)
    frames = list(read_frames(merged))
    span = _both_running(side_logs)
    assert _frames(merged, span) == _frames(side_logs["control"], span)  # each once
    both = _frames(side_logs["drive"]) | _frames(side_logs["control"])
    assert _frames(merged) == both  # and nothing that either side saw is lost
    assert FOREIGN not in {tf.sender for tf in frames}  # every one from its sender's log


def _messages_by_topic(path: Path) -> dict[str, Counter[tuple[int, bytes]]]:
    """(log time, bytes) of every message per topic, read with mcap's own reader."""
    from mcap.reader import make_reader

    out: dict[str, Counter[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for channel in reader.get_summary().channels.values():
            out.setdefault(channel.topic, Counter())
        for _, channel, message in reader.iter_messages():
            out[channel.topic][message.log_time, bytes(message.data)] += 1
    return out


@pytest.mark.realtime
def test_the_merged_log_keeps_every_topic_of_its_sides(side_logs: dict[str, Path],
                                                       tmp_path: Path) -> None:
    merged = tmp_path / "merged.mcap"
    merge_logs([side_logs["drive"], side_logs["control"]], merged)
    drive, control = (_messages_by_topic(side_logs[s]) for s in ("drive", "control"))
    got = _messages_by_topic(merged)
    assert set(got) == set(drive) | set(control)
    assert {"/plant/tf", "/plant/scene", "/plant/angles"} <= set(got)  # the Foxglove view
    assert sum(got["/plant/tf"].values()) > 0.9 * DURATION_S / 0.01
    # each message as often as a side had it: one that both sides logged, once (the frames,
    # re-encoded with their sender, are tested above)
    for topic in set(got) - {"/can/frames"}:
        assert got[topic] == drive.get(topic, Counter()) | control.get(topic, Counter()), topic


# --- faults in a run of two sides -----------------------------------------------------------
SILENCE_AT_S, BABBLE_RATE, BABBLE_FOR_S = 1.0, 50, 0.4
FAULTS = (f"silence:node=controller,at={SILENCE_AT_S},for=0.1",  # the control side's node
          "duplicate:node=encoder_lower,id=0x182,at=0.5,for=0.2",  # the drive side's
          f"babble:id=0x1,data=00ff,rate={BABBLE_RATE},at=0.5,for={BABBLE_FOR_S}")


@pytest.fixture(scope="module")
def fault_sides(tmp_path_factory: pytest.TempPathFactory
                ) -> tuple[dict[str, Path], dict[str, dict]]:
    """Both sides with the same fault specs, as the launcher starts them: the control side
    leaves the injected frames to the drive side."""
    out = tmp_path_factory.mktemp("fault-sides")
    rig = replace(RIG, faults=FAULTS)
    bus = BusOptions(interface="virtual", channel=f"faults-{time.monotonic_ns()}",
                     delay_stage=True)
    epoch, offset = time.monotonic_ns(), realtime_offset_ns()
    logs = {"drive": out / "drive.mcap", "control": out / "control.mcap"}
    outcomes = {}
    drive = threading.Thread(target=lambda: outcomes.setdefault("drive", run_drive(
        PlantRunConfig(rig=rig, duration_s=DURATION_S, params=PlantParams(track_limit=1000.0),
                       fall_angle_deg=1e6), bus,
        log_path=logs["drive"], epoch_ns=epoch, clock_offset_ns=offset)))
    drive.start()
    time.sleep(0.5)
    outcomes["control"] = run_control(rig, CONTROLLER, bus, log_path=logs["control"],
                                      epoch_ns=epoch, clock_offset_ns=offset,
                                      duration_s=DURATION_S, inject_faults=False)
    drive.join(30)
    assert not drive.is_alive()
    return logs, {side: o.summary for side, o in outcomes.items()}


@pytest.mark.realtime
def test_each_side_applies_its_share_of_the_faults(fault_sides: tuple[dict[str, Path],
                                                                      dict[str, dict]],
                                                   tmp_path: Path) -> None:
    logs, summaries = fault_sides
    merged = tmp_path / "merged.mcap"
    merge_logs([logs["drive"], logs["control"]], merged)
    events = [m for _, m in read_topic(merged, "/events") if m["source"] == "faults"]
    kinds = Counter(e["kind"] for e in events)
    assert set(kinds) == {"silence", "duplicate", "babble"}
    # each frame fault where its node runs, the injected frames once (not from both sides)
    assert {e["sender"] for e in events if e["kind"] == "silence"} == {"controller"}
    assert {e["sender"] for e in events if e["kind"] == "duplicate"} == {"encoder_lower"}
    assert summaries["control"]["faults"]["injected"] == {"silence": kinds["silence"]}
    babble = [tf for tf in read_frames(merged) if tf.frame.can_id == 0x1]
    assert {tf.sender for tf in babble} == {"faults"}
    assert abs(len(babble) - BABBLE_RATE * BABBLE_FOR_S) <= 1
    # the run's report joins both sides: every injected fault counted as the log has it
    safety = sides_safety(summaries["drive"], summaries["control"], logs)
    assert safety["faults"] == {"specs": list(FAULTS), "injected": dict(kinds)}
    assert safety["forged_commands"] == 0
    # the controller's silence took the drive's torque off (its SYNC or RPDO watchdog, both
    # 3 periods: the SYNC's comes first, the RPDO followed it by the command delay)
    stop = safety["safe_stops"]["drive"][0]  # type: ignore[index]
    assert stop["cause"] in ("SYNC lost", "RPDO1 lost")
    first_silence = min(e["t_ns"] for e in events if e["kind"] == "silence")
    assert stop["t_ns"] - first_silence <= (RIG.rpdo_timeout_periods + 2) * RIG.control_period_ns


def test_the_sides_node_names_are_those_their_nodes_have() -> None:
    """Each side names the other's nodes (a fault spec's node= applies where its node runs)."""
    from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
    from cosim.plant.fmu_plant import Plant
    from cosim.sim_config import SimConfig
    from cosim.virtual.master import VirtualTimeMaster
    from rig.bus.node import CONTROL_SIDE_NODES, PLANT_SIDE_NODES
    from rig.control.controller import ControllerNode
    from rig.realtime.control_side import NetworkMaster

    assert {ControllerNode(RIG, CONTROLLER).name, NetworkMaster().name} == CONTROL_SIDE_NODES
    with Plant() as plant:
        plant.start()
        master = VirtualTimeMaster(plant, RIG, SimConfig())
        devices = {SimulatedDrive(RIG, master).name,
                   *(SimulatedEncoder(RIG, master, upper=u).name for u in (False, True))}
    assert devices == PLANT_SIDE_NODES
