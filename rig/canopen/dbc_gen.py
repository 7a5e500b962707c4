"""Write ``canopen.dbc`` from the rig's own definitions, so CAN tools decode its frames in SI.

Identifiers, enumerations and bit names come from :mod:`rig.canopen.protocol` and
:mod:`rig.canopen.cia402`,
factors from :class:`~rig.canopen.protocol.Scaling`, cycle times and bit rate from
:class:`~rig.rig_config.RigConfig`; nothing is written here a second time.
``tests/test_protocol.py`` fails when the committed ``canopen.dbc`` is not what
``render_dbc()`` makes of the defaults. Regenerate it with::

    python -m rig.canopen.dbc_gen rig/canopen/canopen.dbc

and write one for a run that had another scaling or timing with
``python -m rig.canopen.dbc_gen --log RUN.mcap RUN.dbc``.

Layout choices, because cantools (strict, its default) refuses overlapping signals: the
controlword and statusword are split into their CiA 402 bit fields (the word itself is not a
signal, so the fields tile bits 0-15 exactly); every bit field of a word carries the word's
object index in ``CANopenIndex``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from rig.canopen.cia402 import Command, Status
from rig.canopen.protocol import (
    CobId,
    EmcyCode,
    ErrorRegister,
    NmtCommand,
    NmtState,
    NodeId,
    Scaling,
    error_register_for,
)
from rig.rig_config import RigConfig

#: The DBC's node names.
NODE_NAMES: dict[NodeId, str] = {
    NodeId.CONTROLLER: "Controller",
    NodeId.DRIVE: "Drive",
    NodeId.ENC_LOWER: "EncoderLower",
    NodeId.ENC_UPPER: "EncoderUpper",
}
_DEVICES = (NodeId.DRIVE, NodeId.ENC_LOWER, NodeId.ENC_UPPER)

_CONTROLWORD = 0x6040
_STATUSWORD = 0x6041
_WORD_BITS = 16

# Statusword bits that rig.canopen.cia402.Status leaves unnamed (the rig's drive keeps them 0).
_STATUS_OTHER = [
    (8, 1, "ManufacturerSpecific8", "Bit 8, manufacturer specific."),
    (10, 1, "TargetReached", "Bit 10, target reached (not used in cyclic synchronous torque)."),
    (13, 1, "OperationModeSpecific13", "Bit 13, operation mode specific."),
    (14, 2, "ManufacturerSpecific14", "Bits 14-15, manufacturer specific."),
]
_STATUS_COMMENTS = {
    Status.READY_TO_SWITCH_ON: "Bit 0, ready to switch on.",
    Status.SWITCHED_ON: "Bit 1, switched on.",
    Status.OPERATION_ENABLED: "Bit 2, operation enabled: the drive applies the target torque.",
    Status.FAULT: "Bit 3, fault.",
    Status.VOLTAGE_ENABLED: "Bit 4, voltage enabled.",
    Status.QUICK_STOP: "Bit 5, quick stop, active low: 0 while a quick stop is in progress.",
    Status.SWITCH_ON_DISABLED: "Bit 6, switch on disabled.",
    Status.WARNING: "Bit 7, warning.",
    Status.REMOTE: "Bit 9, remote: the drive processes the controlword.",
    Status.INTERNAL_LIMIT_ACTIVE: "Bit 11, internal limit active: the target torque is "
                                  "saturated at max torque 0x6072.",
    Status.FOLLOWS_COMMAND: "Bit 12, drive follows the command value (cyclic synchronous "
                            "modes).",
}
# Controlword fields beside the device-control command in bits 0-3.
_CONTROL_OTHER = [
    (4, 3, "OperationModeSpecific", "Bits 4-6, operation mode specific."),
    (7, 1, "FaultReset", "Bit 7, fault reset on its rising edge."),
    (8, 1, "Halt", "Bit 8, halt."),
    (9, 1, "OperationModeSpecific9", "Bit 9, operation mode specific."),
    (10, 1, "Reserved10", "Bit 10, reserved."),
    (11, 5, "ManufacturerSpecific", "Bits 11-15, manufacturer specific."),
]
_COMMAND_BITS = 4


def camel(name: str) -> str:
    """``OPERATION_ENABLED`` -> ``OperationEnabled``: an enum member's name as a DBC name."""
    return "".join(part.capitalize() for part in name.split("_"))


def _choices(members: Iterable[Enum]) -> dict[int, str]:
    return {int(m.value): camel(m.name) for m in members}


@dataclass(frozen=True)
class _Signal:
    name: str
    start: int
    length: int
    signed: bool
    comment: str
    factor: float = 1
    unit: str = ""
    index: int = 0  # CANopen object, 0: none
    sub: int = 0
    choices: dict[int, str] | None = None
    minimum: int | None = None  # raw range, default: the field's
    maximum: int | None = None

    def raw_range(self) -> tuple[int, int]:
        lo, hi = (-(2 ** (self.length - 1)), 2 ** (self.length - 1) - 1) if self.signed else (
            0, 2**self.length - 1)
        return (lo if self.minimum is None else self.minimum,
                hi if self.maximum is None else self.maximum)


@dataclass(frozen=True)
class _Message:
    cob: CobId
    length: int
    sender: NodeId
    receivers: tuple[NodeId, ...]
    comment: str
    signals: tuple[_Signal, ...] = ()
    cycle_ms: int = 0  # 0: sent on events


def _num(x: float) -> str:
    """A number as the DBC writes it: integers bare, floats to the last bit (repr)."""
    if isinstance(x, int):
        return str(x)
    return str(int(x)) if x.is_integer() and abs(x) < 2**53 else repr(x)


def _ms(ns: int) -> int:
    """A period in whole ms (GenMsgCycleTime), rounded to the nearest."""
    return (ns + 500_000) // 1_000_000


def _controlword() -> list[_Signal]:
    commands = {int(c): camel(c.name) for c in Command if int(c) < 2**_COMMAND_BITS}
    sigs = [_Signal("Command", 0, _COMMAND_BITS, False,
                    "Bits 0-3, CiA 402 device control command (with bit 7 = 0): switch on, "
                    "enable voltage, quick stop (active low), enable operation. 7 is also "
                    "Disable operation; other values act as the command their bits select.",
                    index=_CONTROLWORD, choices=commands)]
    sigs += [_Signal(name, start, length, False, comment, index=_CONTROLWORD)
             for start, length, name, comment in _CONTROL_OTHER]
    return sigs


def _statusword() -> list[_Signal]:
    sigs = [_Signal(camel(str(bit.name)), int(bit).bit_length() - 1, 1, False,
                    _STATUS_COMMENTS[bit], index=_STATUSWORD,
                    choices={0: "Active", 1: "Inactive"} if bit is Status.QUICK_STOP else None)
            for bit in Status]
    sigs += [_Signal(name, start, length, False, comment, index=_STATUSWORD)
             for start, length, name, comment in _STATUS_OTHER]
    sigs.sort(key=lambda s: s.start)
    return sigs


def _error_register_choices() -> dict[int, str]:
    """Names of the error register values the rig's nodes send with their EMCY codes."""
    names = {}
    for code in EmcyCode:
        reg = error_register_for(code)
        names[reg] = "+".join(camel(str(b.name)) for b in ErrorRegister if reg & b) or "NoError"
    return dict(sorted(names.items()))


def _emcy(node: NodeId, what: str) -> _Message:
    frame = {NodeId.DRIVE: CobId.DRIVE_EMCY, NodeId.ENC_LOWER: CobId.ENC_LOWER_EMCY,
             NodeId.ENC_UPPER: CobId.ENC_UPPER_EMCY}[node]
    in_drive = " (0x603F in the drive)" if node == NodeId.DRIVE else ""
    return _Message(frame, 8, node, (NodeId.CONTROLLER,),
                    f"{what} EMCY (COB-ID 0x080 + node {int(node)}), sent when an error "
                    "appears; error code 0x0000 = error reset.", (
        _Signal("ErrorCode", 0, 16, False, f"CiA 301 / CiA 402 emergency error code{in_drive}.",
                choices=_choices(EmcyCode)),
        _Signal("ErrorRegister", 16, 8, False,
                "Object 0x1001 error register: bit 0 generic, 1 current, 2 voltage, "
                "3 temperature, 4 communication, 5 device profile, 7 manufacturer.",
                choices=_error_register_choices()),
        _Signal("ManufacturerSpecific", 24, 40, False,
                "5 bytes manufacturer-specific error field, little-endian."),
    ))


def _heartbeat(node: NodeId, frame: CobId, what: str, period_ms: int) -> _Message:
    receivers = _DEVICES if node == NodeId.CONTROLLER else (NodeId.CONTROLLER,)
    return _Message(frame, 1, node, receivers,
                    f"{what} heartbeat (COB-ID 0x700 + node 0x{int(node):02X}), every "
                    f"{period_ms} ms (0x1017).", (
        _Signal("NmtState", 0, 8, False, "NMT state of the sender.", choices=_choices(NmtState)),
    ), cycle_ms=period_ms)


def _messages(rig: RigConfig) -> list[_Message]:
    s: Scaling = rig.scaling
    period = _ms(rig.control_period_ns)
    hb = _ms(rig.heartbeat_period_ns)
    timeout = _ms(rig.heartbeat_timeout_ns)
    angle = s.angle_resolution_rad
    cart = s.cart_resolution_m
    torque = s.torque_resolution_nm
    force_per_nm = s.gear_ratio / s.pulley_radius_m
    every_sync = f"sent on every SYNC ({rig.control_period_ns / 1e6:g} ms)"
    cart_note = (f"{s.motor_counts_per_rev} motor increments per turn, gear {s.gear_ratio:g}, "
                 f"pulley radius r = {s.pulley_radius_m:g} m: 1 increment = 2 pi r / (gear x "
                 f"{s.motor_counts_per_rev}) = {cart:.6g} m")
    torque_note = (f"per mille of motor rated torque 0x6076 ({s.rated_torque_nm:g} N m), here "
                   f"in N m (1 per mille = {torque:g} N m); cart force F = torque x gear / r "
                   f"= {force_per_nm:g} N per N m")
    counts_note = f"{s.angle_counts_per_rev} counts per turn: 1 count = {angle:.6g} rad"
    measures = {"lower": ("lower-link angle theta1", "0 = upright")}
    measures["upper"] = (("joint angle theta2 - theta1", "0 = links in line")
                         if rig.upper_encoder == "relative" else
                         ("upper-link angle theta2", "0 = upright"))
    to_devices = _DEVICES
    ctl = (NodeId.CONTROLLER,)

    def encoder(frame: CobId, node: NodeId, link: str) -> _Message:
        return _Message(frame, 8, node, ctl,
                        f"{link.capitalize()}-link encoder TPDO1 (COB-ID 0x180 + node "
                        f"{int(node)}), {every_sync}.", (
            _Signal("PositionValue", 0, 32, True,
                    f"Object 0x6004 position value: {measures[link][0]}, rad ({counts_note}; "
                    f"{measures[link][1]}; multi-turn signed).", angle, "rad", index=0x6004),
            _Signal("SpeedValue", 32, 32, True,
                    f"Object 0x6030 sub 1 speed value: rate of the {measures[link][0]}, "
                    f"rad/s (1 count/s = {angle:.6g} rad/s).",
                    angle, "rad/s", index=0x6030, sub=1),
        ), cycle_ms=period)

    return [
        _Message(CobId.NMT, 2, NodeId.CONTROLLER, to_devices,
                 "NMT node control (COB-ID 0x000), sent by the NMT master.", (
            _Signal("Command", 0, 8, False, "NMT command specifier.",
                    choices=_choices(NmtCommand)),
            _Signal("NodeId", 8, 8, False, "Addressed node id, 0 = all nodes.", maximum=127,
                    choices={0: "AllNodes"} | {int(n): NODE_NAMES[n] for n in _DEVICES}),
        )),
        _Message(CobId.SYNC, 0, NodeId.CONTROLLER, to_devices,
                 f"SYNC (COB-ID 0x080), sent by the controller once per control period "
                 f"({rig.control_period_ns / 1e6:g} ms). DLC 0: no synchronous counter "
                 "(0x1019 = 0 on every node).", cycle_ms=period),
        _Message(CobId.DRIVE_RPDO1, 4, NodeId.CONTROLLER, (NodeId.DRIVE,),
                 "Drive RPDO1 (COB-ID 0x200 + node 1), sent by the controller once per "
                 "control period after the feedback: controlword (0x6040, bits 0-15) and "
                 "target torque.", (
            *_controlword(),
            _Signal("TargetTorque", 16, 16, True,
                    f"Object 0x6071 target torque, {torque_note}. The drive saturates it at "
                    f"max torque 0x6072 ({s.max_torque_permille} per mille = "
                    f"{s.max_force_n:g} N on the cart).", torque, "N m", index=0x6071),
        ), cycle_ms=period),
        _Message(CobId.DRIVE_TPDO1, 6, NodeId.DRIVE, ctl,
                 f"Drive TPDO1 (COB-ID 0x180 + node 1), {every_sync}: statusword (0x6041, "
                 "bits 0-15) and position.", (
            *_statusword(),
            _Signal("PositionActualValue", 16, 32, True,
                    f"Object 0x6064 position actual value: cart position, m ({cart_note}).",
                    cart, "m", index=0x6064),
        ), cycle_ms=period),
        _Message(CobId.DRIVE_TPDO2, 6, NodeId.DRIVE, ctl,
                 f"Drive TPDO2 (COB-ID 0x280 + node 1), {every_sync}: velocity and torque.", (
            _Signal("VelocityActualValue", 0, 32, True,
                    f"Object 0x606C velocity actual value: cart velocity, m/s ({cart_note}, "
                    "1 increment/s the same in m/s).", cart, "m/s", index=0x606C),
            _Signal("TorqueActualValue", 32, 16, True,
                    f"Object 0x6077 torque actual value, {torque_note}.", torque, "N m",
                    index=0x6077),
        ), cycle_ms=period),
        encoder(CobId.ENC_LOWER_TPDO1, NodeId.ENC_LOWER, "lower"),
        encoder(CobId.ENC_UPPER_TPDO1, NodeId.ENC_UPPER, "upper"),
        _emcy(NodeId.DRIVE, "Drive"),
        _emcy(NodeId.ENC_LOWER, "Lower-link encoder"),
        _emcy(NodeId.ENC_UPPER, "Upper-link encoder"),
        _heartbeat(NodeId.DRIVE, CobId.DRIVE_HEARTBEAT, "Drive", hb),
        _heartbeat(NodeId.ENC_LOWER, CobId.ENC_LOWER_HEARTBEAT, "Lower-link encoder", hb),
        _heartbeat(NodeId.ENC_UPPER, CobId.ENC_UPPER_HEARTBEAT, "Upper-link encoder", hb),
        _Message(CobId.CONTROLLER_HEARTBEAT, 1, NodeId.CONTROLLER, to_devices,
                 f"Controller heartbeat (COB-ID 0x700 + node 0x10), every {hb} ms; the drive "
                 f"consumes it (0x1016, {timeout} ms) and quick-stops when it stops.", (
            _Signal("NmtState", 0, 8, False, "NMT state of the sender.",
                    choices=_choices(NmtState)),
        ), cycle_ms=hb),
    ]


def _quote(text: str) -> str:
    if '"' in text:
        raise ValueError(f"a DBC string cannot hold a double quote: {text!r}")
    return f'"{text}"'


_NS = """NS_ :
\tNS_DESC_
\tCM_
\tBA_DEF_
\tBA_
\tVAL_
\tCAT_DEF_
\tCAT_
\tFILTER
\tBA_DEF_DEF_
\tEV_DATA_
\tENVVAR_DATA_
\tSGTYPE_
\tSGTYPE_VAL_
\tBA_DEF_SGTYPE_
\tBA_SGTYPE_
\tSIG_TYPE_REF_
\tVAL_TABLE_
\tSIG_GROUP_
\tSIG_VALTYPE_
\tSIGTYPE_VALTYPE_
\tBO_TX_BU_
\tBA_DEF_REL_
\tBA_REL_
\tBA_DEF_DEF_REL_
\tBU_SG_REL_
\tBU_EV_REL_
\tBU_BO_REL_
\tSG_MUL_VAL_
"""


def render_dbc(rig: RigConfig | None = None) -> str:
    """The DBC text for ``rig`` (default: ``RigConfig()``, the committed ``canopen.dbc``)."""
    rig = RigConfig() if rig is None else rig
    s = rig.scaling
    messages = _messages(rig)
    out = ['VERSION "dip-rig CANopen 2.0"', "", "", _NS, "BS_:", "",
           "BU_: " + " ".join(sorted(NODE_NAMES.values())),
           "", ""]
    for m in messages:
        out.append(f"BO_ {int(m.cob)} {m.cob.name}: {m.length} {NODE_NAMES[m.sender]}")
        receivers = ",".join(NODE_NAMES[n] for n in m.receivers)
        for sig in m.signals:
            lo, hi = sig.raw_range()
            out.append(
                f" SG_ {sig.name} : {sig.start}|{sig.length}@1{'-' if sig.signed else '+'} "
                f"({_num(sig.factor)},0) [{_num(lo * sig.factor)}|{_num(hi * sig.factor)}] "
                f"{_quote(sig.unit)} {receivers}")
        out.append("")
    out.append("")
    network = (
        "CANopen (CiA 301) frames of the dip-rig: drive (CiA 402, node 1), lower-link encoder "
        "(CiA 406, node 2), upper-link encoder (CiA 406, node 3), controller and NMT master "
        "(node 0x10). All signals little-endian. Physical values in SI units (rad, rad/s, m, "
        "m/s, N m) for this scaling (rig.canopen.protocol.Scaling): link encoders "
        f"{s.angle_counts_per_rev} counts per turn, motor {s.motor_counts_per_rev} increments "
        f"per turn, pulley radius {s.pulley_radius_m:g} m, gear {s.gear_ratio:g}, rated torque "
        f"{s.rated_torque_nm:g} N m; control period {rig.control_period_ns / 1e6:g} ms, "
        f"{rig.bitrate} bit/s. Generated by rig/canopen/dbc_gen.py: a run with another scaling "
        "needs its own (python -m rig.canopen.dbc_gen --log RUN.mcap RUN.dbc).")
    out.append(f"CM_ {_quote(network)};")
    node_notes = {
        NodeId.CONTROLLER: "Controller and NMT master, node id 0x10; SYNC producer.",
        NodeId.DRIVE: "Motor drive, CiA 402, node id 1, cyclic synchronous torque mode "
                      "(0x6060 = 10).",
        NodeId.ENC_LOWER: "Lower-link angle encoder, CiA 406, node id 2.",
        NodeId.ENC_UPPER: "Upper-link angle encoder, CiA 406, node id 3.",
    }
    for node, note in node_notes.items():
        out.append(f"CM_ BU_ {NODE_NAMES[node]} {_quote(note)};")
    for m in messages:
        out.append(f"CM_ BO_ {int(m.cob)} {_quote(m.comment)};")
        out += [f"CM_ SG_ {int(m.cob)} {sig.name} {_quote(sig.comment)};" for sig in m.signals]
    out += [
        "",
        'BA_DEF_  "BusType" STRING ;',
        'BA_DEF_  "DBName" STRING ;',
        'BA_DEF_  "Baudrate" INT 0 1000000;',
        'BA_DEF_ BU_ "CANopenNodeId" INT 0 127;',
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ SG_ "CANopenIndex" INT 0 65535;',
        'BA_DEF_ SG_ "CANopenSubIndex" INT 0 255;',
        'BA_DEF_DEF_  "BusType" "";',
        'BA_DEF_DEF_  "DBName" "";',
        'BA_DEF_DEF_  "Baudrate" 0;',
        'BA_DEF_DEF_  "CANopenNodeId" 0;',
        'BA_DEF_DEF_  "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_  "CANopenIndex" 0;',
        'BA_DEF_DEF_  "CANopenSubIndex" 0;',
        'BA_ "BusType" "CAN";',
        'BA_ "DBName" "dip_rig_canopen";',
        f'BA_ "Baudrate" {rig.bitrate};',
    ]
    out += [f'BA_ "CANopenNodeId" BU_ {NODE_NAMES[n]} {int(n)};' for n in sorted(NODE_NAMES)]
    out += [f'BA_ "GenMsgCycleTime" BO_ {int(m.cob)} {m.cycle_ms};'
            for m in messages if m.cycle_ms]
    for m in messages:
        for sig in m.signals:
            if sig.index:
                out.append(f'BA_ "CANopenIndex" SG_ {int(m.cob)} {sig.name} {sig.index};')
            if sig.sub:
                out.append(f'BA_ "CANopenSubIndex" SG_ {int(m.cob)} {sig.name} {sig.sub};')
    out.append("")
    for m in messages:
        for sig in m.signals:
            if sig.choices:
                table = " ".join(f"{v} {_quote(name)}" for v, name in sig.choices.items())
                out.append(f"VAL_ {int(m.cob)} {sig.name} {table} ;")
    return "\n".join(out) + "\n"


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m rig.canopen.dbc_gen",
        description="Write the rig's DBC (SI scaling, value tables, cycle times).")
    p.add_argument("out", type=Path, metavar="OUT.dbc",
                   help="where to write it (rig/canopen/canopen.dbc to regenerate the "
                        "committed one)")
    p.add_argument("--log", type=Path, metavar="RUN.mcap",
                   help="use the scaling and timing this rig run logged, not the defaults")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(argv)
    rig = None
    if args.log is not None:
        from rig.errors import LogFormatError
        from rig.logs.run_config import read_logged_config

        try:
            rig = read_logged_config(args.log).rig
        except (LogFormatError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    text = render_dbc(rig)
    with open(args.out, "w", encoding="ascii", newline="\n") as f:
        f.write(text)
    print(f"{os.fspath(args.out)}: {text.count(chr(10) + 'BO_ ')} messages")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
