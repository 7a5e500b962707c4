"""The fault manipulator: a layer between the nodes and the bus that makes the bus hostile.

Like libcosim's manipulators it sits where a node's frames enter the bus, so it is the same in
virtual and in real time: :func:`with_faults` wraps each node so that what it sends passes the
layer (drop, delay, corrupt, duplicate, malformed, silence), and adds one node, ``faults``,
that injects frames of its own (spoof, babble, fuzz) and sends the delayed ones. Every
injected fault is an event (``/events``, source ``faults``; at the time of what its node was
handling, with ``clock_ns``, the run clock when the layer acted) and a count in
:meth:`FaultLayer.summary`. Random choices come from one generator per spec seeded from the
run's seed, so a virtual-time run is reproducible.

Spec syntax (``--fault SPEC``, repeatable): ``KIND[:KEY=VALUE[,KEY=VALUE...]]``, times in
seconds, IDs decimal or 0x-hex, several IDs joined with ``+``.

=========  =================================================  ==============================
kind       what it does                                       keys (required in caps)
=========  =================================================  ==============================
drop       loses a frame with probability p                   p, id, node, at, for
delay      holds a frame ``s`` seconds longer                 S, p, id, node, at, for
corrupt    flips ``bits`` random data bits                    p, bits, id, node, at, for
duplicate  sends a frame twice                                p, id, node, at, for
malformed  sends a frame with another DLC (cut or padded)     p, id, node, at, for
silence    the node's frames are lost (it stops)              NODE, at, for
spoof      frames with random payloads on ``id`` at ``rate``  ID, RATE, dlc, ext, at, for
babble     a flood of one fixed frame on ``id`` at ``rate``   ID, RATE, dlc, data, ext, at,
           (``data``: its payload in hex, else random)        for
fuzz       random frames (rig IDs and others, any DLC,        RATE, at, for
           some RTR or 29-bit) at ``rate`` on average
=========  =================================================  ==============================

``p`` defaults to 1, ``at`` to 0 and ``for`` to the rest of the run; ``id`` and ``node`` limit
the frame faults to frames with one of those IDs / from that node (default: all). Times count
from the network's start, the first NMT START as the bus delivered it (the same instant for
every process on a SocketCAN bus; a few microseconds into a virtual-time run); before it no
fault applies, so the start itself and what comes before it (bring-up) are left alone.

A run split over processes (``dip-rig drive`` and ``dip-rig control``) gives every process
the same specs, and each applies its share (:func:`with_faults`): a frame fault in the process
of the frame's sender, so each frame passes one layer; the injected frames from one process.
"""

from __future__ import annotations

import random
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal, get_args

from rig.bus.frames import Frame
from rig.bus.node import Interposed, Node, NodePort, SendHook
from rig.canopen.protocol import CobId, NmtCommand
from rig.errors import ConfigError
from rig.rig_config import NS, RigConfig, seconds_to_ns

FaultKind = Literal["drop", "delay", "corrupt", "duplicate", "malformed", "silence", "spoof",
                    "babble", "fuzz"]
KINDS: Final = get_args(FaultKind)
_FRAME_KINDS: Final = frozenset({"drop", "delay", "corrupt", "duplicate", "malformed",
                                 "silence"})
_INJECTED_KINDS: Final = frozenset({"spoof", "babble", "fuzz"})
_KEYS: Final[dict[str, frozenset[str]]] = {
    "drop": frozenset({"p", "id", "node", "at", "for"}),
    "delay": frozenset({"s", "p", "id", "node", "at", "for"}),
    "corrupt": frozenset({"p", "bits", "id", "node", "at", "for"}),
    "duplicate": frozenset({"p", "id", "node", "at", "for"}),
    "malformed": frozenset({"p", "id", "node", "at", "for"}),
    "silence": frozenset({"node", "at", "for"}),
    "spoof": frozenset({"id", "rate", "dlc", "ext", "at", "for"}),
    "babble": frozenset({"id", "rate", "dlc", "data", "ext", "at", "for"}),
    "fuzz": frozenset({"rate", "at", "for"}),
}
_REQUIRED: Final[dict[str, frozenset[str]]] = {
    "delay": frozenset({"s"}), "silence": frozenset({"node"}),
    "spoof": frozenset({"id", "rate"}), "babble": frozenset({"id", "rate"}),
    "fuzz": frozenset({"rate"}),
}
#: Mapped data length of the rig's frames (a spoof without ``dlc`` uses it, else 8).
RIG_LENGTHS: Final[dict[int, int]] = {
    CobId.NMT: 2, CobId.SYNC: 0, CobId.DRIVE_RPDO1: 4, CobId.DRIVE_TPDO1: 6,
    CobId.DRIVE_TPDO2: 6, CobId.ENC_LOWER_TPDO1: 8, CobId.ENC_UPPER_TPDO1: 8,
    CobId.DRIVE_EMCY: 8, CobId.ENC_LOWER_EMCY: 8, CobId.ENC_UPPER_EMCY: 8,
    CobId.DRIVE_HEARTBEAT: 1, CobId.ENC_LOWER_HEARTBEAT: 1, CobId.ENC_UPPER_HEARTBEAT: 1,
    CobId.CONTROLLER_HEARTBEAT: 1,
}
_MAX_RATE_HZ: Final = 100_000.0
INJECTOR_NAME: Final = "faults"


@dataclass(frozen=True)
class FaultSpec:
    """One parsed ``--fault`` spec; times in ns, ``rate_hz`` in 1/s."""

    text: str
    kind: FaultKind
    ids: frozenset[int] | None = None
    node: str | None = None
    p: float = 1.0
    at_ns: int = 0
    until_ns: int | None = None  # None: for good
    delay_ns: int = 0
    bits: int = 1
    rate_hz: float = 0.0
    dlc: int | None = None
    data: bytes | None = None
    extended: bool = False

    def active(self, now_ns: int) -> bool:
        return now_ns >= self.at_ns and (self.until_ns is None or now_ns < self.until_ns)

    def matches(self, frame: Frame, sender: str) -> bool:
        return ((self.ids is None or frame.can_id in self.ids)
                and (self.node is None or self.node == sender))


def _number(kind: str, key: str, value: str) -> float:
    try:
        number = float(value)
    except ValueError as exc:
        raise ConfigError(f"--fault {kind}: {key}={value!r} is not a number") from exc
    if not number >= 0 or number == float("inf"):
        raise ConfigError(f"--fault {kind}: {key}={value!r} must be finite and not negative")
    return number


def _ids(kind: str, value: str) -> frozenset[int]:
    ids = set()
    for part in value.split("+"):
        try:
            can_id = int(part.strip(), 0)
        except ValueError as exc:
            raise ConfigError(f"--fault {kind}: id={part!r} is not a CAN ID (0x201 or 513)"
                              ) from exc
        if not 0 <= can_id <= 0x1FFF_FFFF:
            raise ConfigError(f"--fault {kind}: CAN ID {part} does not fit 29 bits")
        ids.add(can_id)
    return frozenset(ids)


def parse_fault(text: str) -> FaultSpec:
    """A :class:`FaultSpec` from ``KIND[:KEY=VALUE,...]``; ConfigError with a one-line reason."""
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise ConfigError(f"--fault {text!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    values: dict[str, str] = {}
    for item in filter(None, (i.strip() for i in rest.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip().lower()
        if not sep or not value.strip():
            raise ConfigError(f"--fault {text!r}: expected KEY=VALUE, got {item!r}")
        if key not in _KEYS[kind]:
            raise ConfigError(f"--fault {text!r}: {kind} takes {', '.join(sorted(_KEYS[kind]))}"
                              f", not {key!r}")
        values[key] = value.strip()
    missing = _REQUIRED.get(kind, frozenset()) - set(values)
    if missing:
        raise ConfigError(f"--fault {text!r}: {kind} needs {', '.join(sorted(missing))}")
    fields: dict[str, object] = {}
    for key, value in values.items():
        if key == "id":
            fields["ids"] = _ids(kind, value)
        elif key == "node":
            fields["node"] = value
        elif key == "p":
            p = _number(kind, key, value)
            if p > 1:
                raise ConfigError(f"--fault {text!r}: p={value} is not a probability (0..1)")
            fields["p"] = p
        elif key == "at":
            fields["at_ns"] = seconds_to_ns(_number(kind, key, value), f"--fault {kind} at")
        elif key == "s":
            fields["delay_ns"] = seconds_to_ns(_number(kind, key, value), f"--fault {kind} s")
        elif key == "bits":
            bits = _number(kind, key, value)
            if bits != int(bits) or not 1 <= bits <= 64:
                raise ConfigError(f"--fault {text!r}: bits={value} must be a whole 1..64")
            fields["bits"] = int(bits)
        elif key == "rate":
            rate = _number(kind, key, value)
            if not 0 < rate <= _MAX_RATE_HZ:
                raise ConfigError(f"--fault {text!r}: rate={value} must be in (0, "
                                  f"{_MAX_RATE_HZ:g}] frames/s")
            fields["rate_hz"] = rate
        elif key == "dlc":
            dlc = _number(kind, key, value)
            if dlc != int(dlc) or dlc > 8:
                raise ConfigError(f"--fault {text!r}: dlc={value} must be a whole 0..8")
            fields["dlc"] = int(dlc)
        elif key == "data":
            try:
                payload = bytes.fromhex(value)
            except ValueError as exc:
                raise ConfigError(f"--fault {text!r}: data={value!r} is not hex") from exc
            if len(payload) > 8:
                raise ConfigError(f"--fault {text!r}: data has {len(payload)} bytes, max 8")
            fields["data"] = payload
        elif key == "ext":
            fields["extended"] = value.lower() in ("1", "true", "yes")
    at = int(fields.get("at_ns", 0))  # type: ignore[call-overload]
    if "for" in values:
        fields["until_ns"] = at + seconds_to_ns(_number(kind, "for", values["for"]),
                                                f"--fault {kind} for")
    spec = FaultSpec(text=text.strip(), kind=kind, **fields)  # type: ignore[arg-type]
    for can_id in spec.ids or ():
        if can_id > 0x7FF and not spec.extended and kind in ("spoof", "babble"):
            raise ConfigError(f"--fault {text!r}: ID 0x{can_id:X} needs ext=1 (29 bits)")
    return spec


def parse_faults(texts: Sequence[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(t) for t in texts)


class FaultLayer:
    """The faults of one run (of this process's share of it) and their counts. Build with
    :func:`with_faults`; ``inject``: this process sends the spoof, babble and fuzz frames."""

    def __init__(self, specs: Sequence[FaultSpec], seed: int, *, inject: bool = True,
                 origin_ns: int | None = None) -> None:
        self.specs = tuple(specs)
        self.inject = inject
        self._rngs = [random.Random(f"{seed}:fault:{i}:{s.text}") for i, s in enumerate(specs)]
        self._frame_specs = [(s, r) for s, r in zip(self.specs, self._rngs, strict=True)
                             if s.kind in _FRAME_KINDS]
        self.counts: dict[str, int] = {}
        #: Fault time 0 (run ns): given, or the network's start (the first NMT START seen).
        self.origin_ns = origin_ns
        self.injector = _Injector(self)

    def summary(self) -> dict[str, object]:
        return {"specs": [s.text for s in self.specs], "injected": dict(self.counts)}

    def _count(self, spec: FaultSpec, frame: Frame, sender: str, now_ns: int,
               **more: object) -> None:
        # the event has the time of the event being handled; ``clock_ns`` is the run clock
        # when the layer acted (later in real time, when the loop woke late)
        self.counts[spec.kind] = self.counts.get(spec.kind, 0) + 1
        self.injector.port.event(INJECTOR_NAME, spec.kind, {
            "spec": spec.text, "can_id": frame.can_id, "sender": sender,
            "data": frame.data.hex(), "clock_ns": now_ns, **more})

    def hook(self, sender: str) -> SendHook:
        """The layer in the send path of node ``sender`` (rig.bus.node.Interposed)."""
        return lambda frame, port: self.outgoing(frame, sender, port)

    def outgoing(self, frame: Frame, sender: str, port: NodePort) -> None:
        """A node sends ``frame`` through ``port``: apply the frame faults, then send."""
        now = port.now_ns()
        if self.origin_ns is None:  # the network has not started: no fault yet
            port.send(frame)
            return
        t = now - self.origin_ns
        copies = 1
        delay = 0
        for spec, rng in self._frame_specs:
            if not spec.active(t) or not spec.matches(frame, sender):
                continue
            if spec.kind == "silence":
                self._count(spec, frame, sender, now)
                return
            if spec.p < 1.0 and rng.random() >= spec.p:
                continue
            if spec.kind == "drop":
                self._count(spec, frame, sender, now)
                return
            if spec.kind == "corrupt" and frame.data:
                data = bytearray(frame.data)
                for _ in range(spec.bits):
                    bit = rng.randrange(len(data) * 8)
                    data[bit // 8] ^= 1 << (bit % 8)
                self._count(spec, frame, sender, now, corrupted=bytes(data).hex())
                frame = frame._replace(data=bytes(data))
            elif spec.kind == "malformed":
                n = rng.choice([k for k in range(9) if k != len(frame.data)])
                cut = (frame.data + bytes(rng.randrange(256) for _ in range(8)))[:n]
                self._count(spec, frame, sender, now, dlc=n)
                frame = frame._replace(data=cut)
            elif spec.kind == "duplicate":
                self._count(spec, frame, sender, now)
                copies += 1
            elif spec.kind == "delay":
                self._count(spec, frame, sender, now, delay_ns=spec.delay_ns)
                delay += spec.delay_ns
        for _ in range(copies):
            if delay:
                self.injector.later(now + delay, frame, port)
            else:
                port.send(frame)


_FUZZ_OTHER_SHARE: Final = 0.3  # of fuzz frames on IDs the rig does not use


class _Injector(Node):
    """Sends the injected frames (spoof, babble, fuzz) and the delayed ones; listens for the
    network's start (it refuses nothing: a bad frame there is for the other nodes to count)."""

    name = INJECTOR_NAME
    accepts = remote_ok = frozenset({int(CobId.NMT)})

    def __init__(self, layer: FaultLayer) -> None:
        super().__init__()
        self._layer = layer
        self._held: dict[str, tuple[Frame, NodePort]] = {}
        self._n = 0
        self._babble: dict[int, Frame] = {}

    def later(self, at_ns: int, frame: Frame, port: NodePort) -> None:
        self._n += 1
        tag = f"held:{self._n}"
        self._held[tag] = (frame, port)
        self.port.arm_timer(at_ns, tag)

    def start(self, now_ns: int) -> None:
        if self._layer.origin_ns is not None:  # given: no waiting for the network's start
            self._begin(max(now_ns, self._layer.origin_ns))

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        data = frame.data
        if (self._layer.origin_ns is not None or frame.is_remote or len(data) != 2
                or data[0] != NmtCommand.START):
            return
        self._layer.origin_ns = now_ns
        self._begin(now_ns)

    def _begin(self, origin_ns: int) -> None:
        layer = self._layer
        if layer.inject:
            for i, spec in enumerate(layer.specs):
                if spec.kind in _INJECTED_KINDS:
                    self.port.arm_timer(origin_ns + spec.at_ns, f"inject:{i}")

    def on_timer(self, tag: str, now_ns: int) -> None:
        what, _, key = tag.partition(":")
        if what == "held":
            frame, port = self._held.pop(tag)
            port.send(frame)
            return
        i = int(key)
        spec, rng = self._layer.specs[i], self._layer._rngs[i]
        if not spec.active(now_ns - (self._layer.origin_ns or 0)):
            return
        frame = self._make(i, spec, rng)
        self._layer._count(spec, frame, self.name, self.port.now_ns(),
                           extended=frame.is_extended,
                           remote=frame.is_remote)
        self.port.send(frame)
        period = NS / spec.rate_hz
        step = rng.uniform(0.0, 2.0 * period) if spec.kind == "fuzz" else period
        self.port.arm_timer(now_ns + max(1, round(step)), tag)

    def _make(self, i: int, spec: FaultSpec, rng: random.Random) -> Frame:
        if spec.kind == "babble" and i in self._babble:
            return self._babble[i]
        if spec.kind == "fuzz":
            extended = rng.random() < 0.1
            if rng.random() < _FUZZ_OTHER_SHARE or extended:
                can_id = rng.randrange(1 << (29 if extended else 11))
            else:
                can_id = int(rng.choice(list(RIG_LENGTHS)))
            n = rng.randrange(9)
            remote = rng.random() < 0.1
            return Frame(can_id, b"" if remote else rng.randbytes(n), extended, remote)
        ids = sorted(spec.ids or ())
        can_id = ids[0] if len(ids) == 1 else rng.choice(ids)
        n = spec.dlc if spec.dlc is not None else RIG_LENGTHS.get(can_id, 8)
        payload = spec.data if spec.data is not None else rng.randbytes(n)
        frame = Frame(can_id, payload, spec.extended)
        if spec.kind == "babble":
            self._babble[i] = frame
        return frame

    def summary(self) -> dict[str, object]:
        return self._layer.summary()


def with_faults(nodes: Sequence[Node], rig: RigConfig, *, elsewhere: Collection[str] = (),
                inject: bool = True, origin_ns: int | None = None
                ) -> tuple[list[Node], FaultLayer | None]:
    """``nodes`` with ``rig.faults`` applied (the list to run, and the layer), or as they are.
    The specs' times count from ``origin_ns`` (run ns) if given, else from the network's
    start (what comes before it, a bring-up say, is then left alone).

    In a run split over processes each wraps its own nodes: ``elsewhere`` names the nodes the
    other processes run (a ``node=`` spec naming one of them applies there, not here), and
    only the process with ``inject`` sends the spoof, babble and fuzz frames.

    Raises ConfigError for a bad spec or a ``node=`` that names no node.
    """
    if not rig.faults:
        return list(nodes), None
    specs = parse_faults(rig.faults)
    names = {n.name for n in nodes} | set(elsewhere)
    for spec in specs:
        if spec.node is not None and spec.node not in names:
            raise ConfigError(f"--fault {spec.text!r}: no node {spec.node!r} "
                              f"(nodes: {', '.join(sorted(names))})")
    layer = FaultLayer(specs, rig.seed, inject=inject, origin_ns=origin_ns)
    return [*(Interposed(n, layer.hook(n.name)) for n in nodes), layer.injector], layer


def combined_summary(*summaries: Mapping[str, Any] | None) -> dict[str, object]:
    """One run's :meth:`FaultLayer.summary` from those of its processes (None: a process
    that ran no layer or left no summary): the specs, each kind's count summed."""
    specs: list[str] = []
    injected: dict[str, int] = {}
    for summary in summaries:
        if not summary:
            continue
        specs = specs or list(summary.get("specs", []))
        for kind, n in dict(summary.get("injected", {})).items():
            injected[kind] = injected.get(kind, 0) + int(n)
    return {"specs": specs, "injected": injected} if specs else {}


__all__ = ["KINDS", "FaultLayer", "FaultSpec", "combined_summary", "parse_fault",
           "parse_faults", "with_faults"]
