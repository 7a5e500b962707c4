"""What the paper study is run with (its settings) and what it found (the report's data),
apart from the engine that computes it and the markdown that writes it up."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from cosim.studies.baselines import BaselineSummary
from cosim.studies.delay_limits import DelayLimit, MismatchStudy
from cosim.studies.table import Budget, TableRow


@dataclass(frozen=True)
class ReportSettings:
    budget: Budget = field(default_factory=Budget)
    seeds: int = 3  # baselines: seeds 0..seeds-1 per optimizer
    check_duration_s: float = 10.0  # every "held on the rig" episode
    static_resolution_s: float = 2.5e-4
    predictor_resolution_s: float = 2e-3
    mismatch_delay_s: float = 0.2
    mismatch_errors: tuple[float, ...] = (-0.05, -0.03, -0.02, -0.01, -0.005, 0.0, 0.005,
                                          0.01, 0.02, 0.03, 0.05)
    quick: bool = False

    @classmethod
    def quick_settings(cls, seeds: int = 2) -> ReportSettings:
        return cls(budget=Budget(population=6, generations=3, tuning_duration_s=4.0),
                   seeds=seeds, static_resolution_s=1e-3, predictor_resolution_s=2e-2,
                   mismatch_errors=(-0.05, 0.0, 0.05), quick=True)


@dataclass
class PaperReport:
    settings: ReportSettings
    base_loop_delay_s: float
    free_fall_s: float | None  # the tilt start with no control at all falls after this, s
    rows: list[TableRow]
    baseline_delay_s: float
    baselines: list[BaselineSummary]
    limits: list[DelayLimit]
    mismatch: MismatchStudy
    figures: dict[str, str] = field(default_factory=dict)  # name -> file name in the folder
    # per case delay: when the first non-zero torque reached the drive in its delayed episode
    first_torque_s: dict[float, float | None] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    def row(self, source: str, delay_s: float) -> TableRow:
        return next(r for r in self.rows if r.source == source and r.delay_s == delay_s)

    def as_dict(self) -> dict[str, Any]:
        s = self.settings
        return {"settings": {"budget": dict(s.budget.__dict__), "seeds": s.seeds,
                             "check_duration_s": s.check_duration_s, "quick": s.quick,
                             "mismatch_delay_s": s.mismatch_delay_s},
                "base_loop_delay_s": self.base_loop_delay_s, "free_fall_s": self.free_fall_s,
                "table_ii": [r.as_dict() for r in self.rows],
                "baseline_delay_s": self.baseline_delay_s,
                "baselines": [b.as_dict() for b in self.baselines],
                "delay_limits": [lim.as_dict() for lim in self.limits],
                "mismatch": self.mismatch.as_dict(), "figures": self.figures,
                "first_torque_s": {str(k): v for k, v in self.first_torque_s.items()},
                "timings_s": self.timings_s}
