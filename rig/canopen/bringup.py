"""The rig's CANopen master bring-up: configure the drive and encoders the rig needs, start them.

Any CiA 402 drive and CiA 406 encoders on any python-can bus, through the ``canopen`` library
(SDO client, NMT master). Per node, in this order, nothing written before every node passed
the checks:

1. boot: NMT reset communication, wait for the boot-up message (``wait_boot``: a node that is
   powering up sends it by itself);
2. identify: 0x1000 device type (profile 402 for the drive, 406 for the encoders), 0x1018
   identity; the drive's 0x6502 supported drive modes must include cyclic synchronous torque;
   0x6076 rated torque; the scaling (:func:`check_scaling`): 0x608F position encoder
   resolution and 0x6091 gear ratio must be the rig's (refused, naming both values, when they
   differ), 0x6076 is adopted (the report's ``scaling`` is the rig's with it);
3. configure (:func:`plan`): the PDOs of ``rig.canopen.protocol`` (RPDO1 controlword + target
   torque; TPDO1 statusword + position, TPDO2 velocity + torque; encoder TPDO1 position +
   speed) by the CiA 301 procedure, every other PDO the EDS lists disabled, SYNC transmission
   type 1 for the TPDOs, heartbeat producer 0x1017 and the drive's consumer 0x1016.1 (the
   controller's heartbeat), 0x6060 = 10 (checked in 0x6061), 0x6072 from the rig's torque limit;
4. NMT start of the configured nodes (``start=False``: left Pre-operational, configured, for
   a real-time loop whose own NMT start starts them: rig.realtime.control_side).

:func:`bring_up_on_bus` runs it on a python-can bus the caller keeps: the library's Network and
its notifier thread live only for the bring-up. How the bring-up waits (for a boot-up, an SDO
answer, the mode display) is a :class:`BringupClock`: the wall clock, where the library's
threads deliver the frames, or a virtual-time network (cosim.virtual.bringup) whose waiting
runs the simulation until the frame is there.

Errors (:class:`BringupError`): a missing required object (named), a wrong profile, no CST, an
SDO abort (object, value, abort code) or timeout: one line each, and no node is started.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from rig.canopen.protocol import (
    DRIVE_EDS_PATH,
    ENCODER_EDS_PATH,
    CobId,
    NmtCommand,
    NodeId,
)
from rig.errors import RigError
from rig.rig_config import RigConfig

if TYPE_CHECKING:
    import can
    import canopen

    from rig.canopen.protocol import Scaling

CST_MODE = 10
CST_BIT = 1 << (CST_MODE - 1)  # 0x6502 bit 9
PDO_INVALID = 1 << 31
PROFILE = {"drive": 402, "encoder": 406}
MODE_NAMES = {1: "PP", 2: "VL", 3: "PV", 4: "TQ", 6: "HM", 7: "IP", 8: "CSP", 9: "CSV",
              10: "CST"}
# name, objects every device of the role needs (beyond its PDO parameters)
REQUIRED = {
    "drive": {0x1000: "device type", 0x1018: "identity", 0x1016: "consumer heartbeat time",
              0x1017: "producer heartbeat time", 0x6502: "supported drive modes",
              0x6060: "modes of operation", 0x6061: "modes of operation display",
              0x6072: "max torque", 0x6076: "motor rated torque", 0x6040: "controlword",
              0x6041: "statusword", 0x6064: "position actual value",
              0x606C: "velocity actual value", 0x6071: "target torque",
              0x6077: "torque actual value"},
    "encoder": {0x1000: "device type", 0x1018: "identity", 0x1017: "producer heartbeat time",
                0x6004: "position value", 0x6030: "speed value"},
}
OPTIONAL = {"drive": {0x608F: "position encoder resolution", 0x6091: "gear ratio",
                      0x605A: "quick stop option code", 0x6007: "abort connection option code"},
            "encoder": {0x6001: "measuring units per revolution"}}


class BringupClock(Protocol):
    """How the bring-up waits. Seconds."""

    def monotonic(self) -> float:
        """Now."""

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        """Until ``event`` is set or ``timeout_s`` passed; whether it is set."""

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass."""

    def sdo_client_timeout(self, timeout_s: float) -> float:
        """The SDO client's own wait for an answer, for answers due within ``timeout_s``."""


class WallClock:
    """The bring-up on the wall clock: the library's notifier thread delivers the frames."""

    def monotonic(self) -> float:
        return time.monotonic()

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(max(0.0, timeout_s))

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def sdo_client_timeout(self, timeout_s: float) -> float:
        return timeout_s


class BringupError(RigError):
    """Bring-up refused or failed; the message is one line naming node and object."""

    exit_status = 1  # the check of the device failed: nothing was enabled


@dataclass(frozen=True)
class Pdo:
    """A PDO the rig needs: communication parameter index, COB-ID, type, mapping entries."""

    comm: int
    cob_id: int
    transmission_type: int
    entries: tuple[int, ...]  # index << 16 | sub << 8 | bits

    @property
    def name(self) -> str:
        kind = "RPDO" if self.comm < 0x1800 else "TPDO"
        return f"{kind}{(self.comm & 0x1FF) + 1}"


def rig_pdos(role: str, node_id: int, rig: RigConfig) -> tuple[Pdo, ...]:
    """The PDOs of rig.canopen.protocol (and canopen.dbc) for a node of ``role``."""
    if role == "drive":
        return (
            Pdo(0x1400, CobId.DRIVE_RPDO1, 1 if rig.apply_at_sync else 255,
                (0x60400010, 0x60710010)),
            Pdo(0x1800, CobId.DRIVE_TPDO1, 1, (0x60410010, 0x60640020)),
            Pdo(0x1801, CobId.DRIVE_TPDO2, 1, (0x606C0020, 0x60770010)),
        )
    cob = CobId.ENC_LOWER_TPDO1 if node_id == NodeId.ENC_LOWER else CobId.ENC_UPPER_TPDO1
    return (Pdo(0x1800, cob, 1, (0x60040020, 0x60300120)),)


@dataclass(frozen=True)
class Write:
    """One SDO download of the bring-up."""

    node_id: int
    index: int
    subindex: int
    value: int
    what: str

    def line(self) -> str:
        return (f"node {self.node_id}: write 0x{self.index:04X}:{self.subindex:02X} = "
                f"0x{self.value:X} ({self.value})  {self.what}")


@dataclass
class DeviceReport:
    node_id: int
    role: str
    eds: str
    device_type: int | None = None
    identity: dict[str, int] = field(default_factory=dict)
    supported_modes: list[str] = field(default_factory=list)
    rated_torque_mnm: int | None = None
    mode_display: int | None = None
    encoder_resolution: list[int] = field(default_factory=list)  # 0x608F.1, .2 as read
    gear_ratio: list[int] = field(default_factory=list)  # 0x6091.1, .2 as read
    written: list[dict[str, Any]] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)


@dataclass
class BringupReport:
    devices: list[DeviceReport]
    dry_run: bool
    started: bool = False
    #: The rig's scaling with what the drive told (0x6076 adopted); None: not read (dry run).
    scaling: Scaling | None = None
    adopted: list[str] = field(default_factory=list)  # one line per value adopted

    def as_dict(self) -> dict[str, Any]:
        out = asdict(dataclasses.replace(self, scaling=None))
        out["scaling"] = None if self.scaling is None else _scaling_dict(self.scaling)
        return out


def _scaling_dict(s: Scaling) -> dict[str, Any]:
    return {f.name: getattr(s, f.name) for f in dataclasses.fields(s) if f.init}


def role_of(node_id: int) -> str:
    return "drive" if node_id == NodeId.DRIVE else "encoder"


def default_eds(node_id: int) -> Path:
    return DRIVE_EDS_PATH if role_of(node_id) == "drive" else ENCODER_EDS_PATH


def _variable(od: canopen.ObjectDictionary, index: int, sub: int = 0) -> Any:
    """The entry (a VAR's own, or a record's / array's sub-index); KeyError when absent."""
    from canopen.objectdictionary import ODVariable

    obj = od[index]
    return obj if isinstance(obj, ODVariable) else obj[sub]


def _has(od: canopen.ObjectDictionary, index: int, sub: int) -> bool:
    from canopen.objectdictionary import ODVariable

    if index not in od:
        return False
    obj = od[index]
    return sub == 0 if isinstance(obj, ODVariable) else sub in obj


def _describe(index: int) -> str:
    for table in (*REQUIRED.values(), *OPTIONAL.values()):
        if index in table:
            return table[index]
    if 0x1400 <= index <= 0x1BFF:
        kind = ("RPDO" if index < 0x1800 else "TPDO") + str((index & 0x1FF) + 1)
        return kind + (" mapping" if index & 0x200 else " communication parameter")
    return "object"


def check_dictionary(od: canopen.ObjectDictionary, node_id: int, role: str) -> list[str]:
    """Raise for the first required object the EDS lacks; the optional ones it lacks."""
    needed = dict(REQUIRED[role])
    for pdo in rig_pdos(role, node_id, RigConfig()):
        needed.setdefault(pdo.comm, _describe(pdo.comm))
        needed.setdefault(pdo.comm + 0x200, _describe(pdo.comm + 0x200))
    for index, name in needed.items():
        if index not in od:
            raise BringupError(f"node {node_id}: the {role} lacks required object "
                               f"0x{index:04X} ({name})")
    for pdo in rig_pdos(role, node_id, RigConfig()):
        for sub in range(1, len(pdo.entries) + 1):
            if not _has(od, pdo.comm + 0x200, sub):
                raise BringupError(f"node {node_id}: the {role} lacks required object "
                                   f"0x{pdo.comm + 0x200:04X}:{sub:02X} ({pdo.name} mapping "
                                   f"entry {sub}: needs {len(pdo.entries)} entries)")
        if not _has(od, pdo.comm, 2):
            raise BringupError(f"node {node_id}: the {role} lacks required object "
                               f"0x{pdo.comm:04X}:02 ({pdo.name} transmission type)")
    return [f"0x{i:04X} ({name})" for i, name in OPTIONAL[role].items() if i not in od]


def plan(od: canopen.ObjectDictionary, node_id: int, role: str, rig: RigConfig,
         rated_torque_mnm: int | None) -> list[Write]:
    """The SDO downloads that configure a node for the rig, in order."""
    writes: list[Write] = []

    def w(index: int, sub: int, value: int, what: str) -> None:
        writes.append(Write(node_id, index, sub, value, what))

    wanted = {pdo.comm: pdo for pdo in rig_pdos(role, node_id, rig)}
    for comm in [*range(0x1400, 0x1600), *range(0x1800, 0x1A00)]:
        if comm not in od:
            continue
        pdo = wanted.get(comm)
        name = _describe(comm).split()[0]
        cob_now = _variable(od, comm, 1).default if _has(od, comm, 1) else None
        if pdo is None:
            if cob_now is not None:
                w(comm, 1, (cob_now or 0) | PDO_INVALID, f"{name}: disabled (the rig does not "
                                                         "use it)")
            continue
        w(comm, 1, pdo.cob_id | PDO_INVALID, f"{name}: invalid while it is mapped")
        w(comm, 2, pdo.transmission_type,
          f"{name}: transmission type " + ("SYNC" if pdo.transmission_type <= 240 else
                                           "asynchronous (applied on reception)"))
        w(comm + 0x200, 0, 0, f"{name}: mapping off")
        for sub, entry in enumerate(pdo.entries, 1):
            w(comm + 0x200, sub, entry,
              f"{name}: maps 0x{entry >> 16:04X}:{(entry >> 8) & 0xFF:02X} "
              f"({_describe(entry >> 16)}, {entry & 0xFF} bits)")
        w(comm + 0x200, 0, len(pdo.entries), f"{name}: {len(pdo.entries)} objects mapped")
        w(comm, 1, pdo.cob_id, f"{name}: valid on COB-ID 0x{pdo.cob_id:03X}")
    w(0x1017, 0, round(rig.heartbeat_period_ns / 1e6), "producer heartbeat time, ms")
    if role == "drive":
        timeout_ms = round(rig.heartbeat_timeout_ns / 1e6)
        w(0x1016, 1, NodeId.CONTROLLER << 16 | timeout_ms,
          f"consumer heartbeat: controller (node 0x{NodeId.CONTROLLER:02X}), {timeout_ms} ms")
        w(0x6060, 0, CST_MODE, "modes of operation: cyclic synchronous torque")
        s = rig.scaling
        max_torque_mnm = s.max_torque_permille * s.rated_torque_mnm / 1000
        rated = rated_torque_mnm or s.rated_torque_mnm
        w(0x6072, 0, round(max_torque_mnm * 1000 / rated),
          f"max torque, per mille of 0x6076 = {rated} mN m (the rig's limit: "
          f"{max_torque_mnm / 1000:g} N m)")
    return writes


def check_scaling(rig: RigConfig, drive: DeviceReport) -> tuple[Scaling, list[str]]:
    """The rig's scaling against what the drive reported; the scaling to run with and a line
    per value adopted. Raises :class:`BringupError` (one line: object, both values).

    0x608F position encoder resolution and 0x6091 gear ratio describe the machine the rig's
    conversions of position and velocity assume (and 0x6064's unit): a difference means the
    rig's model or the drive's setting is wrong, which only a person can tell: refused.
    0x6076 motor rated torque is the motor's own, and only the unit of the torque objects
    (0x6071, 0x6077 and 0x6072 are per mille of it): adopted, the rig's limit kept in N m.
    """
    s = rig.scaling
    nid = drive.node_id
    if drive.encoder_resolution:
        increments, revolutions = drive.encoder_resolution
        if not revolutions or Fraction(increments, revolutions) != s.motor_counts_per_rev:
            raise BringupError(
                f"node {nid}: position encoder resolution 0x608F = {increments} increments / "
                f"{revolutions} motor revolutions, the rig's Scaling.motor_counts_per_rev = "
                f"{s.motor_counts_per_rev}: refused (cart position and velocity would be "
                "scaled wrong); make them agree")
    if drive.gear_ratio:
        motor, shaft = drive.gear_ratio
        if not shaft or not math.isclose(motor / shaft, s.gear_ratio, rel_tol=1e-6):
            raise BringupError(
                f"node {nid}: gear ratio 0x6091 = {motor} motor / {shaft} shaft revolutions, "
                f"the rig's Scaling.gear_ratio = {s.gear_ratio:g}: refused (cart force, "
                "position and velocity would be scaled wrong); make them agree")
    rated = drive.rated_torque_mnm
    if rated is None or rated == s.rated_torque_mnm:
        return s, []
    limit_mnm = s.max_torque_permille * s.rated_torque_mnm / 1000
    permille = round(limit_mnm * 1000 / rated)
    try:
        adopted = dataclasses.replace(s, rated_torque_nm=rated / 1000,
                                      max_torque_permille=permille)
    except RigError as exc:
        raise BringupError(f"node {nid}: motor rated torque 0x6076 = {rated} mN m cannot carry "
                           f"the rig's torque limit {limit_mnm / 1000:g} N m: {exc}") from exc
    return adopted, [f"node {nid}: motor rated torque 0x6076 = {rated} mN m, the rig's "
                     f"Scaling.rated_torque_nm = {s.rated_torque_nm:g} N m: adopted the drive's "
                     f"(torques on the bus are per mille of it; 0x6072 = {permille} keeps the "
                     f"rig's limit of {limit_mnm / 1000:g} N m)"]


# ---- on the bus -----------------------------------------------------------------------------

def _sdo_error(node_id: int, action: str, exc: Exception) -> BringupError:
    from canopen.sdo import SdoAbortedError

    if isinstance(exc, SdoAbortedError):
        return BringupError(f"node {node_id}: {action} refused: SDO abort 0x{exc.code:08X} "
                            f"({exc})")
    return BringupError(f"node {node_id}: {action}: no SDO response ({exc})")


class _Node:
    """One remote node during bring-up: SDO through the library, boot-up seen by heartbeat."""

    def __init__(self, network: canopen.Network, node_id: int, eds: Path) -> None:
        import canopen

        self.id = node_id
        self.role = role_of(node_id)
        self.node = canopen.RemoteNode(node_id, str(eds))
        network.add_node(self.node)
        self.booted = threading.Event()
        self.node.nmt.add_heartbeat_callback(self._heartbeat)

    def _heartbeat(self, state: int) -> None:
        if state == 0:
            self.booted.set()

    def read(self, index: int, sub: int = 0, *, required: bool = True) -> int | None:
        from canopen.sdo import SdoAbortedError, SdoCommunicationError

        var = _variable(self.node.object_dictionary, index, sub)
        try:
            data = self.node.sdo.upload(index, sub)
        except SdoAbortedError as exc:
            if exc.code in (0x06020000, 0x06090011) and not required:
                return None
            if exc.code in (0x06020000, 0x06090011):
                raise BringupError(f"node {self.id}: the {self.role} lacks required object "
                                   f"0x{index:04X}:{sub:02X} ({_describe(index)}): SDO abort "
                                   f"0x{exc.code:08X}") from exc
            raise _sdo_error(self.id, f"reading 0x{index:04X}:{sub:02X}", exc) from exc
        except SdoCommunicationError as exc:
            raise _sdo_error(self.id, f"reading 0x{index:04X}:{sub:02X} "
                                      f"({_describe(index)})", exc) from exc
        return int(var.decode_raw(data))

    def write(self, w: Write) -> None:
        from canopen.sdo import SdoAbortedError, SdoCommunicationError

        var = _variable(self.node.object_dictionary, w.index, w.subindex)
        try:
            self.node.sdo.download(w.index, w.subindex, var.encode_raw(w.value))
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise _sdo_error(self.id, f"writing 0x{w.index:04X}:{w.subindex:02X} = "
                                      f"0x{w.value:X} ({w.what})", exc) from exc


def bring_up(network: canopen.Network | None, rig: RigConfig, *,
             node_ids: Sequence[int] = (NodeId.DRIVE, NodeId.ENC_LOWER, NodeId.ENC_UPPER),
             eds: dict[int, Path] | None = None, dry_run: bool = False,
             boot_timeout_s: float = 2.0, sdo_timeout_s: float = 0.5,
             mode_timeout_s: float = 1.0, wait_boot: bool = False, start: bool = True,
             progress: Callable[[str], None] | None = None,
             clock: BringupClock | None = None) -> BringupReport:
    """Bring the nodes up on ``network`` (connected); ``dry_run``: plan from the EDS only,
    touch no bus (``network`` may be None); ``start``: NMT start them at the end; ``clock``:
    how to wait (default: the wall clock). Raises :class:`BringupError`."""
    import canopen

    clock = clock if clock is not None else WallClock()  # a Network with no nodes is falsy

    say = progress or (lambda line: None)
    files = {nid: Path((eds or {}).get(nid) or default_eds(nid)) for nid in node_ids}
    reports = {nid: DeviceReport(nid, role_of(nid), str(files[nid])) for nid in node_ids}
    dictionaries = {}
    for nid in node_ids:
        try:
            dictionaries[nid] = canopen.import_od(str(files[nid]), nid)
        except Exception as exc:  # the library raises what its parsers raise
            raise BringupError(f"node {nid}: cannot read EDS {files[nid]}: {exc}") from exc
        reports[nid].missing = check_dictionary(dictionaries[nid], nid, role_of(nid))
    if dry_run:
        for nid in node_ids:
            for w in plan(dictionaries[nid], nid, role_of(nid), rig, None):
                reports[nid].written.append(asdict(w))
        return BringupReport(list(reports.values()), dry_run=True)
    if network is None:
        raise BringupError("no bus to bring up on")
    nodes = {nid: _Node(network, nid, files[nid]) for nid in node_ids}
    for n in nodes.values():
        n.node.sdo.RESPONSE_TIMEOUT = clock.sdo_client_timeout(sdo_timeout_s)
    # 1. boot
    if not wait_boot:
        for n in nodes.values():
            network.send_message(0, bytes([NmtCommand.RESET_COMMUNICATION, n.id]))
    deadline = clock.monotonic() + boot_timeout_s
    for n in nodes.values():
        if not clock.wait(n.booted, deadline - clock.monotonic()):
            raise BringupError(f"node {n.id}: no boot-up message within {boot_timeout_s:g} s "
                               "(is it powered and on this bus at this bit rate?)")
        say(f"node {n.id}: booted")
    # 2. identify and check
    for n in nodes.values():
        r = reports[n.id]
        r.device_type = n.read(0x1000)
        profile = (r.device_type or 0) & 0xFFFF
        if profile != PROFILE[n.role]:
            raise BringupError(f"node {n.id}: device type 0x{r.device_type:08X} is CiA "
                               f"{profile}, the rig's {n.role} must be CiA {PROFILE[n.role]}")
        for sub, name in ((1, "vendor_id"), (2, "product_code"), (3, "revision"),
                          (4, "serial")):
            if _has(n.node.object_dictionary, 0x1018, sub):
                value = n.read(0x1018, sub, required=sub == 1)
                if value is not None:
                    r.identity[name] = value
        if n.role == "drive":
            modes = n.read(0x6502) or 0
            r.supported_modes = [MODE_NAMES.get(b + 1, f"bit{b}") for b in range(32)
                                 if modes >> b & 1]
            if not modes & CST_BIT:
                raise BringupError(f"node {n.id}: the drive does not support cyclic "
                                   f"synchronous torque (0x6502 = 0x{modes:08X}: "
                                   f"{', '.join(r.supported_modes) or 'no modes'})")
            r.rated_torque_mnm = n.read(0x6076)
            if not r.rated_torque_mnm:
                raise BringupError(f"node {n.id}: motor rated torque 0x6076 is 0")
            for index, into in ((0x608F, r.encoder_resolution), (0x6091, r.gear_ratio)):
                od = n.node.object_dictionary
                if _has(od, index, 1) and _has(od, index, 2):
                    values = [n.read(index, sub, required=False) for sub in (1, 2)]
                    if None not in values:
                        into.extend(v for v in values if v is not None)
        say(f"node {n.id}: CiA {profile} {n.role}, identity {r.identity}")
    scaling, adopted = rig.scaling, list[str]()
    for n in nodes.values():
        if n.role == "drive":
            scaling, adopted = check_scaling(rig, reports[n.id])
    for line in adopted:
        say(line)
    # 3. configure
    for n in nodes.values():
        r = reports[n.id]
        for w in plan(dictionaries[n.id], n.id, n.role, rig, r.rated_torque_mnm):
            n.write(w)
            r.written.append(asdict(w))
        if n.role == "drive":
            end = clock.monotonic() + mode_timeout_s
            while (shown := n.read(0x6061)) != CST_MODE:
                if clock.monotonic() > end:
                    raise BringupError(f"node {n.id}: modes of operation display 0x6061 = "
                                       f"{shown}, not {CST_MODE} (CST), {mode_timeout_s:g} s "
                                       "after 0x6060 = 10")
                clock.sleep(0.01)
            r.mode_display = shown
        say(f"node {n.id}: configured ({len(r.written)} SDO writes)")
    # 4. start
    if start:
        for n in nodes.values():
            network.send_message(0, bytes([NmtCommand.START, n.id]))
        say("NMT start sent")
    return BringupReport(list(reports.values()), dry_run=False, started=start,
                         scaling=scaling, adopted=adopted)


def bring_up_on_bus(bus: can.BusABC, rig: RigConfig, *, notifier_cycle_s: float = 0.02,
                    listeners: Sequence[Callable[[can.Message], object]] = (),
                    **options: Any) -> BringupReport:
    """:func:`bring_up` through a ``canopen.Network`` on ``bus``, which stays open and the
    caller's: the network's notifier thread is stopped before this returns (or raises), so
    nothing else reads the bus and a real-time loop after it has the CPU. ``listeners`` get
    every frame the network receives (a recorder, say), on the notifier's thread.
    ``options``: those of :func:`bring_up`."""
    import canopen

    network = canopen.Network(bus)
    # the notifier calls each with every message (canopen types the list as its own kind)
    network.listeners.extend(listeners)  # type: ignore[arg-type]
    network.NOTIFIER_CYCLE = notifier_cycle_s  # its thread notices the stop this soon
    network.connect()
    try:
        return bring_up(network, rig, **options)
    finally:
        notifier = network.notifier
        if notifier is not None:
            notifier.stop(max(1.0, 10 * notifier_cycle_s))
        network.notifier = None
        network.bus = None  # not the network's to shut down
