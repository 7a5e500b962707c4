"""The simulation's own settings (cosim.sim_config), apart from the rig's: checked, logged in
their own ``sim`` entry, and read back from logs written before they left the rig's entry.

``tests/data/rig_config_v1_run.mcap`` is such a log: written by ``dip-rig simulate --lqr
--duration 0.5 --theta1 3 --seed 1 --jitter 0.0002 --encoder-noise 0.5 --delay 0.004`` at
commit 95fc776, when RigConfig still held ``plant_step_ns`` and ``encoder_noise_counts``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from rig_run import CONTROLLER

from cosim.plant.fmu_plant import Plant
from cosim.plant.resim import resimulate_plant
from cosim.sim_config import SimConfig, sim_config_of
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.cli.main import main
from rig.errors import ConfigError, LogFormatError
from rig.logs.run_config import read_logged_config
from rig.logs.writer import RunLogWriter
from rig.replay.check import check_controller
from rig.rig_config import RigConfig

OLD_LOG = Path(__file__).resolve().parents[1] / "data" / "rig_config_v1_run.mcap"


def _config_record(path: Path) -> dict[str, str]:
    """The ``config`` metadata as mcap's own reader returns it."""
    with path.open("rb") as f:
        return next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "config")


@pytest.mark.parametrize("kwargs", [
    {"encoder_noise_counts": float("nan")}, {"encoder_noise_counts": float("inf")},
    {"encoder_noise_counts": -0.5}, {"plant_step_ns": 0}, {"plant_step_ns": -1_000_000},
])
def test_bad_simulation_settings_raise_config_error(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        SimConfig(**kwargs)


def test_the_control_period_must_be_whole_plant_steps() -> None:
    rig = RigConfig(control_period_ns=1_500_000)
    with pytest.raises(ConfigError, match="whole number of plant steps"):
        EpisodeConfig(controller=CONTROLLER, rig=rig, duration_s=1.0)
    EpisodeConfig(controller=CONTROLLER, rig=rig, sim=SimConfig(plant_step_ns=500_000),
                  duration_s=1.0)


def test_the_rig_holds_no_simulation_setting() -> None:
    rig_fields = {f.name for f in dataclasses.fields(RigConfig)}
    assert not rig_fields & {f.name for f in dataclasses.fields(SimConfig)}


def test_a_new_log_keeps_the_simulation_apart_and_reads_it_back(tmp_path: Path) -> None:
    sim = SimConfig(plant_step_ns=500_000, encoder_noise_counts=1.5)
    log = tmp_path / "run.mcap"
    with Plant(step_ns=sim.plant_step_ns) as plant:
        run_episode(EpisodeConfig(controller=CONTROLLER, sim=sim, duration_s=0.2), plant=plant,
                    log_path=log, measure_delay=False)
    record = _config_record(log)
    assert json.loads(record["sim"]) == {"plant_step_ns": 500_000, "encoder_noise_counts": 1.5}
    assert not {"plant_step_ns", "encoder_noise_counts"} & set(json.loads(record["rig"]))
    assert sim_config_of(read_logged_config(log)) == sim
    assert resimulate_plant(log).max_state_deviation == 0.0


def test_an_old_log_reads_its_simulation_settings_from_the_rig_entry() -> None:
    old_rig = json.loads(_config_record(OLD_LOG)["rig"])
    assert "sim" not in _config_record(OLD_LOG)
    assert (old_rig["plant_step_ns"], old_rig["encoder_noise_counts"]) == (1_000_000, 0.5)
    logged = read_logged_config(OLD_LOG)
    assert sim_config_of(logged) == SimConfig(plant_step_ns=1_000_000, encoder_noise_counts=0.5)
    # nothing else of the old entry is lost: the rig rebuilt has every other field
    rebuilt = dataclasses.asdict(logged.rig)
    assert set(rebuilt) == set(old_rig) - {"plant_step_ns", "encoder_noise_counts"}
    assert all(rebuilt[k] == v for k, v in old_rig.items()
               if k not in ("plant_step_ns", "encoder_noise_counts", "scaling", "faults",
                            "latency_by_id"))
    assert (logged.rig.latency_jitter_ns, logged.rig.command_delay_ns) == (200_000, 4_000_000)


def test_an_old_log_still_replays(capsys: pytest.CaptureFixture[str]) -> None:
    report = check_controller(OLD_LOG)
    assert report.ok and report.recorded == 203
    plant = resimulate_plant(OLD_LOG)
    assert plant.states == 500 and plant.max_force_deviation_n == 0.0
    # bit for bit on the FMU it ran on; a build of the sources by another compiler may round
    # differently, within the replay's default tolerance
    assert (plant.max_state_deviation == 0.0 if plant.fmu_matches_log
            else plant.max_state_deviation < 1e-9)
    assert main(["replay", "--plant", str(OLD_LOG)]) == 0
    assert main(["replay", "--check", str(OLD_LOG)]) == 0
    assert "all 203 identical" in capsys.readouterr().out


def test_a_log_that_gives_a_setting_twice_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "both.mcap"
    rig = {**json.loads(RigConfig().as_json()), "plant_step_ns": 1_000_000}
    with RunLogWriter(log) as writer:
        writer.metadata("config", {"rig": json.dumps(rig),
                                   "sim": SimConfig(plant_step_ns=500_000).as_json()})
    with pytest.raises(LogFormatError, match="plant_step_ns in both"):
        read_logged_config(log)


@pytest.mark.parametrize(("sim", "match"), [
    ({"plant_step_ns": 0}, "does not rebuild"),
    ({"plant_step": 1_000_000}, "does not know"),
    ({"plant_step_ns": 3_000_000}, "whole number of plant steps"),
])
def test_a_bad_sim_entry_is_a_log_format_error(tmp_path: Path, sim: dict[str, Any],
                                               match: str) -> None:
    log = tmp_path / "bad.mcap"
    with RunLogWriter(log) as writer:
        writer.metadata("config", {"rig": RigConfig().as_json(), "sim": json.dumps(sim)})
    with pytest.raises(LogFormatError, match=match):
        sim_config_of(read_logged_config(log))
