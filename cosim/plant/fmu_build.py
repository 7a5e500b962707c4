"""Build the plant FMUs (FMI 2.0 and 3.0 Co-Simulation) from ``fmu/src``.

One command: ``dip-rig build-fmu`` (or ``python -m cosim.plant.fmu_build``). ``ensure_fmu`` rebuilds
automatically when an FMU is missing or older than its sources. The archives are reproducible:
fixed zip timestamps, so the same sources and compiler give the same checksum.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from typing import Literal
from xml.sax.saxutils import quoteattr

import fmpy

from cosim.plant.fmu_variables import MODEL_GUID, MODEL_IDENTIFIER, VARIABLES, Variable
from rig.errors import PlantError

FmiVersion = Literal[2, 3]
REPO_ROOT = Path(__file__).resolve().parents[2]
FMU_DIR = REPO_ROOT / "fmu"
SOURCE_DIR = FMU_DIR / "src"
COMMON_SOURCES = ["model.c", "instance.c"]
_ZIP_DATE = (2020, 1, 1, 0, 0, 0)
_UNITS = {  # unit -> SI base-unit exponents, for the UnitDefinitions both versions need
    "s": {"s": 1}, "m": {"m": 1}, "rad": {"rad": 1}, "N": {"kg": 1, "m": 1, "s": -2},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2}, "N.s/m": {"kg": 1, "s": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "m/s2": {"m": 1, "s": -2},
}


def fmu_path(version: FmiVersion) -> Path:
    """Where the built FMU of this FMI version lives."""
    return FMU_DIR / f"{MODEL_IDENTIFIER}_fmi{version}.fmu"


def _glue(version: FmiVersion) -> str:
    return f"fmi{version}_glue.c"


def _build_inputs() -> list[Path]:
    import rig.plant_params  # the start values in the model description are its defaults

    return [*SOURCE_DIR.iterdir(), Path(__file__), Path(__file__).with_name("fmu_variables.py"),
            Path(rig.plant_params.__file__)]


def ensure_fmu(version: FmiVersion = 2) -> Path:
    """The FMU's path, building it first if it is missing or older than any of its inputs."""
    target = fmu_path(version)
    if target.exists():
        built = target.stat().st_mtime
        if all(p.stat().st_mtime <= built for p in _build_inputs()):
            return target
    return build_fmu(version)


def build_fmu(version: FmiVersion, target: Path | None = None) -> Path:
    """Compile and package the FMU; returns its path. Raises PlantError on failure."""
    target = target or fmu_path(version)
    with tempfile.TemporaryDirectory(prefix="dip-fmu-") as tmp:
        root = Path(tmp)
        sources = [*COMMON_SOURCES, _glue(version)]
        files: dict[str, bytes] = {
            "modelDescription.xml": model_description(version, sources).encode(),
        }
        for src in sorted(SOURCE_DIR.iterdir()):
            if src.suffix == ".h" or src.name in sources:
                files[f"sources/{src.name}"] = src.read_bytes()
        if version == 3:
            files["sources/buildDescription.xml"] = build_description(sources).encode()
        platform = fmpy.platform if version == 2 else fmpy.platform_tuple
        binary = root / f"{MODEL_IDENTIFIER}.so"
        _compile(sources, binary)
        files[f"binaries/{platform}/{MODEL_IDENTIFIER}.so"] = binary.read_bytes()
        partial = root / target.name
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            for name in sorted(files):
                archive.writestr(zipfile.ZipInfo(name, _ZIP_DATE), files[name])
        target.parent.mkdir(parents=True, exist_ok=True)
        # Replace atomically: another process may be loading the old FMU right now.
        staged = target.with_name(f".{target.name}.{os.getpid()}")
        shutil.copyfile(partial, staged)
        os.replace(staged, target)
    return target


def _compile(sources: list[str], output: Path) -> None:
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        raise PlantError("no C compiler found: install gcc (Debian: apt-get install gcc)")
    headers = Path(fmpy.__file__).parent / "c-code"
    cmd = [compiler, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O2", "-fPIC", "-shared",
           "-fvisibility=hidden", "-Wall", "-Werror", f"-I{headers}", f"-I{SOURCE_DIR}",
           "-o", str(output), *[str(SOURCE_DIR / s) for s in sources], "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise PlantError(f"compiling the plant FMU failed:\n{result.stderr.strip()}")


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file: the FMU checksum that runs record as provenance."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --- model descriptions ---------------------------------------------------------------------

def _unit_definitions() -> str:
    rows = []
    for name, exps in _UNITS.items():
        attrs = " ".join(f'{k}="{v}"' for k, v in exps.items())
        rows.append(f'    <Unit name="{name}">\n      <BaseUnit {attrs}/>\n    </Unit>')
    return "  <UnitDefinitions>\n" + "\n".join(rows) + "\n  </UnitDefinitions>\n"


def _variability(v: Variable) -> str:
    if v.causality == "parameter":
        return "fixed"
    return "discrete" if v.type == "Boolean" else "continuous"


def _common_attrs(v: Variable) -> str:
    attrs = (f'name="{v.name}" valueReference="{v.vr}" description={quoteattr(v.description)} '
             f'causality="{v.causality}" variability="{_variability(v)}"')
    return attrs + ' initial="exact"' if v.causality == "parameter" else attrs


def _value_attrs(v: Variable) -> str:
    """unit and start: on the type element in FMI 2, on the variable in FMI 3."""
    out = f' unit="{v.unit}"' if v.unit else ""
    return out + (f' start="{v.start!r}"' if v.start is not None else "")


def _fmi2_variable(v: Variable) -> str:
    return (f"    <ScalarVariable {_common_attrs(v)}>\n      <{v.type}{_value_attrs(v)}/>\n"
            "    </ScalarVariable>")


def _fmi3_variable(v: Variable) -> str:
    tag = "Float64" if v.type == "Real" else "Boolean"
    return f"    <{tag} {_common_attrs(v)}{_value_attrs(v)}/>"


def model_description(version: FmiVersion, sources: list[str]) -> str:
    """The modelDescription.xml text for the given FMI version."""
    outputs = [v for v in VARIABLES if v.causality == "output"]
    head = '<?xml version="1.0" encoding="UTF-8"?>\n'
    common = (f'modelName="{MODEL_IDENTIFIER}" description="Double inverted pendulum on a cart '
              f'(nonlinear Lagrange model, RK4 sub-steps, end stops)" generationTool="dip-rig" '
              f'variableNamingConvention="flat"')
    experiment = '  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.001"/>\n'
    if version == 2:
        index = {v.name: i + 1 for i, v in enumerate(VARIABLES)}
        files = "".join(f'\n      <File name="{s}"/>' for s in sources)
        unknowns = "".join(f'\n      <Unknown index="{index[v.name]}" dependencies=""/>'
                           for v in outputs)
        initial = "".join(f'\n      <Unknown index="{index[v.name]}"/>' for v in outputs)
        return (f'{head}<fmiModelDescription fmiVersion="2.0" {common} guid="{MODEL_GUID}" '
                f'numberOfEventIndicators="0">\n'
                f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
                f'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" '
                f'canSerializeFMUstate="true">\n    <SourceFiles>{files}\n    </SourceFiles>\n'
                f'  </CoSimulation>\n{_unit_definitions()}{experiment}  <ModelVariables>\n'
                + "\n".join(_fmi2_variable(v) for v in VARIABLES)
                + f"\n  </ModelVariables>\n  <ModelStructure>\n    <Outputs>{unknowns}\n"
                f"    </Outputs>\n    <InitialUnknowns>{initial}\n    </InitialUnknowns>\n"
                f"  </ModelStructure>\n</fmiModelDescription>\n")
    structure = "".join(f'\n    <Output valueReference="{v.vr}" dependencies=""/>' for v in outputs)
    structure += "".join(f'\n    <InitialUnknown valueReference="{v.vr}"/>' for v in outputs)
    return (f'{head}<fmiModelDescription fmiVersion="3.0" {common} '
            f'instantiationToken="{MODEL_GUID}">\n'
            f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
            f'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="true" '
            f'canSerializeFMUState="true" hasEventMode="false"/>\n'
            f'{_unit_definitions()}{experiment}  <ModelVariables>\n'
            + "\n".join(_fmi3_variable(v) for v in VARIABLES)
            + f"\n  </ModelVariables>\n  <ModelStructure>{structure}\n  </ModelStructure>\n"
            f"</fmiModelDescription>\n")


def build_description(sources: list[str]) -> str:
    """FMI 3 sources/buildDescription.xml, so ``fmpy compile`` can rebuild the binary."""
    files = "".join(f'\n        <SourceFile name="{s}"/>' for s in sources)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}">\n'
            f'    <SourceFileSet language="C99">{files}\n    </SourceFileSet>\n'
            "  </BuildConfiguration>\n</fmiBuildDescription>\n")


def main() -> None:
    for version in (2, 3):
        print(build_fmu(version))


if __name__ == "__main__":
    main()
