"""rig.canopen.bringup against a drive it did not write: a canopen LocalNode from another EDS.

The third-party drive has another identity, a default mapping and mode the rig does not use
(TPDO1 statusword + mode display, CSP, an extra TPDO3, no heartbeat), and supports CSP, CSV
and CST; after the bring-up its dictionary holds what the rig needs.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from rig.canopen.bringup import BringupError, bring_up
from rig.canopen.protocol import DRIVE_EDS_PATH, Scaling
from rig.cli.main import main
from rig.rig_config import RigConfig

TPDO3 = """
[1802]
SubNumber=3
ParameterName=TPDO3 communication parameter
ObjectType=0x9

[1802sub0]
ParameterName=Highest sub-index supported
ObjectType=0x7
DataType=0x0005
AccessType=const
DefaultValue=2
PDOMapping=0

[1802sub1]
ParameterName=COB-ID used by TPDO
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x380
PDOMapping=0

[1802sub2]
ParameterName=Transmission type
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=255
PDOMapping=0

[1A02]
SubNumber=2
ParameterName=TPDO3 mapping parameter
ObjectType=0x9

[1A02sub0]
ParameterName=Number of mapped objects
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=1
PDOMapping=0

[1A02sub1]
ParameterName=Mapped object 1
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=0x60640020
PDOMapping=0
"""


def third_party_eds(tmp_path: Path, *, without: str | None = None, modes: int = 0x380) -> Path:
    text = DRIVE_EDS_PATH.read_text()
    for old, new in [
        ("[1018sub2]\nParameterName=Product code\nObjectType=0x7\nDataType=0x0007\n"
         "AccessType=ro\nDefaultValue=0x00000001", "[1018sub2]\nParameterName=Product code\n"
         "ObjectType=0x7\nDataType=0x0007\nAccessType=ro\nDefaultValue=0x0000BEEF"),
        ("DefaultValue=0x60640020", "DefaultValue=0x60610008"),  # TPDO1: mode display
        ("ParameterName=Modes of operation\nObjectType=0x7\nDataType=0x0002\nAccessType=rw\n"
         "DefaultValue=10", "ParameterName=Modes of operation\nObjectType=0x7\n"
         "DataType=0x0002\nAccessType=rw\nDefaultValue=8"),
        ("DataType=0x0006\nAccessType=rw\nDefaultValue=100", "DataType=0x0006\n"
         "AccessType=rw\nDefaultValue=0"),  # 0x1017: no heartbeat
        ("DefaultValue=0x00000200", f"DefaultValue=0x{modes:08X}"),
        ("DefaultValue=1000\nPDOMapping=0", "DefaultValue=500\nPDOMapping=0"),  # 0x6076
    ]:
        assert old in text, old
        text = text.replace(old, new, 1)
    text += TPDO3
    if without is not None:
        start = text.index(f"[{without}]")
        text = text[:start] + text[text.index("\n\n", start) + 2:]
        text = text.replace(f"=0x{without}\n", "=0x1001\n")
    path = tmp_path / "third_party.eds"
    path.write_text(text)
    return path


class ThirdParty:
    def __init__(self, channel: str, eds: Path) -> None:
        self.eds = eds
        self.slave_net = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.slave_net.connect()
        self.drive = canopen.LocalNode(1, str(eds))
        self.slave_net.add_node(self.drive)
        # its firmware: the mode display follows a supported mode
        def follow(index: int, subindex: int, od: object, data: bytes) -> None:
            if index == 0x6060:
                self.drive.data_store.setdefault(0x6061, {})[0] = bytes(data)
        self.drive.add_write_callback(follow)
        # and its boot-up after a reset (the library's LocalNode changes state without one)
        self.slave_net.subscribe(0, self._nmt)
        self.master = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.master.connect()

    def _nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if data[0] in (0x81, 0x82) and data[1] in (0, 1):
            self.drive.nmt.send_command(0x82)  # boot-up message
            self.drive.nmt.state = "PRE-OPERATIONAL"

    def value(self, index: int, sub: int = 0) -> int:
        od = self.drive.object_dictionary[index]
        var = od if isinstance(od, canopen.objectdictionary.ODVariable) else od[sub]
        return int(var.decode_raw(self.drive.get_data(index, sub)))

    def close(self) -> None:
        self.drive.nmt.stop_heartbeat()
        self.master.disconnect()
        self.slave_net.disconnect()


@pytest.fixture
def make_third(request: pytest.FixtureRequest,
               tmp_path: Path) -> Iterator[Callable[..., ThirdParty]]:
    made: list[ThirdParty] = []

    def make(**kwargs: Any) -> ThirdParty:
        made.append(ThirdParty(f"third-{request.node.name}", third_party_eds(tmp_path, **kwargs)))
        return made[-1]

    yield make
    for t in made:
        t.close()


def test_bringup_configures_a_drive_it_did_not_write(
        make_third: Callable[..., ThirdParty]) -> None:
    third = make_third()
    assert third.value(0x6060) == 8 and third.value(0x1A00, 2) == 0x60610008
    report = bring_up(third.master, RigConfig(), node_ids=(1,), eds={1: third.eds})
    d = report.devices[0]
    assert d.identity["product_code"] == 0xBEEF
    assert d.supported_modes == ["CSP", "CSV", "CST"] and d.rated_torque_mnm == 500
    # the rig's mapping, types, heartbeat, mode and torque limit now live in its dictionary
    assert [third.value(0x1A00, s) for s in range(3)] == [2, 0x60410010, 0x60640020]
    assert [third.value(0x1A01, s) for s in range(3)] == [2, 0x606C0020, 0x60770010]
    assert [third.value(0x1600, s) for s in range(3)] == [2, 0x60400010, 0x60710010]
    assert third.value(0x1800, 1) == 0x181 and third.value(0x1800, 2) == 1
    assert third.value(0x1400, 1) == 0x201
    assert third.value(0x1802, 1) & 0x80000000  # its extra TPDO3 disabled
    assert third.value(0x6060) == 10 and third.value(0x6061) == 10
    assert third.value(0x1017) == 100 and third.value(0x1016, 1) == 0x001000FA
    assert third.value(0x6072) == 4000  # 2 N m of a 0.5 N m motor
    time.sleep(0.1)  # the NMT start frame on its way
    assert third.drive.nmt.state == "OPERATIONAL"


def test_a_drive_lacking_a_required_object_is_refused(
        make_third: Callable[..., ThirdParty], tmp_path: Path) -> None:
    third = make_third(without="6502")
    eds = third_party_eds(tmp_path, without="6502")
    with pytest.raises(BringupError, match=r"^node 1: the drive lacks required object 0x6502 "
                                           r"\(supported drive modes\)"):
        bring_up(third.master, RigConfig(), node_ids=(1,), eds={1: eds})
    # the rig's EDS lists it, the drive does not: its SDO abort names it the same way
    with pytest.raises(BringupError, match=r"node 1: the drive lacks required object "
                                           r"0x6502:00 .*SDO abort 0x06020000"):
        bring_up(third.master, RigConfig(), node_ids=(1,), eds={1: DRIVE_EDS_PATH})
    assert third.drive.nmt.state != "OPERATIONAL" and third.value(0x6060) == 8


def test_a_drive_without_cst_is_refused(make_third: Callable[..., ThirdParty]) -> None:
    third = make_third(modes=0x80)
    with pytest.raises(BringupError, match=r"does not support cyclic synchronous torque "
                                           r"\(0x6502 = 0x00000080: CSP\)"):
        bring_up(third.master, RigConfig(), node_ids=(1,), eds={1: DRIVE_EDS_PATH})
    assert third.value(0x6060) == 8  # nothing written


def test_cli_dry_run_and_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["bringup", "--dry-run", "--nodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "node 1: write 0x6060:00 = 0xA  modes of operation" in out
    assert main(["bringup", "--dry-run", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [d["node_id"] for d in report["devices"]] == [1, 2, 3] and report["dry_run"]
    bad = third_party_eds(tmp_path, without="6072")
    assert main(["bringup", "--dry-run", "--nodes", "1", "--eds", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dip-rig bringup: error: node 1: the drive lacks required object 0x6072 "
                   "(max torque)"]


def test_cli_timeout_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bringup", "--interface", "virtual", "--channel", "nobody-here",
                 "--boot-timeout", "0.2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "node 1: no boot-up message within 0.2 s" in err[0]


def test_the_drives_gear_ratio_must_be_the_rigs_its_rated_torque_is_adopted(
        make_third: Callable[..., ThirdParty]) -> None:
    third = make_third()  # 0x608F 4096 / 1 and 0x6091 1 / 1 as the rig's; 0x6076 = 500 mN m
    geared = dataclasses.replace(RigConfig(), scaling=Scaling(gear_ratio=2.0))
    with pytest.raises(BringupError) as err:
        bring_up(third.master, geared, node_ids=(1,), eds={1: third.eds})
    assert str(err.value) == ("node 1: gear ratio 0x6091 = 1 motor / 1 shaft revolutions, the "
                              "rig's Scaling.gear_ratio = 2: refused (cart force, position and "
                              "velocity would be scaled wrong); make them agree")
    assert third.value(0x6060) == 8  # nothing written
    report = bring_up(third.master, RigConfig(), node_ids=(1,), eds={1: third.eds}, start=False)
    assert report.scaling == Scaling(rated_torque_nm=0.5, max_torque_permille=4000)
    assert report.scaling.max_force_n == RigConfig().scaling.max_force_n  # the limit kept
    assert report.adopted == [
        "node 1: motor rated torque 0x6076 = 500 mN m, the rig's Scaling.rated_torque_nm = 1 "
        "N m: adopted the drive's (torques on the bus are per mille of it; 0x6072 = 4000 keeps "
        "the rig's limit of 2 N m)"]
    assert third.value(0x6072) == 4000
    assert json.loads(json.dumps(report.as_dict()))["scaling"]["rated_torque_nm"] == 0.5
    time.sleep(0.1)
    assert not report.started and third.drive.nmt.state == "PRE-OPERATIONAL"
