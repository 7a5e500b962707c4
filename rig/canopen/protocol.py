"""The rig's CANopen protocol in Python: identifiers, hot-path codecs and raw <-> SI scaling.

This module and ``canopen.dbc`` (for CAN tools, generated from it and ``Scaling`` by
``rig.canopen.dbc_gen``, SI units) / ``drive.eds`` (for CANopen tools) describe the same frames;
``tests/rig/canopen/test_protocol.py`` and ``test_dbc.py`` fail when they drift apart. The
codecs are precompiled
``struct.Struct`` objects: measured here, one costs about 0.13 us against cantools' 5 us to
encode (strict) and 2 us to decode, and the virtual-time loop handles several frames per
control period.

Frames of one control cycle (CiA 301 pre-defined connection set, node ids in ``NodeId``):

- controller -> all: ``SYNC`` (DLC 0, no counter);
- drive -> controller on SYNC: ``DRIVE_TPDO1`` (statusword, position), ``DRIVE_TPDO2``
  (velocity, torque); encoders -> controller on SYNC: ``ENC_*_TPDO1`` (position, speed);
- controller -> drive: ``DRIVE_RPDO1`` (controlword, target torque).

All fields are little-endian, as CANopen is. Raw values only cross the bus; ``Scaling`` holds
the configuration that turns them into SI units.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from importlib.resources import files
from pathlib import Path
from typing import Final

from mypy_extensions import mypyc_attr

from rig.errors import ConfigError, FrameLengthError, ProtocolError

# The package's folder, not this file's: a compiled build of this module lives elsewhere.
_DATA: Final = Path(str(files("rig.canopen")))
DBC_PATH: Final = _DATA / "canopen.dbc"
DRIVE_EDS_PATH: Final = _DATA / "drive.eds"
ENCODER_EDS_PATH: Final = _DATA / "encoder.eds"

# COB-ID = function code + node id (CiA 301 pre-defined connection set).
EMCY_BASE: Final = 0x080
TPDO1_BASE: Final = 0x180
RPDO1_BASE: Final = 0x200
TPDO2_BASE: Final = 0x280
SDO_TX_BASE: Final = 0x580  # server -> client (the device's answers)
SDO_RX_BASE: Final = 0x600  # client -> server (the master's requests)
HEARTBEAT_BASE: Final = 0x700


class NodeId(IntEnum):
    """CANopen node ids of the rig."""

    DRIVE = 1
    ENC_LOWER = 2
    ENC_UPPER = 3
    CONTROLLER = 0x10  # NMT master and SYNC producer; sends only NMT, SYNC, RPDO, heartbeat


class CobId(IntEnum):
    """Every CAN identifier the rig uses; member names are the DBC's message names."""

    NMT = 0x000
    SYNC = 0x080
    DRIVE_RPDO1 = RPDO1_BASE + NodeId.DRIVE
    DRIVE_TPDO1 = TPDO1_BASE + NodeId.DRIVE
    DRIVE_TPDO2 = TPDO2_BASE + NodeId.DRIVE
    ENC_LOWER_TPDO1 = TPDO1_BASE + NodeId.ENC_LOWER
    ENC_UPPER_TPDO1 = TPDO1_BASE + NodeId.ENC_UPPER
    DRIVE_EMCY = EMCY_BASE + NodeId.DRIVE
    ENC_LOWER_EMCY = EMCY_BASE + NodeId.ENC_LOWER
    ENC_UPPER_EMCY = EMCY_BASE + NodeId.ENC_UPPER
    DRIVE_HEARTBEAT = HEARTBEAT_BASE + NodeId.DRIVE
    ENC_LOWER_HEARTBEAT = HEARTBEAT_BASE + NodeId.ENC_LOWER
    ENC_UPPER_HEARTBEAT = HEARTBEAT_BASE + NodeId.ENC_UPPER
    CONTROLLER_HEARTBEAT = HEARTBEAT_BASE + NodeId.CONTROLLER


class NmtCommand(IntEnum):
    """NMT command specifiers (first byte of COB-ID 0x000)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as a heartbeat reports them."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class EmcyCode(IntEnum):
    """The CiA 301 / CiA 402 emergency error codes the rig's nodes send."""

    NO_ERROR = 0x0000  # "error reset": sent when the last error clears
    GENERIC = 0x1000
    CURRENT = 0x2000
    VOLTAGE = 0x3000
    TEMPERATURE = 0x4000
    DEVICE_HARDWARE = 0x5000
    SENSOR = 0x7300
    COMMUNICATION = 0x8100
    HEARTBEAT = 0x8130  # a consumed heartbeat timed out
    PDO_LENGTH = 0x8210  # PDO shorter than its mapping
    PDO_LENGTH_EXCEEDED = 0x8220  # PDO longer than its mapping
    RPDO_TIMEOUT = 0x8250  # an RPDO did not come within its event timer
    SYNC_LENGTH = 0x8240  # SYNC with a DLC the node does not expect


class ErrorRegister(IntFlag):
    """Bits of object 0x1001, the error register an EMCY carries."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


def error_register_for(error_code: int) -> int:
    """The error register (0x1001) that goes with an EMCY error code: 0 once errors clear."""
    if error_code == EmcyCode.NO_ERROR:
        return 0
    register = ErrorRegister.GENERIC  # CiA 301: set whenever any error is present
    group = error_code >> 12
    if group == 0x2:
        register |= ErrorRegister.CURRENT
    elif group == 0x3:
        register |= ErrorRegister.VOLTAGE
    elif group == 0x4:
        register |= ErrorRegister.TEMPERATURE
    elif error_code >> 8 in (0x81, 0x82):  # communication and protocol errors
        register |= ErrorRegister.COMMUNICATION
    return int(register)


# ---- codecs ---------------------------------------------------------------------------------
# Encoders raise ProtocolError when a value does not fit its field; decoders when the frame
# has the wrong length (CiA 301 would have the node send EMCY 0x8210 / 0x8220 then).

_NMT: Final = struct.Struct("<BB")
_RPDO1: Final = struct.Struct("<Hh")  # 0x6040 controlword, 0x6071 target torque
_DRIVE_TPDO1: Final = struct.Struct("<Hi")  # 0x6041 statusword, 0x6064 position actual value
_DRIVE_TPDO2: Final = struct.Struct("<ih")  # 0x606C velocity, 0x6077 torque actual values
_ENCODER_TPDO1: Final = struct.Struct("<ii")  # 0x6004 position value, 0x6030.1 speed value
_EMCY: Final = struct.Struct("<HB5s")
_HEARTBEAT: Final = struct.Struct("<B")
_EMCY_MANUFACTURER_SIZE: Final = 5
_MAX_NODE_ID: Final = 127


def _length_error(frame: str, expected: int, data: bytes) -> FrameLengthError:
    return FrameLengthError(
        f"{frame}: expected {expected} data bytes, got {len(data)} ({bytes(data).hex()})",
        expected=expected, got=len(data))


def _value_error(frame: str, values: Mapping[str, object], exc: struct.error) -> ProtocolError:
    shown = ", ".join(f"{k}={v!r}" for k, v in values.items())
    return ProtocolError(f"{frame}: cannot encode {shown}: {exc}")


def encode_nmt(command: int, node_id: int) -> bytes:
    """NMT node-control payload; ``node_id`` 0 addresses all nodes."""
    if not 0 <= node_id <= _MAX_NODE_ID:
        raise ProtocolError(f"NMT: node id {node_id!r} is outside 0..{_MAX_NODE_ID}")
    try:
        return _NMT.pack(command, node_id)
    except struct.error as exc:
        raise _value_error("NMT", {"command": command, "node_id": node_id}, exc) from exc


def decode_nmt(data: bytes) -> tuple[int, int]:
    """``(command, node_id)`` of an NMT payload."""
    try:
        return _NMT.unpack(data)
    except struct.error as exc:
        raise _length_error("NMT", _NMT.size, data) from exc


def encode_sync() -> bytes:
    """SYNC payload: empty, the rig's SYNC carries no counter (0x1019 = 0)."""
    return b""


def decode_sync(data: bytes) -> None:
    """Check a SYNC payload; a counter byte is an error here (CiA 301 EMCY 0x8240)."""
    if data:
        raise _length_error("SYNC", 0, data)


def encode_rpdo1(controlword: int, torque_permille: int) -> bytes:
    """Drive RPDO1: controlword (0x6040), target torque (0x6071, per mille of rated torque)."""
    try:
        return _RPDO1.pack(controlword, torque_permille)
    except struct.error as exc:
        values = {"controlword": controlword, "torque_permille": torque_permille}
        raise _value_error("DRIVE_RPDO1", values, exc) from exc


def decode_rpdo1(data: bytes) -> tuple[int, int]:
    """``(controlword, target torque in per mille of rated torque)`` of drive RPDO1."""
    try:
        return _RPDO1.unpack(data)
    except struct.error as exc:
        raise _length_error("DRIVE_RPDO1", _RPDO1.size, data) from exc


def encode_drive_tpdo1(statusword: int, position_inc: int) -> bytes:
    """Drive TPDO1: statusword (0x6041), position actual value (0x6064, increments)."""
    try:
        return _DRIVE_TPDO1.pack(statusword, position_inc)
    except struct.error as exc:
        values = {"statusword": statusword, "position_inc": position_inc}
        raise _value_error("DRIVE_TPDO1", values, exc) from exc


def decode_drive_tpdo1(data: bytes) -> tuple[int, int]:
    """``(statusword, position in increments)`` of drive TPDO1."""
    try:
        return _DRIVE_TPDO1.unpack(data)
    except struct.error as exc:
        raise _length_error("DRIVE_TPDO1", _DRIVE_TPDO1.size, data) from exc


def encode_drive_tpdo2(velocity_inc_s: int, torque_permille: int) -> bytes:
    """Drive TPDO2: velocity (0x606C, increments/s), torque (0x6077, per mille of rated)."""
    try:
        return _DRIVE_TPDO2.pack(velocity_inc_s, torque_permille)
    except struct.error as exc:
        values = {"velocity_inc_s": velocity_inc_s, "torque_permille": torque_permille}
        raise _value_error("DRIVE_TPDO2", values, exc) from exc


def decode_drive_tpdo2(data: bytes) -> tuple[int, int]:
    """``(velocity in increments/s, torque in per mille of rated torque)`` of drive TPDO2."""
    try:
        return _DRIVE_TPDO2.unpack(data)
    except struct.error as exc:
        raise _length_error("DRIVE_TPDO2", _DRIVE_TPDO2.size, data) from exc


def encode_encoder_tpdo1(position_counts: int, speed_counts_s: int) -> bytes:
    """Encoder TPDO1 (CiA 406): position value (0x6004, counts), speed (0x6030.1, counts/s)."""
    try:
        return _ENCODER_TPDO1.pack(position_counts, speed_counts_s)
    except struct.error as exc:
        values = {"position_counts": position_counts, "speed_counts_s": speed_counts_s}
        raise _value_error("ENC_TPDO1", values, exc) from exc


def decode_encoder_tpdo1(data: bytes) -> tuple[int, int]:
    """``(position in counts, speed in counts/s)`` of an encoder TPDO1 (either encoder)."""
    try:
        return _ENCODER_TPDO1.unpack(data)
    except struct.error as exc:
        raise _length_error("ENC_TPDO1", _ENCODER_TPDO1.size, data) from exc


def encode_emcy(
    error_code: int, error_register: int, manufacturer: bytes = bytes(_EMCY_MANUFACTURER_SIZE)
) -> bytes:
    """EMCY payload: error code, error register (0x1001), 5 manufacturer-specific bytes."""
    # struct's "5s" would pad or cut silently, so the length is checked here.
    if len(manufacturer) != _EMCY_MANUFACTURER_SIZE:
        raise ProtocolError(
            f"EMCY: manufacturer-specific field needs {_EMCY_MANUFACTURER_SIZE} bytes, "
            f"got {len(manufacturer)}"
        )
    try:
        return _EMCY.pack(error_code, error_register, manufacturer)
    except struct.error as exc:
        values = {"error_code": error_code, "error_register": error_register}
        raise _value_error("EMCY", values, exc) from exc


def decode_emcy(data: bytes) -> tuple[int, int, bytes]:
    """``(error code, error register, manufacturer-specific bytes)`` of an EMCY payload."""
    try:
        return _EMCY.unpack(data)
    except struct.error as exc:
        raise _length_error("EMCY", _EMCY.size, data) from exc


def encode_heartbeat(state: int) -> bytes:
    """Heartbeat payload: the sender's NMT state (``NmtState``)."""
    try:
        return _HEARTBEAT.pack(state)
    except struct.error as exc:
        raise _value_error("HEARTBEAT", {"state": state}, exc) from exc


def decode_heartbeat(data: bytes) -> int:
    """The NMT state a heartbeat reports (compare with ``NmtState``)."""
    try:
        return _HEARTBEAT.unpack(data)[0]
    except struct.error as exc:
        raise _length_error("HEARTBEAT", _HEARTBEAT.size, data) from exc


def decode_heartbeat_state(data: bytes) -> NmtState:
    """The NMT state a heartbeat reports, for a consumer: a byte that names none of CiA 301's
    states (a corrupted heartbeat) is a ProtocolError (reason "no such NMT state")."""
    state = decode_heartbeat(data)
    try:
        return NmtState(state)
    except ValueError as exc:
        error = ProtocolError(f"HEARTBEAT: state 0x{state:02X} is no NMT state")
        error.reason = "no such NMT state"
        raise error from exc


# ---- scaling --------------------------------------------------------------------------------

_I16_MIN: Final = -(2**15)
_I16_MAX: Final = 2**15 - 1
_I32_MIN: Final = -(2**31)
_I32_MAX: Final = 2**31 - 1
_U16_MAX: Final = 2**16 - 1
_U32_MAX: Final = 2**32 - 1
_TWO_PI: Final = 2.0 * math.pi


def feedback_in_si(counts_per_rad: float, inc_per_m: float, relative_upper: bool,
                   position_inc: int, velocity_inc_s: int, lower: int, lower_s: int,
                   upper: int, upper_s: int) -> tuple[float, float, float, float, float, float]:
    """[x, theta1, theta2, dx, dtheta1, dtheta2] (m, rad, m/s, rad/s) from one feedback set's
    raw values (``RigConfig.feedback_state``), with the factors of
    :attr:`Scaling.feedback_factors`: a module function so that the controller's every
    command (compiled) pays no method calls on the plain Scaling class. The divisions are
    those of the counts_to_* and increments_to_* conversions, so the values are theirs."""
    th1, w1 = lower / counts_per_rad, lower_s / counts_per_rad
    th2, w2 = upper / counts_per_rad, upper_s / counts_per_rad
    if relative_upper:  # the upper encoder on the joint measures theta2 - theta1
        th2, w2 = th1 + th2, w1 + w2
    return (position_inc / inc_per_m, th1, th2, velocity_inc_s / inc_per_m, w1, w2)


def _to_raw(value: float, lo: int, hi: int, what: str) -> int:
    """Round to the nearest integer, saturating at ``lo``/``hi`` as a real device clamps."""
    if value >= hi:
        return hi
    if value <= lo:
        return lo
    try:
        return round(value)
    except ValueError as exc:  # only NaN gets here: both comparisons above are false for it
        raise ProtocolError(f"{what}: cannot encode {value!r}") from exc


class RawScale:
    """The conversions between SI values and the bus's raw integers, with a Scaling's factors
    (``Scaling.raw``; the rules live here, Scaling's methods call these). A native class when
    compiled: the devices and the controller convert every sample with direct calls (through
    the plain Scaling each was a call by Python's protocol: 3 % of an episode)."""

    def __init__(self, counts_per_rad: float, inc_per_m: float, permille_per_n: float,
                 torque_limit: int) -> None:
        self.counts_per_rad = counts_per_rad  # link encoder counts per rad
        self.inc_per_m = inc_per_m  # motor increments per m of cart travel
        self.permille_per_n = permille_per_n  # torque per mille per N of cart force
        self.torque_limit = torque_limit  # |target torque| limit, per mille (0x6072, INT16)

    def angle_to_counts(self, angle_rad: float) -> int:
        return _to_raw(angle_rad * self.counts_per_rad, _I32_MIN, _I32_MAX, "angle")

    def counts_to_angle(self, counts: int) -> float:
        return counts / self.counts_per_rad

    def angular_velocity_to_counts(self, omega_rad_s: float) -> int:
        return _to_raw(omega_rad_s * self.counts_per_rad, _I32_MIN, _I32_MAX, "speed")

    def cart_position_to_increments(self, position_m: float) -> int:
        return _to_raw(position_m * self.inc_per_m, _I32_MIN, _I32_MAX, "cart position")

    def increments_to_cart(self, increments: int) -> float:
        return increments / self.inc_per_m

    def cart_velocity_to_increments(self, velocity_m_s: float) -> int:
        return _to_raw(velocity_m_s * self.inc_per_m, _I32_MIN, _I32_MAX, "cart velocity")

    def force_to_torque_permille(self, force_n: float) -> int:
        lim = self.torque_limit
        return _to_raw(force_n * self.permille_per_n, -lim, lim, "force")

    def torque_permille_to_force(self, torque_permille: int) -> float:
        return torque_permille / self.permille_per_n

    def saturate_torque_permille(self, torque_permille: int) -> int:
        lim = self.torque_limit
        return lim if torque_permille > lim else -lim if torque_permille < -lim else torque_permille


# Compiled (rig.compiled), a plain class still: its checks must raise ConfigError for values of
# the wrong type (a native class refuses them with a TypeError first), and it pickles.
@mypyc_attr(native_class=False)
@dataclass(frozen=True, slots=True)
class Scaling:
    """Resolution and mechanics that map the bus's raw values to SI units.

    - ``angle_counts_per_rev``: link encoder resolution, counts per revolution (CiA 406
      0x6001 measuring units per revolution). Angles are radians, 0 = link upright.
    - ``motor_counts_per_rev``: motor encoder resolution, increments per motor revolution;
      the drive's position 0x6064 and velocity 0x606C are in these increments.
    - ``pulley_radius_m``: radius of the belt pulley, m.
    - ``gear_ratio``: motor revolutions per pulley revolution (dimensionless). So cart force
      F = motor torque * gear / radius (N) and cart position x = motor angle * radius / gear (m).
    - ``rated_torque_nm``: motor rated torque 0x6076, N m (the object holds mN m); torques on
      the bus are per mille of it.
    - ``max_torque_permille``: max torque 0x6072, per mille of rated torque; the drive
      saturates there (defaults: 2 N m, i.e. 100 N on the cart).
    """

    angle_counts_per_rev: int = 16384
    motor_counts_per_rev: int = 4096
    pulley_radius_m: float = 0.02
    gear_ratio: float = 1.0
    rated_torque_nm: float = 1.0
    max_torque_permille: int = 2000

    # Derived factors, computed once so each conversion is one multiply (RawScale's).
    _counts_per_rad: float = field(init=False, repr=False, compare=False)
    _inc_per_m: float = field(init=False, repr=False, compare=False)
    _permille_per_n: float = field(init=False, repr=False, compare=False)
    _torque_limit: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("angle_counts_per_rev", "motor_counts_per_rev"):
            value = getattr(self, name)
            if not _is_int(value) or not 0 < value <= _I32_MAX:
                raise ConfigError(f"Scaling.{name} must be a positive integer, got {value!r}")
        for name in ("pulley_radius_m", "gear_ratio", "rated_torque_nm"):
            value = getattr(self, name)
            if not _is_real(value) or not (math.isfinite(value) and value > 0):
                raise ConfigError(f"Scaling.{name} must be positive and finite, got {value!r}")
        if not 1 <= round(self.rated_torque_nm * 1000) <= _U32_MAX:
            raise ConfigError(
                f"Scaling.rated_torque_nm={self.rated_torque_nm!r} does not fit 0x6076 "
                "(UNSIGNED32 in mN m)"
            )
        # getattr (Any): compiled, a typed read would refuse a float with a TypeError first
        mt = getattr(self, "max_torque_permille")  # noqa: B009
        if not _is_int(mt) or not 0 < mt <= _U16_MAX:
            raise ConfigError(
                f"Scaling.max_torque_permille must be an integer in 1..{_U16_MAX} (0x6072), "
                f"got {mt!r}"
            )
        # object.__setattr__ because the dataclass is frozen.
        object.__setattr__(self, "_counts_per_rad", self.angle_counts_per_rev / _TWO_PI)
        object.__setattr__(
            self,
            "_inc_per_m",
            self.motor_counts_per_rev * self.gear_ratio / (_TWO_PI * self.pulley_radius_m),
        )
        object.__setattr__(
            self,
            "_permille_per_n",
            1000.0 * self.pulley_radius_m / (self.gear_ratio * self.rated_torque_nm),
        )
        # 0x6072 may exceed what the INTEGER16 target torque can carry; the field wins.
        object.__setattr__(self, "_torque_limit", min(mt, _I16_MAX))

    @property
    def raw(self) -> RawScale:
        """The conversions with these factors, a new native object (a caller converting
        every sample keeps one; the methods below make one per call, as plain-class calls
        are not hot). Not a field: the logs' JSON of a Scaling stays as it was."""
        return RawScale(self._counts_per_rad, self._inc_per_m, self._permille_per_n,
                        self._torque_limit)

    @property
    def rated_torque_mnm(self) -> int:
        """Object 0x6076 motor rated torque as the drive stores it, mN m."""
        return round(self.rated_torque_nm * 1000)

    # One count of each bus value in SI units: the factors ``canopen.dbc`` carries.

    @property
    def angle_resolution_rad(self) -> float:
        """Link angle of one encoder count, rad (angular speed of one count/s, rad/s)."""
        return 1.0 / self._counts_per_rad

    @property
    def cart_resolution_m(self) -> float:
        """Cart travel of one motor increment, m (cart velocity of one increment/s, m/s)."""
        return 1.0 / self._inc_per_m

    @property
    def torque_resolution_nm(self) -> float:
        """Motor torque of one per mille of rated torque 0x6076, N m."""
        return self.rated_torque_nm / 1000.0

    @property
    def max_force_n(self) -> float:
        """Largest cart force the drive delivers (at ``max_torque_permille``), N."""
        return self._torque_limit / self._permille_per_n

    # Link encoders (CiA 406): counts and counts/s, INTEGER32.

    def angle_to_counts(self, angle_rad: float) -> int:
        """Link angle (rad, 0 = upright) -> encoder position value (counts), saturated."""
        return self.raw.angle_to_counts(angle_rad)

    def counts_to_angle(self, counts: int) -> float:
        """Encoder position value (counts) -> link angle (rad)."""
        return self.raw.counts_to_angle(counts)

    def angular_velocity_to_counts(self, omega_rad_s: float) -> int:
        """Link angular velocity (rad/s) -> encoder speed value (counts/s), saturated."""
        return self.raw.angular_velocity_to_counts(omega_rad_s)

    def counts_to_angular_velocity(self, counts_s: int) -> float:
        """Encoder speed value (counts/s) -> link angular velocity (rad/s)."""
        return self.raw.counts_to_angle(counts_s)  # the same factor

    @property
    def feedback_factors(self) -> tuple[float, float]:
        """(counts per rad, increments per m): what :func:`feedback_in_si` divides by."""
        return self._counts_per_rad, self._inc_per_m

    # Drive (CiA 402): motor increments and increments/s, INTEGER32.

    def cart_position_to_increments(self, position_m: float) -> int:
        """Cart position (m) -> drive position actual value 0x6064 (increments), saturated."""
        return self.raw.cart_position_to_increments(position_m)

    def increments_to_cart_position(self, increments: int) -> float:
        """Drive position actual value 0x6064 (increments) -> cart position (m)."""
        return self.raw.increments_to_cart(increments)

    def cart_velocity_to_increments(self, velocity_m_s: float) -> int:
        """Cart velocity (m/s) -> drive velocity actual value 0x606C (increments/s), saturated."""
        return self.raw.cart_velocity_to_increments(velocity_m_s)

    def increments_to_cart_velocity(self, increments_s: int) -> float:
        """Drive velocity actual value 0x606C (increments/s) -> cart velocity (m/s)."""
        return self.raw.increments_to_cart(increments_s)  # the same factor

    # Torque: per mille of rated torque, INTEGER16, limited by 0x6072.

    def force_to_torque_permille(self, force_n: float) -> int:
        """Cart force (N) -> torque (per mille of rated), saturated at +-max torque 0x6072."""
        return self.raw.force_to_torque_permille(force_n)

    def torque_permille_to_force(self, torque_permille: int) -> float:
        """Torque (per mille of rated) -> cart force (N), unsaturated: what the value means."""
        return self.raw.torque_permille_to_force(torque_permille)

    def saturate_torque_permille(self, torque_permille: int) -> int:
        """A received target torque 0x6071 (per mille) limited to +-max torque 0x6072."""
        return self.raw.saturate_torque_permille(torque_permille)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
