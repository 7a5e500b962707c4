"""rig.canopen.protocol against its two other descriptions:
canopen.dbc (via cantools) and drive.eds."""

from __future__ import annotations

import configparser
import dataclasses
import math
import random
from collections.abc import Callable
from typing import Any

import cantools
import pytest

from rig import compiled
from rig.canopen import protocol as p
from rig.errors import ConfigError, ProtocolError

I16 = (-(2**15), 2**15 - 1)
I32 = (-(2**31), 2**31 - 1)
RANDOM_CASES = 300


@pytest.fixture(scope="module")
def db() -> Any:
    return cantools.database.load_file(str(p.DBC_PATH))


def _signals(message: Any) -> list[Any]:
    """A message's signals in payload order."""
    return sorted(message.signals, key=lambda s: s.start)


def _index(signal: Any) -> int:
    attr = signal.dbc.attributes.get("CANopenIndex")
    return 0 if attr is None else int(attr.value)


def _fields(message: Any) -> list[list[Any]]:
    """A message's signals grouped as the codec's arguments, in payload order: the bit fields
    of one CANopen object (controlword, statusword) make one argument, any other signal its
    own."""
    groups: list[list[Any]] = []
    for s in _signals(message):
        if groups and _index(s) and _index(groups[-1][0]) == _index(s):
            groups[-1].append(s)
        else:
            groups.append([s])
    return groups


def _field_bits(group: list[Any]) -> tuple[int, int, bool]:
    """(start, length, signed) of one codec argument."""
    return group[0].start, sum(s.length for s in group), len(group) == 1 and group[0].is_signed


def _split(group: list[Any], value: int) -> dict[str, int]:
    """One codec argument as the raw values of its DBC signals."""
    if len(group) == 1:
        return {group[0].name: value}
    base = group[0].start
    return {s.name: value >> (s.start - base) & ((1 << s.length) - 1) for s in group}


# ---- identifiers ------------------------------------------------------------------------------


def test_cob_ids_equal_dbc_frame_ids(db: Any) -> None:
    assert {m.name: m.frame_id for m in db.messages} == {c.name: int(c) for c in p.CobId}


def test_cob_ids_follow_the_predefined_connection_set() -> None:
    for node in (p.NodeId.DRIVE, p.NodeId.ENC_LOWER, p.NodeId.ENC_UPPER):
        assert p.HEARTBEAT_BASE + node in set(p.CobId)
        assert p.EMCY_BASE + node in set(p.CobId)
        assert p.TPDO1_BASE + node in set(p.CobId)
    assert p.CobId.CONTROLLER_HEARTBEAT == 0x710
    assert (p.CobId.DRIVE_RPDO1, p.CobId.DRIVE_TPDO1, p.CobId.DRIVE_TPDO2) == (0x201, 0x181, 0x281)
    assert (p.CobId.ENC_LOWER_TPDO1, p.CobId.ENC_UPPER_TPDO1) == (0x182, 0x183)


def test_dbc_senders_match_node_ids(db: Any) -> None:
    node_names = {
        p.NodeId.DRIVE: "Drive",
        p.NodeId.ENC_LOWER: "EncoderLower",
        p.NodeId.ENC_UPPER: "EncoderUpper",
        p.NodeId.CONTROLLER: "Controller",
    }
    master_sent = {p.CobId.NMT, p.CobId.SYNC, p.CobId.DRIVE_RPDO1}
    for m in db.messages:
        sender = "Controller" if m.frame_id in master_sent else node_names[m.frame_id & 0x7F]
        assert m.senders == [sender], m.name


def test_dbc_is_plain_little_endian_and_commented(db: Any) -> None:
    for m in db.messages:
        assert not m.is_extended_frame and m.comment, m.name
        for s in m.signals:
            assert s.byte_order == "little_endian", (m.name, s.name)
            assert s.offset == 0 and not s.is_float, (m.name, s.name)  # factors: test_dbc.py
            assert s.comment, (m.name, s.name)


def test_bit_fields_tile_their_word(db: Any) -> None:
    """Controlword and statusword are split into bit fields (cantools refuses overlapping
    signals): together they cover the 16 bits of the object, each once, unscaled."""
    words = {"DRIVE_RPDO1": 0x6040, "DRIVE_TPDO1": 0x6041}
    for name, index in words.items():
        group = next(g for g in _fields(db.get_message_by_name(name)) if _index(g[0]) == index)
        bits = [b for s in group for b in range(s.start, s.start + s.length)]
        assert bits == list(range(16)), name
        assert all((s.scale, s.is_signed) == (1, False) for s in group), name


def test_sync_has_dlc_zero(db: Any) -> None:
    assert db.get_message_by_frame_id(p.CobId.SYNC).length == 0


# ---- codecs against cantools ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Codec:
    """A struct codec plus adapters from/to the DBC's per-signal integers."""

    encode: Callable[..., bytes]
    decode: Callable[[bytes], Any]
    to_args: Callable[[tuple[int, ...]], tuple[Any, ...]] = lambda v: v
    from_result: Callable[[Any], tuple[int, ...]] = lambda r: tuple(r)


def _emcy_args(v: tuple[int, ...]) -> tuple[Any, ...]:
    return (v[0], v[1], v[2].to_bytes(5, "little"))


def _emcy_result(r: tuple[int, int, bytes]) -> tuple[int, ...]:
    return (r[0], r[1], int.from_bytes(r[2], "little"))


EMCY = Codec(p.encode_emcy, p.decode_emcy, _emcy_args, _emcy_result)
HEARTBEAT = Codec(p.encode_heartbeat, p.decode_heartbeat, from_result=lambda r: (r,))
ENCODER = Codec(p.encode_encoder_tpdo1, p.decode_encoder_tpdo1)
CODECS = {
    "NMT": Codec(p.encode_nmt, p.decode_nmt),
    "SYNC": Codec(p.encode_sync, p.decode_sync, from_result=lambda r: () if r is None else r),
    "DRIVE_RPDO1": Codec(p.encode_rpdo1, p.decode_rpdo1),
    "DRIVE_TPDO1": Codec(p.encode_drive_tpdo1, p.decode_drive_tpdo1),
    "DRIVE_TPDO2": Codec(p.encode_drive_tpdo2, p.decode_drive_tpdo2),
    "ENC_LOWER_TPDO1": ENCODER,
    "ENC_UPPER_TPDO1": ENCODER,
    "DRIVE_EMCY": EMCY,
    "ENC_LOWER_EMCY": EMCY,
    "ENC_UPPER_EMCY": EMCY,
    "DRIVE_HEARTBEAT": HEARTBEAT,
    "ENC_LOWER_HEARTBEAT": HEARTBEAT,
    "ENC_UPPER_HEARTBEAT": HEARTBEAT,
    "CONTROLLER_HEARTBEAT": HEARTBEAT,
}


def test_every_dbc_message_has_a_codec(db: Any) -> None:
    assert {m.name for m in db.messages} == set(CODECS)


def _raw_range(group: list[Any]) -> tuple[int, int]:
    _start, length, signed = _field_bits(group)
    s = group[0]
    if len(group) == 1 and s.minimum is not None and s.scale == 1:
        return int(s.minimum), int(s.maximum)  # a narrower range, e.g. NMT node id 0..127
    return (-(2 ** (length - 1)), 2 ** (length - 1) - 1) if signed else (0, 2**length - 1)


def _cases(message: Any, seed: int) -> list[tuple[int, ...]]:
    """The extremes of every argument's raw range, then seeded random values across it."""
    ranges = [_raw_range(g) for g in _fields(message)]
    cases = [tuple(lo for lo, _ in ranges), tuple(hi for _, hi in ranges)]
    cases += [tuple(lo if i % 2 else hi for i, (lo, hi) in enumerate(ranges))]
    cases += [tuple(hi if i % 2 else lo for i, (lo, hi) in enumerate(ranges))]
    cases += [tuple(0 if lo <= 0 <= hi else lo for lo, hi in ranges)]
    rng = random.Random(seed)
    cases += [tuple(rng.randint(lo, hi) for lo, hi in ranges) for _ in range(RANDOM_CASES)]
    return cases


@pytest.mark.parametrize("name", sorted(CODECS))
def test_struct_codec_agrees_with_cantools(db: Any, name: str) -> None:
    message = db.get_message_by_name(name)
    codec = CODECS[name]
    groups = _fields(message)
    for values in _cases(message, seed=message.frame_id):
        signals = {k: v for g, value in zip(groups, values, strict=True)
                   for k, v in _split(g, value).items()}
        ours = codec.encode(*codec.to_args(values))
        theirs = message.encode(signals, scaling=False, strict=True)
        assert ours == theirs, (name, values)
        assert codec.from_result(codec.decode(theirs)) == values, (name, values)
        decoded = message.decode(ours, decode_choices=False, scaling=False)
        assert decoded == signals, (name, values)


def test_codec_byte_layout_is_little_endian() -> None:
    # Fixed vectors, written out by hand, so the layout is pinned even if the DBC changed too.
    assert p.encode_rpdo1(0x000F, -2) == bytes.fromhex("0f00feff")
    assert p.encode_drive_tpdo1(0x1237, 0x01020304) == bytes.fromhex("371204030201")
    assert p.encode_drive_tpdo2(-1, 1000) == bytes.fromhex("ffffffffe803")
    assert p.encode_encoder_tpdo1(16384, -1) == bytes.fromhex("00400000ffffffff")
    assert p.encode_emcy(0x8130, 0x11, b"abcde") == bytes.fromhex("3081116162636465")
    assert p.encode_nmt(p.NmtCommand.START, 0) == b"\x01\x00"
    assert p.encode_heartbeat(p.NmtState.PRE_OPERATIONAL) == b"\x7f"
    assert p.encode_sync() == b""


def test_dbc_choices_match_enums(db: Any) -> None:
    command = db.get_message_by_name("NMT").get_signal_by_name("Command")
    assert {int(k) for k in command.choices} == {int(c) for c in p.NmtCommand}
    for m in db.messages:
        if m.name.endswith("HEARTBEAT"):
            state = m.get_signal_by_name("NmtState")
            assert {int(k) for k in state.choices} == {int(s) for s in p.NmtState}


# ---- wrong lengths and values -----------------------------------------------------------------

DECODERS: list[tuple[Callable[[bytes], Any], int, str]] = [
    (p.decode_nmt, 2, "NMT"),
    (p.decode_rpdo1, 4, "DRIVE_RPDO1"),
    (p.decode_drive_tpdo1, 6, "DRIVE_TPDO1"),
    (p.decode_drive_tpdo2, 6, "DRIVE_TPDO2"),
    (p.decode_encoder_tpdo1, 8, "ENC_TPDO1"),
    (p.decode_emcy, 8, "EMCY"),
    (p.decode_heartbeat, 1, "HEARTBEAT"),
]


@pytest.mark.parametrize(("decode", "size", "frame"), DECODERS)
def test_wrong_length_raises_protocol_error_naming_the_frame(
    decode: Callable[[bytes], Any], size: int, frame: str
) -> None:
    decode(bytes(size))  # the right length decodes
    for wrong in {0, size - 1, size + 1, 8 if size != 8 else 7}:
        with pytest.raises(ProtocolError, match=frame):
            decode(bytes(wrong))


def test_sync_with_a_counter_byte_is_rejected() -> None:
    p.decode_sync(b"")
    with pytest.raises(ProtocolError, match="SYNC"):
        p.decode_sync(b"\x01")


@pytest.mark.parametrize(
    ("call", "frame"),
    [
        (lambda: p.encode_rpdo1(0x10000, 0), "DRIVE_RPDO1"),
        (lambda: p.encode_rpdo1(0, I16[1] + 1), "DRIVE_RPDO1"),
        (lambda: p.encode_drive_tpdo1(-1, 0), "DRIVE_TPDO1"),
        (lambda: p.encode_drive_tpdo2(I32[1] + 1, 0), "DRIVE_TPDO2"),
        (lambda: p.encode_encoder_tpdo1(0, I32[0] - 1), "ENC_TPDO1"),
        (lambda: p.encode_emcy(0x10000, 0), "EMCY"),
        (lambda: p.encode_emcy(0x1000, 1, b"abcd"), "EMCY"),
        (lambda: p.encode_emcy(0x1000, 1, b"abcdef"), "EMCY"),
        (lambda: p.encode_heartbeat(256), "HEARTBEAT"),
        (lambda: p.encode_nmt(p.NmtCommand.START, 128), "NMT"),
        (lambda: p.encode_nmt(256, 1), "NMT"),
    ],
)
def test_unencodable_values_raise_protocol_error(call: Callable[[], bytes], frame: str) -> None:
    with pytest.raises(ProtocolError, match=frame):
        call()


def test_a_torque_that_is_no_integer_is_refused() -> None:
    # Plain Python: struct refuses it (ProtocolError); the compiled build (rig.compiled)
    # checks the argument's type at the call, before the function runs (TypeError).
    compiled_here = "rig.canopen.protocol" in compiled.compiled_modules()
    with pytest.raises(TypeError if compiled_here else ProtocolError):
        p.encode_rpdo1(0, 1.5)  # type: ignore[arg-type]


def test_error_register_for_codes() -> None:
    assert p.error_register_for(p.EmcyCode.NO_ERROR) == 0
    assert p.error_register_for(p.EmcyCode.GENERIC) == 0x01
    assert p.error_register_for(0x2310) == 0x03
    assert p.error_register_for(0x3210) == 0x05
    assert p.error_register_for(0x4310) == 0x09
    assert p.error_register_for(p.EmcyCode.HEARTBEAT) == 0x11
    assert p.error_register_for(p.EmcyCode.PDO_LENGTH) == 0x11
    assert p.error_register_for(0x8611) == 0x01  # following error: monitoring, not comms


# ---- EDS against DBC --------------------------------------------------------------------------

# CiA 301 data types: (bits, signed).
EDS_TYPES = {0x02: (8, True), 0x03: (16, True), 0x04: (32, True)}
EDS_TYPES |= {0x05: (8, False), 0x06: (16, False), 0x07: (32, False)}


@pytest.fixture(scope="module")
def eds() -> configparser.ConfigParser:
    cfg = configparser.ConfigParser(interpolation=None, strict=True)
    cfg.optionxform = str  # type: ignore[assignment,method-assign]
    assert cfg.read(p.DRIVE_EDS_PATH, encoding="ascii") == [str(p.DRIVE_EDS_PATH)]
    return cfg


def _num(text: str, node_id: int = p.NodeId.DRIVE) -> int:
    """An EDS number: decimal, 0x hex, or ``$NODEID+...`` (CiA 306)."""
    return sum(int(part.strip(), 0) for part in text.replace("$NODEID", str(node_id)).split("+"))


def _obj(eds: configparser.ConfigParser, index: int, sub: int | None = None) -> Any:
    name = f"{index:04X}" if sub is None else f"{index:04X}sub{sub:X}"
    assert eds.has_section(name), f"EDS has no [{name}]"
    return eds[name]


def _leaf(eds: configparser.ConfigParser, index: int, sub: int) -> Any:
    """Object ``index`` if it is a variable (sub 0 only), else its sub-index ``sub``."""
    section = _obj(eds, index)
    if int(section["ObjectType"], 0) == 0x7:
        assert sub == 0, f"0x{index:04X} is a variable, sub-index {sub} mapped"
        return section
    return _obj(eds, index, sub)


def _dbc_mapping(db: Any, message: Any) -> list[tuple[int, int, int]]:
    """(index, sub-index, bits) of each mapped object, a split word counted once."""
    defaults = db.dbc.attribute_definitions
    mapping = []
    for group in _fields(message):
        attrs = group[0].dbc.attributes
        index = attrs["CANopenIndex"].value
        sub = attrs["CANopenSubIndex"].value if "CANopenSubIndex" in attrs else None
        sub = defaults["CANopenSubIndex"].default_value if sub is None else sub
        mapping.append((index, sub, _field_bits(group)[1]))
    return mapping


DRIVE_PDOS = [("DRIVE_RPDO1", 0x1400, 0x1600), ("DRIVE_TPDO1", 0x1800, 0x1A00)]
DRIVE_PDOS += [("DRIVE_TPDO2", 0x1801, 0x1A01)]


@pytest.mark.parametrize(("name", "comm", "mapping"), DRIVE_PDOS)
def test_eds_pdo_mapping_agrees_with_dbc(
    db: Any, eds: configparser.ConfigParser, name: str, comm: int, mapping: int
) -> None:
    message = db.get_message_by_name(name)
    assert _num(_obj(eds, comm, 1)["DefaultValue"]) == message.frame_id == p.CobId[name]
    count = _num(_obj(eds, mapping, 0)["DefaultValue"])
    entries = [_num(_obj(eds, mapping, i)["DefaultValue"]) for i in range(1, count + 1)]
    eds_mapping = [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]
    assert eds_mapping == _dbc_mapping(db, message)
    assert sum(bits for *_, bits in eds_mapping) == 8 * message.length
    receive = comm < 0x1800
    for (index, sub, _bits), group in zip(eds_mapping, _fields(message), strict=True):
        obj = _leaf(eds, index, sub)
        assert EDS_TYPES[int(obj["DataType"], 0)] == _field_bits(group)[1:], index
        assert obj["PDOMapping"] == "1", hex(index)
        access = obj["AccessType"].lower()
        assert access in (("rw", "rww", "wo") if receive else ("ro", "rw", "rwr")), hex(index)


def test_encoder_pdos_map_cia406_objects(db: Any) -> None:
    for name in ("ENC_LOWER_TPDO1", "ENC_UPPER_TPDO1"):
        mapping = _dbc_mapping(db, db.get_message_by_name(name))
        assert mapping == [(0x6004, 0, 32), (0x6030, 1, 32)]


def test_eds_object_lists_match_sections(eds: configparser.ConfigParser) -> None:
    listed: list[int] = []
    for group in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        section = eds[group]
        count = int(section["SupportedObjects"], 0)
        listed += [int(section[str(i)], 0) for i in range(1, count + 1)]
        assert len(section) == count + 1, group
    assert len(listed) == len(set(listed))
    assert {0x1000, 0x1001, 0x1018} <= {int(x, 0) for x in eds["MandatoryObjects"].values()}
    objects = {int(s, 16) for s in eds.sections() if len(s) == 4 and s.isalnum()}
    assert objects == set(listed)
    required = {0x1000, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x1801, 0x1A01}
    required |= {0x6040, 0x6041, 0x6060, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077}
    assert required <= objects


def test_eds_sections_are_complete(eds: configparser.ConfigParser) -> None:
    leaf_keys = {"ParameterName", "ObjectType", "DataType", "AccessType", "PDOMapping"}
    for name in eds.sections():
        if len(name) == 4 and name.isalnum():
            obj = eds[name]
            kind = int(obj["ObjectType"], 0)
            if kind == 0x7:
                assert leaf_keys <= set(obj), name
                assert int(obj["DataType"], 0) in EDS_TYPES, name
            else:
                assert kind in (0x8, 0x9), name
                subs = [s for s in eds.sections() if s.startswith(f"{name}sub")]
                assert int(obj["SubNumber"]) == len(subs), name
                for sub in subs:
                    assert leaf_keys <= set(eds[sub]), sub


def test_eds_defaults_agree_with_protocol(eds: configparser.ConfigParser) -> None:
    scaling = p.Scaling()
    assert _num(_obj(eds, 0x1000)["DefaultValue"]) & 0xFFFF == 402
    assert _num(_obj(eds, 0x1005)["DefaultValue"]) == p.CobId.SYNC
    assert _num(_obj(eds, 0x1014)["DefaultValue"]) == p.CobId.DRIVE_EMCY
    assert _num(_obj(eds, 0x1016, 1)["DefaultValue"]) >> 16 == p.NodeId.CONTROLLER
    assert _num(_obj(eds, 0x6060)["DefaultValue"]) == 10  # cyclic synchronous torque
    assert _num(_obj(eds, 0x6072)["DefaultValue"]) == scaling.max_torque_permille
    assert _num(_obj(eds, 0x6076)["DefaultValue"]) == scaling.rated_torque_mnm


# ---- scaling ------------------------------------------------------------------------------------

S = p.Scaling()
ROUND_TRIPS = [
    (S.angle_to_counts, S.counts_to_angle, 2 * math.pi / 16384, 20.0),
    (S.angular_velocity_to_counts, S.counts_to_angular_velocity, 2 * math.pi / 16384, 50.0),
    (S.cart_position_to_increments, S.increments_to_cart_position, 0.04 * math.pi / 4096, 5.0),
    (S.cart_velocity_to_increments, S.increments_to_cart_velocity, 0.04 * math.pi / 4096, 10.0),
    (S.force_to_torque_permille, S.torque_permille_to_force, 0.05, 100.0),
]


@pytest.mark.parametrize(("to_raw", "to_si", "lsb", "span"), ROUND_TRIPS)
def test_scaling_round_trips_within_half_a_count(
    to_raw: Callable[[float], int], to_si: Callable[[int], float], lsb: float, span: float
) -> None:
    rng = random.Random(406)
    for _ in range(2000):
        value = rng.uniform(-span, span)
        raw = to_raw(value)
        assert isinstance(raw, int)
        assert abs(to_si(raw) - value) <= 0.5 * lsb * (1 + 1e-9), value
        assert to_raw(to_si(raw)) == raw


def test_scaling_reference_values() -> None:
    assert S.angle_to_counts(2 * math.pi) == 16384
    assert S.angle_to_counts(-math.pi / 2) == -4096
    assert S.angular_velocity_to_counts(math.pi) == 8192
    assert S.cart_position_to_increments(2 * math.pi * 0.02) == 4096  # one pulley turn
    assert S.cart_velocity_to_increments(-2 * math.pi * 0.02) == -4096
    assert S.force_to_torque_permille(50.0) == 1000  # 1 N m on a 0.02 m pulley
    assert S.torque_permille_to_force(2000) == pytest.approx(100.0)
    assert S.max_force_n == pytest.approx(100.0)
    assert S.rated_torque_mnm == 1000


def test_scaling_gear_and_rated_torque() -> None:
    s = p.Scaling(gear_ratio=2.0, rated_torque_nm=0.5, pulley_radius_m=0.01)
    # F = T * gear / r: 50 N needs 0.25 N m, i.e. 500 per mille of 0.5 N m.
    assert s.force_to_torque_permille(50.0) == 500
    # x = angle * r / gear: one motor turn moves the cart pi * 0.01 m.
    assert s.cart_position_to_increments(math.pi * 0.01) == 4096
    assert s.max_force_n == pytest.approx(200.0)


def test_scaling_saturates() -> None:
    assert S.force_to_torque_permille(1e6) == 2000
    assert S.force_to_torque_permille(-math.inf) == -2000
    assert S.force_to_torque_permille(100.02) == 2000
    assert S.force_to_torque_permille(120.0) == 2000
    assert S.force_to_torque_permille(-150.0) == -2000
    just_over = (I32[1] + 1000) * 2 * math.pi / 16384
    assert S.angle_to_counts(just_over) == I32[1]
    assert S.angle_to_counts(-just_over) == I32[0]
    assert S.angle_to_counts(1e12) == I32[1]
    assert S.angle_to_counts(-math.inf) == I32[0]
    assert S.angular_velocity_to_counts(math.inf) == I32[1]
    assert S.cart_position_to_increments(-1e9) == I32[0]
    assert S.cart_velocity_to_increments(1e9) == I32[1]
    # 0x6072 above the INTEGER16 range of 0x6071: the field's range wins.
    wide = p.Scaling(max_torque_permille=40000)
    assert wide.force_to_torque_permille(1e9) == I16[1]
    assert wide.force_to_torque_permille(-1e9) == -I16[1]
    assert S.saturate_torque_permille(5000) == 2000
    assert S.saturate_torque_permille(-5000) == -2000
    assert S.saturate_torque_permille(-1234) == -1234


def test_scaled_values_always_encode() -> None:
    extreme = [-math.inf, -1e30, 0.0, 1e30, math.inf]
    for x in extreme:
        p.encode_encoder_tpdo1(S.angle_to_counts(x), S.angular_velocity_to_counts(x))
        p.encode_rpdo1(0x0F, p.Scaling(max_torque_permille=65535).force_to_torque_permille(x))
        p.encode_drive_tpdo1(0x0237, S.cart_position_to_increments(x))
        p.encode_drive_tpdo2(S.cart_velocity_to_increments(x), S.force_to_torque_permille(x))


def test_nan_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        S.angle_to_counts(math.nan)
    with pytest.raises(ProtocolError):
        S.force_to_torque_permille(math.nan)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"angle_counts_per_rev": 0},
        {"angle_counts_per_rev": -16384},
        {"angle_counts_per_rev": 16384.0},
        {"motor_counts_per_rev": True},
        {"motor_counts_per_rev": 2**31},
        {"pulley_radius_m": 0.0},
        {"pulley_radius_m": -0.02},
        {"pulley_radius_m": math.nan},
        {"gear_ratio": 0},
        {"gear_ratio": math.inf},
        {"rated_torque_nm": 0.0},
        {"rated_torque_nm": 1e-5},  # rounds to 0 mN m in 0x6076
        {"rated_torque_nm": "1.0"},
        {"max_torque_permille": 0},
        {"max_torque_permille": 65536},
        {"max_torque_permille": 2000.0},
    ],
)
def test_bad_scaling_raises_config_error(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        p.Scaling(**kwargs)


def test_scaling_is_frozen_and_comparable() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        S.pulley_radius_m = 0.03  # type: ignore[misc]
    assert p.Scaling() == S
    assert p.Scaling(gear_ratio=3) != S


@pytest.mark.parametrize("kwargs", [
    {"upper_encoder": "relativ"}, {"control_period_ns": 0}, {"latency_jitter_ns": -1},
])
def test_bad_rig_configuration_raises_config_error(kwargs: dict[str, Any]) -> None:
    from rig.rig_config import RigConfig

    with pytest.raises(ConfigError):
        RigConfig(**kwargs)


def test_a_heartbeat_consumer_refuses_a_state_cia_301_does_not_define() -> None:
    cia301 = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
    for byte in range(256):
        if byte in cia301:
            assert p.decode_heartbeat_state(bytes([byte])) == byte
        else:
            with pytest.raises(ProtocolError, match="HEARTBEAT") as info:
                p.decode_heartbeat_state(bytes([byte]))
            assert info.value.reason == "no such NMT state"


@pytest.mark.parametrize("upper_encoder", ["absolute", "relative"])
def test_a_feedback_set_in_si_units_follows_the_counts_per_revolution(
        upper_encoder: str) -> None:
    from rig.rig_config import RigConfig

    scaling = p.Scaling(angle_counts_per_rev=8192, motor_counts_per_rev=2048,
                      pulley_radius_m=0.025, gear_ratio=3.0)
    rig = RigConfig(scaling=scaling, upper_encoder=upper_encoder)
    raw = (-3072, 40960, 512, -1024, -256, 2048)  # position, velocity, lower, upper encoder
    per_count = 2 * math.pi / 8192  # rad per encoder count
    per_inc = 2 * math.pi * 0.025 / (2048 * 3.0)  # m of cart travel per motor increment
    th1, w1, th2, w2 = 512 * per_count, -1024 * per_count, -256 * per_count, 2048 * per_count
    if upper_encoder == "relative":  # the upper encoder measures theta2 - theta1
        th2, w2 = th1 + th2, w1 + w2
    expected = (-3072 * per_inc, th1, th2, 40960 * per_inc, w1, w2)
    assert rig.feedback_state(*raw) == pytest.approx(expected, rel=1e-14)
    # the controller's form: the same values from the factors read once
    factors = scaling.feedback_factors
    assert p.feedback_in_si(*factors, upper_encoder == "relative", *raw) \
        == rig.feedback_state(*raw)
