"""The configuration a rig run wrote into its log, read back as the objects that ran.

A run log's ``config`` metadata record holds ``rig`` and ``controller`` as JSON of
:class:`RigConfig` and :class:`ControllerConfig`, and ``plant``, ``episode`` and ``sim`` (the
simulation's own settings, cosim.sim_config) as JSON objects. Re-simulation rebuilds nodes and
plants from them, so anything that does not rebuild exactly the configuration that ran raises
:class:`LogFormatError` instead of guessing.

Logs written before the simulation's settings left RigConfig hold them in ``rig``: they are
read as the ``sim`` entry (:data:`MOVED_TO_SIM`), so those logs read and replay as before.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from typing import Any, TypeVar

from rig.bus.frames import FOREIGN
from rig.canopen.protocol import Scaling
from rig.errors import ConfigError, LogFormatError
from rig.logs.reader import read_frames, read_metadata
from rig.plant_params import PlantParams
from rig.rig_config import ControllerConfig, RigConfig

PathLike = str | os.PathLike[str]
T = TypeVar("T")

#: Fields of the ``rig`` entry that moved to the ``sim`` entry (cosim.sim_config.SimConfig):
#: a fact about old logs, so it stays as it is when SimConfig grows.
MOVED_TO_SIM = ("plant_step_ns", "encoder_noise_counts")


@dataclass(frozen=True)
class LoggedConfig:
    """What a rig run's log says about the run. ``controller`` is None when the controller
    ran outside the rig (a real-time run with an external controller); ``params`` and
    ``episode`` (EpisodeConfig's own fields: duration_s, theta1_deg, ...) are None when the
    log has no plant run. ``sim`` holds the fields of cosim.sim_config.SimConfig the log
    records (empty: none, the simulation's defaults)."""

    rig: RigConfig
    controller: ControllerConfig | None
    params: PlantParams | None
    episode: dict[str, Any] | None
    clock: str
    fmu_sha256: str
    path: str = ""
    plant_origin_ns: int = 0  # log time of the plant's t = 0 (a wall-clock log's plant start)
    #: log time the plant side's nodes (drive, encoders) started: their timers' grid (a log
    #: that does not say: the plant's t = 0)
    plant_nodes_start_ns: int = 0
    side: str = ""  # a real-time run's "drive" or "control" log, "both", "merged"; "" virtual
    sim: dict[str, Any] = dataclasses.field(default_factory=dict)

    def require_whole_run(self) -> None:
        """LogFormatError for one side's log that lacks the other side's frames.

        Side logs hold every frame their process saw (the other side's as foreign); logs
        written before that hold only their own frames, and cannot replay."""
        if self.side in ("drive", "control") and not any(
                tf.sender == FOREIGN for tf in read_frames(self.path)):
            raise LogFormatError(
                f"{self.path} is the {self.side} side's own log and holds only the frames that "
                "side sent; re-simulate the merged log (dip-rig simulate --realtime --out)")

    @property
    def wall_clock(self) -> bool:
        """Whether the run was paced by the wall clock (times are not reproducible)."""
        return self.clock.startswith("wall")

    def require_controller(self) -> ControllerConfig:
        if self.controller is None:
            raise LogFormatError(f"{self.path}: the log has no controller configuration "
                                 "(the controller ran outside the rig)")
        return self.controller

    def require_plant(self) -> tuple[PlantParams, dict[str, Any]]:
        if self.params is None or self.episode is None:
            raise LogFormatError(f"{self.path}: the log has no plant parameters and episode")
        return self.params, self.episode


def _init_fields(cls: type, values: dict[str, Any], what: str) -> dict[str, Any]:
    """The values a dataclass takes in __init__; derived (init=False) fields are dropped, as
    ``asdict`` writes them too. Unknown keys are an error: the log is from another version."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    derived = {f.name for f in dataclasses.fields(cls) if not f.init}
    unknown = set(values) - names - derived
    if unknown:
        raise LogFormatError(f"{what} has fields this version does not know: {sorted(unknown)}")
    return {k: v for k, v in values.items() if k in names}


def rebuild(cls: type[T], values: dict[str, Any], what: str) -> T:
    """The frozen dataclass ``cls`` from a log's JSON object ``values`` (``what`` names it in
    errors); LogFormatError for unknown fields and for values it refuses."""
    try:
        return cls(**_init_fields(cls, values, what))
    except LogFormatError:
        raise
    except (ValueError, TypeError) as exc:  # ConfigError is a ValueError
        raise LogFormatError(f"the log's {what.removeprefix('the ')} does not rebuild: "
                             f"{exc}") from exc


def split_rig_json(text: str, sim: dict[str, Any] | None = None
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """A ``rig`` entry's JSON and a ``sim`` entry's object as (rig fields, sim fields): the
    fields of :data:`MOVED_TO_SIM` an old log keeps in ``rig`` go to the sim fields."""
    rig = _json_dict(text, "rig configuration")
    sim = dict(sim or {})
    for name in MOVED_TO_SIM:
        if name in rig:
            if name in sim:
                raise LogFormatError(f"the log gives {name} in both its rig and its sim "
                                     "configuration")
            sim[name] = rig.pop(name)
    return rig, sim


def rig_config_from_json(text: str) -> RigConfig:
    """:class:`RigConfig` from its ``as_json`` text (an old log's simulation fields dropped:
    :func:`split_rig_json` keeps them)."""
    return _rig_config(split_rig_json(text)[0])


def _rig_config(values: dict[str, Any]) -> RigConfig:
    try:
        d = _init_fields(RigConfig, values, "the rig configuration")
        if "scaling" in d:
            d["scaling"] = Scaling(**_init_fields(Scaling, d["scaling"], "the scaling"))
        if "latency_by_id" in d:  # JSON has no tuples
            d["latency_by_id"] = tuple((int(cid), int(ns)) for cid, ns in d["latency_by_id"])
        return RigConfig(**d)
    except LogFormatError:
        raise
    except (ValueError, TypeError, AttributeError) as exc:  # ConfigError is a ValueError
        raise LogFormatError(f"the log's rig configuration does not rebuild: {exc}") from exc


def controller_config_from_json(text: str) -> ControllerConfig:
    """:class:`ControllerConfig` from its ``as_json`` text."""
    try:
        d = _init_fields(ControllerConfig, json.loads(text), "the controller configuration")
        d["gains"] = tuple(float(g) for g in d["gains"])
        return ControllerConfig(**d)
    except LogFormatError:
        raise
    except (ValueError, TypeError, KeyError) as exc:
        raise LogFormatError(
            f"the log's controller configuration does not rebuild: {exc}") from exc


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError as exc:
        raise LogFormatError(f"{what} is not an integer: {text!r}") from exc


def _json_dict(text: str, what: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise LogFormatError(f"the log's {what} is not JSON") from exc
    if not isinstance(value, dict):
        raise LogFormatError(f"the log's {what} is not a mapping")
    return value


def plant_params_from_text(text: str) -> PlantParams:
    try:
        return PlantParams(**_init_fields(PlantParams, _json_dict(text, "plant parameters"),
                                          "the plant parameters")).validated()
    except ConfigError as exc:
        raise LogFormatError(f"the log's plant parameters are invalid: {exc}") from exc
    except TypeError as exc:
        raise LogFormatError(f"the log's plant parameters do not rebuild: {exc}") from exc


def read_logged_config(path: PathLike) -> LoggedConfig:
    """The configuration of the rig run logged at ``path``; :class:`LogFormatError` when the
    log has none (a python-can log, say) or it does not rebuild."""
    meta = read_metadata(path)
    config = meta.get("config")
    where = os.fspath(path)
    if config is None:
        raise LogFormatError(
            f"{where} has no 'config' metadata: it is not a rig run's log (a python-can "
            "log only has frames), so there is no controller or plant to rebuild")
    if "rig" not in config:
        raise LogFormatError(f"{where}: the config metadata has no rig configuration")
    try:
        rig, sim = split_rig_json(config["rig"], _json_dict(config["sim"], "sim configuration")
                                  if "sim" in config else None)
        plant_start = meta.get("plant_start", {})
        origin = _int(plant_start.get("origin_ns", "0"), "plant_start origin_ns")
        return LoggedConfig(
            rig=_rig_config(rig),
            controller=(controller_config_from_json(config["controller"])
                        if "controller" in config else None),
            params=plant_params_from_text(config["plant"]) if "plant" in config else None,
            episode=(_json_dict(config["episode"], "episode") if "episode" in config
                     else None),
            clock=config.get("clock", ""),
            fmu_sha256=meta.get("provenance", {}).get("fmu_sha256", ""),
            path=where,
            plant_origin_ns=origin,
            plant_nodes_start_ns=_int(plant_start.get("nodes_started_ns", str(origin)),
                                      "plant_start nodes_started_ns"),
            side=config.get("side", ""),
            sim=sim,
        )
    except LogFormatError as exc:
        raise LogFormatError(f"{where}: {exc}") from exc
