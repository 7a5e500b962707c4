"""The project's compiled hot path: mypyc builds of some of its own modules, used only when
they were built from exactly the sources present.

The same ``.py`` files are the one implementation; ``tools/build_compiled.py`` (run by
``./dev.sh``'s set-up) compiles the hot ones with mypyc into ``build/compiled/<key>/``, where
``<key>`` is :func:`source_key` of the sources it compiled. At the first import of ``rig``,
:func:`install` computes the key of the sources as they are now and, only if a build with
that key exists, puts a finder first on ``sys.meta_path`` that loads each module of that build
from it (and the build's own C extensions, such as cosim.plant._fmucall, which have no Python
twin: without the build, their callers take the ctypes way). Any edit to any source under
``rig/`` or ``cosim/`` changes the key, so a build can
never run stale: until it is rebuilt, every module runs as plain Python. Built modules never
sit next to their sources (where an extension module would win at import, stale or not).

What compiling changes, and the rules the sources keep for it (tools/build_compiled.py lists
the modules): a compiled module's own classes become native (fixed attributes, no patching,
no plain-Python subclass) unless they derive from a plain Python class; a compiled class
that others subclass in plain Python says ``@mypyc_attr(allow_interpreted_subclasses=True)``,
and since compiled code reads a native attribute from the instance's slot, a plain-Python
subclass's class attribute of the same name is invisible to it (``rig.bus.node.Node`` copies
``name``, ``accepts`` and ``remote_ok`` into the slots for that reason). Typed arguments are
checked at a call from plain Python (a wrong type is a TypeError before the function runs):
a class whose checks of bad values must raise the project's errors stays a plain class
(``mypyc_attr(native_class=False)``, as ``rig.canopen.protocol.Scaling``), and the codecs of
``rig.canopen.protocol`` take ``bytes`` (what every frame carries: ``Frame.from_message``,
the log reader), for which they raise only ProtocolError. A value narrowed by a test
(``x.a is None``) stays narrowed across calls for mypyc, so a loop re-reads what a call may
have changed instead of testing it in its head.

``DIP_RIG_PURE_PYTHON=1`` in the environment leaves the build unused (the tests compare the
two bit for bit). :func:`active` says which build, if any, this process loaded from.

Call sequence: ``install()`` once per process, before any other project module is imported
(``rig/__init__.py`` and ``cosim/__init__.py`` see to it); then ``active()`` at any time.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

#: The folders whose sources make the key: every module mypyc may have read (it inlines
#: Final constants and native classes across modules).
PACKAGES = ("rig", "cosim")
ROOT = Path(__file__).resolve().parent.parent  # the source tree holding PACKAGES
SOURCES = (".py", ".c")  # what the key covers
PURE_ENV = "DIP_RIG_PURE_PYTHON"
_SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]  # e.g. .cpython-311-x86_64-linux-gnu.so


def source_key(root: Path = ROOT) -> str:
    """Hex SHA-256 over this interpreter's ABI and every source file (``.py``, and ``.c`` of
    the build's own extensions; path and bytes) under ``root``'s PACKAGES: what a compiled
    build must have been made from."""
    digest = hashlib.sha256(f"{sys.implementation.cache_tag}\0{_SUFFIX}\0".encode())
    for package in PACKAGES:
        for path in sorted(p for p in (root / package).rglob("*") if p.suffix in SOURCES):
            data = path.read_bytes()
            digest.update(f"\0{path.relative_to(root).as_posix()}\0{len(data)}\0".encode())
            digest.update(data)
    return digest.hexdigest()


def build_dir(root: Path, key: str) -> Path:
    """Where the build of the sources with ``key`` lives."""
    return root / "build" / "compiled" / key[:32]


class _BuildFinder:
    """Finds the modules of one build (a meta path finder): each extension module in the
    build folder under its dotted name, nothing else."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.modules = {_dotted(path.relative_to(folder)): path
                        for path in folder.rglob("*" + _SUFFIX)}

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        found = self.modules.get(fullname)
        return importlib.util.spec_from_file_location(fullname, found) if found else None


def _dotted(relative: Path) -> str:
    return ".".join((*relative.parent.parts, relative.name.removesuffix(_SUFFIX)))


_finder: _BuildFinder | None = None


def install(root: Path = ROOT) -> None:
    """Use the build of the present sources, if there is one (idempotent)."""
    global _finder
    if _finder is not None or os.environ.get(PURE_ENV, "") not in ("", "0"):
        return
    folder = build_dir(root, source_key(root))
    if not folder.is_dir():
        return
    loaded = [name for name in sys.modules if name.partition(".")[0] in PACKAGES
              and name not in PACKAGES and name != __name__]
    if loaded:  # a module already runs as Python: the build's native classes would not match
        return
    _finder = _BuildFinder(folder)
    sys.meta_path.insert(0, _finder)


def active() -> Path | None:
    """The build folder this process loads compiled modules from, or None (plain Python)."""
    return _finder.folder if _finder is not None else None


def compiled_modules() -> frozenset[str]:
    """The modules the active build holds (empty without one)."""
    return frozenset(_finder.modules) if _finder is not None else frozenset()
