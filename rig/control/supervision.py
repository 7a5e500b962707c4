"""The controller's supervision of the drive and its feedback: when to stop, and the record.

The controller stops the drive (quick stop, zero torque, latched) and reports when

- no complete feedback set came for ``RigConfig.feedback_timeout_periods`` control periods
  (a sensor is silent, or its frames are malformed, or the drive left NMT Operational),
  counted in SYNCs sent: the feedback answers SYNC, so what is owed is a set per SYNC. A
  controller that itself woke late (a stall of its process: no SYNC went out) is owed nothing
  for that time; measured by its own clock it would stop the drive on its own lateness, with
  every sensor well. Where the SYNCs are regular (virtual time, a controller on time) the two
  measures stop at the same tick;
- an EMCY other than "error reset" (0x0000) arrives from any device;
- the drive reports a statusword that matches no CiA 402 state (a feedback fault);
- the drive, once in *Operation enabled*, reports any other state (it stopped on its own);
- the drive is in *Fault*: it is not reset unless ``reenable`` is set.

The latch holds for the rest of the run; with ``reenable`` (an explicit option) the controller
runs the enable sequence again, fault reset included, once the feedback is complete again.
Pure logic apart from the times the node passes in (integer ns).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping

from rig.canopen.supervision import Watchdog
from rig.rig_config import RigConfig


class ControllerSupervisor:
    """Decides when the controller stops the drive; keeps the list of safe stops."""

    def __init__(self, rig: RigConfig, *, reenable: bool = False) -> None:
        self.period_ns = rig.control_period_ns
        #: watches the feedback on the SYNC count (its "now": the SYNCs sent so far)
        self.feedback = Watchdog(rig.feedback_timeout_periods)
        self.syncs = 0
        self.feedback_ns: int | None = None  # when the last complete set came
        self.reenable = reenable
        self.cause: str | None = None  # set while stopped
        self.was_enabled = False
        self.stops: list[dict[str, object]] = []

    @property
    def stopped(self) -> bool:
        return self.cause is not None

    def stop(self, cause: str, since_ns: int, now_ns: int) -> dict[str, object] | None:
        """Latch a stop for ``cause`` (began at ``since_ns``); its record, None if latched."""
        if self.cause is not None:
            return None
        self.cause = cause
        record: dict[str, object] = {"cause": cause, "t_ns": now_ns, "since_ns": since_ns,
                                     "periods": (now_ns - since_ns) / self.period_ns}
        self.stops.append(record)
        return record

    def feedback_seen(self, now_ns: int) -> None:
        """A complete feedback set came at ``now_ns``."""
        self.feedback_ns = now_ns
        self.feedback.seen(self.syncs)

    def tick(self, now_ns: int) -> dict[str, object] | None:
        """Each control period, before its SYNC goes out: the stop record if the feedback
        has just gone missing."""
        expired = self.feedback.expired(self.syncs)
        self.syncs += 1
        if expired:
            since = self.feedback_ns
            return self.stop("feedback missing", now_ns if since is None else since, now_ns)
        return None

    def may_resume(self) -> bool:
        """With ``reenable``: whether a latched stop may be lifted now (feedback is back)."""
        if self.cause is None or not self.reenable or self.feedback.lost:
            return False
        self.cause = None
        self.was_enabled = False
        return True


def forged_commands(applied: Mapping[bytes, int], sent: Mapping[bytes, int]) -> int:
    """RPDO1 payloads the drive applied beyond those the controller sent (0 unless forged),
    from the count of each payload on either side."""
    return sum(max(n - sent.get(data, 0), 0) for data, n in applied.items())


def payloads_text(payloads: Mapping[bytes, int]) -> str:
    """RPDO1 payload counts as JSON (``{hex: count}``), for a side's log in a run of two
    processes: neither side alone knows both what was sent and what was applied."""
    return json.dumps({data.hex(): n for data, n in sorted(payloads.items())},
                      separators=(",", ":"))


def payloads_from_text(text: str) -> Counter[bytes]:
    """The counts :func:`payloads_text` wrote."""
    return Counter({bytes.fromhex(data): int(n) for data, n in json.loads(text).items()})


def safety_report(summaries: Mapping[str, Mapping[str, object]], applied: Mapping[bytes, int],
                  sent: Mapping[bytes, int], faults: Mapping[str, object] | None = None
                  ) -> dict[str, object]:
    """What went wrong in a run and how the rig answered, from the nodes' summaries.

    ``rejected``: frames refused, by node and reason; ``emcy_sent`` / ``emcy_received``: by
    node and code; ``safe_stops``: by node, each with its cause and its reaction time in
    control periods (``periods``, from when the cause began); ``forged_commands``: RPDO1s
    the drive applied that the controller did not send; ``faults``: the manipulator's counts.
    """
    def pick(key: str) -> dict[str, object]:
        return {name: s[key] for name, s in summaries.items() if s.get(key)}

    return {"rejected": pick("rejected"), "emcy_sent": pick("emcy_sent"),
            "emcy_received": pick("emcy_received"), "safe_stops": pick("safe_stops"),
            "forged_commands": forged_commands(applied, sent),
            "faults": dict(faults) if faults else {}}
