"""report.md for ``dip-rig paper``: the tables, the figures, and findings written from the
numbers just computed (every sentence is chosen by a comparison, none is fixed text about
what the outcome "should" be)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from cosim.studies.paper_results import PaperReport
from cosim.studies.table import DELAYS_S, PAPER_TABLE_II, TableRow
from rig.tuning.tuner import FALL_PENALTY

_SOURCE_NAMES = {"published": "paper, as published",
                 "pade-printed": "paper set-up, Pade as printed",
                 "pade-corrected": "paper set-up, Pade corrected", "rig": "rig, true delay"}


def _table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _ms(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e3:.2f}"


def on_rig(row: TableRow) -> str:
    c = row.rig
    if c is None:
        return "gains refused (pole on a pendulum pole)"
    if c.held:
        return "held"
    if c.fell:
        return f"fell at {c.fall_time_s:.2f} s"
    return "up, not settled"


def _table_ii(report: PaperReport) -> list[str]:
    head = ("source", "delay (s)", "computation (s)", "zeta", "wn (rad/s)", "fitness",
            "corrected Pade model", f"on the rig ({report.settings.check_duration_s:g} s)",
            "delay margin, total (ms)", "margin as added delay (ms)")
    rows = []
    for r in report.rows:
        fit = "-" if r.fitness is None else f"{r.fitness:.5g}"
        pade = {None: "-", True: "stable", False: "unstable"}[r.pade_says_stable]
        rows.append((_SOURCE_NAMES[r.source], f"{r.delay_s:g}", f"{r.computation_s:.2f}",
                     f"{r.zeta:.4f}", f"{r.wn:.4f}", fit, pade, on_rig(r),
                     _ms(r.rig.margin_total_s if r.rig else None),
                     _ms(r.rig.margin_added_s if r.rig else None)))
    return _table(head, rows)


def _uncontrolled_note(report: PaperReport, delay_s: float, fall_s: float | None) -> str:
    """Says so when a fall is the uncontrolled pendulum's: no torque had reached the drive."""
    free = report.free_fall_s
    if fall_s is None or free is None or abs(fall_s - free) > 0.01:
        return ""
    first = report.first_torque_s.get(delay_s, 0.0)
    torque = ("no non-zero torque command reached the drive before the fall (in the "
              "logged episode of its figures)" if first is None else
              f"the first non-zero torque reached the drive at {first:.2f} s")
    return (f" It falls when the pendulum with no control at all does ({free:.2f} s): "
            f"{torque}. The drive's CiA 402 enable handshake needs round trips through the "
            "delayed command path, so at this delay no control law, static or "
            "predictive, acts before the fall from this start.")


def table_findings(report: PaperReport) -> list[str]:
    """Where the rig and the paper part ways, from the table's numbers."""
    out = []
    base = report.base_loop_delay_s
    printed = [report.row("pade-printed", d) for d in DELAYS_S]
    same = len({(r.zeta, r.wn, r.fitness) for r in printed}) == 1
    if same:
        r = printed[0]
        out.append(f"The paper's set-up with the Pade state as printed gives the same tuning for "
                   f"all three delays (zeta {r.zeta:.4f}, wn {r.wn:.4f} rad/s, fitness "
                   f"{r.fitness:.5g}): its delay state feeds nothing, so the loop it tunes has "
                   "no delay in it.")
    else:
        out.append("The paper's set-up with the Pade state as printed gives different tunings "
                   "for the three delays: " + "; ".join(
                       f"{r.delay_s:g} s: zeta {r.zeta:.4f}, wn {r.wn:.4f}" for r in printed))
    for pub in PAPER_TABLE_II:
        r = report.row("published", pub.delay_s)
        total = pub.delay_s + base
        c = r.rig
        if c is None:
            continue
        verdict = ("holds the pendulum" if c.held else
                   f"does not hold the pendulum ({on_rig(r)})")
        fits = c.margin_total_s >= total
        out.append(f"Case {PAPER_TABLE_II.index(pub) + 1}, {pub.delay_s:g} s: the paper's "
                   f"zeta {pub.zeta:.4f}, wn {pub.wn:.4f} {verdict} on the rig with the true "
                   f"delay ({total * 1e3:.2f} ms of total loop delay). Its delay margin is "
                   f"{c.margin_total_s * 1e3:.2f} ms total ({c.margin_added_s * 1e3:.2f} ms "
                   f"added), {'above' if fits else 'below'} the loop's delay"
                   + ("." if fits else f", {total / c.margin_total_s:.1f} times short.")
                   + _uncontrolled_note(report, pub.delay_s, c.fall_time_s))
    for d in DELAYS_S:
        r = report.row("rig", d)
        n = len(r.history)
        if r.rig is not None and r.rig.held:
            out.append(f"With {d:g} s of true delay the bat algorithm on the rig finds gains "
                       f"that hold (zeta {r.zeta:.4f}, wn {r.wn:.4f}, episode ISE "
                       f"{r.fitness:.4g}).")
        elif r.fitness is not None and r.fitness >= FALL_PENALTY:
            flat = (" All its candidates scored exactly the same: the fitness cannot tell "
                    "them apart, so the reported (zeta, wn) is arbitrary."
                    if r.evaluated_range == 0 else "")
            out.append(f"With {d:g} s of true delay the bat algorithm on the rig finds no gains "
                       f"that hold: every candidate of its {n - 1} generations falls (best "
                       f"fitness {r.fitness:.5g}, a fall penalty), where the paper reports a "
                       f"stabilizing design.{flat}")
        else:
            out.append(f"With {d:g} s of true delay the rig tuning's best candidate "
                       f"({r.zeta:.4f}, {r.wn:.4f}) stays up during tuning but is "
                       f"'{on_rig(r)}' in the {report.settings.check_duration_s:g} s check.")
        corrected = report.row("pade-corrected", d)
        if corrected.pade_says_stable and corrected.rig is not None and not corrected.rig.held:
            out.append(f"The corrected Pade model calls its own {d:g} s tuning (zeta "
                       f"{corrected.zeta:.4f}, wn {corrected.wn:.4f}) stable; on the rig with "
                       f"the true delay it is '{on_rig(corrected)}'. A first-order Pade is not "
                       "the delay at these frequencies.")
        elif corrected.pade_says_stable is False:
            out.append(f"The corrected Pade model finds no stable tuning at {d:g} s either: its "
                       f"best (zeta {corrected.zeta:.4f}, wn {corrected.wn:.4f}) is unstable "
                       "in the model too.")
    margins = [r.rig.margin_total_s for r in report.rows if r.rig is not None]
    out.append(f"Every static gain in the table has a delay margin between {min(margins) * 1e3:.1f}"
               f" and {max(margins) * 1e3:.1f} ms of total loop delay, i.e. at most "
               f"{(max(margins) - base) * 1e3:.1f} ms added on this rig (its bus alone takes "
               f"{base * 1e3:.2f} ms).")
    paper_times = [p.computation_s for p in PAPER_TABLE_II]
    ours = [r.computation_s for r in report.rows if r.source == "pade-corrected"]
    rig = [r.computation_s for r in report.rows if r.source == "rig"]
    out.append(f"Computation time: the paper reports {min(paper_times):.2f}-{max(paper_times):.2f}"
               f" s; the same 20 x 20 budget here takes {min(ours):.2f}-{max(ours):.2f} s on the "
               f"linear Pade model and {min(rig):.1f}-{max(rig):.1f} s with every evaluation a "
               "rig episode." + _fall_note(report) if report.settings.budget.population == 20 and
               report.settings.budget.generations == 20 else
               f"Computation time (reduced budget {report.settings.budget.population} x "
               f"{report.settings.budget.generations}): {min(ours):.2f}-{max(ours):.2f} s on the "
               f"linear Pade model, {min(rig):.1f}-{max(rig):.1f} s on the rig; the paper's "
               f"{min(paper_times):.2f}-{max(paper_times):.2f} s are for 20 x 20.")
    return out


def _fall_note(report: PaperReport) -> str:
    """Whether the rig tunings whose episodes fall took less time than the one that holds."""
    rig = {r.delay_s: r for r in report.rows if r.source == "rig"}
    held = [r for r in rig.values() if r.rig is not None and r.rig.held]
    fell = [r for r in rig.values() if r not in held]
    if held and fell and max(r.computation_s for r in fell) < min(r.computation_s for r in held):
        return (" On the rig the delays whose candidates all fall tune faster "
                f"({', '.join(f'{r.delay_s:g} s: {r.computation_s:.1f} s' for r in fell)}): "
                "a falling episode ends at the fall.")
    return ""


def _baselines(report: PaperReport) -> list[str]:
    head = ("method", "runs", "mean best fitness", "spread (std)", "min", "max",
            "episodes per run", "wall per run (s)", "best (zeta, wn)")
    rows = []
    for s in report.baselines:
        best = min(s.runs, key=lambda r: r.best_fitness)
        where = "-" if best.zeta is None else f"({best.zeta:.4f}, {best.wn:.4f})"
        evals = sorted({r.evaluations for r in s.runs})
        wall = sum(r.wall_time_s for r in s.runs) / len(s.runs)
        rows.append((s.method, str(len(s.runs)), f"{s.mean:.5g}", f"{s.spread:.2g}",
                     f"{min(s.fitnesses):.5g}", f"{max(s.fitnesses):.5g}",
                     "/".join(map(str, evals)), f"{wall:.1f}", where))
    lines = _table(head, rows)
    by = {s.method: s for s in report.baselines}
    tuned = [s for s in report.baselines if s.method != "lqr"]
    ranked = sorted(tuned, key=lambda s: s.mean)
    lines.append("")
    lines.append(f"- Lowest mean: {ranked[0].method} ({ranked[0].mean:.5g}); highest: "
                 f"{ranked[-1].method} ({ranked[-1].mean:.5g}).")
    if "lqr" in by:
        lqr = by["lqr"].mean
        beat = [s.method for s in tuned if min(s.fitnesses) < lqr]
        lines.append(f"- The fixed LQR gains score {lqr:.5g} without any tuning; "
                     + (f"{', '.join(beat)} found a lower fitness in at least one run."
                        if beat else "no tuned run found a lower fitness."))
    if "bat" in by and "niapy-bat" in by:
        a, b = by["bat"], by["niapy-bat"]
        overlap = min(a.fitnesses) <= max(b.fitnesses) and min(b.fitnesses) <= max(a.fitnesses)
        rel = (a.mean - b.mean) / b.mean
        lines.append(f"- Ours against niapy's bat algorithm: {a.mean:.5g} +- {a.spread:.2g} vs "
                     f"{b.mean:.5g} +- {b.spread:.2g} (ours {abs(rel) * 100:.3g} % "
                     f"{'higher' if rel > 0 else 'lower'}); their ranges "
                     f"{'overlap' if overlap else 'do not overlap'}.")
    return lines


def _limits(report: PaperReport) -> list[str]:
    base = report.base_loop_delay_s
    head = ("controller", "start", "largest added delay held (ms)", "first added delay not held"
            " (ms)", "held, as total loop delay (ms)", "theory: delay margin, total (ms)",
            "theory, as added delay (ms)")
    rows = []
    for lim in report.limits:
        b = lim.bisection
        held = "none" if b.held_s is None else _ms(b.held_s) + ("+" if b.failed_s is None else "")
        theory = ("no finite limit (exact prediction)" if lim.theory_total_s is None
                  else _ms(lim.theory_total_s))
        theory_added = "-" if lim.theory_total_s is None else _ms(lim.theory_total_s - base)
        rows.append((lim.controller, lim.start, held, _ms(b.failed_s),
                     "-" if b.held_s is None else _ms(b.held_s + base), theory, theory_added))
    lines = _table(head, rows)
    lines.append("")
    for start in ("cart-offset", "tilt"):
        mine = [lim for lim in report.limits if lim.start == start]
        pred = next((lim for lim in mine if lim.controller == "predictor"), None)
        statics = [lim for lim in mine if lim.controller != "predictor"]
        best_static = max((lim.bisection.held_s or 0.0) for lim in statics)
        if pred is not None and pred.bisection.held_s is not None:
            ratio = (pred.bisection.held_s / best_static) if best_static > 0 else float("inf")
            lines.append(f"- From the {start} start the predictor holds up to "
                         f"{_ms(pred.bisection.held_s)} ms added, {ratio:.1f} times the best "
                         f"static controller ({_ms(best_static)} ms).")
        gaps = [abs(lim.bisection.held_s + base - lim.theory_total_s) for lim in statics
                if lim.bisection.held_s is not None and lim.bisection.failed_s is not None
                and lim.theory_total_s is not None]
        if gaps:
            worst = max(gaps)
            lines.append(f"- From the {start} start the static controllers' rig limits lie within"
                         f" {worst * 1e3:.2f} ms of their linear delay margins.")
    return lines


def _mismatch(report: PaperReport) -> list[str]:
    m = report.mismatch
    lines = [f"The predictor (LQR gains) at {m.added_delay_s:g} s added "
             f"({(m.added_delay_s + report.base_loop_delay_s) * 1e3:.2f} ms of total loop delay), "
             "assuming the delay wrong by the given fraction, from the cart-offset start:", ""]
    lines += _table(("assumed / true - 1", "held"),
                    [(f"{p.relative_error * 100:+.1f} %", "held" if p.held else "not held")
                     for p in m.points])
    lost = [p.relative_error for p in m.points if not p.held]
    lines.append("")
    lines.append(f"- Linear theory: the loop stays stable for errors from "
                 f"-{m.theory_under * 100:.2f} % to +{m.theory_over * 100:.2f} %.")
    if lost:
        smallest = min(abs(e) for e in lost)
        lines.append(f"- On the rig the smallest error tried that loses the pendulum is "
                     f"{smallest * 100:.1f} %.")
    else:
        lines.append("- On the rig every error tried still holds.")
    return lines


def write_markdown(report: PaperReport, path: Path) -> Path:
    s = report.settings
    b = s.budget
    figs = report.figures
    lines = ["# The paper's Table II, reproduced on the rig", ""]
    if s.quick:
        lines += ["**Quick run**: reduced budget and short tuning episodes; the numbers show the"
                  " pipeline works, not the paper's results.", ""]
    lines += [f"Bat budget {b.population} x {b.generations} (seed {b.seed}), tuning episodes "
              f"{b.tuning_duration_s:g} s, rig checks {s.check_duration_s:g} s from a 3 deg tilt "
              f"of both links; control period 5 ms; the rig's own loop delay (bus, no added "
              f"delay) measured at {report.base_loop_delay_s * 1e3:.3f} ms, so the true loop "
              "delay is the added delay plus that.", "", "## Table II, two ways", ""]
    lines += _table_ii(report)
    lines += ["", "Fitness: the paper set-up rows give the linear-model ISE, the rig rows the "
              "episode ISE (a value of 1000 or more is a fall penalty); the two scales are not "
              "comparable. 'corrected Pade model' says whether the linear model with the "
              "sign-corrected Pade state calls the row's gains stable.", "",
              "## What the rig shows where it differs from the paper", ""]
    lines += [f"- {f}" for f in table_findings(report)]
    lines += ["", "## Figures", "",
              "Each case's gains are the paper's published (zeta, wn). Solid: the rig with no "
              "added delay and with the true delay (a trace ends where the pendulum fell); "
              "dashed: what the paper's linear model with the corrected Pade state predicts "
              "for the same gains.", ""]
    for number in range(4, 13):
        if f"fig{number}" in figs:
            lines += [f"![Fig. {number}]({figs[f'fig{number}']})", ""]
    for name, title in (("convergence", "Convergence"), ("fig13", "Fig. 13")):
        if name in figs:
            lines += [f"![{title}]({figs[name]})", ""]
    lines += ["## Beyond the paper", "",
              f"### Other optimizers, same rig fitness and budget ({report.baseline_delay_s:g} s "
              f"delay, seeds 0-{s.seeds - 1})", ""]
    lines += _baselines(report)
    lines += ["", "### The largest true delay each controller holds", "",
              "Bisection over the added delay, 10 s episodes, held = not fallen and settled. "
              "'tilt': the paper's 3 deg start; 'cart-offset': upright at rest with the cart "
              "0.1 m off, so the drive's start-up handshake (three round trips through the "
              "delayed command path, with no torque) costs nothing. The predictor uses the LQR "
              "gains and knows the delay (added + the measured base).", ""]
    lines += _limits(report)
    lines += ["", "### A few per cent of delay error in the predictor", ""]
    lines += _mismatch(report)
    lines += ["", "## Timings (s)", ""]
    lines += _table(("step", "wall time (s)"),
                    [(k, f"{v:.1f}") for k, v in report.timings_s.items()])
    path.write_text("\n".join(lines) + "\n")
    return path
