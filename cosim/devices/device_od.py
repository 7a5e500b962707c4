"""What the simulated devices' object dictionaries hold and how the devices act on them.

The EDS files (rig/canopen/drive.eds, encoder.eds) give the objects; this module gives the
values the rig's configuration sets (heartbeat times, torque limit, scaling), the objects read
live from the device (statusword, positions) and the writes the device honours:

- drive: 0x6040 controlword (power state machine), 0x6071 target torque (applied, or latched
  to the next SYNC when RPDO1's transmission type is 0..240), 0x6060 mode (only 10, CST, or 0:
  no torque in any other), 0x6072 max torque, 0x6076 rated torque, 0x605A quick stop option
  (in *Switch on disabled* only), 0x1016.1 consumer heartbeat (0 disables the watchdog);
- both: 0x1017 producer heartbeat, PDO parameters (cosim.devices.canopen_slave).
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction
from typing import Any

from canopen.sdo import SdoAbortedError

from cosim.devices.canopen_slave import (
    ABORT_DEVICE_STATE,
    ABORT_VALUE_RANGE,
    CanOpenSlave,
    Key,
)
from rig.canopen.cia402 import PowerStateMachine, State
from rig.canopen.protocol import CobId, NodeId, Scaling
from rig.errors import ConfigError
from rig.rig_config import RigConfig

# The devices are cosim.devices.nodes' classes; typed Any here because that module imports
# this one (no import circle, tests/test_layering.py).

CST_MODE = 10


def _ms(ns: int) -> int:
    return round(ns / 1e6)


def defaults(device: CanOpenSlave, rig: RigConfig) -> dict[Key, int]:
    """Values of the rig's configuration that replace the EDS defaults."""
    s = rig.scaling
    values: dict[Key, int] = {(0x1017, 0): _ms(rig.heartbeat_period_ns)}
    if device.node_id == NodeId.DRIVE:
        gear = Fraction(s.gear_ratio).limit_denominator(10_000)
        values |= {
            (0x1016, 1): NodeId.CONTROLLER << 16 | _ms(rig.heartbeat_timeout_ns),
            (0x1400, 2): 1 if rig.apply_at_sync else 255,
            (0x6072, 0): s.max_torque_permille,
            (0x6076, 0): s.rated_torque_mnm,
            (0x608F, 1): s.motor_counts_per_rev,
            (0x6091, 1): gear.numerator,
            (0x6091, 2): gear.denominator,
        }
    else:
        values[0x6001, 0] = s.angle_counts_per_rev
    return values


def _refuse(code: int = ABORT_VALUE_RANGE) -> SdoAbortedError:
    return SdoAbortedError(code)


def wire_drive(drive: Any) -> None:
    """Connect the drive to its dictionary: live objects, honoured writes, TPDO sources."""
    od, rig = drive.od, drive.rig
    raw = drive._raw  # position and velocity: 0x6072 / 0x6076 do not change them

    def state_now() -> tuple[float, float]:
        x, _, _, dx, _, _ = drive.plant.plant_state()
        return x, dx

    od.live |= {
        (0x6041, 0): lambda: drive.power.statusword,
        (0x6061, 0): lambda: od.get(0x6060, 0),
        (0x6064, 0): lambda: raw.cart_position_to_increments(state_now()[0]),
        (0x606C, 0): lambda: raw.cart_velocity_to_increments(state_now()[1]),
        (0x6077, 0): lambda: drive._torque,
        (0x603F, 0): lambda: drive.power.error_code,
        (0x1001, 0): lambda: drive.power.error_register,
    }

    def mode(value: int) -> None:
        if value not in (0, CST_MODE):
            raise _refuse()
        drive.cst_selected = value == CST_MODE

    def scaling(**change: float) -> None:
        try:
            s: Scaling = dataclasses.replace(drive._scaling, **change)
        except ConfigError as exc:
            raise _refuse() from exc
        drive._scaling = s
        drive._raw = s.raw

    def consumer(value: int) -> None:
        node, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if not (node and ms):
            drive.heartbeat_timeout_ns = 0
        elif node != NodeId.CONTROLLER:
            raise _refuse()  # the drive watches the controller's heartbeat only
        else:
            drive.heartbeat_timeout_ns = rig.heartbeat_timeout_ns \
                if ms == _ms(rig.heartbeat_timeout_ns) else ms * 1_000_000

    def quick_stop_option(value: int) -> None:
        if drive.power.state is not State.SWITCH_ON_DISABLED or value > 8:
            raise _refuse(ABORT_DEVICE_STATE if value <= 8 else ABORT_VALUE_RANGE)
        drive.power = PowerStateMachine(value)
        drive.power.initialise()

    def rpdo_cob_id(value: int) -> None:
        if value & 0x7FF != CobId.DRIVE_RPDO1:
            raise _refuse()  # the node's receive filter is fixed for the run

    od.hooks |= {
        (0x6040, 0): drive.power_controlword,
        (0x6071, 0): drive.target_torque,
        (0x6060, 0): mode,
        (0x6072, 0): lambda v: scaling(max_torque_permille=v),
        (0x6076, 0): lambda v: scaling(rated_torque_nm=v / 1000),
        (0x1016, 1): consumer,
        (0x605A, 0): quick_stop_option,
        (0x1400, 1): rpdo_cob_id,
    }

    def apply_dictionary(application: bool) -> None:
        drive._scaling = rig.scaling
        scaling(max_torque_permille=od.get(0x6072), rated_torque_nm=od.get(0x6076) / 1000)
        mode(od.get(0x6060))
        consumer(od.get(0x1016, 1))
        if application:  # reset node: the power stage restarts too
            drive.power = PowerStateMachine(od.get(0x605A))
            drive.power.initialise()
            drive._latched = None
            drive._apply(0)

    drive.on_dictionary_reset = apply_dictionary
    apply_dictionary(False)
    drive._rebuild_pdos()


def wire_encoder(encoder: Any) -> None:
    """Connect an encoder to its dictionary: live position and speed, TPDO sources."""
    od = encoder.od
    raw = encoder._raw

    def sample_now() -> tuple[int, int]:
        _, th1, th2, _, w1, w2 = encoder.plant.plant_state()
        if encoder._upper:
            angle, rate = (th2 - th1, w2 - w1) if encoder._relative else (th2, w2)
        else:
            angle, rate = th1, w1
        return raw.angle_to_counts(angle), raw.angular_velocity_to_counts(rate)

    od.live |= {(0x6004, 0): lambda: sample_now()[0], (0x6030, 1): lambda: sample_now()[1]}
    encoder._rebuild_pdos()
