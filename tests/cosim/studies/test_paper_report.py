"""``dip-rig paper``: the report pipeline, the paper set-up's delay (in)sensitivity, Table II's
long-delay rows on the rig, and the predictor controller on the bus.

References: scipy's ODE solver for the predictor's state prediction (an independent
integration of x' = A x + B u over the commands in flight), the frames in the episode log for
what the controller really sent, and
rig.control.delay_margin's exact analysis for the delay-free loop.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.studies.delay_limits import bisect_delay
from cosim.studies.paper_model import tune_paper
from cosim.studies.paper_results import PaperReport, ReportSettings
from cosim.studies.report import build_report
from cosim.studies.table import DELAYS_S, Budget
from cosim.virtual.episode import EpisodeConfig, run_episode
from rig.canopen.protocol import CobId, Scaling, decode_rpdo1
from rig.cli.main import parse_args
from rig.control.delay_margin import spectral_radius
from rig.control.design import lqr_gains
from rig.control.linear_model import LinearModel
from rig.control.predictor import PredictorControllerNode, prediction
from rig.control.predictor_margin import mismatch_tolerance, predictor_spectral_radius
from rig.logs.reader import read_frames, read_topic
from rig.rig_config import ControllerConfig, RigConfig

BASE_LOOP_S = 0.00119  # the rig's own loop delay at 500 kbit/s, measured (rig_eval)
PERIOD_S = 0.005
TINY = ReportSettings(budget=Budget(population=4, generations=1, tuning_duration_s=2.0),
                      seeds=1, static_resolution_s=4e-3, predictor_resolution_s=0.1,
                      mismatch_errors=(0.0,), quick=True)


@pytest.fixture(scope="module")
def model() -> LinearModel:
    return LinearModel.upright()


@pytest.fixture(scope="module")
def lqr(model: LinearModel) -> ControllerConfig:
    return ControllerConfig(gains=tuple(lqr_gains(model).as_list()))


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[PaperReport, Path]:
    out = tmp_path_factory.mktemp("paper")
    return build_report(TINY, out), out


# ---- the report ---------------------------------------------------------------------------


def test_the_quick_report_writes_the_table_figures_and_markdown(
        report: tuple[PaperReport, Path]) -> None:
    rep, out = report
    data = json.loads((out / "report.json").read_text())
    rows = data["table_ii"]
    assert {(r["source"], r["delay_s"]) for r in rows} == {
        (s, d) for s in ("published", "pade-printed", "pade-corrected", "rig") for d in DELAYS_S}
    assert data["base_loop_delay_s"] == pytest.approx(BASE_LOOP_S, abs=5e-5)
    md = (out / "report.md").read_text()
    expected = {f"fig{n}" for n in range(4, 13)} | {"convergence", "fig13"}
    assert set(rep.figures) == expected
    for name in rep.figures.values():
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"]({name})" in md
    assert "| paper, as published | 0.2 |" in md
    # the figures' rig traces come from MCAP logs that were really written
    assert len(list((out / "logs").glob("case*-*.mcap"))) == 6
    assert {b["method"] for b in data["baselines"]} == {"bat", "niapy-bat",
                                                        "differential-evolution", "lqr"}


def test_the_long_delay_rows_are_not_held_on_the_rig(report: tuple[PaperReport, Path]) -> None:
    rep, _ = report
    for d in (0.2, 2.0):
        for source in ("published", "rig", "pade-corrected"):
            check = rep.row(source, d).rig
            assert check is not None and not check.held and check.fell, (source, d)
            assert check.margin_total_s < d  # the theory agrees: far beyond the margin
    # while the paper's own 20 ms design does hold: the check can tell them apart
    first = rep.row("published", 0.02).rig
    assert first is not None and first.held and first.margin_total_s > 0.02 + BASE_LOOP_S
    # from the 3 deg tilt the long delays fall as the uncontrolled pendulum does: no torque
    # command reaches the drive before the fall
    assert rep.free_fall_s is not None
    for d in (0.2, 2.0):
        fall = rep.row("published", d).rig
        assert fall is not None and fall.fall_time_s == pytest.approx(rep.free_fall_s, abs=0.01)
        assert rep.first_torque_s[d] is None
    assert rep.first_torque_s[0.02] is not None and rep.first_torque_s[0.02] < 0.2
    md_rows = [line for line in (report[1] / "report.md").read_text().splitlines()
               if line.startswith("| paper, as published | 2 |")]
    assert len(md_rows) == 1 and "fell at" in md_rows[0]


def test_the_printed_pade_model_gives_the_same_tuning_for_every_delay() -> None:
    printed = [tune_paper(d, "printed", population=6, generations=3, seed=2) for d in DELAYS_S]
    corrected = [tune_paper(d, "corrected", population=6, generations=3, seed=2)
                 for d in DELAYS_S]
    first = printed[0]
    for t in printed[1:]:
        assert (t.zeta, t.wn, t.fitness) == (first.zeta, first.wn, first.fitness)
        assert t.result.history == first.result.history
    # the corrected model does see the delay: not all three the same
    assert len({(t.zeta, t.wn, t.fitness) for t in corrected}) == 3


def test_cli_parses_the_paper_command() -> None:
    args = parse_args(["paper", "--quick", "--seeds", "2", "--out", "x", "--json"])
    assert (args.command, args.quick, args.seeds, args.out, args.json) == (
        "paper", True, 2, Path("x"), True)


def test_bisection_finds_the_edge_of_a_known_predicate() -> None:
    b = bisect_delay(lambda d: d <= 0.0314, 0.1, 1e-4)
    assert b.held_s is not None and b.failed_s is not None
    assert b.held_s <= 0.0314 < b.failed_s and b.failed_s - b.held_s <= 1e-4
    assert bisect_delay(lambda d: False, 0.1, 1e-3).held_s is None
    assert bisect_delay(lambda d: True, 0.1, 1e-3).failed_s is None


# ---- the predictor ------------------------------------------------------------------------


def _predict_by_ode(model: LinearModel, x: np.ndarray, in_flight: list[float], delay_s: float,
                    period_s: float) -> np.ndarray:
    """x(t + delay) integrated by scipy, in_flight = [u[n-1], u[n-2], ...] (N)."""
    k = int(delay_s // period_s)
    r = delay_s - k * period_s
    segments = [(r, in_flight[k])] + [(period_s, in_flight[k - 1 - i]) for i in range(k)]
    for length, u in segments:
        if length <= 0:
            continue
        sol = solve_ivp(lambda _t, s, u=u: model.A @ s + model.B[:, 0] * u, (0.0, length), x,
                        rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
    return x


def test_prediction_matches_an_ode_integration(model: LinearModel) -> None:
    rng = np.random.default_rng(7)
    for delay in (0.0031, 0.02119, 0.10119, 0.2):
        p = prediction(model, PERIOD_S, delay)
        x = rng.normal(0, 0.01, 6)
        u = rng.normal(0, 5.0, p.depth)
        ref = _predict_by_ode(model, x, list(u), delay, PERIOD_S)
        np.testing.assert_allclose(p(x, u), ref, rtol=1e-7, atol=1e-10)


def test_exact_prediction_gives_the_delay_free_loop(model: LinearModel) -> None:
    K = lqr_gains(model).K
    free = spectral_radius(model, K, PERIOD_S, 0.0)
    for delay in (0.02119, 0.20119):
        assert predictor_spectral_radius(model, K, PERIOD_S, delay, delay) == \
            pytest.approx(free, abs=1e-9)
    under, over = mismatch_tolerance(model, K, PERIOD_S, 0.20119, resolution=1e-3)
    assert 0.002 < under < 0.03 and 0.002 < over < 0.03  # docs/PHYSICS.md: a few per cent breaks it


def _offset_start(lqr: ControllerConfig, added_s: float) -> EpisodeConfig:
    return EpisodeConfig(controller=lqr, rig=RigConfig().with_delay(command_s=added_s),
                         theta1_deg=0.0, theta2_deg=0.0, x0_m=0.1)


def test_the_predictor_is_the_controller_on_the_bus(model: LinearModel, lqr: ControllerConfig,
                                                    tmp_path: Path) -> None:
    added = 0.1
    loop = added + BASE_LOOP_S
    cfg = _offset_start(lqr, added)
    log = tmp_path / "predictor.mcap"
    result = run_episode(cfg, log_path=log,
                         controller_node=PredictorControllerNode(cfg.rig, lqr, loop_delay_s=loop))
    assert result.stabilized, result.as_dict()
    scaling = Scaling()
    sent = [decode_rpdo1(tf.frame.data)[1] for tf in read_frames(log)
            if tf.frame.can_id == int(CobId.DRIVE_RPDO1) and tf.sender == "controller"]
    measured = [np.array([m[k] for k in ("x", "theta1", "theta2", "dx", "dtheta1", "dtheta2")])
                for _, m in read_topic(log, "/controller/measured")]
    # frames are logged on delivery: the commands of the last delay are still in flight
    assert len(measured) == result.controller["commands"] > 1900
    assert len(sent) == len(measured) - round(added / PERIOD_S)
    forces = [scaling.torque_permille_to_force(t) for t in sent]
    K = np.asarray(lqr.gains)
    depth = int(loop // PERIOD_S) + 1
    static_differs = 0
    # every 29th command (66): with every 97th (20), the static law differed in 10 or 11,
    # so a change in the last bits of the plant could tip the count; here in 43 of 66
    checked = range(depth + 50, len(sent), 29)
    for n in checked:
        in_flight = forces[n - depth:n][::-1]  # u[n-1], u[n-2], ...
        x_pred = _predict_by_ode(model, measured[n], in_flight, loop, PERIOD_S)
        expected = scaling.force_to_torque_permille(float(-K @ x_pred))
        assert abs(sent[n] - expected) <= 1, n  # the frame carries -K x_pred
        static = scaling.force_to_torque_permille(float(-K @ measured[n]))
        static_differs += abs(static - sent[n]) > 1
    assert static_differs > len(checked) // 2  # and not the static law's -K x


def test_the_predictor_holds_beyond_the_static_margin_but_not_a_wrong_delay(
        lqr: ControllerConfig) -> None:
    for added in (0.1, 0.2):
        cfg = _offset_start(lqr, added)
        loop = added + BASE_LOOP_S
        held = run_episode(cfg, controller_node=PredictorControllerNode(cfg.rig, lqr,
                                                                         loop_delay_s=loop))
        assert held.stabilized, (added, held.as_dict())
        assert not run_episode(cfg).stabilized  # the static LQR, same delay: margin ~31 ms
    cfg = _offset_start(lqr, 0.2)
    for error in (-0.05, 0.05):
        node = PredictorControllerNode(cfg.rig, lqr, loop_delay_s=(0.2 + BASE_LOOP_S)
                                       * (1 + error))
        assert not run_episode(cfg, controller_node=node).stabilized, error


def test_the_predictor_needs_the_same_rig_as_the_episode(lqr: ControllerConfig) -> None:
    from rig.errors import ConfigError

    cfg = _offset_start(lqr, 0.02)
    node = PredictorControllerNode(replace(cfg.rig, command_delay_ns=0), lqr, loop_delay_s=0.02)
    with pytest.raises(ConfigError):
        run_episode(cfg, controller_node=node)
