"""Build the plant FMUs (FMI 2.0 and 3.0 Co-Simulation) from ``fmu/src``.

One command: ``dip-rig build-fmu`` (or ``python -m cosim.plant.fmu_build``). The variable table in
``cosim/fmu_variables.py`` is the one source of the numbering: the build generates the C header
``fmu_variables.h`` and both model descriptions from it. Everything is compiled in a temporary
folder from copies of the sources (the source tree is only read). ``ensure_fmu`` rebuilds when
the build key stored in the FMU (a SHA-256 over everything that goes into it but the binary,
and this build script) differs from the current one: a changed source, table or default
rebuilds; a touched but unchanged file does not. The archives are reproducible: fixed zip
timestamps, so the same sources and compiler give the same checksum.
"""

from __future__ import annotations

import hashlib
import html
import os
import re
import shutil
import subprocess
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import fmpy

from cosim.plant.fmu_variables import (
    LOG_CATEGORIES,
    MODEL_GUID,
    MODEL_IDENTIFIER,
    OUTPUT_NAMES,
    START_NAMES,
    VARIABLES,
    Variable,
)
from rig.errors import PlantError

FmiVersion = Literal[2, 3]
REPO_ROOT = Path(__file__).resolve().parents[2]
FMU_DIR = REPO_ROOT / "fmu"
SOURCE_DIR = FMU_DIR / "src"
COMMON_SOURCES = ["model.c", "instance.c"]
GENERATED_HEADER = "fmu_variables.h"
_KEY_PREFIX = b"dip-rig build key sha256:"  # the zip comment of a built FMU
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


def _archive_files(version: FmiVersion) -> dict[str, bytes]:
    """Every file of the FMU but its binary, from the sources and the table as they are now."""
    sources = [*COMMON_SOURCES, _glue(version)]
    files: dict[str, bytes] = {
        "modelDescription.xml": model_description(version, sources).encode(),
        f"sources/{GENERATED_HEADER}": variables_header().encode(),
    }
    for src in sorted(SOURCE_DIR.iterdir()):
        if src.name == GENERATED_HEADER:
            raise PlantError(f"{src} shadows the generated header: remove it")
        if src.suffix == ".h" or src.name in sources:
            files[f"sources/{src.name}"] = src.read_bytes()
    if version == 3:
        files["sources/buildDescription.xml"] = build_description(sources).encode()
    return files


def _key(files: dict[str, bytes]) -> str:
    digest = hashlib.sha256(Path(__file__).read_bytes())  # the compiler flags live here
    for name in sorted(files):
        digest.update(f"\0{name}\0{len(files[name])}\0".encode())
        digest.update(files[name])
    return digest.hexdigest()


def build_key(version: FmiVersion) -> str:
    """The key a freshly built FMU of this version would store (hex SHA-256)."""
    return _key(_archive_files(version))


def stored_key(path: Path) -> str | None:
    """The build key stored in a built FMU, or None (no FMU, not ours, unreadable)."""
    try:
        with zipfile.ZipFile(path) as archive:
            comment = archive.comment
    except (OSError, zipfile.BadZipFile):
        return None
    return comment[len(_KEY_PREFIX):].decode() if comment.startswith(_KEY_PREFIX) else None


def ensure_fmu(version: FmiVersion = 2, target: Path | None = None) -> Path:
    """The FMU's path, building it first if it is missing or was built from other inputs."""
    target = target or fmu_path(version)
    if stored_key(target) == build_key(version):
        return target
    return build_fmu(version, target)


def build_fmu(version: FmiVersion, target: Path | None = None) -> Path:
    """Compile and package the FMU; returns its path. Raises PlantError on failure."""
    target = target or fmu_path(version)
    files = _archive_files(version)
    with tempfile.TemporaryDirectory(prefix="dip-fmu-") as tmp:
        root = Path(tmp)
        source_copy = root / "sources"
        source_copy.mkdir()
        for name, data in files.items():  # compile exactly the bytes that go into the FMU
            if name.startswith("sources/"):
                (source_copy / name.removeprefix("sources/")).write_bytes(data)
        platform = fmpy.platform if version == 2 else fmpy.platform_tuple
        binary = root / f"{MODEL_IDENTIFIER}.so"
        _compile(source_copy, [*COMMON_SOURCES, _glue(version)], binary)
        files[f"binaries/{platform}/{MODEL_IDENTIFIER}.so"] = binary.read_bytes()
        partial = root / target.name
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.comment = _KEY_PREFIX + _key({n: d for n, d in files.items()
                                                  if not n.startswith("binaries/")}).encode()
            for name in sorted(files):
                archive.writestr(zipfile.ZipInfo(name, _ZIP_DATE), files[name])
        target.parent.mkdir(parents=True, exist_ok=True)
        # Replace atomically: another process may be loading the old FMU right now.
        staged = target.with_name(f".{target.name}.{os.getpid()}")
        shutil.copyfile(partial, staged)
        os.replace(staged, target)
    return target


def _compile(source_dir: Path, sources: list[str], output: Path) -> None:
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        raise PlantError("no C compiler found: install gcc (Debian: apt-get install gcc)")
    headers = Path(fmpy.__file__).parent / "c-code"
    # -O3: 2-3 % faster episodes than -O2, the same doubles (ISO C99: no contraction into
    # FMAs, no reassociation; an episode's ISE compared bit for bit)
    cmd = [compiler, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O3", "-fPIC", "-shared",
           "-fvisibility=hidden", "-Wall", "-Werror", f"-I{headers}", f"-I{source_dir}",
           "-o", str(output), *[str(source_dir / s) for s in sources], "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise PlantError(f"compiling the plant FMU failed:\n{result.stderr.strip()}")


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file: the FMU checksum that runs record as provenance."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --- the generated C header -------------------------------------------------------------------

_C_NAME = re.compile(r"[A-Z][A-Z0-9_]*\Z")
_KINDS = {("Real", "input"): "VK_REAL_INPUT", ("Real", "output"): "VK_REAL_OUTPUT",
          ("Real", "parameter"): "VK_REAL_PARAMETER", ("Real", "independent"): "VK_TIME",
          ("Boolean", "output"): "VK_BOOLEAN_OUTPUT"}  # what instance.c knows how to serve


def _c_double(value: float) -> str:
    """A C double literal that reads back as exactly ``value`` (repr is the shortest such)."""
    text = repr(float(value))
    if text in ("inf", "-inf", "nan"):
        raise PlantError(f"start value {text} cannot be a C constant")
    return text if any(c in text for c in ".en") else text + ".0"


def _c_comment(text: str) -> str:
    return text.replace("*/", "* /")


def _check_table() -> None:
    """The generated header must compile to what the table says: refuse what it cannot."""
    columns: list[tuple[str, list[object]]] = [("name", [v.name for v in VARIABLES]),
                                               ("value reference", [v.vr for v in VARIABLES]),
                                               ("C name", [v.symbol for v in VARIABLES])]
    for what, values in columns:
        seen = sorted({str(x) for x in values if values.count(x) > 1})
        if seen:
            raise PlantError(f"the variable table repeats the {what}(s) {', '.join(seen)}")
    for v in VARIABLES:
        if not _C_NAME.match(v.symbol) or v.vr < 0:
            raise PlantError(f"variable {v.name}: C name {v.symbol} or value reference {v.vr} "
                             "is not usable")
        if (v.type, v.causality) not in _KINDS:
            raise PlantError(f"variable {v.name}: a {v.causality} {v.type} is not supported by "
                             "fmu/src/instance.c")
    for c in LOG_CATEGORIES:
        if not _C_NAME.match(c.symbol) or not re.fullmatch(r"\w+", c.name):
            raise PlantError(f"log category {c.name}/{c.symbol} is not usable in C")


def _c_initializer(items: Iterable[str]) -> str:
    """A brace initializer for a macro: one item a line, lines continued with backslashes."""
    return "{ \\\n" + ", \\\n".join(f"    {item}" for item in items) + " }"


def variables_header() -> str:
    """The text of ``fmu_variables.h``: value references, their kinds and start values, the
    state's output and start-value references in state order, and the log categories."""
    _check_table()
    by_name = {v.name: v for v in VARIABLES}
    width = max(len(v.symbol) for v in VARIABLES) + 1
    enum = ",\n".join(f"    {v.symbol:<{width}}= {v.vr}"
                      for v in sorted(VARIABLES, key=lambda v: v.vr))
    notes = "\n".join(f" *   {v.symbol:<{width}}{v.causality} {v.type}"
                      f"{f', {v.unit}' if v.unit else ''}: {_c_comment(v.description)}"
                      for v in sorted(VARIABLES, key=lambda v: v.vr))
    kinds = _c_initializer(f"[{v.symbol}] = {_KINDS[v.type, v.causality]}" for v in VARIABLES)
    starts = _c_initializer(f"[{v.symbol}] = {_c_double(v.start)}"
                            for v in VARIABLES if v.start is not None)
    outputs = ", ".join(by_name[n].symbol for n in OUTPUT_NAMES)
    start_refs = ", ".join(by_name[n].symbol for n in START_NAMES)
    log_enum = "".join(f"    {c.symbol} = {i},\n" for i, c in enumerate(LOG_CATEGORIES))
    log_names = ", ".join(f'"{c.name}"' for c in LOG_CATEGORIES)
    log_debug = ", ".join("1" if c.debug else "0" for c in LOG_CATEGORIES)
    return f"""/* GENERATED by cosim/fmu_build.py from the table in cosim/fmu_variables.py:
 * do not edit. It exists in the build's temporary folder and in the FMU's sources/ only.
 *
 * Value references:
{notes}
 */
#ifndef DIP_FMU_VARIABLES_H
#define DIP_FMU_VARIABLES_H

#define MODEL_IDENTIFIER {MODEL_IDENTIFIER}
#define MODEL_GUID "{MODEL_GUID}"

typedef enum {{
{enum}
}} ValueReference;

/* One more than the largest value reference: the length of arrays indexed by one. */
#define VR_COUNT {max(v.vr for v in VARIABLES) + 1}

/* What a value reference is; numbers the table does not use are VK_NONE. */
typedef enum {{
    VK_NONE = 0, VK_REAL_INPUT, VK_REAL_OUTPUT, VK_REAL_PARAMETER, VK_TIME, VK_BOOLEAN_OUTPUT
}} VariableKind;

/* Initializers for arrays of VR_COUNT elements, indexed by value reference. */
#define VARIABLE_KINDS {kinds}
#define VARIABLE_STARTS {starts}

/* The state q = [x, theta1, theta2, dx, dtheta1, dtheta2]: its outputs, its start values. */
#define STATE_SIZE {len(OUTPUT_NAMES)}
#define STATE_OUTPUTS {{ {outputs} }}
#define STATE_STARTS {{ {start_refs} }}

/* Log categories (declared in the model descriptions); debug ones follow loggingOn. */
typedef enum {{
{log_enum}    LOG_CATEGORY_COUNT = {len(LOG_CATEGORIES)}
}} LogCategory;
#define LOG_CATEGORY_NAMES {{ {log_names} }}
#define LOG_CATEGORY_IS_DEBUG {{ {log_debug} }}

#endif
"""


# --- model descriptions ---------------------------------------------------------------------

def _attr(text: str) -> str:
    """``text`` as a double-quoted XML attribute value (html.escape: xml.sax.saxutils'
    quoteattr imports urllib.request, http.client and ssl with it, 20 ms of every process
    that loads the FMU)."""
    return f'"{html.escape(text, quote=True)}"'


def _unit_definitions() -> str:
    rows = []
    for name, exps in _UNITS.items():
        attrs = " ".join(f'{k}="{v}"' for k, v in exps.items())
        rows.append(f'    <Unit name="{name}">\n      <BaseUnit {attrs}/>\n    </Unit>')
    return "  <UnitDefinitions>\n" + "\n".join(rows) + "\n  </UnitDefinitions>\n"


def _log_categories() -> str:
    rows = "".join(f"\n    <Category name=\"{c.name}\" description={_attr(c.description)}/>"
                   for c in LOG_CATEGORIES)
    return f"  <LogCategories>{rows}\n  </LogCategories>\n"


def _variability(v: Variable) -> str:
    if v.causality == "parameter":
        return "fixed"
    return "discrete" if v.type == "Boolean" else "continuous"


def _common_attrs(v: Variable) -> str:
    attrs = (f'name="{v.name}" valueReference="{v.vr}" description={_attr(v.description)} '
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
              f'(nonlinear Lagrange model, RK6 sub-steps, end stops)" generationTool="dip-rig" '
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
                f'  </CoSimulation>\n{_unit_definitions()}{_log_categories()}{experiment}'
                f'  <ModelVariables>\n'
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
            f'{_unit_definitions()}{_log_categories()}{experiment}  <ModelVariables>\n'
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
