"""The FMU as a component: validation, numbering, defaults, errors, state, rebuild, tools."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from mcap.reader import make_reader

from cosim.plant import fmu_build
from cosim.plant.fmu_plant import Plant
from cosim.plant.fmu_variables import BY_NAME, LOG_CATEGORIES, OUTPUT_NAMES, VARIABLES
from rig.errors import ConfigError, PlantError
from rig.plant_params import PlantParams, parameter_names
from rig.plant_state import STATE, STATE_NAMES

Log = list[tuple[int, str, str]]  # (status, category, message) exactly as the FMU passed them


@contextmanager
def raw_instance(path: Path, logging_on: bool = False) -> Iterator[tuple[Any, Log]]:
    """An fmpy instance of the FMU whose logger keeps what the FMU passed, unformatted.

    For FMI 2 the logger is a plain ctypes callback without fmpy's formatting proxy, as a plain
    importer has it: the FMU's format string arrives as it is.
    """
    md = read_model_description(str(path))
    unzipped = extract(str(path))
    log: Log = []
    ident = md.coSimulation.modelIdentifier
    fmu: Any
    keep: Any
    if md.fmiVersion.startswith("2"):
        def keep2(env: object, name: bytes, status: int, category: bytes, msg: bytes) -> None:
            log.append((status, category.decode(), msg.decode()))
        keep = fmi2CallbackLoggerTYPE(keep2)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = keep
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident,
                        instanceName="raw")
        fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
    else:
        def keep(env: object, status: int, category: bytes, msg: bytes) -> None:
            log.append((status, category.decode(), msg.decode()))
        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident,
                        instanceName="raw")
        fmu.instantiate(loggingOn=logging_on, logMessage=keep)
    try:
        yield fmu, log
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)


def _is2(fmu: Any) -> bool:
    return isinstance(fmu, FMU2Slave)


def get_real(fmu: Any, vrs: list[int]) -> list[float]:
    return list(fmu.getReal(vrs) if _is2(fmu) else fmu.getFloat64(vrs))


def set_real(fmu: Any, vrs: list[int], values: list[float]) -> None:
    (fmu.setReal if _is2(fmu) else fmu.setFloat64)(vrs, values)


def initialize(fmu: Any, start_time: float = 0.0, **values: float) -> None:
    """Parameters and start values by name, then through initialization at ``start_time``."""
    if values:
        set_real(fmu, [BY_NAME[n].vr for n in values], list(values.values()))
    if _is2(fmu):
        fmu.setupExperiment(startTime=start_time)
        fmu.enterInitializationMode()
    else:
        fmu.enterInitializationMode(startTime=start_time)
    fmu.exitInitializationMode()


def do_step(fmu: Any, t: float, h: float) -> None:
    fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate_finds_no_problems(fmu_paths, version: int) -> None:
    assert validate_fmu(str(fmu_paths[version])) == []


def test_fmus_are_built_from_the_table_as_it_is(fmu_paths) -> None:
    """Model descriptions number the variables as the table does; the C header inside is the
    one generated from the table now; the build key says nothing else changed either."""
    for version, path in fmu_paths.items():
        md = read_model_description(str(path))
        xml = {v.name: v.valueReference for v in md.modelVariables}
        assert xml == {v.name: v.vr for v in VARIABLES}, f"FMI {version}"
        assert [c.name for c in md.logCategories] == [c.name for c in LOG_CATEGORIES]
        with zipfile.ZipFile(path) as z:
            header = z.read(f"sources/{fmu_build.GENERATED_HEADER}").decode()
        assert header == fmu_build.variables_header()
        assert fmu_build.stored_key(path) == fmu_build.build_key(version)
    assert not (fmu_build.SOURCE_DIR / fmu_build.GENERATED_HEADER).exists()  # never hand-kept


def test_the_fmus_outputs_are_the_state_the_rig_names(fmu_paths, rig_log: Path) -> None:
    """The FMU's outputs and start values as fmpy reads them from the built model
    descriptions, and the fields of a run log's ``/plant/state`` as mcap's reader gives its
    schema, are rig.plant_state's six states, in its order and units."""
    states = [(s.name, s.unit) for s in STATE]
    for version, path in fmu_paths.items():
        variables = read_model_description(str(path)).modelVariables
        outputs = sorted((v for v in variables if v.causality == "output" and v.unit),
                         key=lambda v: v.valueReference)
        assert [(v.name, v.unit) for v in outputs] == states, f"FMI {version}"
        starts = sorted((v for v in variables if v.description.startswith("start value of")),
                        key=lambda v: v.valueReference)
        assert [(v.description.removeprefix("start value of "), v.unit)
                for v in starts] == states, f"FMI {version}"
    with rig_log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schema = next(s for s in summary.schemas.values() if s.name == "dip_rig/PlantState")
    assert schema.encoding == "ros1msg"
    fields = [line.split()[1] for line in schema.data.decode().splitlines()
              if line and not line.startswith("#")]
    assert fields == [*STATE_NAMES, "force_n", "at_limit"]


def test_the_binary_serves_each_value_reference_as_the_table_says(fmu_paths) -> None:
    """Read back by value reference through fmpy: every Float64 of the table starts at the
    table's start value, exactly; inputs and parameters take a value and give back that one
    (no two share storage); outputs, time and numbers the table does not use refuse."""
    reals = [v for v in VARIABLES if v.type == "Real"]
    settable = [v.vr for v in reals if v.causality in ("input", "parameter")]
    unused = sorted(set(range(max(v.vr for v in VARIABLES) + 3)) - {v.vr for v in VARIABLES})
    for path in fmu_paths.values():
        with raw_instance(path) as (fmu, _):
            assert get_real(fmu, [v.vr for v in reals]) == [v.start or 0.0 for v in reals]
            marks = [1000.0 + vr for vr in settable]
            set_real(fmu, settable, marks)
            assert get_real(fmu, settable) == marks
            for v in VARIABLES:
                if v.type == "Boolean":
                    assert list(fmu.getBoolean([v.vr])) == [False]
                    with pytest.raises(FMICallException):
                        get_real(fmu, [v.vr])
                if v.causality in ("output", "independent"):
                    with pytest.raises(FMICallException):
                        set_real(fmu, [v.vr], [1.0])
            for vr in unused:
                with pytest.raises(FMICallException):
                    get_real(fmu, [vr])
                with pytest.raises(FMICallException):
                    set_real(fmu, [vr], [1.0])


def test_defaults_agree_between_c_xml_and_python(plant: Plant) -> None:
    md = read_model_description(str(plant.path))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    defaults = PlantParams().as_dict()
    for name in parameter_names():
        assert starts[name] == defaults[name], name  # exactly: repr round-trips
    plant.fmu.reset()  # a fresh instance: the C defaults are what getReal reports
    vrs = [BY_NAME[n].vr for n in starts]
    get = plant.fmu.getReal if plant.fmi_version == 2 else plant.fmu.getFloat64
    c_values = dict(zip(starts, get(vrs), strict=True))
    for name, start in starts.items():
        assert c_values[name] == start, name  # exactly: the header is generated from repr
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
    snap_s = plant.time_ns * 1e-9
    for _ in range(100):
        plant.step(-2.0)
    first = plant.state()
    if plant.fmi_version == 2:
        fmu.setFMUstate(fmu.deSerializeFMUstate(fmu.serializeFMUstate(snap)))
    else:
        fmu.setFMUState(fmu.deserializeFMUState(fmu.serializeFMUState(snap)))
    # the restored state carries its time (0.1 s); the wrapper's clock (0.2 s) is not FMU state
    with pytest.raises(PlantError, match="not the FMU's time"):
        plant.step(-2.0)
    for k in range(100):  # so step from the state's own time, below the wrapper
        set_real(fmu, [BY_NAME["F"].vr], [-2.0])
        do_step(fmu, snap_s + k * 1e-3, 1e-3)
    assert tuple(get_real(fmu, [BY_NAME[n].vr for n in OUTPUT_NAMES])) == first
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
    assert x == 0.3 and plant.at_limit()  # exactly: the stop sets x and holds it (measured)
    assert all(math.isfinite(v) for v in plant.state())
    for _ in range(100):  # pull back: the stop releases
        plant.step(-30.0)
    assert -0.3 < plant.state()[0] < 0.29 and not plant.at_limit()


def test_the_stop_is_met_as_finely_as_with_quarter_sub_steps(fmu_paths) -> None:
    """A 1 ms RK6 sub-step in which the cart arrives at the stop (or leaves it) is taken again
    in quarters: the impact then comes out as with 0.25 ms sub-steps, to the integration's
    error, instead of up to 0.75 ms late (measured without the quarters: 1.0e-2 rad/s apart;
    with them, both are 1.0e-4 rad off a run of 1/256 ms sub-steps)."""
    params = PlantParams(track_limit=0.3)
    runs = []
    for substep in (1e-3, 2.5e-4):
        with Plant(fmu_paths[2], substep_s=substep) as plant:
            plant.start(params, (0.0, math.pi, math.pi, 0.0, 0.0, 0.0))  # hanging, pushed right
            states, held = [], []
            for _ in range(400):
                plant.step(30.0)
                states.append(plant.state())
                held.append(plant.at_limit())
            runs.append(np.array(states))
    assert not held[150] and held[250]  # it hit the stop between, and stays there
    assert np.max(np.abs(runs[0] - runs[1])) < 1e-11  # measured 4.7e-14


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_simulate_runs_the_fmu(fmu_paths, version: int) -> None:
    """fmpy's own master (its times, its calls) gives the trajectory the rig's wrapper does."""
    result = simulate_fmu(str(fmu_paths[version]), stop_time=1.0, output_interval=1e-3,
                          start_values={"theta1_0": 0.05}, output=["x", "theta1", "at_limit"])
    with Plant(fmu_paths[version]) as plant:
        plant.start(PlantParams(), (0.0, 0.05, 0.0, 0.0, 0.0, 0.0))
        theta1 = [plant.state()[1]]
        for _ in range(1000):
            plant.step(0.0)
            theta1.append(plant.state()[1])
    assert np.array_equal(result["time"], np.arange(1001) * 1e-3)
    # fmpy steps by differences of its grid times (1e-3 s give or take an ulp): measured
    # 1.3e-15 rad apart after 1 s of falling
    assert np.max(np.abs(result["theta1"] - theta1)) < 1e-13
    assert theta1[-1] > 0.5  # it fell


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
        # other compiler flags (cmake's): measured 2.8e-17 rad apart after 0.2 s
        assert result["theta1"][-1] == pytest.approx(reference.state()[1], abs=1e-15)


def test_build_is_reproducible_and_only_reads_the_sources(tmp_path: Path) -> None:
    before = {p.name: p.stat().st_mtime_ns for p in fmu_build.SOURCE_DIR.iterdir()}
    a = fmu_build.build_fmu(2, tmp_path / "a.fmu")
    b = fmu_build.build_fmu(2, tmp_path / "b.fmu")
    assert fmu_build.sha256(a) == fmu_build.sha256(b)
    assert {p.name: p.stat().st_mtime_ns for p in fmu_build.SOURCE_DIR.iterdir()} == before


def test_ensure_fmu_rebuilds_when_a_source_or_the_table_changes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Content decides, not mtimes: a touched file alone does not rebuild, a changed source
    does, and a changed table does, with the binary then numbering as the new table."""
    builds: list[int] = []
    build = fmu_build.build_fmu

    def counted(version: fmu_build.FmiVersion, target: Path | None = None) -> Path:
        builds.append(version)
        return build(version, target)

    monkeypatch.setattr(fmu_build, "build_fmu", counted)
    target = tmp_path / "plant.fmu"
    fmu_build.ensure_fmu(2, target)
    fmu_build.ensure_fmu(2, target)
    assert builds == [2]
    sources = tmp_path / "src"  # a copy: the real source tree is never written
    shutil.copytree(fmu_build.SOURCE_DIR, sources)
    monkeypatch.setattr(fmu_build, "SOURCE_DIR", sources)
    os.utime(sources / "model.c", (1e9, 4e9))  # touched, far in the future, same content
    fmu_build.ensure_fmu(2, target)
    assert builds == [2]
    with (sources / "model.c").open("a") as f:
        f.write("/* changed */\n")
    fmu_build.ensure_fmu(2, target)
    assert builds == [2, 2]
    # the table: g renumbered to an unused 29, with another default
    assert 29 not in {v.vr for v in VARIABLES}
    table = [dataclasses.replace(v, vr=29, start=1.62) if v.name == "g" else v
             for v in VARIABLES]
    monkeypatch.setattr(fmu_build, "VARIABLES", table)
    fmu_build.ensure_fmu(2, target)
    assert builds == [2, 2, 2]
    assert {v.name: v.valueReference for v in read_model_description(str(target)
                                                                     ).modelVariables}["g"] == 29
    with raw_instance(target) as (fmu, _):
        assert get_real(fmu, [29]) == [1.62]
        with pytest.raises(FMICallException):
            get_real(fmu, [BY_NAME["g"].vr])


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
        with pytest.raises(PlantError, match="the plant is closed"):
            plant.step_grid(0.0, 1_000_000, 2)
        plant.close()  # twice is harmless


# --- logging and doStep's time check (through fmpy, on the built binaries) --------------------

def _events(log: Log) -> list[str]:
    return [msg for _, category, msg in log if category == "logEvents"]


def _errors(log: Log) -> list[str]:
    return [msg for status, category, msg in log if category == "logStatusError" and status == 3]


def _end_stop_episode(fmu: Any) -> None:
    """Hanging, pushed into the right end stop (0.3 m) and pulled out again."""
    fmu.reset()
    initialize(fmu, track_limit=0.3, theta1_0=math.pi, theta2_0=math.pi)
    f = [BY_NAME["F"].vr]
    for k in range(1600):
        set_real(fmu, f, [30.0 if k < 1500 else -30.0])
        do_step(fmu, k * 1e-3, 1e-3)


def _provoke_error(fmu: Any) -> None:
    with pytest.raises(FMICallException) as info:
        get_real(fmu, [max(v.vr for v in VARIABLES) + 1])  # no such variable
    assert info.value.status == 3


@pytest.mark.parametrize("version", [2, 3])
def test_debug_logging_follows_logging_on_and_the_category_list(fmu_paths, version: int) -> None:
    declared = {c.name for c in LOG_CATEGORIES}
    with raw_instance(fmu_paths[version]) as (fmu, log):  # loggingOn = false
        _end_stop_episode(fmu)
        _provoke_error(fmu)
        assert _events(log) == [] and len(_errors(log)) == 1  # nothing but the error
        fmu.setDebugLogging(True, ["logEvents"])
        log.clear()
        _end_stop_episode(fmu)
        assert [m.split(" (")[0] for m in _events(log)] == [
            "the cart is at the right end stop", "the cart left the end stop by t = 1.501 s"]
        fmu.setDebugLogging(False, [])  # all debug categories off; errors stay on
        log.clear()
        _end_stop_episode(fmu)
        _provoke_error(fmu)
        assert _events(log) == [] and len(_errors(log)) == 1
        fmu.setDebugLogging(False, ["logStatusError"])  # named: errors off too
        log.clear()
        _provoke_error(fmu)  # still an Error status, just no message
        assert log == []
        fmu.setDebugLogging(True, [])  # everything on
        _end_stop_episode(fmu)
        _provoke_error(fmu)
        assert len(_events(log)) == 2 and len(_errors(log)) == 1
        log.clear()
        with pytest.raises(FMICallException):
            fmu.setDebugLogging(False, ["logEvents", "logNoSuchThing"])
        assert _errors(log) == ['setDebugLogging: unknown log category "logNoSuchThing" (this '
                                'FMU has logStatusError, logEvents)']
        log.clear()
        _end_stop_episode(fmu)  # the refused call changed nothing: events still on
        assert len(_events(log)) == 2
        assert {category for _, category, _ in log} <= declared
    with raw_instance(fmu_paths[version], logging_on=True) as (fmu, log):
        _end_stop_episode(fmu)
        assert len(_events(log)) == 2 and all(status == 0 for status, _, _ in log)


def test_logger_gets_plain_text_or_a_format_with_every_percent_doubled(fmu_paths) -> None:
    """FMI 2's logger message is a printf format: the FMU passes its text as the format with
    '%' doubled and no arguments, so printf shows the text. FMI 3's is plain text."""
    text = ('setDebugLogging: unknown log category "50%d%s%" (this FMU has logStatusError, '
            'logEvents)')
    raw = {}
    for version, path in fmu_paths.items():
        with raw_instance(path) as (fmu, log):
            with pytest.raises(FMICallException):
                fmu.setDebugLogging(True, ["50%d%s%"])
            assert [(status, category) for status, category, _ in log] == [(3, "logStatusError")]
            raw[version] = log[0][2]
    assert raw[3] == text
    assert raw[2] == text.replace("%", "%%")
    libc = ctypes.CDLL(None)
    shown = ctypes.create_string_buffer(512)
    libc.snprintf(shown, ctypes.c_size_t(len(shown)), raw[2].encode())  # what printf makes of it
    assert shown.value.decode() == text


def test_plant_reports_fmu_messages_with_their_percent_signs(plant: Plant) -> None:
    """Through fmpy's formatting logger proxy (FMI 2) and logMessage (FMI 3): the text itself."""
    plant.start()
    with pytest.raises(FMICallException):
        plant.fmu.setDebugLogging(True, ["100%"])
    assert plant.messages()[-1].startswith('setDebugLogging: unknown log category "100%" (')


@pytest.mark.parametrize("version", [2, 3])
def test_do_step_refuses_a_time_that_is_not_the_fmus(fmu_paths, version: int) -> None:
    """Tolerance: 1e-9 * max(1 s, |t|), i.e. 1 ns up to 1 s, relative 1e-9 beyond."""
    outputs = [BY_NAME[n].vr for n in OUTPUT_NAMES]
    with raw_instance(fmu_paths[version]) as (fmu, log):
        initialize(fmu, theta1_0=0.1)
        do_step(fmu, 0.0, 1e-3)
        after_one = get_real(fmu, outputs)
        for t in (0.0, 2e-3, 1e-3 - 2e-9, 1e-3 + 2e-9, math.nan):  # repeated, skipped, off
            with pytest.raises(FMICallException) as info:
                do_step(fmu, t, 1e-3)
            assert info.value.status == 3
            assert "is not the FMU's time 0.001 s" in _errors(log)[-1]
            assert get_real(fmu, outputs) == after_one  # refused: nothing moved
        do_step(fmu, 1e-3 + 5e-10, 1e-3)  # within 1 ns
        assert get_real(fmu, [BY_NAME["time"].vr])[0] == pytest.approx(2e-3, abs=1e-9)
        fmu.reset()
        initialize(fmu, start_time=1e4)  # at 10^4 s the tolerance is 10 us
        do_step(fmu, 1e4 + 5e-6, 1e-3)
        with pytest.raises(FMICallException):
            do_step(fmu, 1e4 + 1e-3 + 2e-5, 1e-3)
