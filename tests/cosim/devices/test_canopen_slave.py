"""The simulated drive and encoders as CANopen slaves, brought up by independent masters.

The devices run on the real-time runner (rig.realtime.runner) in a thread on a python-can
virtual bus, with a still plant; the masters are the ``canopen`` library's RemoteNode and
BaseNode402, and the rig's own bring-up (rig.canopen.bringup).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from cosim.devices.nodes import SimulatedDrive, SimulatedEncoder
from rig.canopen.bringup import BringupError, bring_up
from rig.canopen.protocol import DRIVE_EDS_PATH, NodeId
from rig.realtime.clock import RunClock
from rig.realtime.runner import RealTimeRunner
from rig.rig_config import RigConfig


class StillPlant:
    def __init__(self) -> None:
        self.force = 0.0

    def plant_state(self) -> tuple[float, float, float, float, float, float]:
        return (0.01, 0.1, -0.05, 0.0, 0.0, 0.0)

    def set_force(self, force_n: float) -> None:
        self.force = force_n

    def at_limit(self) -> bool:
        return False


class Rig:
    """Devices on a runner thread; a canopen Network on the same virtual channel."""

    def __init__(self, channel: str, encoders: bool = False) -> None:
        self.rig, self.plant = RigConfig(), StillPlant()
        self.drive = SimulatedDrive(self.rig, self.plant)
        self.nodes = [self.drive]
        if encoders:
            self.nodes += [SimulatedEncoder(self.rig, self.plant, upper=False),
                           SimulatedEncoder(self.rig, self.plant, upper=True)]
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
        self.runner = RealTimeRunner(self.bus, self.nodes, rig=self.rig, clock=RunClock())
        self.thread = threading.Thread(target=self.runner.run, daemon=True)
        self.network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.frames: list[can.Message] = []
        self.network.listeners.append(self.frames.append)  # type: ignore[arg-type]
        self.network.connect()

    def start(self) -> None:
        self.thread.start()
        time.sleep(0.05)

    def close(self) -> None:
        self.runner.request_stop("test over")
        self.thread.join(5)
        self.network.disconnect()
        self.bus.shutdown()


@pytest.fixture
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    r = Rig(f"slave-{request.node.name}", encoders="encoders" in request.node.name)
    r.start()
    yield r
    r.close()


def test_remote_node_reads_and_writes_over_sdo(rig: Rig) -> None:
    node = canopen.RemoteNode(1, str(DRIVE_EDS_PATH))
    rig.network.add_node(node)
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x1018][2].raw == 1
    assert node.sdo[0x6502].raw & (1 << 9)
    assert node.sdo[0x6076].raw == 1000
    node.sdo[0x6072].raw = 1500  # honoured: the drive saturates there now
    assert node.sdo[0x6072].raw == 1500
    assert rig.drive._raw.saturate_torque_permille(3000) == 1500
    with pytest.raises(canopen.SdoAbortedError) as err:
        node.sdo[0x6041].raw = 1  # read-only
    assert err.value.code == 0x06010002
    with pytest.raises(canopen.SdoAbortedError) as err:
        node.sdo.upload(0x2000, 0)
    assert err.value.code == 0x06020000


def test_segmented_transfers(rig: Rig) -> None:
    node = canopen.RemoteNode(1, str(DRIVE_EDS_PATH))
    rig.network.add_node(node)
    # force_segment makes the client use a segmented download even for 4 bytes
    node.sdo.download(0x6072, 0, (1234).to_bytes(2, "little"), force_segment=True)
    assert node.sdo[0x6072].raw == 1234
    with node.sdo[0x1017].open("rb") as f:  # stream reads go through upload as well
        assert int.from_bytes(f.read(), "little") == 100


def test_base_node_402_sets_cst_and_enables_operation(rig: Rig) -> None:
    node = BaseNode402(1, str(DRIVE_EDS_PATH))
    rig.network.add_node(node)
    node.sdo[0x1016][1].raw = 0  # no controller heartbeat here: do not watch it
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x6060].raw = 8  # CSP: not supported by this drive
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    assert rig.drive.power.torque_enabled
    node.nmt.state = "OPERATIONAL"
    node.sdo[0x6071].raw = 500  # target torque by SDO: applied (RPDO1 type 255)
    time.sleep(0.05)
    assert rig.plant.force == pytest.approx(rig.rig.scaling.torque_permille_to_force(500))


def test_nmt_reset_gives_boot_up_and_restores_the_dictionary(rig: Rig) -> None:
    node = canopen.RemoteNode(1, str(DRIVE_EDS_PATH))
    rig.network.add_node(node)
    node.sdo[0x1017].raw = 50
    node.nmt.state = "OPERATIONAL"
    node.nmt.send_command(0x82)  # reset communication
    node.nmt.wait_for_bootup(2)
    assert node.sdo[0x1017].raw == 100  # communication objects back to their defaults
    node.sdo[0x6072].raw = 1200
    node.nmt.send_command(0x81)  # reset node
    node.nmt.wait_for_bootup(2)
    assert node.sdo[0x6072].raw == 2000
    assert rig.drive.nmt_state == 0x7F


def test_pdos_only_in_operational_and_mapping_honoured(rig: Rig) -> None:
    node = canopen.RemoteNode(1, str(DRIVE_EDS_PATH))
    rig.network.add_node(node)
    rig.network.sync.transmit()
    time.sleep(0.05)
    assert not [m for m in rig.frames if m.arbitration_id == 0x181]  # pre-operational
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x1A00][1].raw = 0x60410010  # valid PDO: mapping locked (CiA 301)
    node.sdo[0x1800][1].raw = 0x80000181
    node.sdo[0x1A00][0].raw = 0
    node.sdo[0x1A00][1].raw = 0x60410010
    node.sdo[0x1A00][0].raw = 1  # statusword only
    node.sdo[0x1800][1].raw = 0x181
    with pytest.raises(canopen.SdoAbortedError) as err:
        node.sdo[0x1A01][0].raw = 0  # TPDO2 is valid: refused
    assert err.value.code == 0x08000022
    node.nmt.state = "OPERATIONAL"
    time.sleep(0.05)
    rig.frames.clear()
    rig.network.sync.transmit()
    time.sleep(0.05)
    tpdo1 = [bytes(m.data) for m in rig.frames if m.arbitration_id == 0x181]
    assert len(tpdo1) == 1 and len(tpdo1[0]) == 2


def test_rig_bringup_configures_the_simulated_devices_encoders(rig: Rig) -> None:
    report = bring_up(rig.network, rig.rig)
    assert report.started
    drive = report.devices[0]
    assert drive.supported_modes == ["CST"] and drive.mode_display == 10
    assert drive.identity["product_code"] == 1
    time.sleep(0.05)
    assert all(n.nmt_state == 0x05 for n in rig.nodes)
    rig.frames.clear()
    rig.network.sync.transmit()
    time.sleep(0.05)
    assert {m.arbitration_id for m in rig.frames} >= {0x181, 0x281, 0x182, 0x183}


def test_bringup_times_out_on_a_silent_node(rig: Rig) -> None:
    with pytest.raises(BringupError, match="node 5: no boot-up message"):
        bring_up(rig.network, rig.rig, node_ids=(NodeId.DRIVE, 5), boot_timeout_s=0.3)


def test_bringup_reports_an_sdo_abort(rig: Rig) -> None:
    # the drive refuses the mode write: the bring-up names object and code, starts nothing
    rig.drive.od.hooks[0x6060, 0] = lambda v: (_ for _ in ()).throw(
        canopen.SdoAbortedError(0x06090030))
    with pytest.raises(BringupError, match=r"node 1: writing 0x6060:00 = 0xA .*SDO abort "
                                           r"0x06090030"):
        bring_up(rig.network, rig.rig, node_ids=(NodeId.DRIVE,))
    assert rig.drive.nmt_state != 0x05


def _tpdo1_keys(drive: SimulatedDrive) -> tuple[tuple[int, int], ...]:
    from cosim.devices.canopen_slave import read_pdos
    return read_pdos(drive.od, 0x1800)[0].codec.keys


def test_a_remapped_pdo_is_the_devices_own_and_a_reset_restores_the_eds_mapping() -> None:
    # read_pdos keeps its results per configuration: a device's remapping must not reach a
    # fresh device of the same EDS, and its reset must bring the default mapping back
    rig, plant = RigConfig(), StillPlant()
    remapped, fresh = SimulatedDrive(rig, plant), SimulatedDrive(rig, plant)
    default = _tpdo1_keys(fresh)
    assert default == ((0x6041, 0), (0x6064, 0))  # drive.eds: statusword, position
    od = remapped.od
    for index, sub, value in [(0x1800, 1, 0x80000181), (0x1A00, 0, 0), (0x1A00, 1, 0x60410010),
                              (0x1A00, 0, 1), (0x1800, 1, 0x181)]:
        od.set_data(index, sub, od.variable(index, sub).encode_raw(value), check_writable=True)
    assert _tpdo1_keys(remapped) == ((0x6041, 0),)
    assert _tpdo1_keys(fresh) == default == _tpdo1_keys(SimulatedDrive(rig, plant))
    od.reset(0x1000, 0x1FFF)  # NMT reset communication
    assert _tpdo1_keys(remapped) == default
