"""Compile the hot modules with mypyc into build/compiled/<key>/ (rig.compiled says why there).

    .venv/bin/python tools/build_compiled.py [--force]

Run by ``./dev.sh``'s set-up; does nothing when the build of the present sources exists. It
compiles a snapshot of the sources (copied first, so the key is that of exactly what was
compiled), moves the finished build into place in one rename, and removes the builds of
other sources. Needs mypy (the test extra), a C compiler and the Python headers.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from rig import compiled

#: The hot path of an episode (cProfile and callgrind of a 10 s episode: event loop, stepper,
#: watcher, delivery, nodes, devices, codecs and scaling, controller, log writer).
#: rig/bus/node.py is compiled so that the node classes are native (their attributes slots,
#: not dicts: 6 % of an episode); Node copies a plain-Python subclass's class attributes into
#: its slots. rig/canopen/protocol.py (9 % of an episode's instructions) keeps Scaling a plain
#: class (native_class=False), whose checks raise ConfigError and which pickles to workers.
#: cosim/virtual/event_queue.py: events as native objects compared by machine integers (heapq
#: on tuples was a tenth of an episode); cosim/plant/fmu_plant.py: a native Plant, so the
#: stepper's calls into it leave no interpreted frame (5 %).
MODULES = (
    "cosim/virtual/master.py", "cosim/virtual/event_queue.py", "cosim/virtual/bus.py",
    "cosim/virtual/watch.py", "cosim/plant/stepper.py", "cosim/plant/fmu_plant.py",
    "cosim/devices/nodes.py",
    "cosim/devices/canopen_slave.py",
    "rig/bus/node.py", "rig/bus/delivery.py", "rig/canopen/protocol.py",
    "rig/control/controller.py", "rig/control/supervision.py", "rig/canopen/supervision.py",
    "rig/canopen/cia402.py", "rig/logs/writer.py", "rig/logs/foxglove.py",
)
#: C extensions of the build (module, source): thin callers with a ctypes fallback.
EXTENSIONS = (("cosim.plant._fmucall", "cosim/plant/_fmucall.c"),)
GROUP = "dip_rig_compiled"


def _snapshot(root: Path, into: Path) -> None:
    for package in compiled.PACKAGES:
        for path in (root / package).rglob("*"):
            if path.is_file() and (path.suffix in compiled.SOURCES or path.name == "py.typed"):
                target = into / path.relative_to(root)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(path, target)
    shutil.copyfile(root / "pyproject.toml", into / "pyproject.toml")  # mypy's settings


def build(root: Path = compiled.ROOT, *, force: bool = False) -> Path:
    """The build folder of the present sources, compiled first unless it exists."""
    key = compiled.source_key(root)
    target = compiled.build_dir(root, key)
    if target.is_dir() and not force:
        return target
    from mypyc.build import mypycify  # heavy, and only here
    from setuptools import Distribution, Extension

    with tempfile.TemporaryDirectory(prefix="dip-compiled-") as tmp:
        src, out = Path(tmp) / "src", Path(tmp) / "out"
        _snapshot(root, src)
        key = compiled.source_key(src)  # what is compiled, even if a file changed meanwhile
        target = compiled.build_dir(root, key)
        cwd = os.getcwd()
        os.chdir(src)  # mypycify names modules by their paths from here
        try:
            extensions = mypycify(list(MODULES), opt_level="3", group_name=GROUP,
                                  target_dir=str(Path(tmp) / "c"))
            extensions += [Extension(name, [source], extra_compile_args=["-O2"])
                           for name, source in EXTENSIONS]
            dist = Distribution({"name": "dip-rig-compiled", "ext_modules": extensions})
            command = dist.get_command_obj("build_ext")
            command.build_lib = str(out)
            command.build_temp = str(Path(tmp) / "obj")
            dist.run_command("build_ext")
        finally:
            os.chdir(cwd)
        staged = target.with_name(f".{target.name}.{os.getpid()}")
        staged.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(out, staged)
        if force and target.exists():
            shutil.rmtree(target)
        try:
            os.replace(staged, target)  # one rename: a half-built folder is never used
        except OSError:
            if not target.is_dir():
                raise
            shutil.rmtree(staged)  # another build of the same sources got there first
    for other in target.parent.iterdir():  # builds of other sources are never used again
        if other != target:
            shutil.rmtree(other, ignore_errors=True)
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="rebuild even if the build exists")
    args = ap.parse_args(argv)
    folder = build(force=args.force)
    print(f"compiled hot path: {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
