"""What a deterministic rig already said of a candidate, so that a repeat is not run again.

The bat's flights end on the bounds of the search box often (rig.tuning.bat): in a 20 x 20
tuning about one evaluation in five is a candidate, bit for bit, that an earlier one was
(the corner (0.01, 5.0) alone 34 times). An episode runner that is deterministic (the
virtual-time rig: every source of noise seeded by its configuration) gives such a candidate
the same episode, so its fitness is known; a runner on hardware is not, and runs every
evaluation (``EpisodeRunner.deterministic``).

An answer is ``(value, pruned)`` as ``bounded_episode_fitness`` gives it: an exact value
answers any bound; a pruned one, a lower bound L found with a bound B < L, answers every
bound b < L (the candidate's fitness is above b too), and a looser bound needs the episode.

Call sequence: ``plan(jobs)`` (the candidates that need an episode, each once, with the
loosest bound of its copies) -> ``learn`` each of their answers -> ``answer`` every job.
"""

from __future__ import annotations

Candidate = tuple[float, float]
Answer = tuple[float, bool]  # (fitness, or a lower bound of it when pruned; pruned)
Job = tuple[Candidate, float | None]  # a candidate and its bound (None: none)


def looser(a: float | None, b: float | None) -> float | None:
    """The looser of two bounds (None, no bound, is the loosest)."""
    return None if a is None or b is None else max(a, b)


class FitnessMemo:
    """The answers so far, one per candidate: the most telling one."""

    __slots__ = ("_known", "reused")

    def __init__(self) -> None:
        self._known: dict[Candidate, Answer] = {}
        self.reused = 0  # jobs answered without an episode of their own

    def known(self, job: Job) -> Answer | None:
        """The answer to ``job`` from earlier episodes, or None when it needs one."""
        found = self._known.get(job[0])
        if found is None:
            return None
        value, pruned = found
        bound = job[1]
        if not pruned or (bound is not None and value > bound):
            return found
        return None

    def plan(self, jobs: list[Job]) -> list[Job]:
        """The episodes that ``jobs`` need: each candidate not known well enough, once, with
        the loosest bound among its jobs (so its answer answers them all)."""
        needed: dict[Candidate, float | None] = {}
        for job in jobs:
            if self.known(job) is None:
                x = job[0]
                needed[x] = looser(needed[x], job[1]) if x in needed else job[1]
        return list(needed.items())

    def learn(self, x: Candidate, answer: Answer) -> None:
        """An episode's answer for ``x``; kept if it tells more than what was known (an exact
        value more than any bound, a higher bound more than a lower)."""
        old = self._known.get(x)
        if old is None or (old[1] and (not answer[1] or answer[0] > old[0])):
            self._known[x] = answer

    def answers(self, jobs: list[Job], ran: int) -> list[Answer]:
        """Every job's answer, once the planned episodes were learnt (``ran`` of them: the
        other jobs count as reused)."""
        out = []
        for job in jobs:
            found = self.known(job)
            if found is None:
                raise RuntimeError(f"no episode answered {job}: its plan() was not run")
            out.append(found)
        self.reused += len(jobs) - ran
        return out
