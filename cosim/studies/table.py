"""The paper's Table II, reproduced two ways and checked on the rig.

Sources of a row, per delay:

* ``published``: the paper's own (zeta, wn) and computation time, as printed;
* ``pade-printed`` / ``pade-corrected``: the bat algorithm on the paper's set-up (linear model
  plus the first-order Pade state, as printed and with its sign corrected;
  :mod:`cosim.studies.paper_model`), fitness the linear-model ISE;
* ``rig``: the bat algorithm with every fitness a rig episode with the TRUE transport delay
  (:func:`rig.tuning.tuner.tune_on_rig`), fitness the episode ISE or the fall penalty.

Every row's (zeta, wn) is then run on the rig with that true delay for a fixed-length
episode (:class:`cosim.studies.rig_eval.RigJudge`), and its linear delay margin is computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from cosim.studies.paper_model import pade_closed_loop, tune_paper
from cosim.studies.rig_eval import RigCheck, RigJudge, gain_matrix
from cosim.virtual.episode import EpisodeConfig
from cosim.virtual.episode_runner import VirtualEpisodeRunner
from rig.errors import ConfigError
from rig.tuning.bat import BatResult
from rig.tuning.tuner import TuningResult, TuningSpec, tune_on_rig

Source = Literal["published", "pade-printed", "pade-corrected", "rig"]
SOURCES: tuple[Source, ...] = ("published", "pade-printed", "pade-corrected", "rig")
DELAYS_S: tuple[float, ...] = (0.02, 0.2, 2.0)


@dataclass(frozen=True)
class PublishedRow:
    delay_s: float
    computation_s: float
    zeta: float
    wn: float  # rad/s


PAPER_TABLE_II: tuple[PublishedRow, ...] = (
    PublishedRow(0.02, 11.073860, 0.4431, 0.9248),
    PublishedRow(0.2, 4.03, 0.0512, 0.4570),
    PublishedRow(2.0, 3.928, 0.4013, 1.1270),
)


@dataclass(frozen=True)
class TableRow:
    """One (source, delay) row. ``fitness`` is the source's own fitness (None: published)."""

    source: Source
    delay_s: float
    computation_s: float  # wall time of the tuning, s (published: the paper's)
    zeta: float
    wn: float  # rad/s
    fitness: float | None
    history: tuple[float, ...]  # best fitness per generation (empty: published)
    evaluated_range: float | None  # max - min over every evaluated fitness (0: a flat search)
    pade_says_stable: bool | None  # the corrected Pade loop of these gains is stable
    rig: RigCheck | None  # None: the pole placement refuses (zeta, wn)

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["history"] = list(self.history)
        d["rig"] = self.rig.as_dict() if self.rig else None
        return d


@dataclass(frozen=True)
class Budget:
    """Bat budget and the rig tuning's episode. Defaults: the paper's 20 x 20, 10 s episodes."""

    population: int = 20
    generations: int = 20
    tuning_duration_s: float = 10.0
    seed: int = 0


def _pade_stable(judge: RigJudge, zeta: float, wn: float, delay_s: float) -> bool | None:
    try:
        gains = judge.controller_for(zeta, wn).gains
    except ConfigError:
        return None
    return pade_closed_loop(judge.model, gain_matrix(gains), delay_s, "corrected").plant_stable()


def _range(result: BatResult) -> float:
    values = [f for _, f in result.evaluated]
    return max(values) - min(values)


def _row(judge: RigJudge, source: Source, delay_s: float, computation_s: float, zeta: float,
         wn: float, fitness: float | None, history: tuple[float, ...],
         evaluated_range: float | None = None) -> TableRow:
    try:
        controller = judge.controller_for(zeta, wn)
    except ConfigError:
        check = None
    else:
        check = judge.check(controller, delay_s)
    return TableRow(source=source, delay_s=delay_s, computation_s=computation_s, zeta=zeta,
                    wn=wn, fitness=fitness, history=history, evaluated_range=evaluated_range,
                    pade_says_stable=_pade_stable(judge, zeta, wn, delay_s), rig=check)


def tune_rig_case(judge: RigJudge, delay_s: float, budget: Budget) -> TuningResult:
    """The bat algorithm on rig episodes with ``delay_s`` added on the command path."""
    spec = TuningSpec(delay_s=delay_s, population=budget.population,
                      generations=budget.generations, seed=budget.seed)
    template: EpisodeConfig = replace(judge.template, duration_s=budget.tuning_duration_s)
    return tune_on_rig(spec, VirtualEpisodeRunner(template, judge.plant))


def table_ii(judge: RigJudge, budget: Budget, *,
             on_row: Callable[[TableRow], None] | None = None
             ) -> tuple[list[TableRow], dict[float, TuningResult]]:
    """Every source's row for every delay of Table II, and the rig tunings by delay."""
    rows: list[TableRow] = []
    tunings: dict[float, TuningResult] = {}

    def add(row: TableRow) -> None:
        rows.append(row)
        if on_row is not None:
            on_row(row)

    for pub in PAPER_TABLE_II:
        d = pub.delay_s
        add(_row(judge, "published", d, pub.computation_s, pub.zeta, pub.wn, None, ()))
        for variant in ("printed", "corrected"):
            t = tune_paper(d, variant, model=judge.model, population=budget.population,
                           generations=budget.generations, seed=budget.seed)
            add(_row(judge, "pade-printed" if variant == "printed" else "pade-corrected", d,
                     t.computation_s, t.zeta, t.wn, t.fitness, t.result.history,
                     _range(t.result)))
        tuning = tunings[d] = tune_rig_case(judge, d, budget)
        add(_row(judge, "rig", d, tuning.wall_time_s, tuning.zeta, tuning.wn, tuning.fitness,
                 tuning.history, _range(tuning.bat)))
    return rows, tunings
