"""CANopen slave behaviour of a simulated device: object dictionary, SDO server, PDO mapping.

The dictionary comes from the device's EDS (``canopen.objectdictionary.import_od``); the SDO
server is the ``canopen`` library's ``SdoServer`` (expedited, segmented and block transfers),
fed one request frame at a time by the node, its replies sent through the node's port. So it
runs unchanged in virtual time and on the real-time runner: no thread, no ``canopen.Network``.

What is written here rather than taken from the library, and why: ``canopen.LocalNode`` would
hold the values, but its NMT slave and PDOs run heartbeats and event timers on threads of a
``canopen.Network`` (wall clock), which virtual time cannot have. So :class:`SlaveDictionary`
keeps the values itself (the ``get_data``/``set_data`` the library's server calls), with live
reads (statusword, positions: sampled when read) and write hooks (the device acting on a
controlword or a mode); and :class:`PdoCodec` compiles a PDO mapping into one
``struct.Struct`` so the hot path packs a PDO in one call, rebuilt when a mapping changes.

CiA 301 rules the dictionary enforces on SDO writes: a PDO's COB-ID may change only while the
PDO is invalid (bit 31), its mapping only while it is invalid and its sub-index 0 is 0; writing
sub-index 0 checks the mapping (objects exist, are mappable, lengths match, at most 64 bits).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, cast

from canopen.objectdictionary import ObjectDictionary, ODVariable, import_od
from canopen.sdo import SdoAbortedError, SdoServer
from mypy_extensions import mypyc_attr

from rig.bus.frames import Frame, new_frame
from rig.bus.node import Node, NodePort
from rig.canopen.protocol import SDO_RX_BASE, SDO_TX_BASE, NmtState
from rig.errors import FrameLengthError, ProtocolError

Key = tuple[int, int]
LiveRead = Callable[[], int]
WriteHook = Callable[[int], None]  # the decoded value; raise SdoAbortedError to refuse

PDO_INVALID: Final = 1 << 31
_COB_ID_MASK: Final = 0x7FF  # 11-bit identifiers only (bit 29 = extended is refused)
_EXTENDED: Final = 1 << 29

# CiA 301 SDO abort codes used here
ABORT_UNSUPPORTED: Final = 0x06010000  # unsupported access to an object
ABORT_NOT_IN_OD: Final = 0x06020000
ABORT_CANNOT_MAP: Final = 0x06040041
ABORT_PDO_TOO_LONG: Final = 0x06040042
ABORT_SUBINDEX: Final = 0x06090011
ABORT_VALUE_RANGE: Final = 0x06090030
ABORT_DEVICE_STATE: Final = 0x08000022

_FORMATS: Mapping[int, str] = {
    0x01: "?", 0x02: "b", 0x03: "h", 0x04: "i", 0x05: "B", 0x06: "H", 0x07: "I", 0x08: "f",
    0x11: "d", 0x15: "q", 0x1B: "Q",
}


@functools.lru_cache(maxsize=32)
def _definitions(eds: str, node_id: int) -> ObjectDictionary:
    """The EDS parsed once per process (50 ms a device): the definitions are never changed,
    values live in each :class:`SlaveDictionary`."""
    return import_od(eds, node_id)


@functools.lru_cache(maxsize=32)
def _eds_values(eds: str, node_id: int) -> tuple[tuple[Key, ODVariable, bytes], ...]:
    """Every variable of the EDS with its default encoded (an object without one holds 0, or
    nothing for a string), in the dictionary's order: a reset copies these (encoding them
    was most of a device's construction, which every episode pays)."""
    out = []
    od = _definitions(eds, node_id)
    for index in od:
        obj = od[index]
        for var in [obj] if isinstance(obj, ODVariable) else list(obj.values()):
            value = var.default
            if value is None:
                value = 0 if var.data_type in _FORMATS else b""
            out.append(((index, var.subindex), var, var.encode_raw(value)))
    return tuple(out)


def _abort(code: int) -> SdoAbortedError:
    return SdoAbortedError(code)


class SlaveDictionary:
    """A device's object dictionary with values, as the library's ``SdoServer`` expects it.

    ``defaults`` override the EDS default values (the rig's configuration: heartbeat times,
    torque limits); a reset restores them. ``live`` objects are read from the device when
    read; ``hooks`` see every accepted write (SDO or RPDO) after it is stored.
    """

    def __init__(self, eds: str | Path, node_id: int,
                 defaults: Mapping[Key, int] | None = None) -> None:
        self.node_id = node_id
        self.eds = str(eds)
        self.object_dictionary: ObjectDictionary = _definitions(self.eds, node_id)
        self._defaults = dict(defaults or {})
        self.values: dict[Key, bytes] = {}  # encoded, as SDO carries them
        self.live: dict[Key, LiveRead] = {}
        self.hooks: dict[Key, WriteHook] = {}
        self.on_pdo_change: Callable[[], None] | None = None
        for key in self._defaults:
            self.variable(*key)  # a default for an object the EDS lacks is a bug: fail early
        self.reset(0x0000, 0xFFFF)

    # --- look-up ---------------------------------------------------------------------------
    def variable(self, index: int, subindex: int = 0) -> ODVariable:
        """The dictionary entry, or the SDO abort a master would get for it."""
        od = self.object_dictionary
        if index not in od:
            raise _abort(ABORT_NOT_IN_OD)
        obj = od[index]
        if isinstance(obj, ODVariable):
            if subindex != 0:
                raise _abort(ABORT_SUBINDEX)
            return obj
        if subindex not in obj:
            raise _abort(ABORT_SUBINDEX)
        return obj[subindex]

    def __contains__(self, key: Key) -> bool:
        try:
            self.variable(*key)
        except SdoAbortedError:
            return False
        return True

    def get(self, index: int, subindex: int = 0) -> int:
        """The object's value now (a live one read from the device)."""
        read = self.live.get((index, subindex))
        if read is not None:
            return read()
        return cast(int, self.variable(index, subindex).decode_raw(self.values[index, subindex]))

    def set(self, index: int, subindex: int, value: int) -> None:
        """Store a value from inside the device: no access check, no hooks."""
        self.values[index, subindex] = self.variable(index, subindex).encode_raw(value)

    def reset(self, first: int, last: int) -> None:
        """Restore objects ``first..last`` to their defaults (CiA 301 reset node: all,
        reset communication: 0x1000..0x1FFF)."""
        defaults, values = self._defaults, self.values
        for key, var, eds_value in _eds_values(self.eds, self.node_id):
            if first <= key[0] <= last:
                value = defaults.get(key)
                values[key] = eds_value if value is None else var.encode_raw(value)
        if first <= 0x1400 and last >= 0x1BFF and self.on_pdo_change is not None:
            self.on_pdo_change()

    # --- what SdoServer calls ------------------------------------------------------------
    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        var = self.variable(index, subindex)
        if check_readable and not var.readable:
            raise _abort(0x06010001)
        read = self.live.get((index, subindex))
        if read is not None:
            return var.encode_raw(read())
        return self.values[index, subindex]

    def set_data(self, index: int, subindex: int, data: bytes | bytearray,
                 check_writable: bool = False) -> None:
        var = self.variable(index, subindex)
        if check_writable and not var.writable:
            raise _abort(0x06010002)
        fmt = _FORMATS.get(var.data_type or 0)
        if fmt is not None and len(data) != struct.calcsize("<" + fmt):
            raise _abort(0x06070010)
        data = bytes(data)
        value = cast(int, var.decode_raw(data)) if fmt is not None else 0
        if fmt is not None and (
            (var.min is not None and value < var.min) or (var.max is not None and value > var.max)
        ):
            raise _abort(ABORT_VALUE_RANGE)
        pdo_object = 0x1400 <= index <= 0x1BFF
        if pdo_object:
            self._check_pdo_write(index, subindex, value)
        hook = self.hooks.get((index, subindex))
        old = self.values.get((index, subindex))
        self.values[index, subindex] = data
        if hook is not None:
            try:
                hook(value)
            except SdoAbortedError:
                if old is not None:
                    self.values[index, subindex] = old
                raise
        if pdo_object and self.on_pdo_change is not None:
            self.on_pdo_change()

    # --- CiA 301 PDO parameter rules -----------------------------------------------------
    def _check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        mapping = index & 0x0200 != 0  # 0x16xx / 0x1Axx
        comm = index & ~0x0200
        if comm not in self.object_dictionary:
            raise _abort(ABORT_NOT_IN_OD)
        valid = not self.get(comm, 1) & PDO_INVALID
        if not mapping:
            if subindex == 1:
                if value & _EXTENDED:
                    raise _abort(ABORT_VALUE_RANGE)
                if valid and not value & PDO_INVALID \
                        and (value ^ self.get(comm, 1)) & _COB_ID_MASK:
                    raise _abort(ABORT_VALUE_RANGE)  # a valid PDO's COB-ID is fixed
            elif subindex == 2 and 241 <= value <= 253:
                raise _abort(ABORT_VALUE_RANGE)  # reserved transmission types
            elif subindex == 2 and index >= 0x1800 and value > 240:
                raise _abort(ABORT_VALUE_RANGE)  # these devices send TPDOs on SYNC only
            return
        if valid:
            raise _abort(ABORT_DEVICE_STATE)
        if subindex != 0:
            if self.get(index, 0) != 0:
                raise _abort(ABORT_DEVICE_STATE)
            return
        entries = [self.get(index, n) for n in range(1, value + 1)] if value else []
        if any((index, n) not in self for n in range(1, value + 1)):
            raise _abort(ABORT_VALUE_RANGE)
        PdoCodec.build(self, entries, receive=index < 0x1800)


@dataclass(frozen=True, slots=True)
class PdoCodec:
    """One PDO's mapping compiled: the mapped objects in order and their ``struct``."""

    keys: tuple[Key, ...]
    codec: struct.Struct
    spans: tuple[tuple[int, int], ...]  # each object's bytes in the PDO

    @classmethod
    def build(cls, od: SlaveDictionary, entries: list[int], *, receive: bool) -> PdoCodec:
        """Compile mapping entries (index << 16 | sub << 8 | bits), or raise the SDO abort
        CiA 301 prescribes for a mapping the device cannot take."""
        keys, fmt, bits, spans = [], "<", 0, []
        for entry in entries:
            index, sub, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            try:
                var = od.variable(index, sub)
            except SdoAbortedError as exc:
                raise _abort(ABORT_CANNOT_MAP) from exc
            char = _FORMATS.get(var.data_type or 0)
            if (char is None or not var.pdo_mappable or length != len(var)
                    or not (var.writable if receive else var.readable) or char == "?"):
                raise _abort(ABORT_CANNOT_MAP)
            keys.append((index, sub))
            spans.append((bits // 8, (bits + length) // 8))
            fmt += char
            bits += length
        if bits > 64:
            raise _abort(ABORT_PDO_TOO_LONG)
        return cls(tuple(keys), struct.Struct(fmt), tuple(spans))


@dataclass(frozen=True, slots=True)
class Pdo:
    """A PDO as its communication and mapping parameters configure it now."""

    number: int  # 1-based
    cob_id: int
    valid: bool
    transmission_type: int
    codec: PdoCodec


#: read_pdos' results by (EDS, node, base, the stored bytes of the PDO parameters): every
#: episode builds its devices afresh on the same few configurations, and reading them through
#: the library's dictionary cost a device 0.4 M instructions. Pdo and PdoCodec are frozen.
_PDO_CACHE: Final[dict[tuple[str, int, int, tuple[bytes, ...]], tuple[Pdo, ...]]] = {}
_PDO_CACHE_SIZE: Final = 256


def read_pdos(od: SlaveDictionary, comm_base: int) -> list[Pdo]:
    """The PDOs (RPDOs for 0x1400, TPDOs for 0x1800) the dictionary configures, in order."""
    last = comm_base + 0x3FF  # communication and mapping parameters
    if any(comm_base <= index <= last for index, _ in od.live):  # read live: not cacheable
        return _read_pdos(od, comm_base)
    key = (od.eds, od.node_id, comm_base,
           tuple(v for (index, _), v in od.values.items() if comm_base <= index <= last))
    found = _PDO_CACHE.get(key)
    if found is None:
        found = tuple(_read_pdos(od, comm_base))
        if len(_PDO_CACHE) < _PDO_CACHE_SIZE:
            _PDO_CACHE[key] = found
    return list(found)


def _read_pdos(od: SlaveDictionary, comm_base: int) -> list[Pdo]:
    pdos = []
    for n in range(512):
        comm = comm_base + n
        if comm not in od.object_dictionary:
            break
        cob = od.get(comm, 1)
        count = od.get(comm + 0x200, 0)
        entries = [od.get(comm + 0x200, k) for k in range(1, count + 1)]
        codec = PdoCodec.build(od, entries, receive=comm_base == 0x1400)
        pdos.append(Pdo(n + 1, cob & _COB_ID_MASK, not cob & PDO_INVALID, od.get(comm, 2), codec))
    return pdos


class _SdoNetwork:
    """The one thing the library's SDO server needs of a network: sending its reply."""

    __slots__ = ("port",)

    def __init__(self) -> None:
        self.port: NodePort | None = None

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        if self.port is not None:
            self.port.send(Frame(can_id, bytes(data)))


class SdoEndpoint:
    """The device's SDO server: feed it request frames, it answers through the port."""

    def __init__(self, od: SlaveDictionary) -> None:
        self.rx_cob_id = SDO_RX_BASE + od.node_id
        self.tx_cob_id = SDO_TX_BASE + od.node_id
        self._network = _SdoNetwork()
        self._server = SdoServer(self.rx_cob_id, self.tx_cob_id, od)
        self._server.network = cast(Any, self._network)

    def attach(self, port: NodePort) -> None:
        self._network.port = port

    def on_request(self, data: bytes, now_ns: int) -> None:
        """One request frame; a frame that is no SDO request (CiA 301: always 8 bytes), or that
        the library's server cannot even answer with an abort, is a ProtocolError, so the
        node counts and drops it like any other bad frame."""
        if len(data) != 8:
            raise FrameLengthError(f"SDO request with {len(data)} data bytes",
                                   expected=8, got=len(data))
        try:
            self._server.on_request(self.rx_cob_id, bytearray(data), now_ns / 1e9)
        except (struct.error, TypeError, ValueError, KeyError, IndexError) as exc:
            # e.g. a segment with no transfer begun: the server has no index to abort with
            raise ProtocolError(f"SDO request {bytes(data).hex()} fits no transfer: {exc}"
                                ) from exc


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled: see rig.compiled
class CanOpenSlave(Node):
    """A node with an object dictionary: SDO server, PDOs from the mapping, NMT resets.

    Subclasses set ``node_id`` and ``eds_path``, fill ``od.live`` / ``od.hooks`` and
    ``sampled`` (what a TPDO sends of the values sampled at SYNC: each object's index in
    ``samples``, which they fill before they call :meth:`send_tpdos` at SYNC), call it then,
    and :meth:`receive_rpdo` with an RPDO's data, and route SDO requests
    (``sdo.rx_cob_id``) to :meth:`on_sdo`.

    ``heartbeat_period_ns`` follows 0x1017 (0: no heartbeat); it stays the configured
    nanoseconds while 0x1017 holds their value in ms, so runs keep their exact timing.
    """

    node_id: int = 0
    eds_path: Path

    def __init__(self, defaults: Mapping[Key, int], heartbeat_period_ns: int) -> None:
        super().__init__()
        self.od = SlaveDictionary(self.eds_path, self.node_id, defaults)
        self.sdo = SdoEndpoint(self.od)
        self.sampled: dict[Key, int] = {}
        self.samples: list[int] = []
        self._configured_hb_ns = heartbeat_period_ns
        self.heartbeat_period_ns = heartbeat_period_ns
        self.nmt_state = NmtState.PRE_OPERATIONAL  # kept by the subclass's NMT handling
        self._syncs = 0
        # per valid TPDO: COB-ID, every n-th SYNC, pack, a read of each mapped object, and
        # its index in samples (-1: not sampled, read it)
        self._tpdo_plan: list[tuple[int, int, Callable[..., bytes], tuple[LiveRead, ...],
                                    tuple[int, ...]]] = []
        self._rpdos: dict[int, Pdo] = {}
        #: Called after an NMT reset restored the dictionary (True: reset node).
        self.on_dictionary_reset: Callable[[bool], None] | None = None
        self.od.hooks[0x1017, 0] = self._heartbeat_written
        self.od.on_pdo_change = self._rebuild_pdos
        self._rebuild_pdos()

    def attach(self, port: NodePort) -> None:
        super().attach(port)
        self.sdo.attach(port)

    def on_sdo(self, data: bytes, now_ns: int) -> None:
        """An SDO request arrived: the library's server answers it (any NMT state but
        Stopped, CiA 301)."""
        if not self.stopped:
            self.sdo.on_request(data, now_ns)

    @property
    def stopped(self) -> bool:
        return self.nmt_state == NmtState.STOPPED

    @property
    def operational(self) -> bool:
        return self.nmt_state == NmtState.OPERATIONAL

    # --- NMT resets ----------------------------------------------------------------------
    def reset_dictionary(self, *, application: bool) -> None:
        """Reset node (``application``): every object to its default; reset communication:
        0x1000..0x1FFF. The caller sends the boot-up message."""
        self.od.reset(0x0000, 0xFFFF) if application else self.od.reset(0x1000, 0x1FFF)
        self.heartbeat_period_ns = self._configured_hb_ns
        self._syncs = 0
        self._rebuild_pdos()
        if self.on_dictionary_reset is not None:
            self.on_dictionary_reset(application)

    def _heartbeat_written(self, ms: int) -> None:
        configured = self._configured_hb_ns
        self.heartbeat_period_ns = configured if ms * 1_000_000 == configured or \
            (ms and ms == round(configured / 1e6)) else ms * 1_000_000

    # --- PDOs ----------------------------------------------------------------------------
    def _rebuild_pdos(self) -> None:
        od, plan = self.od, []
        for pdo in read_pdos(od, 0x1800):
            if not pdo.valid:
                continue
            slots = tuple(self.sampled.get(key, -1) for key in pdo.codec.keys)
            reads = tuple(self._sample(slot) if slot >= 0 else
                          od.live.get(key) or self._stored(key)
                          for key, slot in zip(pdo.codec.keys, slots, strict=True))
            every = pdo.transmission_type or 1  # 0 (acyclic synchronous): with every SYNC
            plan.append((pdo.cob_id, every, pdo.codec.codec.pack, reads, slots))
        self._tpdo_plan = plan
        self._rpdos = {pdo.cob_id: pdo for pdo in read_pdos(od, 0x1400) if pdo.valid}

    def _stored(self, key: Key) -> LiveRead:
        return lambda: self.od.get(*key)

    def _sample(self, slot: int) -> LiveRead:
        return lambda: self.samples[slot]

    def send_tpdos(self) -> None:
        """A SYNC arrived in Operational: send each valid TPDO whose transmission type says
        so (1..240: every n-th SYNC)."""
        self._syncs += 1
        send, syncs, samples = self.port.send, self._syncs, self.samples
        for cob_id, every, pack, reads, slots in self._tpdo_plan:
            if every == 1 or syncs % every == 0:
                # the rig's mappings: two sampled objects each, read from the list directly
                if len(slots) == 2 and slots[0] >= 0 and slots[1] >= 0:
                    data = pack(samples[slots[0]], samples[slots[1]])
                else:
                    data = pack(*[read() for read in reads])
                send(new_frame(Frame, (cob_id, data, False, False)))

    def rpdo_synchronous(self, cob_id: int) -> bool:
        """Whether the RPDO on ``cob_id`` applies at the next SYNC (types 0..240)."""
        pdo = self._rpdos.get(cob_id)
        return pdo is not None and pdo.transmission_type <= 240

    def receive_rpdo(self, cob_id: int, data: bytes) -> bool:
        """Store an RPDO's values and run their hooks in mapping order; False (ignored) when
        the RPDO is not valid or the node is not Operational."""
        pdo = self._rpdos.get(cob_id)
        if pdo is None or not self.operational:
            return False
        codec = pdo.codec
        try:
            values = codec.codec.unpack(data)
        except struct.error as exc:
            raise FrameLengthError(f"RPDO 0x{cob_id:03X}: expected {codec.codec.size} data "
                                   f"bytes, got {len(data)} ({bytes(data).hex()})",
                                   expected=codec.codec.size, got=len(data)) from exc
        store, hooks = self.od.values, self.od.hooks
        keys, spans = codec.keys, codec.spans  # as many as values: one mapping made all three
        for i in range(len(keys)):  # by index: zip(..., strict=True) is a generic call
            key = keys[i]
            a, b = spans[i]
            store[key] = data[a:b]
            hook = hooks.get(key)
            if hook is not None:
                hook(values[i])
        return True
