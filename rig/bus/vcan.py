"""Real SocketCAN for the rig: a Linux ``vcan`` with a true transport delay, checked by probes.

The delay comes from ``tc netem`` on the vcan's egress. That only delays what *local* sockets
receive when the vcan module was loaded with ``echo=1``: with the default ``echo=0`` the CAN
core loops frames back to other sockets before the qdisc, and netem delays nothing they see.

Two paths share the one vcan. The *command path* is the CAN IDs the controller sends to the
drive (by default the drive's RPDO1, 0x201 for node id 1; add SYNC, 0x080, if it should be
delayed too); the *feedback path* is every other ID. Equal delays on both use one root netem;
different ones use a ``prio`` qdisc with a netem per band and a ``basic`` filter with the
``canid`` ematch that sends the command IDs to band 1.

Call sequence: :func:`kernel_has_can` (cheap, never raises) -> :func:`vcan_up` (root; run it
before any node opens the bus, since it sends probe frames) -> the rig runs -> :func:`vcan_down`.
Everything that fails raises :class:`rig.errors.BusError` (the system is not fit) or
:class:`rig.errors.ConfigError` (an argument is wrong), with what to do in the message.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import re
import shutil
import socket
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import BusError, ConfigError
from rig.numeric import nearest_rank

RPDO1_ID = 0x201
"""The drive's RPDO1 (node id 1): the controller's command, the default command path."""
SYNC_ID = 0x080
"""CANopen SYNC; not delayed unless it is put into ``command_ids``."""
TPDO1_ID = 0x181
"""The drive's TPDO1 (node id 1): a feedback frame, the default feedback probe."""

DEFAULT_COMMAND_IDS: tuple[int, ...] = (RPDO1_ID,)

_SFF_MAX = 0x7FF
_EFF_MAX = 0x1FFF_FFFF
_IFNAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")
_VCAN_ECHO_PARAM = Path("/sys/module/vcan/parameters/echo")
_PROBE_MAGIC = b"\xd1\x9c"  # marks probe frames so stray traffic on a probe ID is ignored
_TOOL_TIMEOUT_S = 10.0

_NO_CAN_HINT = (
    "this kernel has no CAN support; run the tests through tests/uml (User-Mode Linux: "
    "tests/uml/run_in_uml.sh -- pytest tests/vcan) or load the vcan module "
    "(modprobe vcan echo=1) on a kernel that has CAN"
)


@dataclass(frozen=True)
class ProbeResult:
    """One-way latency of probe frames on one CAN ID, send call to the kernel's receive
    timestamp (so a busy machine's slow wake-ups do not count as bus delay).

    ``expected_s`` is the configured delay of the path the ID is on, in seconds;
    ``latencies_s`` are the measured one-way latencies in seconds, in sending order.
    """

    can_id: int
    path: str
    expected_s: float
    latencies_s: tuple[float, ...]

    @property
    def median_s(self) -> float:
        """Median latency in seconds."""
        return nearest_rank(self.latencies_s, 0.5)

    @property
    def p99_s(self) -> float:
        """99th-percentile latency in seconds (nearest rank)."""
        return nearest_rank(self.latencies_s, 0.99)

    @property
    def min_s(self) -> float:
        """Smallest latency in seconds."""
        return min(self.latencies_s)

    def describe(self) -> str:
        """A one-line summary in milliseconds."""
        return (
            f"0x{self.can_id:03X} ({self.path}, expected {self.expected_s * 1e3:.2f} ms): "
            f"median {self.median_s * 1e3:.3f} ms, p99 {self.p99_s * 1e3:.3f} ms, "
            f"min {self.min_s * 1e3:.3f} ms over {len(self.latencies_s)} frames"
        )


@dataclass(frozen=True)
class VcanStatus:
    """What :func:`vcan_up` set up and measured.

    Delays and jitter are in seconds. ``echo`` is the vcan's ECHO flag (``echo=1``);
    ``qdisc`` is ``tc``'s own listing of the qdiscs and filters, for logs.
    """

    channel: str
    echo: bool
    command_delay_s: float
    feedback_delay_s: float
    jitter_s: float
    command_ids: tuple[int, ...]
    qdisc: str
    probes: tuple[ProbeResult, ...]


def kernel_has_can() -> bool:
    """Whether this kernel can open a raw CAN socket (``AF_CAN``, ``SOCK_RAW``, ``CAN_RAW``).

    False where the address family is missing (errno 97, ``EAFNOSUPPORT``: no CAN core) or the
    raw protocol is (``EPROTONOSUPPORT``: no can-raw module). Never raises.
    """
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    sock.close()
    return True


def vcan_up(
    channel: str = "vcan0",
    *,
    command_delay_s: float = 0.0,
    feedback_delay_s: float = 0.0,
    command_ids: Sequence[int] = DEFAULT_COMMAND_IDS,
    jitter_s: float = 0.0,
    command_probe_id: int | None = None,
    feedback_probe_id: int = TPDO1_ID,
    probe_count: int = 50,
    tolerance_s: float = 1e-3,
    verify: bool = True,
) -> VcanStatus:
    """Create (or reuse) vcan ``channel``, bring it up, delay its paths, and verify the delays.

    ``command_delay_s`` delays frames whose ID is in ``command_ids``, ``feedback_delay_s`` all
    others; both in seconds, one way. ``jitter_s`` (seconds) adds a uniform random 0..jitter_s to
    every frame on a delayed path, as the rig's jitter does (netem's delay D + J/2 +- J/2);
    netem reorders frames when it is non-zero.

    With ``verify`` the function sends ``probe_count`` probe frames on ``command_probe_id``
    (default: the first command ID) and on ``feedback_probe_id`` (default 0x181, the drive's
    TPDO1) from one socket to another, and raises :class:`BusError` unless each path's fastest
    probe is within ``tolerance_s`` (plus an eighth of the jitter) of its delay and none came
    earlier. Pick probe IDs that no running node listens to, or set up the vcan before the
    nodes start.

    Needs root (``CAP_NET_ADMIN``), ``ip`` and ``tc`` (iproute2), and a kernel with CAN.
    Loads the vcan module with ``echo=1`` when it is not loaded; raises when it is loaded with
    ``echo=0`` and a delay is asked for, since netem would then delay no local receiver.
    """
    ids = _check_args(channel, command_delay_s, feedback_delay_s, command_ids, jitter_s)
    cmd_probe = ids[0] if command_probe_id is None else command_probe_id
    _check_probe_ids(ids, cmd_probe, feedback_probe_id, probe_count, tolerance_s)
    _require_system()
    delayed = command_delay_s > 0 or feedback_delay_s > 0

    _load_vcan_module()
    link = _link(channel)
    created = link is None
    if link is None:
        _run(["ip", "link", "add", "dev", channel, "type", "vcan"])
        link = _link(channel)
        if link is None:
            raise BusError(f"'ip link add dev {channel} type vcan' made no link {channel}")
    if link.get("linkinfo", {}).get("info_kind") != "vcan":
        raise BusError(f"{channel} exists and is not a vcan; pick another channel name")
    echo = "ECHO" in link.get("flags", [])
    if delayed and not echo:
        if created:
            _run(["ip", "link", "del", "dev", channel])
        raise BusError(
            f"{channel} has no ECHO flag: the vcan module is loaded with echo=0, so netem "
            "would not delay what local sockets receive; remove the vcan links and reload it: "
            "'rmmod vcan && modprobe vcan echo=1' (in UML, tests/uml/guest.sh does this)"
        )
    _run(["ip", "link", "set", "dev", channel, "up"])
    _set_qdisc(channel, command_delay_s, feedback_delay_s, ids, jitter_s)

    status = VcanStatus(
        channel=channel,
        echo=echo,
        command_delay_s=command_delay_s,
        feedback_delay_s=feedback_delay_s,
        jitter_s=jitter_s,
        command_ids=ids,
        qdisc=_run(["tc", "qdisc", "show", "dev", channel])
        + _run(["tc", "filter", "show", "dev", channel]),
        probes=(),
    )
    if not verify:
        return status
    probes = _probe(
        channel,
        [
            (cmd_probe, "command", command_delay_s),
            (feedback_probe_id, "feedback", feedback_delay_s),
        ],
        probe_count,
    )
    status = dataclasses.replace(status, probes=probes)
    _check_probes(status, tolerance_s)
    return status


def vcan_down(channel: str = "vcan0") -> bool:
    """Delete vcan ``channel`` and its qdiscs; True if it existed, False if there was none.

    Refuses (:class:`BusError`) to delete a link that is not a vcan.
    """
    _check_channel(channel)
    _require_system()
    link = _link(channel)
    if link is None:
        return False
    if link.get("linkinfo", {}).get("info_kind") != "vcan":
        raise BusError(f"{channel} is not a vcan; not deleting it")
    _run(["ip", "link", "del", "dev", channel])
    return True


# --- arguments -------------------------------------------------------------------------------


def _check_channel(channel: str) -> None:
    if not _IFNAME.fullmatch(channel):
        raise ConfigError(f"channel {channel!r} is not an interface name (1-15 of [A-Za-z0-9_.-])")


def _check_args(
    channel: str,
    command_delay_s: float,
    feedback_delay_s: float,
    command_ids: Sequence[int],
    jitter_s: float,
) -> tuple[int, ...]:
    _check_channel(channel)
    for name, value in (
        ("command_delay_s", command_delay_s),
        ("feedback_delay_s", feedback_delay_s),
        ("jitter_s", jitter_s),
    ):
        if not math.isfinite(value) or value < 0:
            raise ConfigError(f"{name} must be a finite number of seconds >= 0, got {value!r}")
    ids = tuple(command_ids)
    if not ids:
        raise ConfigError("command_ids must name at least one CAN ID")
    for can_id in ids:
        if not isinstance(can_id, int) or not 0 <= can_id <= _EFF_MAX:
            raise ConfigError(f"CAN ID {can_id!r} is not in 0..0x1FFFFFFF")
    if jitter_s > 0 and command_delay_s == 0 and feedback_delay_s == 0:
        raise ConfigError("jitter_s needs a delay to vary: set command_delay_s or feedback_delay_s")
    return ids


def _check_probe_ids(
    ids: tuple[int, ...], cmd_probe: int, fb_probe: int, count: int, tolerance_s: float
) -> None:
    if cmd_probe not in ids:
        raise ConfigError(f"command_probe_id 0x{cmd_probe:X} is not one of the command_ids")
    if fb_probe in ids or not 0 <= fb_probe <= _EFF_MAX:
        raise ConfigError(f"feedback_probe_id 0x{fb_probe:X} must be a CAN ID not in command_ids")
    if count < 1:
        raise ConfigError(f"probe_count must be >= 1, got {count}")
    if not tolerance_s > 0:
        raise ConfigError(f"tolerance_s must be > 0 seconds, got {tolerance_s!r}")


# --- system ----------------------------------------------------------------------------------


def _require_system() -> None:
    if not kernel_has_can():
        raise BusError(_NO_CAN_HINT)
    if os.geteuid() != 0:
        raise BusError("setting up a vcan needs root (CAP_NET_ADMIN): run it as root or via sudo")
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            raise BusError(f"'{tool}' is not on PATH: install iproute2 (apt-get install iproute2)")


def _exec(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """Run a system tool, turning a missing or hung one into a BusError."""
    try:
        return subprocess.run(
            argv, capture_output=True, text=True, timeout=_TOOL_TIMEOUT_S, check=False
        )
    except FileNotFoundError as exc:
        package = "kmod" if argv[0] == "modprobe" else "iproute2"
        raise BusError(
            f"'{argv[0]}' not found: install {package} (apt-get install {package})"
        ) from exc
    except subprocess.TimeoutExpired as exc:
        raise BusError(f"'{' '.join(argv)}' hung for {_TOOL_TIMEOUT_S:.0f} s") from exc


def _run(argv: list[str]) -> str:
    """Run an iproute2 command; its stdout, or a BusError that quotes it and its stderr."""
    done = _exec(argv)
    if done.returncode != 0:
        raise BusError(f"'{' '.join(argv)}' failed: {done.stderr.strip()}{_hint(done.stderr)}")
    return done.stdout


def _hint(stderr: str) -> str:
    if "Operation not permitted" in stderr:
        return "; run as root (CAP_NET_ADMIN)"
    if "Unknown device type" in stderr:
        return "; the vcan module is missing: modprobe vcan echo=1"
    if "qdisc kind is unknown" in stderr or "ematch" in stderr.lower():
        return "; load the modules sch_prio sch_netem cls_basic em_canid (modprobe each)"
    return ""


def _link(channel: str) -> dict[str, Any] | None:
    """``ip -details -json link show`` for one link, or None when there is no such link."""
    done = _exec(["ip", "-details", "-json", "link", "show", "dev", channel])
    if done.returncode != 0:
        if "does not exist" in done.stderr:
            return None
        raise BusError(f"'ip link show dev {channel}' failed: {done.stderr.strip()}")
    try:
        links = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise BusError(f"'ip -json link show' printed no JSON: {done.stdout[:200]!r}") from exc
    return links[0] if links else None


def _load_vcan_module() -> None:
    """Load vcan with echo=1 unless it is loaded (or built in) already.

    ``ip link add ... type vcan`` would auto-load it with the default echo=0, so this must
    come first.
    """
    if _VCAN_ECHO_PARAM.parent.parent.exists():
        return
    done = _exec(["modprobe", "vcan", "echo=1"])
    if done.returncode != 0:
        raise BusError(
            f"'modprobe vcan echo=1' failed: {done.stderr.strip()}; load vcan with echo=1 "
            "yourself (insmod .../vcan.ko echo=1, after can-dev)"
        )


def _netem(delay_s: float, jitter_s: float) -> list[str]:
    # The rig's jitter adds 0..J to the delay; netem's varies it by +-J: centre it at D + J/2.
    if jitter_s > 0:
        return ["netem", "delay", f"{round((delay_s + jitter_s / 2) * 1e6)}us",
                f"{round(jitter_s / 2 * 1e6)}us"]
    return ["netem", "delay", f"{round(delay_s * 1e6)}us"]


def _set_qdisc(
    channel: str, cmd_s: float, fb_s: float, ids: tuple[int, ...], jitter_s: float
) -> None:
    dev = ["dev", channel]
    # Drop what an earlier run left; fails harmlessly on the default noqueue root.
    _exec(["tc", "qdisc", "del", *dev, "root"])
    if cmd_s == fb_s:
        if cmd_s > 0:
            _run(["tc", "qdisc", "add", *dev, "root", *_netem(cmd_s, jitter_s)])
        return
    # Band 1 (class 1:1) is the command path, band 2 (1:2) the rest: the priomap sends every
    # unfiltered frame to band 2, the canid filter sends the command IDs to band 1.
    _run(
        ["tc", "qdisc", "add", *dev, "root", "handle", "1:", "prio", "bands", "2", "priomap"]
        + ["1"] * 16
    )
    for band, delay_s in ((1, cmd_s), (2, fb_s)):
        if delay_s > 0:
            parent = ["parent", f"1:{band}", "handle", f"{band}0:"]
            _run(["tc", "qdisc", "add", *dev, *parent, *_netem(delay_s, jitter_s)])
    match = " ".join(f"{'sff' if i <= _SFF_MAX else 'eff'} 0x{i:x}" for i in ids)
    classify = ["basic", "match", f"canid({match})", "flowid", "1:1"]
    _run(["tc", "filter", "add", *dev, "parent", "1:", "protocol", "all", "prio", "1", *classify])


# --- verification ----------------------------------------------------------------------------


def _probe(
    channel: str, paths: list[tuple[int, str, float]], count: int
) -> tuple[ProbeResult, ...]:
    """Send ``count`` probes per path, interleaved, from one socket to another; time each."""
    import can  # heavy (0.7 s in UML): only here

    filters: list[can.typechecking.CanFilter] = [
        {"can_id": can_id, "can_mask": _EFF_MAX if can_id > _SFF_MAX else _SFF_MAX}
        for can_id, _, _ in paths
    ]
    latencies: dict[int, list[float]] = {can_id: [] for can_id, _, _ in paths}
    try:
        with (
            can.Bus(interface="socketcan", channel=channel, can_filters=filters) as rx,
            can.Bus(interface="socketcan", channel=channel) as tx,
        ):
            for seq in range(count):
                for can_id, _, delay_s in paths:
                    latencies[can_id].append(_one_probe(tx, rx, can_id, seq, delay_s))
    except BusError:
        raise
    except (can.CanError, OSError) as exc:
        if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            raise BusError(_NO_CAN_HINT) from exc
        raise BusError(f"probing {channel} failed: {exc}") from exc
    return tuple(
        ProbeResult(can_id, path, delay_s, tuple(latencies[can_id]))
        for can_id, path, delay_s in paths
    )


def _one_probe(tx: Any, rx: Any, can_id: int, seq: int, delay_s: float) -> float:
    import can

    payload = _PROBE_MAGIC + (seq & 0xFFFF).to_bytes(2, "big")
    msg = can.Message(arbitration_id=can_id, data=payload, is_extended_id=can_id > _SFF_MAX)
    deadline = time.perf_counter() + delay_s + 1.0
    sent = time.time()  # the clock of the kernel's receive timestamps (SO_TIMESTAMPNS)
    tx.send(msg)
    while (left := deadline - time.perf_counter()) > 0:
        got = rx.recv(timeout=left)
        if got is not None and got.arbitration_id == can_id and bytes(got.data) == payload:
            # the bus's delay, not how soon this process was scheduled to read the frame
            return float(got.timestamp - sent)
    raise BusError(
        f"probe frame 0x{can_id:X} #{seq} never arrived within {delay_s + 1.0:.1f} s: "
        "is the vcan up, and does a filter or a full queue drop it?"
    )


def _check_probes(status: VcanStatus, tolerance_s: float) -> None:
    # On the fastest probe: a busy machine only ever adds latency (a late send, a slow
    # kernel), so the minimum is the bus's own delay. Every probe at least the delay says all
    # frames are delayed; the fastest within tolerance says by no more. Jitter only adds
    # (0..J): the fastest of the probes lies within J/8 of the delay but once in ~10^3 sets.
    allowed = tolerance_s + status.jitter_s / 8
    bad = [p for p in status.probes
           if not p.expected_s - tolerance_s <= p.min_s <= p.expected_s + allowed]
    if bad:
        lines = "; ".join(p.describe() for p in bad)
        hint = "" if status.echo else " (no ECHO flag: vcan loaded with echo=0?)"
        raise BusError(
            f"{status.channel} does not show the configured delay within "
            f"{allowed * 1e3:.2f} ms{hint}: {lines}. The qdisc stays as set; "
            f"vcan_down('{status.channel}') removes it.\n{status.qdisc}"
        )

