"""The controller's supervision of the drive and its feedback: when to stop, and the record.

The controller stops the drive (quick stop, zero torque, latched) and reports when

- no complete feedback set came for ``RigConfig.feedback_timeout_periods`` control periods
  (a sensor is silent, or its frames are malformed, or the drive left NMT Operational);
- an EMCY other than "error reset" (0x0000) arrives from any device;
- the drive reports a statusword that matches no CiA 402 state (a feedback fault);
- the drive, once in *Operation enabled*, reports any other state (it stopped on its own);
- the drive is in *Fault*: it is not reset unless ``reenable`` is set.

The latch holds for the rest of the run; with ``reenable`` (an explicit option) the controller
runs the enable sequence again, fault reset included, once the feedback is complete again.
Pure logic apart from the times the node passes in (integer ns).
"""

from __future__ import annotations

from rig.canopen.supervision import Watchdog
from rig.rig_config import RigConfig


class ControllerSupervisor:
    """Decides when the controller stops the drive; keeps the list of safe stops."""

    def __init__(self, rig: RigConfig, *, reenable: bool = False) -> None:
        self.period_ns = rig.control_period_ns
        self.feedback = Watchdog(rig.feedback_timeout_periods * rig.control_period_ns)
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

    def tick(self, now_ns: int) -> dict[str, object] | None:
        """Each control period: the stop record if the feedback has just gone missing."""
        if self.feedback.expired(now_ns):
            since = self.feedback.lost_since_ns
            return self.stop("feedback missing", now_ns if since is None else since, now_ns)
        return None

    def may_resume(self) -> bool:
        """With ``reenable``: whether a latched stop may be lifted now (feedback is back)."""
        if self.cause is None or not self.reenable or self.feedback.lost:
            return False
        self.cause = None
        self.was_enabled = False
        return True
