"""What a real-time side asks of the operating system before its loop: a real-time scheduling
class and memory that never faults.

- ``SCHED_FIFO`` at a modest priority: the side runs as soon as a frame or timer wakes it,
  ahead of every ordinary process on the machine (a launcher, a logger, a compiler). The loop
  sleeps in ``select`` between events and uses a fraction of a CPU, and the kernel keeps 5 %
  of every second for ordinary processes anyway (``sched_rt_runtime_us``).
- ``mlockall(MCL_CURRENT | MCL_FUTURE)``: every page mapped now is faulted in and stays, so
  the first pass through a code path or a buffer costs no page fault in the loop (in
  User-Mode Linux, where a fault is a round trip through the host, the first second of a run
  had 10-15 ms stalls).

Both need privileges (root, or CAP_SYS_NICE / CAP_IPC_LOCK and RLIMIT_MEMLOCK); without them
the side runs as an ordinary process and says so. Nothing here is undone: the process ends
with its run.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

from rig.errors import ConfigError

DEFAULT_PRIORITY = 10  # SCHED_FIFO 1..99: above ordinary processes, below kernel threads


def drive_priority(control_priority: int) -> int:
    """The drive side's SCHED_FIFO priority beside a controller at ``control_priority``: one
    above (0 stays 0; capped at 99, where the two are equal). The drive side stands for
    hardware, which never waits for the controller's CPU; at equal priority a FIFO task that
    wakes waits until the running one blocks, and in User-Mode Linux (one CPU) the drive
    side's timers fired up to 0.96 s late while the control side started up and brought the
    devices up."""
    return 0 if control_priority == 0 else min(control_priority + 1, 99)


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def enter_realtime(priority: int = DEFAULT_PRIORITY) -> dict[str, str]:
    """Ask for SCHED_FIFO at ``priority`` and locked memory; what was granted (0: ask for
    nothing, an ordinary process: ``{}``)."""
    if not 0 <= priority <= 99:
        raise ConfigError(f"a SCHED_FIFO priority is 1..99 (0: don't ask), got {priority}")
    if priority == 0:
        return {}
    granted = {"memory": "pageable"}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted["scheduling"] = f"SCHED_FIFO {priority}"
    except (OSError, AttributeError) as exc:  # no permission, or not Linux
        granted["scheduling"] = f"ordinary (SCHED_FIFO refused: {_reason(exc)})"
    libc_name = ctypes.util.find_library("c")
    if libc_name is not None:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            granted["memory"] = "locked (mlockall)"
        else:
            granted["memory"] = f"pageable (mlockall refused: {os.strerror(ctypes.get_errno())})"
    return granted


def _reason(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
