"""A hostile bus on the virtual-time rig: real FMU, real nodes, faults from rig.bus.faults.

Expectations come from the configured limits (RigConfig's timeouts in control periods) and
from the frames in the log, not from the counters under test.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from rig_run import CONTROLLER

from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from rig.bus.faults import parse_fault
from rig.canopen.cia402 import Command
from rig.canopen.protocol import CobId, decode_rpdo1
from rig.errors import ConfigError
from rig.logs.reader import read_frames, read_topic
from rig.plant_params import PlantParams
from rig.rig_config import NS, RigConfig

RIG = RigConfig()
PERIOD = RIG.control_period_ns
AT_NS = 2 * NS  # when each fault starts, from the network's start (fault_at)
RPDO1 = int(CobId.DRIVE_RPDO1)
# The pendulum may fall once the drive is stopped: keep the run going to see what follows.
OPEN_PARAMS = PlantParams(track_limit=1000.0)


@pytest.fixture(scope="module")
def rig_plant(fmu_paths) -> Iterator[Plant]:
    with Plant(fmu_paths[2]) as p:
        yield p


def run(plant: Plant, tmp_path: Path, *faults: str, seed: int = 1, duration: float = 4.0,
        reenable: bool = False) -> tuple[EpisodeResult, Path]:
    cfg = EpisodeConfig(controller=replace(CONTROLLER, reenable=reenable),
                        rig=replace(RIG, seed=seed, faults=faults), params=OPEN_PARAMS,
                        duration_s=duration, fall_angle_deg=1e6)
    log = tmp_path / f"faults-{seed}.mcap"
    return run_episode(cfg, plant=plant, log_path=log, measure_delay=False), log


def fault_at(log: Path) -> int:
    """Run time (ns) at which the faults start: AT_NS after the first NMT START on the bus."""
    start = next(tf.rx_ns for tf in read_frames(log)
                 if tf.frame.can_id == int(CobId.NMT) and tf.frame.data[:1] == b"\x01")
    return start + AT_NS


def events(log: Path, source: str | None = None, kind: str | None = None) -> list[dict]:
    return [m for _, m in read_topic(log, "/events")
            if (source is None or m["source"] == source) and (kind is None or m["kind"] == kind)]


def quick_stop_at_drive(log: Path, after_ns: int) -> int:
    """rx time (ns) of the first quick-stop RPDO1 the controller sent after ``after_ns``."""
    for tf in read_frames(log):
        if (tf.sender == "controller" and tf.frame.can_id == RPDO1 and tf.rx_ns >= after_ns
                and decode_rpdo1(tf.frame.data)[0] == Command.QUICK_STOP):
            return tf.rx_ns
    raise AssertionError("the controller never quick-stopped the drive")


@pytest.mark.parametrize("text", ["", "nope", "drop:p=2", "drop:q=1", "delay", "spoof:id=0x201",
                                  "spoof:id=zz,rate=1", "babble:id=0x1,rate=1,data=xyz",
                                  "corrupt:bits=0", "silence:at=1", "drop:p"])
def test_a_bad_spec_is_a_one_line_config_error(text: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    assert "\n" not in str(info.value)


def test_the_normal_run_has_no_events_and_no_safe_stop(rig_plant: Plant, tmp_path: Path
                                                        ) -> None:
    result, _ = run(rig_plant, tmp_path, duration=2.0)
    s = result.safety
    assert s["rejected"] == {} and s["safe_stops"] == {} and s["forged_commands"] == 0


@pytest.mark.parametrize("seed", range(10))
def test_fuzz_ends_no_run_and_every_bad_frame_is_counted(rig_plant: Plant, tmp_path: Path,
                                                         seed: int) -> None:
    result, log = run(rig_plant, tmp_path, "fuzz:rate=200", seed=seed, duration=10.0)
    assert result.sim_time_s == pytest.approx(10.0)  # no exception, no early end
    fuzz = [tf for tf in read_frames(log) if tf.sender == "faults"]
    assert len(fuzz) == pytest.approx(2000, rel=0.1)
    rejected = events(log, kind="rejected")
    # the nodes' counters agree with their events
    for name, reasons in result.safety["rejected"].items():  # type: ignore[union-attr]
        assert sum(reasons.values()) == sum(1 for e in rejected if e["source"] == name)
    # Every fuzz frame on 0x201 (11 bit) of the wrong length, or RTR, was refused by the drive;
    # a 29-bit 0x201 never reaches it.
    at_drive = {(e["t_ns"], e["data"], e["remote"]) for e in rejected
                if e["source"] == "drive" and e["can_id"] == RPDO1}
    assert not any(e["extended"] for e in rejected if e["source"] == "drive")
    on_rpdo = [tf for tf in fuzz if tf.frame.can_id == RPDO1 and not tf.frame.is_extended]
    bad = [tf for tf in on_rpdo if tf.frame.is_remote or len(tf.frame.data) != 4]
    assert bad and all((tf.rx_ns, tf.frame.data.hex(), tf.frame.is_remote) in at_drive
                       for tf in bad)
    # every command the drive applied is the controller's or reported forged: the forged
    # ones are the well-formed fuzz RPDOs the drive did not refuse (NMT Operational then)
    good = [tf for tf in on_rpdo if tf not in bad
            and (tf.rx_ns, tf.frame.data.hex(), False) not in at_drive]
    assert result.safety["forged_commands"] == len(good)
    from_controller = [tf for tf in read_frames(log)
                       if tf.sender == "controller" and tf.frame.can_id == RPDO1]
    refused = sum(1 for tf in from_controller
                  if (tf.rx_ns, tf.frame.data.hex(), False) in at_drive)
    assert result.drive["drive_commands"] == len(from_controller) - refused + len(good)


def test_controller_death_takes_the_torque_off(rig_plant: Plant, tmp_path: Path) -> None:
    result, log = run(rig_plant, tmp_path, f"silence:node=controller,at={AT_NS / NS}")
    at = fault_at(log)
    stops = result.safety["safe_stops"]["drive"]  # type: ignore[index]
    consumer = min(RIG.rpdo_timeout_periods * PERIOD, RIG.heartbeat_timeout_ns)
    assert stops[0]["t_ns"] - at <= consumer + 2 * PERIOD
    assert result.drive["drive_state"] == "SWITCH_ON_DISABLED"


def test_heartbeat_lost_twice_is_detected_twice(rig_plant: Plant, tmp_path: Path) -> None:
    hb = int(CobId.CONTROLLER_HEARTBEAT)
    result, _ = run(rig_plant, tmp_path, f"drop:id={hb},at=1,for=0.5",
                      f"drop:id={hb},at=3,for=0.5", duration=5.0, reenable=True)
    assert result.drive["heartbeat_losses"] == 2
    assert result.drive["heartbeat_recoveries"] == 2
    lost = [s for s in result.safety["safe_stops"]["drive"]  # type: ignore[index]
            if s["cause"] == "controller heartbeat lost"]
    assert len(lost) == 2  # the controller re-enabled in between (reenable), so both acted
    for stop, at in zip(lost, (1 * NS, 3 * NS), strict=True):
        assert stop["t_ns"] - at <= RIG.heartbeat_timeout_ns + PERIOD


@pytest.mark.parametrize(("cob", "limit"), [(CobId.DRIVE_RPDO1, RIG.rpdo_timeout_periods),
                                            (CobId.SYNC, RIG.sync_timeout_periods)])
def test_rpdo_or_sync_stop_with_heartbeat_alive(rig_plant: Plant, tmp_path: Path, cob: CobId,
                                                limit: int) -> None:
    result, log = run(rig_plant, tmp_path, f"drop:id={int(cob)},at={AT_NS / NS}")
    at = fault_at(log)
    assert result.drive["heartbeat_losses"] == 0
    what = "RPDO1 lost" if cob == CobId.DRIVE_RPDO1 else "SYNC lost"
    seen = [e for e in events(log, "drive") if e.get("cause") == what]
    assert seen and seen[0]["t_ns"] - at <= (limit + 1) * PERIOD  # the drive noticed
    # and the torque is off by then: the drive's own quick stop, or the controller's first
    # (without SYNC the feedback stops too)
    off = [e["t_ns"] for e in events(log, "drive", "safe stop")]
    if cob == CobId.SYNC:
        off.append(quick_stop_at_drive(log, at))
    assert min(off) - at <= (limit + 1) * PERIOD


def test_encoder_silence_quick_stops_within_three_periods(rig_plant: Plant, tmp_path: Path
                                                          ) -> None:
    result, log = run(rig_plant, tmp_path, f"silence:node=encoder_lower,at={AT_NS / NS}")
    missing = events(log, "faults", "silence")[0]["t_ns"]  # its first TPDO that never came
    assert missing >= fault_at(log)
    assert quick_stop_at_drive(log, missing) - missing <= 3 * PERIOD
    assert result.safety["safe_stops"]["controller"][0]["cause"] == "feedback missing"


def test_nmt_stop_takes_the_torque_off_and_rpdos_change_nothing(rig_plant: Plant,
                                                                 tmp_path: Path) -> None:
    result, log = run(rig_plant, tmp_path, f"babble:id=0,data=0201,rate=1,at={AT_NS / NS},for=0.5")
    at = fault_at(log)
    stop = result.safety["safe_stops"]["drive"][0]  # type: ignore[index]
    assert stop["cause"] == "NMT STOPPED" and stop["t_ns"] - at <= PERIOD
    # the controller's RPDOs that reach the stopped drive are refused, not applied
    assert result.drive["rejected"]["PDO outside Operational"] > 0  # type: ignore[index]
    # the feedback goes missing from the first SYNC the stopped drive does not answer
    missing = next(tf.rx_ns for tf in read_frames(log)
                   if tf.frame.can_id == int(CobId.SYNC) and tf.rx_ns > stop["t_ns"])
    assert quick_stop_at_drive(log, missing) - missing <= (RIG.feedback_timeout_periods + 1
                                                           ) * PERIOD


def test_an_emcy_quick_stops_the_drive(rig_plant: Plant, tmp_path: Path) -> None:
    emcy = int(CobId.ENC_LOWER_EMCY)
    result, log = run(rig_plant, tmp_path,
                      f"babble:id={emcy},data=0073010000000000,rate=1,at={AT_NS / NS},for=0.5")
    at = fault_at(log)
    assert result.safety["emcy_received"] == {"controller": {"0x082:0x7300": 1}}
    assert quick_stop_at_drive(log, at) - at <= PERIOD
    assert result.drive["drive_state"] == "SWITCH_ON_DISABLED"  # and it stays there


def test_faults_are_deterministic_under_the_seed(rig_plant: Plant, tmp_path: Path) -> None:
    specs = ("drop:p=0.01", "corrupt:id=0x181,p=0.01", "delay:id=0x201,s=0.002,p=0.1",
             "duplicate:id=0x282,p=0.05", "spoof:id=0x183,rate=5")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, log_a = run(rig_plant, tmp_path / "a", *specs, seed=3)
    b, log_b = run(rig_plant, tmp_path / "b", *specs, seed=3)
    assert a.safety == b.safety and a.safety["faults"]["injected"]  # type: ignore[index]
    assert [tuple(tf) for tf in read_frames(log_a)] == [tuple(tf) for tf in read_frames(log_b)]
