"""The compiled hot path (rig.compiled): what the tests run is what users run, a build of other
sources is never used, and compiled and plain Python give the same run bit for bit.

Building takes about a minute, so these tests use the build ``./dev.sh``'s set-up made
(``tools/build_compiled.py``) and skip where there is none at all.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rig import compiled

ROOT = Path(__file__).resolve().parent.parent
_BUILDS = ROOT / "build" / "compiled"
needs_build = pytest.mark.skipif(
    not _BUILDS.is_dir() or not any(_BUILDS.iterdir()) or bool(os.environ.get(compiled.PURE_ENV)),
    reason="no compiled build here (tools/build_compiled.py), or plain Python asked for")


@needs_build
def test_the_tests_run_on_the_build_of_these_sources() -> None:
    folder = compiled.build_dir(ROOT, compiled.source_key(ROOT))
    assert compiled.active() == folder, (
        f"the compiled build is not that of the present sources: run "
        f"{sys.executable} tools/build_compiled.py (builds there: {os.listdir(_BUILDS)})")
    import cosim.virtual.master
    import rig.logs.writer
    for module in (cosim.virtual.master, rig.logs.writer):
        assert module.__file__ is not None and Path(module.__file__).parent.is_relative_to(folder)


def _active_in(root: Path) -> str:
    """What ``rig.compiled.active()`` says in a fresh interpreter on the tree at ``root``."""
    code = "import cosim, rig.compiled as c; print(c.active())"
    env = {**os.environ, "PYTHONPATH": str(root)}
    env.pop(compiled.PURE_ENV, None)
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=root, check=True,
                          capture_output=True, text=True).stdout.strip()


@needs_build
def test_a_build_of_other_sources_is_never_used(tmp_path: Path) -> None:
    key = compiled.source_key(ROOT)
    for package in compiled.PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(compiled.build_dir(ROOT, key), compiled.build_dir(tmp_path, key))
    assert _active_in(tmp_path) == str(compiled.build_dir(tmp_path, key))
    # one byte more in one source: the build is of other sources now, plain Python runs
    stepper = tmp_path / "cosim" / "plant" / "stepper.py"
    stepper.write_bytes(stepper.read_bytes() + b"\n")
    assert compiled.source_key(tmp_path) != key
    assert _active_in(tmp_path) == "None"
    stepper.write_bytes(stepper.read_bytes()[:-1])
    assert _active_in(tmp_path) == str(compiled.build_dir(tmp_path, key))
    (tmp_path / "rig" / "extra.py").write_text("X = 1\n")  # a new module changes it too
    assert _active_in(tmp_path) == "None"


def test_the_key_is_the_sources_bytes(tmp_path: Path) -> None:
    for package in compiled.PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "a.py").write_text("A = 1\n")
    key = compiled.source_key(tmp_path)
    (tmp_path / "rig" / "a.py").touch()  # touched, unchanged: same key
    assert compiled.source_key(tmp_path) == key
    (tmp_path / "rig" / "a.py").rename(tmp_path / "rig" / "b.py")
    assert compiled.source_key(tmp_path) != key


def _run(tmp_path: Path, name: str, pure: bool) -> tuple[dict[str, object], dict[str, str]]:
    """A short simulate with faults in a fresh interpreter: its JSON summary (less what the
    wall clock decides) and a digest of every logged message per topic."""
    out = tmp_path / f"{name}.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop(compiled.PURE_ENV, None)
    if pure:
        env[compiled.PURE_ENV] = "1"
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "simulate", "--lqr", "--duration", "3", "--seed", "5",
         "--delay", "0.01", "--fault", "fuzz:rate=300", "--fault", "drop:id=0x181,p=0.05",
         "--out", str(out), "--json"], env=env, cwd=ROOT, check=True, capture_output=True,
        text=True)
    summary = json.loads(done.stdout)
    for key in ("wall_time_s", "real_time_factor", "log_path"):
        summary.pop(key, None)
    if isinstance(summary.get("bringup"), dict):
        summary["bringup"].pop("wall_time_s", None)  # the wall clock's
    digests: dict[str, hashlib._Hash] = {}
    with out.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            h = digests.setdefault(channel.topic, hashlib.sha256())
            h.update(message.log_time.to_bytes(8, "little") + message.data)
    return summary, {topic: h.hexdigest() for topic, h in digests.items()}


@needs_build
@pytest.mark.slow
def test_compiled_and_plain_python_runs_are_the_same_bit_for_bit(tmp_path: Path) -> None:
    pure_summary, pure_log = _run(tmp_path, "pure", pure=True)
    summary, log = _run(tmp_path, "compiled", pure=False)
    assert set(log) >= {"/can/frames", "/plant/state", "/controller/command", "/events"}
    assert log == pure_log
    assert summary == pure_summary
