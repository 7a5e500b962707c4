"""canopen.dbc in SI units: generated from the code's definitions, and cantools (the independent
implementation) decodes the rig's frames to the SI values the rig's own codecs mean."""

from __future__ import annotations

import configparser
import math
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest

from rig.canopen import dbc_gen
from rig.canopen import protocol as p
from rig.canopen.cia402 import Command, command_of
from rig.rig_config import RigConfig

S = p.Scaling()
# A rig that shares no number with the defaults, so a factor taken from the wrong place shows.
ODD = p.Scaling(angle_counts_per_rev=4000, motor_counts_per_rev=10000, pulley_radius_m=0.015,
                gear_ratio=3.5, rated_torque_nm=0.32, max_torque_permille=3000)
CASES = 500


def _load(rig: RigConfig | None = None) -> Any:
    if rig is None:
        return cantools.database.load_file(str(p.DBC_PATH))
    return cantools.database.load_string(dbc_gen.render_dbc(rig), database_format="dbc")


@pytest.fixture(scope="module", params=["default", "odd"])
def case(request: pytest.FixtureRequest) -> tuple[p.Scaling, Any]:
    """(scaling, its DBC): the committed file for the defaults, a generated one for ODD."""
    if request.param == "default":
        return S, _load()
    return ODD, _load(RigConfig(scaling=ODD))


# ---- one source of truth ----------------------------------------------------------------------


def test_committed_dbc_is_the_generated_one() -> None:
    committed = p.DBC_PATH.read_text(encoding="ascii")
    assert committed == dbc_gen.render_dbc(), (
        "rig/canopen/canopen.dbc is out of date: "
        "python -m rig.canopen.dbc_gen rig/canopen/canopen.dbc")


def test_generator_cli_writes_the_same_text(tmp_path: Path) -> None:
    out = tmp_path / "rig.dbc"
    assert dbc_gen.main([str(out)]) == 0
    assert out.read_text(encoding="ascii") == p.DBC_PATH.read_text(encoding="ascii")


def _resolutions(s: p.Scaling) -> dict[str, tuple[float, str]]:
    """Factor and unit of every scaled signal, worked out here from the mechanics."""
    rad = 2 * math.pi / s.angle_counts_per_rev
    m = 2 * math.pi * s.pulley_radius_m / (s.gear_ratio * s.motor_counts_per_rev)
    nm = s.rated_torque_nm / 1000
    out = {"DRIVE_RPDO1.TargetTorque": (nm, "N m"),
           "DRIVE_TPDO1.PositionActualValue": (m, "m"),
           "DRIVE_TPDO2.VelocityActualValue": (m, "m/s"),
           "DRIVE_TPDO2.TorqueActualValue": (nm, "N m")}
    for enc in ("ENC_LOWER_TPDO1", "ENC_UPPER_TPDO1"):
        out |= {f"{enc}.PositionValue": (rad, "rad"), f"{enc}.SpeedValue": (rad, "rad/s")}
    return out


def test_factors_and_units_follow_the_mechanics(case: tuple[p.Scaling, Any]) -> None:
    s, db = case
    expected = _resolutions(s)
    seen = {}
    for m in db.messages:
        for sig in m.signals:
            if sig.scale != 1 or sig.unit:
                seen[f"{m.name}.{sig.name}"] = (sig.scale, sig.unit)
    assert set(seen) == set(expected)
    for name, (factor, unit) in expected.items():
        assert seen[name][1] == unit, name
        assert seen[name][0] == pytest.approx(factor, rel=1e-15), name
    assert s.angle_resolution_rad == pytest.approx(expected["ENC_LOWER_TPDO1.PositionValue"][0],
                                                   rel=1e-15)


def test_signal_ranges_are_the_fields_in_si(case: tuple[p.Scaling, Any]) -> None:
    _s, db = case
    for m in db.messages:
        for sig in m.signals:
            if sig.scale != 1:
                half = 2 ** (sig.length - 1)
                assert sig.minimum == pytest.approx(-half * sig.scale, rel=1e-15)
                assert sig.maximum == pytest.approx((half - 1) * sig.scale, rel=1e-15)


# ---- SI values: the rig's codecs against cantools ------------------------------------------------


def _word(message: Any, index: int, value: int) -> dict[str, int]:
    """The bit fields of a split word (CANopenIndex ``index``) holding ``value``."""
    out = {}
    for sig in message.signals:
        attr = sig.dbc.attributes.get("CANopenIndex")
        if attr is not None and attr.value == index:
            out[sig.name] = value >> sig.start & ((1 << sig.length) - 1)
    return out


def _states(seed: int) -> list[dict[str, float]]:
    """Rig states in SI (m, rad, m/s, rad/s, N): named ones, then seeded random ones."""
    named = [dict(x=0.0, th1=0.0, th2=0.0, dx=0.0, w1=0.0, w2=0.0, f=0.0),
             dict(x=0.25, th1=math.pi / 8, th2=-0.3, dx=-0.4, w1=2.0, w2=-7.5, f=37.5),
             dict(x=-1.2, th1=-3.0, th2=6.5, dx=3.0, w1=-30.0, w2=45.0, f=-99.0)]
    rng = random.Random(seed)
    spans = dict(x=2.0, th1=7.0, th2=7.0, dx=5.0, w1=50.0, w2=50.0, f=99.0)
    return named + [{k: rng.uniform(-v, v) for k, v in spans.items()} for _ in range(CASES)]


def _within(value: float, expected: float, lsb: float, counts: float = 0.5) -> bool:
    return abs(value - expected) <= counts * lsb * (1 + 1e-9)


def test_cantools_decodes_the_rig_frames_to_si(case: tuple[p.Scaling, Any]) -> None:
    s, db = case
    res = {k: f for k, (f, _unit) in _resolutions(s).items()}
    newton = res["DRIVE_RPDO1.TargetTorque"] * s.gear_ratio / s.pulley_radius_m  # N per count
    enc = db.get_message_by_name("ENC_LOWER_TPDO1")
    tpdo1 = db.get_message_by_name("DRIVE_TPDO1")
    tpdo2 = db.get_message_by_name("DRIVE_TPDO2")
    rpdo = db.get_message_by_name("DRIVE_RPDO1")
    rad, m = res["ENC_LOWER_TPDO1.PositionValue"], res["DRIVE_TPDO1.PositionActualValue"]
    for st in _states(seed=s.angle_counts_per_rev):
        frame = p.encode_encoder_tpdo1(s.angle_to_counts(st["th1"]),
                                       s.angular_velocity_to_counts(st["w1"]))
        got = enc.decode(frame)
        assert _within(got["PositionValue"], st["th1"], rad), st
        assert _within(got["SpeedValue"], st["w1"], rad), st

        frame = p.encode_drive_tpdo1(0x1237, s.cart_position_to_increments(st["x"]))
        got = tpdo1.decode(frame)
        assert _within(got["PositionActualValue"], st["x"], m), st

        torque = s.force_to_torque_permille(st["f"])
        frame = p.encode_drive_tpdo2(s.cart_velocity_to_increments(st["dx"]), torque)
        got = tpdo2.decode(frame)
        assert _within(got["VelocityActualValue"], st["dx"], m), st
        # N m on the bus; the cart sees F = T * gear / r.
        assert _within(got["TorqueActualValue"] * s.gear_ratio / s.pulley_radius_m, st["f"],
                       newton), st

        got = rpdo.decode(p.encode_rpdo1(Command.ENABLE_OPERATION, torque))
        assert _within(got["TargetTorque"] * s.gear_ratio / s.pulley_radius_m, st["f"],
                       newton), st
        assert got["TargetTorque"] == pytest.approx(s.torque_permille_to_force(torque)
                                                    * s.pulley_radius_m / s.gear_ratio,
                                                    rel=1e-12)


def test_rig_decodes_cantools_frames_from_si(case: tuple[p.Scaling, Any]) -> None:
    s, db = case
    res = {k: f for k, (f, _unit) in _resolutions(s).items()}
    rad, m = res["ENC_UPPER_TPDO1.PositionValue"], res["DRIVE_TPDO1.PositionActualValue"]
    per_n = s.pulley_radius_m / s.gear_ratio  # N m per N of cart force
    enc = db.get_message_by_name("ENC_UPPER_TPDO1")
    tpdo1 = db.get_message_by_name("DRIVE_TPDO1")
    tpdo2 = db.get_message_by_name("DRIVE_TPDO2")
    rpdo = db.get_message_by_name("DRIVE_RPDO1")
    for st in _states(seed=s.motor_counts_per_rev):
        data = enc.encode({"PositionValue": st["th2"], "SpeedValue": st["w2"]})
        counts, speed = p.decode_encoder_tpdo1(data)
        assert _within(s.counts_to_angle(counts), st["th2"], rad), st
        assert _within(s.counts_to_angular_velocity(speed), st["w2"], rad), st
        assert data == p.encode_encoder_tpdo1(s.angle_to_counts(st["th2"]),
                                              s.angular_velocity_to_counts(st["w2"]))

        data = tpdo1.encode({**_word(tpdo1, 0x6041, 0x0250), "PositionActualValue": st["x"]})
        statusword, inc = p.decode_drive_tpdo1(data)
        assert statusword == 0x0250
        assert _within(s.increments_to_cart_position(inc), st["x"], m), st

        torque_nm = st["f"] * per_n
        data = tpdo2.encode({"VelocityActualValue": st["dx"], "TorqueActualValue": torque_nm})
        inc_s, permille = p.decode_drive_tpdo2(data)
        assert _within(s.increments_to_cart_velocity(inc_s), st["dx"], m), st
        assert _within(s.torque_permille_to_force(permille), st["f"],
                       res["DRIVE_TPDO2.TorqueActualValue"] / per_n), st

        data = rpdo.encode({**_word(rpdo, 0x6040, 0x000F), "TargetTorque": torque_nm})
        assert p.decode_rpdo1(data) == (0x000F, s.force_to_torque_permille(st["f"]))


# ---- CiA 402 words, value tables ----------------------------------------------------------------

# Statuswords written out from the CiA 402 tables, with the bits each one sets.
STATUSWORDS = {
    0x0250: {"VoltageEnabled", "SwitchOnDisabled", "Remote"},
    0x0231: {"ReadyToSwitchOn", "VoltageEnabled", "QuickStop", "Remote"},
    0x1237: {"ReadyToSwitchOn", "SwitchedOn", "OperationEnabled", "VoltageEnabled", "QuickStop",
             "Remote", "FollowsCommand"},
    0x1A37: {"ReadyToSwitchOn", "SwitchedOn", "OperationEnabled", "VoltageEnabled", "QuickStop",
             "Remote", "InternalLimitActive", "FollowsCommand"},
    0x0217: {"ReadyToSwitchOn", "SwitchedOn", "OperationEnabled", "VoltageEnabled", "Remote"},
    0x0218: {"Fault", "VoltageEnabled", "Remote"},
    0x02B0: {"VoltageEnabled", "QuickStop", "Warning", "Remote"},
}


@pytest.mark.parametrize("word", sorted(STATUSWORDS))
def test_statusword_bits_decode_by_name(word: int) -> None:
    tpdo1 = _load().get_message_by_name("DRIVE_TPDO1")
    got = tpdo1.decode(p.encode_drive_tpdo1(word, 0), decode_choices=False)
    bits = {name for name, v in got.items() if name != "PositionActualValue" and v}
    assert bits == STATUSWORDS[word]
    shown = tpdo1.decode(p.encode_drive_tpdo1(word, 0))["QuickStop"]
    assert str(shown) == ("Inactive" if "QuickStop" in STATUSWORDS[word] else "Active")


# Controlword commands (CiA 402 device control) by the name cantools shows.
COMMANDS = {0x0000: "DisableVoltage", 0x0002: "QuickStop", 0x0006: "Shutdown",
            0x0007: "SwitchOn", 0x000F: "EnableOperation"}


def test_controlword_command_names() -> None:
    rpdo = _load().get_message_by_name("DRIVE_RPDO1")
    choices = rpdo.get_signal_by_name("Command").choices
    assert {int(k): str(v) for k, v in choices.items()} == COMMANDS
    for word, name in COMMANDS.items():
        got = rpdo.decode(p.encode_rpdo1(word, 0))
        assert str(got["Command"]) == name and got["FaultReset"] == 0
        assert command_of(word) == Command(word)  # the drive reads the same command
    got = rpdo.decode(p.encode_rpdo1(Command.FAULT_RESET | 0x0100, 0))
    assert (str(got["Command"]), got["FaultReset"], got["Halt"]) == ("DisableVoltage", 1, 1)


def test_value_tables_match_the_enums() -> None:
    db = _load()
    nmt = db.get_message_by_name("NMT")
    assert {int(k): str(v) for k, v in nmt.get_signal_by_name("NodeId").choices.items()} == {
        0: "AllNodes", 1: "Drive", 2: "EncoderLower", 3: "EncoderUpper"}
    codes = {int(c) for c in p.EmcyCode}
    registers = {p.error_register_for(c) for c in p.EmcyCode}
    for name in ("DRIVE_EMCY", "ENC_LOWER_EMCY", "ENC_UPPER_EMCY"):
        m = db.get_message_by_name(name)
        assert {int(k) for k in m.get_signal_by_name("ErrorCode").choices} == codes
        assert {int(k) for k in m.get_signal_by_name("ErrorRegister").choices} == registers
    emcy = db.get_message_by_name("DRIVE_EMCY").decode(p.encode_emcy(0x8130, 0x11))
    assert (str(emcy["ErrorCode"]), str(emcy["ErrorRegister"])) == (
        "Heartbeat", "Generic+Communication")
    beat = db.get_message_by_name("ENC_UPPER_HEARTBEAT")
    assert str(beat.decode(p.encode_heartbeat(p.NmtState.PRE_OPERATIONAL))["NmtState"]) == \
        "PreOperational"


# ---- cycle times, attributes, comments ----------------------------------------------------------


@pytest.fixture(scope="module")
def eds() -> configparser.ConfigParser:
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.optionxform = str  # type: ignore[assignment,method-assign]
    cfg.read(p.DRIVE_EDS_PATH, encoding="ascii")
    return cfg


def test_cycle_times(eds: configparser.ConfigParser) -> None:
    db = _load()
    rig = RigConfig()
    cyclic = {"SYNC", "DRIVE_RPDO1", "DRIVE_TPDO1", "DRIVE_TPDO2", "ENC_LOWER_TPDO1",
              "ENC_UPPER_TPDO1"}
    for m in db.messages:
        if m.name in cyclic:
            assert m.cycle_time * 1_000_000 == rig.control_period_ns == 5_000_000, m.name
        elif m.name.endswith("HEARTBEAT"):
            assert m.cycle_time * 1_000_000 == rig.heartbeat_period_ns, m.name
            assert m.cycle_time == int(eds["1017"]["DefaultValue"]), m.name  # 0x1017, ms
        else:
            assert m.cycle_time is None, m.name  # NMT and EMCY: on events
    fast = _load(RigConfig(control_period_ns=2_000_000))
    assert fast.get_message_by_name("SYNC").cycle_time == 2


def test_network_and_node_attributes() -> None:
    db = _load()
    assert db.dbc.attributes["Baudrate"].value == RigConfig().bitrate
    assert db.dbc.attributes["BusType"].value == "CAN"
    ids = {n.name: n.dbc.attributes["CANopenNodeId"].value for n in db.nodes}
    assert ids == {"Controller": p.NodeId.CONTROLLER, "Drive": p.NodeId.DRIVE,
                   "EncoderLower": p.NodeId.ENC_LOWER, "EncoderUpper": p.NodeId.ENC_UPPER}
    assert all(n.comment for n in db.nodes)
    network = next(line for line in p.DBC_PATH.read_text().splitlines()
                   if line.startswith('CM_ "'))  # cantools keeps no network comment
    assert "SI units" in network and "python -m rig.canopen.dbc_gen --log" in network


def test_upper_encoder_comment_follows_its_mode() -> None:
    def comment(mode: str) -> str:
        rig = RigConfig(upper_encoder=mode)  # type: ignore[arg-type]
        sig = _load(rig).get_message_by_name("ENC_UPPER_TPDO1").get_signal_by_name(
            "PositionValue")
        return str(sig.comment)

    assert "theta2 - theta1" in comment("relative")
    assert "theta2 - theta1" not in comment("absolute")


# ---- the cantools command line ------------------------------------------------------------------


def test_cantools_decode_command_shows_si_and_names() -> None:
    lines = [
        "  can0  182   [8]  00 04 00 00 00 F0 FF FF",  # 1024 counts, -4096 counts/s
        "  can0  281   [6]  00 10 00 00 30 F8",  # 4096 inc/s, -2000 per mille
        "  can0  201   [4]  0F 00 E8 03",  # enable operation, 1000 per mille
        "  can0  181   [6]  37 1A 00 00 00 00",
        "  can0  081   [8]  30 81 11 00 00 00 00 00",
        "  can0  701   [1]  05",
    ]
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(p.DBC_PATH)],
        input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60, check=True,
    ).stdout
    values: dict[str, str] = {}
    for line in out.splitlines():
        for part in line.split("(", 1)[1].rstrip(")").split(", "):
            key, value = part.split(": ", 1)
            values[key] = values.get(key, value)
    assert float(values["PositionValue"].removesuffix(" rad")) == pytest.approx(math.pi / 8)
    assert float(values["SpeedValue"].removesuffix(" rad/s")) == pytest.approx(-math.pi / 2)
    assert float(values["VelocityActualValue"].removesuffix(" m/s")) == pytest.approx(
        2 * math.pi * 0.02)  # one pulley turn per second
    assert values["TorqueActualValue"] == "-2.0 N m"
    assert values["TargetTorque"] == "1.0 N m"
    assert values["Command"] == "EnableOperation"
    assert (values["InternalLimitActive"], values["QuickStop"]) == ("1", "Inactive")
    assert (values["ErrorCode"], values["NmtState"]) == ("Heartbeat", "Operational")
