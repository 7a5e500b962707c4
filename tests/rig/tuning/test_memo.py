"""FitnessMemo: which repeats an earlier episode answers, and with what."""

from __future__ import annotations

import pytest

from rig.tuning.memo import FitnessMemo, looser

A, B = (0.5, 2.0), (1.0, 5.0)


def test_the_loosest_bound_is_none_then_the_largest() -> None:
    assert looser(1.0, 2.0) == 2.0
    assert looser(None, 2.0) is None and looser(2.0, None) is None


def test_each_unknown_candidate_runs_once_with_its_copies_loosest_bound() -> None:
    memo = FitnessMemo()
    assert memo.plan([(A, 0.2), (B, 0.1), (A, 0.3), (A, 0.25)]) == [(A, 0.3), (B, 0.1)]
    assert memo.plan([(A, 0.2), (A, None), (A, 0.3)]) == [(A, None)]


def test_an_exact_value_answers_every_bound() -> None:
    memo = FitnessMemo()
    memo.learn(A, (0.17, False))
    for bound in (None, 0.1, 0.17, 5.0):
        assert memo.known((A, bound)) == (0.17, False)
    assert memo.plan([(A, None), (A, 0.01)]) == []


def test_a_pruned_value_answers_only_the_bounds_below_it() -> None:
    memo = FitnessMemo()
    memo.learn(A, (0.4, True))  # stopped at ISE 0.4, past a bound below it
    assert memo.known((A, 0.39)) == (0.4, True)
    assert memo.known((A, 0.4)) is None  # the fitness may be exactly 0.4
    assert memo.known((A, 0.5)) is None and memo.known((A, None)) is None
    assert memo.plan([(A, 0.3), (A, 0.6)]) == [(A, 0.6)]


def test_what_tells_more_is_kept() -> None:
    memo = FitnessMemo()
    memo.learn(A, (0.4, True))
    memo.learn(A, (0.3, True))  # a lower lower bound tells less
    assert memo.known((A, 0.35)) == (0.4, True)
    memo.learn(A, (0.45, True))
    assert memo.known((A, 0.44)) == (0.45, True)
    memo.learn(A, (0.5, False))  # an exact value tells all
    memo.learn(A, (0.9, True))
    assert memo.known((A, None)) == (0.5, False)


def test_answers_count_the_jobs_without_an_episode_and_need_the_plan_run() -> None:
    memo = FitnessMemo()
    jobs = [(A, 0.2), (A, 0.3), (B, None)]
    planned = memo.plan(jobs)
    memo.learn(A, (0.35, True))
    memo.learn(B, (0.1, False))
    assert memo.answers(jobs, ran=len(planned)) == [(0.35, True), (0.35, True), (0.1, False)]
    assert memo.reused == 1
    with pytest.raises(RuntimeError, match="plan"):
        memo.answers([((0.1, 0.1), None)], ran=0)
