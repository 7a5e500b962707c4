"""The report's figures as PNGs: the paper's Figs. 4-12 (cart, lower and upper link against
time, with and without delay, per case), the convergence curves, and Fig. 13's 3-D case plot.

Rig traces are read back from the episodes' MCAP logs (``/plant/state``, the FMU's true
state on the 1 ms plant grid). Beside them, dashed, what the paper's set-up predicts for the
same gains: the linear model with the sign-corrected first-order Pade state, simulated
exactly (matrix exponential on a fixed grid) until a link passes the fall angle.
matplotlib is imported only here, with the Agg backend (no display needed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from cosim.studies.paper_model import pade_closed_loop
from rig.control.linear_model import LinearModel
from rig.logs.reader import read_topic
from rig.logs.writer import TOPIC_STATE
from rig.plant_state import STATE_NAMES

Array = NDArray[np.float64]
SIGNALS = {"x": ("cart position", "m", 1.0), "theta1": ("lower pendulum position", "deg",
                                                         180 / math.pi),
           "theta2": ("upper pendulum position", "deg", 180 / math.pi)}
# The paper's figure numbers: case index (0, 1, 2 = 0.02, 0.2, 2.0 s) and signal
PAPER_FIGURES: dict[int, tuple[int, str]] = {
    4: (0, "x"), 5: (0, "theta1"), 6: (0, "theta2"), 7: (1, "x"), 8: (1, "theta1"),
    9: (1, "theta2"), 10: (2, "theta2"), 11: (2, "theta1"), 12: (2, "x")}


@dataclass(frozen=True)
class Trace:
    """A time series: t (s) and one column per state of STATE_NAMES (SI units)."""

    label: str
    t: Array
    states: Array  # len(t) x 6

    def signal(self, name: str) -> Array:
        return np.asarray(self.states[:, STATE_NAMES.index(name)])


def trace_from_log(path: Path, label: str) -> Trace:
    t, rows = [], []
    for t_ns, msg in read_topic(path, TOPIC_STATE):
        t.append(t_ns * 1e-9)
        rows.append([float(msg[f]) for f in STATE_NAMES])
    return Trace(label, np.asarray(t), np.asarray(rows).reshape(-1, len(STATE_NAMES)))


def pade_trace(model: LinearModel, K: Array, delay_s: float, x0: Sequence[float],
               duration_s: float, label: str, *, dt: float = 0.005,
               fall_angle_rad: float = math.radians(30.0)) -> Trace:
    """The corrected-Pade linear closed loop from x0 (Pade state at rest), cut at a fall."""
    loop = pade_closed_loop(model, K, delay_s, "corrected")
    step = expm(loop.A_cl * dt)
    z = np.append(np.asarray(x0, dtype=np.float64), 0.0)
    t, rows = [0.0], [z[:6].copy()]
    for n in range(1, round(duration_s / dt) + 1):
        z = step @ z
        t.append(n * dt)
        rows.append(z[:6].copy())
        if max(abs(z[1]), abs(z[2])) > fall_angle_rad or not np.all(np.isfinite(z)):
            break
    return Trace(label, np.asarray(t), np.asarray(rows))


@dataclass(frozen=True)
class CaseTraces:
    """One case of Table II: its delay, the gains' (zeta, wn), and the traces to overlay."""

    delay_s: float
    zeta: float
    wn: float
    traces: tuple[Trace, ...]


def _pyplot() -> Any:  # matplotlib.pyplot
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_STYLES = ("-", "-", "--", ":")


def case_figures(cases: Sequence[CaseTraces], out_dir: Path) -> dict[int, Path]:
    """Figs. 4-12, one PNG per (case, signal), numbered as the paper numbers them."""
    plt = _pyplot()
    paths = {}
    for number, (case_index, name) in PAPER_FIGURES.items():
        if case_index >= len(cases):
            continue
        case = cases[case_index]
        title, unit, scale = SIGNALS[name]
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for style, trace in zip(_STYLES, case.traces, strict=False):
            ax.plot(trace.t, trace.signal(name) * scale, style, lw=1.3, label=trace.label)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{name} ({unit})")
        ax.set_title(f"Fig. {number}: {title}, case {case_index + 1} (delay {case.delay_s:g} s,"
                     f" zeta {case.zeta:.4f}, wn {case.wn:.4f} rad/s)", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"fig{number:02d}_case{case_index + 1}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths[number] = path
    return paths


def spans_decades(values: Sequence[float]) -> bool:
    """Whether positive ``values`` span more than a decade: then a log axis shows them all."""
    finite = [v for v in values if np.isfinite(v)]
    return bool(finite) and min(finite) > 0 and max(finite) / min(finite) > 10


def convergence_figure(histories: Mapping[tuple[str, float], Sequence[float]],
                       path: Path) -> Path:
    """Best fitness per generation, keyed by (tuning, delay s): one panel per delay (rows)
    and per fitness (columns: the paper's linear-model fitness, the rig's), each scaled to
    its own curves, since the fitnesses differ by decades (a rig fall scores >= 1000)."""
    plt = _pyplot()
    delays = sorted({d for _, d in histories})
    fig, axes = plt.subplots(len(delays), 2, figsize=(9, 2.4 * len(delays)), squeeze=False)
    for row, delay in enumerate(delays):
        for col, rig in enumerate((False, True)):
            ax = axes[row][col]
            values: list[float] = []
            for (label, d), h in histories.items():
                if d == delay and (label == "rig") == rig:
                    ax.plot(range(len(h)), h, "o-", ms=3, lw=1.2, label=label)
                    values.extend(h)
            kind = "rig episode ISE" if rig else "linear-model ISE"
            ax.set_title(f"delay {delay:g} s: {kind}", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            if spans_decades(values):
                ax.set_yscale("log")  # a fall (>= 1000) and a held run (< 1) on one panel
            else:
                ax.ticklabel_format(axis="y", useOffset=False)
            if row == len(delays) - 1:
                ax.set_xlabel("generation (0 = initial population)")
            if col == 0:
                ax.set_ylabel("best fitness so far")
    fig.suptitle("Bat algorithm convergence", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class CasePoint:
    """Fig. 13's data for one (source, delay): delay and computation time (s), zeta, wn."""

    source: str
    delay_s: float
    computation_s: float
    zeta: float
    wn: float


def case_3d_figure(points: Sequence[CasePoint], path: Path) -> Path:
    """Fig. 13: delay (log axis) and computation time against zeta (left) and wn (right):
    one quantity per axis, per source."""
    plt = _pyplot()
    fig = plt.figure(figsize=(11, 5.0))
    sources = sorted({p.source for p in points}, key=[p.source for p in points].index)
    delays = sorted({p.delay_s for p in points})
    for k, (name, label, marker) in enumerate((("zeta", "damping factor zeta", "o-"),
                                               ("wn", "natural frequency wn (rad/s)", "^--"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        for i, source in enumerate(sources):
            pts = [p for p in points if p.source == source]
            ax.plot(np.log10([p.delay_s for p in pts]), [p.computation_s for p in pts],
                    [getattr(p, name) for p in pts], marker, color=f"C{i}", label=source)
        ax.set_xticks(np.log10(delays))
        ax.set_xticklabels([f"{d:g}" for d in delays])
        ax.set_xlabel("time delay (s)")
        ax.set_ylabel("computation time (s)")
        ax.set_zlabel(label)
        ax.set_title(f"Fig. 13: {label}", fontsize=10)
        ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
