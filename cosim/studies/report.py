"""``dip-rig paper``'s engine: Table II both ways, the baselines, the delay limits, the
figures, and report.md / report.json under one output folder.

Order of work (each step's numbers feed the next): measure the rig's own loop delay -> Table
II (paper set-up and rig tunings, every row checked on the rig) -> baselines at the first
case's delay -> largest held delay per controller and the predictor's delay-mismatch study ->
figures from logged episodes -> report. ``ReportSettings.quick()`` is the same pipeline on a
small budget with short tuning episodes (for tests and demos); the rig checks keep their full
length, so "held" means the same in both.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from cosim.plant.fmu_plant import Plant
from cosim.studies.baselines import bat_run_of, run_baselines
from cosim.studies.delay_limits import delay_limits, mismatch_study
from cosim.studies.figures import (
    CasePoint,
    CaseTraces,
    case_3d_figure,
    case_figures,
    convergence_figure,
    pade_trace,
    trace_from_log,
)
from cosim.studies.paper_results import PaperReport, ReportSettings
from cosim.studies.rig_eval import (
    RigJudge,
    first_torque_s,
    gain_matrix,
    lqr_controller,
    measure_base_loop_delay,
)
from cosim.studies.table import PAPER_TABLE_II, table_ii
from cosim.virtual.episode import EpisodeConfig
from rig.rig_config import ControllerConfig

Progress = Callable[[str], None]


def _figures(report: PaperReport, judge: RigJudge, out: Path) -> None:
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    cases = []
    for i, pub in enumerate(PAPER_TABLE_II, start=1):
        controller = judge.controller_for(pub.zeta, pub.wn)
        traces = []
        for added, label in ((0.0, "rig, no added delay"),
                             (pub.delay_s, f"rig, true delay {pub.delay_s:g} s")):
            path = logs / f"case{i}-{'delay' if added else 'nodelay'}.mcap"
            judge.episode(controller, added, log_path=path)
            traces.append(trace_from_log(path, label))
            if added:
                report.first_torque_s[pub.delay_s] = first_torque_s(path)
        traces.append(pade_trace(judge.model, gain_matrix(controller.gains), pub.delay_s,
                                 judge.template.initial_state(), judge.template.duration_s,
                                 f"paper's model, corrected Pade {pub.delay_s:g} s"))
        cases.append(CaseTraces(pub.delay_s, pub.zeta, pub.wn, tuple(traces)))
    for number, path in case_figures(cases, out).items():
        report.figures[f"fig{number}"] = path.name
    histories: dict[tuple[str, float], Sequence[float]] = {
        (r.source, r.delay_s): r.history for r in report.rows if r.history}
    report.figures["convergence"] = convergence_figure(histories, out / "convergence.png").name
    points = [CasePoint(r.source, r.delay_s, r.computation_s, r.zeta, r.wn)
              for r in report.rows if r.source in ("published", "pade-corrected", "rig")]
    report.figures["fig13"] = case_3d_figure(points, out / "fig13_cases_3d.png").name


def _seconds(value: float | None) -> str:
    """A time for a progress line: 6 significant digits, not 0.42200000000000004."""
    return "none" if value is None else f"{value:.6g} s"


def build_report(settings: ReportSettings, out: Path, *,
                 progress: Progress | None = None) -> PaperReport:
    """Run everything and write report.md, report.json, the PNGs and the episode logs."""
    from cosim.studies.markdown import write_markdown

    say = progress or (lambda _msg: None)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = now - clock
        clock = now

    template = EpisodeConfig(controller=ControllerConfig(gains=(0.0,) * 6),
                             duration_s=settings.check_duration_s)
    with Plant(step_ns=template.sim.plant_step_ns) as plant:
        base = measure_base_loop_delay(template, plant)
        judge = RigJudge(template, plant, base)
        free_fall = judge.free_fall_time_s()
        say(f"base loop delay of the rig: {base * 1e3:.3f} ms; uncontrolled fall after "
            f"{_seconds(free_fall)}")
        rows, tunings = table_ii(judge, settings.budget, on_row=lambda r: say(
            f"Table II {r.source} {r.delay_s:g} s: zeta {r.zeta:.4f} wn {r.wn:.4f} "
            f"({r.computation_s:.2f} s)"))
        lap("table_ii")
        b = settings.budget
        first = PAPER_TABLE_II[0].delay_s
        tuning_template = replace(template, duration_s=b.tuning_duration_s)
        reuse = {("bat", b.seed): bat_run_of(tunings[first], b.seed)}
        baselines = run_baselines(tuning_template, first, settings.seeds,
                                  population=b.population, generations=b.generations,
                                  reuse=reuse, on_run=lambda r: say(
                                      f"baseline {r.method} seed {r.seed}: {r.best_fitness:.5g}"))
        lap("baselines")
        lqr = lqr_controller(template)
        statics = {f"bat-tuned on the rig ({first:g} s)":
                   judge.controller_for(tunings[first].zeta, tunings[first].wn),
                   "paper's Table II case 1": judge.controller_for(
                       PAPER_TABLE_II[0].zeta, PAPER_TABLE_II[0].wn),
                   "LQR": lqr}
        limits = delay_limits(judge, statics, lqr,
                              static_resolution_s=settings.static_resolution_s,
                              predictor_resolution_s=settings.predictor_resolution_s,
                              on_limit=lambda lim: say(
                                  f"delay limit {lim.controller} ({lim.start}): "
                                  f"{_seconds(lim.bisection.held_s)}"))
        mismatch = mismatch_study(judge, lqr, settings.mismatch_delay_s,
                                  settings.mismatch_errors)
        lap("delay_limits")
        report = PaperReport(settings, base, free_fall, rows, first, baselines, limits, mismatch,
                             timings_s=timings)
        _figures(report, judge, out)
        lap("figures")
    write_markdown(report, out / "report.md")
    (out / "report.json").write_text(json.dumps(report.as_dict(), indent=2))
    lap("report")
    return report
