"""The largest true delay each controller holds the pendulum with, on the rig, next to what
the linear theory says; and what an error in the delay the predictor assumes does to it.

"Holds" is ``EpisodeResult.stabilized``: not fallen, and settled (links within 0.5 deg and
the cart within 5 cm over the last second). The search is a bisection over the ADDED delay,
which assumes held/not held changes once along it (true of the linear loops here: the
spectral radius grows with the delay through the range searched).

Two starts, because they answer different questions:

* ``tilt``: the paper's, both links 3 deg from upright at rest. The drive is only enabled after
  the CiA 402 handshake, three round trips through the delayed command path, and the first
  torque lands one delay later still: with a few tenths of a second of delay the pendulum has
  fallen before any controller acts, whatever its law;
* ``cart-offset``: the pendulum upright at rest (an equilibrium: nothing moves until the drive
  pushes) and the cart 0.1 m off the origin, so the controller must move the cart back through
  a closed-loop transient. The startup costs nothing and the limit is the loop's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from cosim.studies.rig_eval import RigJudge, gain_matrix
from cosim.virtual.episode import EpisodeConfig, run_episode
from cosim.virtual.episode_runner import VirtualEpisodeRunner, with_added_delay
from rig.control.predictor import PredictorControllerNode
from rig.control.predictor_margin import mismatch_tolerance
from rig.numeric import bisect_edge
from rig.rig_config import ControllerConfig

Start = Literal["tilt", "cart-offset"]
STARTS: tuple[Start, ...] = ("tilt", "cart-offset")
CART_OFFSET_M = 0.1


def start_template(judge: RigJudge, start: Start) -> EpisodeConfig:
    if start == "tilt":
        return judge.template
    return replace(judge.template, theta1_deg=0.0, theta2_deg=0.0, x0_m=CART_OFFSET_M)


@dataclass(frozen=True)
class Bisection:
    """Added delays (s): ``held_s`` held, ``failed_s`` did not (None: held up to the top)."""

    held_s: float | None  # None: not even at zero added delay
    failed_s: float | None
    episodes: int


def bisect_delay(holds: Callable[[float], bool], top_s: float, resolution_s: float
                 ) -> Bisection:
    """The largest added delay in [0, top_s] that ``holds``, to ``resolution_s`` (s)."""
    count = 0

    def check(d: float) -> bool:
        nonlocal count
        count += 1
        return holds(d)

    if not check(0.0):
        return Bisection(None, 0.0, count)
    if check(top_s):
        return Bisection(top_s, None, count)
    lo, hi = bisect_edge(check, 0.0, top_s, resolution_s)
    return Bisection(lo, hi, count)


def static_holds(judge: RigJudge, controller: ControllerConfig, start: Start
                 ) -> Callable[[float], bool]:
    runner = VirtualEpisodeRunner(start_template(judge, start), judge.plant)

    def holds(added_s: float) -> bool:
        return runner.run(controller, added_s).stabilized

    return holds


def predictor_holds(judge: RigJudge, controller: ControllerConfig, start: Start, *,
                    mismatch: float = 0.0) -> Callable[[float], bool]:
    """The predictor assuming the total loop delay (added + base) times (1 + mismatch)."""
    template = start_template(judge, start)

    def holds(added_s: float) -> bool:
        cfg = replace(with_added_delay(template, added_s), controller=controller)
        assumed = (added_s + judge.base_loop_delay_s) * (1.0 + mismatch)
        node = PredictorControllerNode(cfg.rig, controller, loop_delay_s=assumed,
                                       model=judge.model)
        return run_episode(cfg, plant=judge.plant, controller_node=node).stabilized

    return holds


@dataclass(frozen=True)
class DelayLimit:
    """One controller, one start: the rig's bisection and the theory's limit (s, total)."""

    controller: str
    start: Start
    bisection: Bisection
    theory_total_s: float | None  # delay_margin (static); None: no finite limit (predictor)
    base_loop_delay_s: float

    def as_dict(self) -> dict[str, Any]:
        b = self.bisection
        return {"controller": self.controller, "start": self.start, "held_added_s": b.held_s,
                "failed_added_s": b.failed_s, "episodes": b.episodes,
                "theory_total_s": self.theory_total_s,
                "base_loop_delay_s": self.base_loop_delay_s}


@dataclass(frozen=True)
class MismatchPoint:
    relative_error: float  # assumed / true - 1
    held: bool


@dataclass(frozen=True)
class MismatchStudy:
    added_delay_s: float
    points: tuple[MismatchPoint, ...]
    theory_under: float  # largest relative under-estimate the linear loop survives
    theory_over: float  # ... over-estimate

    def as_dict(self) -> dict[str, Any]:
        return {"added_delay_s": self.added_delay_s, "theory_under": self.theory_under,
                "theory_over": self.theory_over,
                "points": [dict(p.__dict__) for p in self.points]}


def delay_limits(judge: RigJudge, controllers: dict[str, ControllerConfig],
                 predictor_gains: ControllerConfig, *, static_top_s: float = 0.1,
                 static_resolution_s: float = 2.5e-4, predictor_top_s: float = 1.0,
                 predictor_resolution_s: float = 2e-3,
                 on_limit: Callable[[DelayLimit], None] | None = None) -> list[DelayLimit]:
    """Bisect every static controller and the predictor (with ``predictor_gains``) from
    both starts."""
    out = []
    for start in STARTS:
        for name, ctl in controllers.items():
            b = bisect_delay(static_holds(judge, ctl, start), static_top_s, static_resolution_s)
            out.append(DelayLimit(name, start, b, judge.margin_total_s(ctl.gains),
                                  judge.base_loop_delay_s))
            if on_limit is not None:
                on_limit(out[-1])
        b = bisect_delay(predictor_holds(judge, predictor_gains, start), predictor_top_s,
                         predictor_resolution_s)
        out.append(DelayLimit("predictor", start, b, None, judge.base_loop_delay_s))
        if on_limit is not None:
            on_limit(out[-1])
    return out


def mismatch_study(judge: RigJudge, gains: ControllerConfig, added_delay_s: float,
                   errors: tuple[float, ...]) -> MismatchStudy:
    """The predictor at ``added_delay_s`` with each relative error of its assumed delay,
    from the cart-offset start (the tilt start falls during the startup at such delays)."""
    points = tuple(MismatchPoint(e, predictor_holds(judge, gains, "cart-offset",
                                                    mismatch=e)(added_delay_s))
                   for e in errors)
    under, over = mismatch_tolerance(judge.model, gain_matrix(gains.gains),
                                     judge.period_s, added_delay_s + judge.base_loop_delay_s)
    return MismatchStudy(added_delay_s, points, under, over)
