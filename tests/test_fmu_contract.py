"""The FMU as a component: validation, numbering, defaults, errors, state, rebuild, tools."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from cosim import fmu_build
from cosim.fmu_variables import BY_NAME, VARIABLES
from cosim.plant import Plant
from rig.errors import ConfigError, PlantError
from rig.plant_params import PlantParams, parameter_names

CONFIG_H = fmu_build.SOURCE_DIR / "config.h"


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate_finds_no_problems(fmu_paths, version: int) -> None:
    assert validate_fmu(str(fmu_paths[version])) == []


def _c_enum() -> dict[str, int]:
    """VR_NAME = number pairs from config.h, without the VR_ prefix."""
    return {m[1]: int(m[2]) for m in re.finditer(r"\bVR_(\w+)\s*=\s*(\d+)", CONFIG_H.read_text())}


def test_value_references_agree_between_c_table_and_xml(fmu_paths) -> None:
    c_enum = _c_enum()
    c_enum.pop("COUNT")
    # C names are the upper-cased FMI names, with l1/l2 as LC1/LC2 and f as FRICTION
    rename = {"l1": "LC1", "l2": "LC2", "f": "FRICTION"}
    by_c_name = {rename.get(v.name, v.name.upper()): v for v in VARIABLES}
    assert len(by_c_name) == len(VARIABLES)
    for c_name, vr in c_enum.items():
        assert by_c_name[c_name].vr == vr, c_name
    assert len(c_enum) == len(VARIABLES)
    for version, path in fmu_paths.items():
        md = read_model_description(str(path))
        xml = {v.name: v.valueReference for v in md.modelVariables}
        assert xml == {v.name: v.vr for v in VARIABLES}, f"FMI {version}"


def test_defaults_agree_between_c_xml_and_python(plant: Plant) -> None:
    md = read_model_description(str(plant.path))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    defaults = PlantParams().as_dict()
    for name in parameter_names():
        assert starts[name] == pytest.approx(defaults[name], rel=1e-15), name
    plant.fmu.reset()  # a fresh instance: the C defaults are what getReal reports
    vrs = [BY_NAME[n].vr for n in starts]
    get = plant.fmu.getReal if plant.fmi_version == 2 else plant.fmu.getFloat64
    c_values = dict(zip(starts, get(vrs), strict=True))
    for name, start in starts.items():
        assert c_values[name] == pytest.approx(start, rel=1e-15), name
    plant.start()


@pytest.mark.parametrize("name,value", [("m1", -1.0), ("L1", 0.0), ("J2", float("nan")),
                                        ("substep", 0.0), ("track_limit", -0.5),
                                        ("l1", 0.5000001), ("l2", 0.7500001)])
def test_bad_parameter_is_refused_with_its_name(plant: Plant, name: str, value: float) -> None:
    """By the FMU, and (for the plant parameters) by PlantParams.validated the same way."""
    params = PlantParams()
    if name != "substep":
        with pytest.raises(ConfigError, match=rf"\b{name}\b"):
            params.with_values(**{name: value}).validated()
    with pytest.raises(PlantError, match=rf"\b{name}\b"):
        if name == "substep":
            with Plant(plant.path, substep_s=value) as other:
                other.start(params)
        else:
            plant.start(params.with_values(**{name: value}))
    plant.start(params)  # the same instance recovers for the next episode


def test_bad_parameter_is_an_fmi_error_status(fmu_paths, tmp_path: Path) -> None:
    """Below the wrapper: exitInitializationMode itself returns fmi2Error/fmi3Error."""
    from fmpy import extract, instantiate_fmu
    for path in fmu_paths.values():
        unzipped = extract(str(path), unzipdir=str(tmp_path / path.stem))
        fmu = instantiate_fmu(unzipped, read_model_description(str(path)), "CoSimulation")
        try:
            setter = getattr(fmu, "setReal", None) or fmu.setFloat64
            setter([BY_NAME["m2"].vr], [-0.75])
            fmu.enterInitializationMode()
            with pytest.raises(FMICallException) as info:
                fmu.exitInitializationMode()
            assert info.value.status == 3  # Error, not a silent NaN trajectory later
        finally:
            fmu.freeInstance()


def test_fmu_state_restore_and_reset_reproduce_a_trajectory(plant: Plant) -> None:
    x0 = (0.0, 0.05, -0.02, 0.0, 0.0, 0.0)
    plant.start(PlantParams(), x0)
    for _ in range(100):
        plant.step(1.0)
    fmu = plant.fmu
    snap = fmu.getFMUState() if plant.fmi_version == 3 else fmu.getFMUstate()
    for _ in range(100):
        plant.step(-2.0)
    first = plant.state()
    if plant.fmi_version == 2:
        fmu.setFMUstate(fmu.deSerializeFMUstate(fmu.serializeFMUstate(snap)))
    else:
        fmu.setFMUState(fmu.deserializeFMUState(fmu.serializeFMUState(snap)))
    for _ in range(100):
        plant.step(-2.0)
    # the wrapper's step counter is not FMU state; only the physics is compared
    assert plant.state() == first
    plant.start(PlantParams(), x0)  # reset path: same episode again, bit for bit
    for _ in range(100):
        plant.step(1.0)
    for _ in range(100):
        plant.step(-2.0)
    assert plant.state() == first


def test_end_stop_holds_the_cart_and_reports_it(plant: Plant) -> None:
    params = PlantParams(track_limit=0.3)
    plant.start(params, (0.0, math.pi, math.pi, 0.0, 0.0, 0.0))  # hanging, pushed right
    hit = None
    for k in range(1500):
        plant.step(30.0)
        if hit is None and plant.at_limit():
            hit = k
    assert hit is not None
    x, *_ = plant.state()
    assert x == pytest.approx(0.3, abs=1e-12) and plant.at_limit()
    assert all(math.isfinite(v) for v in plant.state())
    for _ in range(100):  # pull back: the stop releases
        plant.step(-30.0)
    assert -0.3 < plant.state()[0] < 0.29 and not plant.at_limit()


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_simulate_runs_the_fmu(fmu_paths, version: int) -> None:
    result = simulate_fmu(str(fmu_paths[version]), stop_time=1.0, output_interval=1e-3,
                          start_values={"theta1_0": 0.05}, output=["x", "theta1", "at_limit"])
    assert len(result) == 1001
    assert result["theta1"][-1] > 0.5  # it fell


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy compile needs cmake")
@pytest.mark.parametrize("version", [2, 3])
def test_sources_in_the_fmu_rebuild_with_fmpy_compile(fmu_paths, tmp_path: Path,
                                                      version: int) -> None:
    copy = tmp_path / fmu_paths[version].name
    with zipfile.ZipFile(fmu_paths[version]) as src, zipfile.ZipFile(copy, "w") as dst:
        for item in src.infolist():  # drop the binary: it must come back from the sources
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    subprocess.run([sys.executable, "-m", "fmpy", "compile", str(copy)],
                   check=True, capture_output=True)
    result = simulate_fmu(str(copy), stop_time=0.2, output_interval=1e-3,
                          start_values={"theta1_0": 0.05})
    with Plant(fmu_paths[version]) as reference:
        reference.start(PlantParams(), (0.0, 0.05, 0.0, 0.0, 0.0, 0.0))
        for _ in range(200):
            reference.step(0.0)
        assert result["theta1"][-1] == pytest.approx(reference.state()[1], abs=1e-12)


def test_build_is_reproducible_and_rebuilds_when_sources_change(tmp_path: Path) -> None:
    a = fmu_build.build_fmu(2, tmp_path / "a.fmu")
    b = fmu_build.build_fmu(2, tmp_path / "b.fmu")
    assert fmu_build.sha256(a) == fmu_build.sha256(b)
    target = fmu_build.ensure_fmu(2)
    before = target.stat().st_mtime
    source = fmu_build.SOURCE_DIR / "model.c"
    stat = source.stat()
    try:
        os.utime(source, (stat.st_atime, before + 10))
        assert fmu_build.ensure_fmu(2).stat().st_mtime > before
    finally:
        os.utime(source, (stat.st_atime, stat.st_mtime))


def test_model_description_declares_outputs_without_direct_feedthrough(fmu_paths) -> None:
    with zipfile.ZipFile(fmu_paths[3]) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    outputs = root.find("ModelStructure").findall("Output")  # type: ignore[union-attr]
    assert {int(o.get("valueReference")) for o in outputs} == {1, 2, 3, 4, 5, 6, 40}
    assert all(o.get("dependencies") == "" for o in outputs)
    assert np.isclose(float(root.find("DefaultExperiment").get("stepSize")), 1e-3)  # type: ignore[union-attr]


def test_a_closed_plant_refuses_to_run(fmu_paths: dict[int, Path]) -> None:
    """After close the library is unloaded: a call is a clear PlantError, not a crash."""
    for path in fmu_paths.values():
        plant = Plant(path)
        plant.start()
        plant.step(0.0)
        plant.close()
        with pytest.raises(PlantError, match="the plant is closed"):
            plant.step(0.0)
        with pytest.raises(PlantError, match="the plant is closed"):
            plant.start()
        with pytest.raises(PlantError, match="the plant is closed"):
            plant.at_limit()
        plant.close()  # twice is harmless
