"""The bat tuner with rig episodes as fitness, on every kind of executor."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from cosim.virtual.episode import EpisodeConfig, EpisodeResult, run_episode
from cosim.virtual.episode_runner import VirtualEpisodeRunner
from rig.logs.reader import read_frames
from rig.rig_config import ControllerConfig
from rig.tuning.executors import make_executor
from rig.tuning.tuner import FALL_PENALTY, TuningSpec, controller_for, tune_on_rig

TEMPLATE = EpisodeConfig(controller=ControllerConfig(gains=(0.0,) * 6), duration_s=4.0)
RUNNER = VirtualEpisodeRunner(TEMPLATE)
SMALL = TuningSpec(delay_s=0.02, population=6, generations=3, seed=3)


def test_tuned_controller_holds_three_degrees_with_twenty_ms_of_true_delay() -> None:
    result = tune_on_rig(SMALL, RUNNER)
    assert result.found and result.fitness < 1.0
    assert result.evaluations == 6 * 4
    assert list(result.history) == sorted(result.history, reverse=True)  # never gets worse
    # the tuned gains on a full 10 s episode with the same true delay
    check = replace(TEMPLATE, duration_s=10.0, controller=controller_for(
        TEMPLATE.params, 100.0, result.zeta, result.wn),
        rig=TEMPLATE.rig.with_delay(command_s=0.02))
    episode = run_episode(check)
    assert episode.stabilized, episode.as_dict()


def test_a_delay_no_static_gain_survives_is_reported_as_not_found() -> None:
    result = tune_on_rig(replace(SMALL, delay_s=0.2), RUNNER)
    assert not result.found
    assert result.fitness >= FALL_PENALTY
    assert result.best_episode["fell"]


@pytest.fixture(scope="module")
def dask_address() -> Iterator[str]:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster.scheduler_address.removeprefix("tcp://")


@pytest.mark.parametrize("kind", ["auto", "process:2", "dask"])
def test_every_executor_gives_the_same_tuning(kind: str, request: pytest.FixtureRequest
                                              ) -> None:
    spec = replace(SMALL, population=4, generations=2)
    template = VirtualEpisodeRunner(replace(TEMPLATE, duration_s=1.5))
    plain = tune_on_rig(spec, template, prune=False)  # serial, every episode to its end
    reference = tune_on_rig(spec, template)  # serial, pruned
    # only the dask case needs (and starts) the local cluster
    address = f"dask://{request.getfixturevalue('dask_address')}" if kind == "dask" else kind
    executor, release = make_executor(address)
    try:
        other = tune_on_rig(spec, template, executor=executor)
    finally:
        release()
    assert [(tuple(x), f) for x, f in other.bat.evaluated] == \
        [(tuple(x), f) for x, f in reference.bat.evaluated]
    assert other.bat.pruned == reference.bat.pruned
    for result in (other, reference):
        assert (result.zeta, result.wn, result.fitness, result.history) == \
            (plain.zeta, plain.wn, plain.fitness, plain.history)


def test_pruned_tuning_is_the_unpruned_tuning() -> None:
    spec = replace(SMALL, population=8, generations=4)
    plain = tune_on_rig(spec, RUNNER, prune=False)
    pruned = tune_on_rig(spec, RUNNER)
    assert pruned.pruned > 0 and plain.pruned == 0
    assert (pruned.zeta, pruned.wn, pruned.fitness, pruned.history, pruned.gains) == \
        (plain.zeta, plain.wn, plain.fitness, plain.history, plain.gains)
    assert pruned.best_episode == {**plain.best_episode,
                                   "wall_time_s": pruned.best_episode["wall_time_s"],
                                   "real_time_factor": pruned.best_episode["real_time_factor"]}
    cut = set(pruned.bat.pruned)
    for i, ((xa, fa), (xb, fb)) in enumerate(zip(pruned.bat.evaluated, plain.bat.evaluated,
                                                  strict=True)):
        assert xa.tobytes() == xb.tobytes()  # so every acceptance was the same
        assert (fa < fb or fa == fb == FALL_PENALTY) if i in cut else fa == fb


class _CountedRunner:
    """The rig's runner, its episodes counted, saying it is deterministic or not."""

    def __init__(self, inner: VirtualEpisodeRunner, deterministic: bool) -> None:
        self.inner, self.deterministic, self.runs = inner, deterministic, 0
        self.params, self.max_force_n = inner.params, inner.max_force_n
        self.duration_s = inner.duration_s

    def run(self, *args: Any, **kwargs: Any) -> EpisodeResult:
        self.runs += 1
        return self.inner.run(*args, **kwargs)


def test_a_repeated_candidate_is_answered_by_its_earlier_episode() -> None:
    # seed 1: 5 repeated candidates; one of them has only a pruned earlier answer, below the
    # looser bound it has now, so its episode runs again (not every repeat is reused)
    spec = replace(SMALL, population=10, generations=4, seed=1)
    every = _CountedRunner(RUNNER, deterministic=True)
    plain = tune_on_rig(spec, every, reuse=False)
    assert every.runs == plain.evaluations + 1 and plain.reused == 0  # + the best's episode
    once = _CountedRunner(RUNNER, deterministic=True)
    reusing = tune_on_rig(spec, once)
    repeats = len(reusing.bat.evaluated) - len({x.tobytes() for x, _ in reusing.bat.evaluated})
    # (an earlier pruned answer does not do for a looser bound: that repeat runs again)
    assert 0 < reusing.reused < repeats
    assert once.runs == reusing.episodes + 1 == reusing.evaluations - reusing.reused + 1
    assert (reusing.zeta, reusing.wn, reusing.fitness, reusing.history, reusing.gains) == \
        (plain.zeta, plain.wn, plain.fitness, plain.history, plain.gains)
    cut = set(reusing.bat.pruned) | set(plain.bat.pruned)
    for i, ((xa, fa), (xb, fb)) in enumerate(zip(reusing.bat.evaluated, plain.bat.evaluated,
                                                  strict=True)):
        assert xa.tobytes() == xb.tobytes()
        assert i in cut or fa == fb


def test_a_runner_that_is_not_deterministic_runs_every_evaluation() -> None:
    spec = replace(SMALL, population=8, generations=4)
    hardware_like = _CountedRunner(RUNNER, deterministic=False)
    result = tune_on_rig(spec, hardware_like)
    assert result.reused == 0 and hardware_like.runs == result.evaluations + 1


def _without_times(episode: dict[str, Any]) -> dict[str, Any]:
    return {**episode, "wall_time_s": None, "real_time_factor": None, "log_path": None}


@pytest.mark.parametrize(("seed", "early"), [(7, True), (0, False)],
                         ids=["best-kept", "best-moved"])
def test_on_a_pool_the_best_episode_runs_during_the_last_generation(
        seed: int, early: bool, tmp_path: Path) -> None:
    # seed 7: the last generation leaves the best where it was, seed 0 moves it (its early
    # episode, for the best before, is run again for the new one)
    spec = replace(SMALL, population=4, generations=2, seed=seed)
    runner = VirtualEpisodeRunner(replace(TEMPLATE, duration_s=1.5))
    inline = tune_on_rig(spec, runner, best_log=tmp_path / "inline.mcap")
    executor, release = make_executor("process:2")
    try:
        pooled = tune_on_rig(spec, runner, executor=executor, best_log=tmp_path / "pool.mcap")
    finally:
        release()
    assert not inline.final_run_early and pooled.final_run_early is early
    assert (pooled.zeta, pooled.wn, pooled.fitness, pooled.history) == \
        (inline.zeta, inline.wn, inline.fitness, inline.history)
    assert pooled.best_episode["log_path"] == str(tmp_path / "pool.mcap")
    assert _without_times(pooled.best_episode) == _without_times(inline.best_episode)
    frames = [list(read_frames(tmp_path / f"{name}.mcap")) for name in ("inline", "pool")]
    assert len(frames[0]) > 1000 and frames[0] == frames[1]  # the best's log, every frame


def test_a_tuning_stopped_in_its_last_generation_leaves_no_best_log(tmp_path: Path) -> None:
    spec = replace(SMALL, population=4, generations=2, seed=7)
    runner = VirtualEpisodeRunner(replace(TEMPLATE, duration_s=1.5))

    def interrupt(t: int, best: float, x: Any) -> None:
        if t == spec.generations:  # the early episode of the best is under way or done
            raise KeyboardInterrupt

    executor, release = make_executor("process:2")
    try:
        with pytest.raises(KeyboardInterrupt):
            tune_on_rig(spec, runner, executor=executor, on_generation=interrupt,
                        best_log=tmp_path / "best.mcap")
    finally:
        release()
    assert not (tmp_path / "best.mcap").exists()
