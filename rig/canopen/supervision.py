"""Consumer-side supervision of a periodic message (heartbeat, RPDO, SYNC), re-arming.

CiA 301's heartbeat consumer, the RPDO event timer and the SYNC cycle supervision work alike:
the consumer starts watching when the first message comes, reports the loss once when none
came for the timeout, and watches again as soon as the message is back, so every later loss
is reported too. Pure logic, no clock: the node passes its times (integer ns).

Times are integers on the caller's clock: ns for the consumers here, a count of SYNCs sent for
the controller's feedback watch (rig.control.supervision), whatever the names say.

Call sequence: ``Watchdog(timeout_ns)`` -> ``seen(now_ns)`` for every message, ``expired(now_ns)``
from a periodic timer (at least as often as the reaction must be fast).
"""

from __future__ import annotations

from rig.errors import ConfigError


class Watchdog:
    """Supervises one periodic message; ``timeout_ns`` (ns) without it is a loss."""

    __slots__ = ("last_ns", "losses", "lost", "lost_since_ns", "recoveries", "timeout_ns")

    def __init__(self, timeout_ns: int) -> None:
        if timeout_ns <= 0:
            raise ConfigError(f"a watchdog timeout must be positive, got {timeout_ns} ns")
        self.timeout_ns = timeout_ns
        self.last_ns: int | None = None  # None: not armed, nothing seen yet
        self.lost = False
        self.losses = 0
        self.recoveries = 0
        self.lost_since_ns: int | None = None  # when the missing message was last seen

    def seen(self, now_ns: int) -> bool:
        """The message came at ``now_ns``; True when that ends a loss (re-armed)."""
        self.last_ns = now_ns
        if self.lost:
            self.lost = False
            self.recoveries += 1
            return True
        return False

    def expired(self, now_ns: int) -> bool:
        """True exactly once per loss: armed, and nothing for ``timeout_ns`` by ``now_ns``."""
        last = self.last_ns
        if last is None or self.lost or now_ns - last < self.timeout_ns:
            return False
        self.lost = True
        self.losses += 1
        self.lost_since_ns = last
        return True

    def disarm(self) -> None:
        """Stop watching until the next message (e.g. the consumer left Operational)."""
        self.last_ns = None
        self.lost = False
