"""The controller's feedback supervision: counted in SYNCs sent, so the controller's own
lateness is not taken for a silent sensor, and a real silence still stops it on the tick the
configured periods give."""

from __future__ import annotations

from collections import Counter

from rig.control.supervision import (
    ControllerSupervisor,
    forged_commands,
    payloads_from_text,
    payloads_text,
)
from rig.rig_config import RigConfig

P = 5_000_000  # the default control period
RIG = RigConfig(control_period_ns=P, feedback_timeout_periods=2)


def _ticks(sup: ControllerSupervisor, times: list[int]) -> list[int]:
    """The tick times (of ``times``) at which ``sup`` stopped."""
    return [t for t in times if sup.tick(t) is not None]


def test_silent_feedback_stops_at_the_third_sync_after_the_last_set() -> None:
    sup = ControllerSupervisor(RIG)
    assert _ticks(sup, [0]) == []
    sup.feedback_seen(300_000)  # the answer to the SYNC at 0
    # SYNCs at P and 2P go unanswered: two owed; the tick at 3P stops (as 2 periods of the
    # clock since 0.3 ms would: the first tick 10 ms or more after it)
    assert _ticks(sup, [P, 2 * P, 3 * P, 4 * P]) == [3 * P]
    stop = sup.stops[0]
    assert stop == {"cause": "feedback missing", "t_ns": 3 * P, "since_ns": 300_000,
                    "periods": (3 * P - 300_000) / P}


def test_a_controller_that_woke_late_is_owed_nothing_for_the_time_it_slept() -> None:
    sup = ControllerSupervisor(RIG)
    sup.tick(0)
    sup.feedback_seen(300_000)
    # the controller's process stalled for 37 ms: its next SYNC goes out late, the answer
    # comes as soon after it as ever; no stop (by its clock it was 7 periods without feedback)
    assert _ticks(sup, [37 * 1_000_000]) == []
    sup.feedback_seen(37_300_000)
    assert _ticks(sup, [42_000_000, 47_000_000]) == []
    assert sup.stops == []


def test_the_watch_re_arms_after_feedback_returns() -> None:
    sup = ControllerSupervisor(RIG, reenable=True)
    sup.tick(0)
    sup.feedback_seen(100)
    assert _ticks(sup, [P, 2 * P, 3 * P]) == [3 * P]
    sup.feedback_seen(3 * P + 100)
    assert sup.may_resume()
    assert _ticks(sup, [4 * P, 5 * P, 6 * P, 7 * P]) == [6 * P]
    assert [s["since_ns"] for s in sup.stops] == [100, 3 * P + 100]


def test_nothing_is_owed_before_the_first_set() -> None:
    sup = ControllerSupervisor(RIG)
    assert _ticks(sup, [k * P for k in range(20)]) == []


def test_forged_commands_are_the_payloads_applied_beyond_those_sent() -> None:
    # a payload applied more often than sent, one never sent, one sent but lost (not negative)
    applied = {b"\x0f\x00\x10\x00": 5, b"\x0f\x00\x99\x00": 2, b"\x0f\x00\x00\x00": 1}
    sent = {b"\x0f\x00\x10\x00": 3, b"\x0f\x00\x00\x00": 4}
    assert forged_commands(applied, sent) == 2 + 2 == sum((Counter(applied) - Counter(sent))
                                                           .values())
    assert forged_commands(sent, sent) == 0 and forged_commands({}, sent) == 0
    # what a side of a two-process run logs reads back as the counts it wrote
    assert payloads_from_text(payloads_text(applied)) == applied
