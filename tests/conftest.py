"""Shared fixtures: the built plant FMUs (built once per session if missing or stale)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # the reference models beside the tests

from rig_run import make_rig_log

from cosim.plant.fmu_build import ensure_fmu
from cosim.plant.fmu_plant import Plant
from cosim.virtual.episode import EpisodeResult


@pytest.fixture(scope="session")
def fmu_paths() -> dict[int, Path]:
    return {2: ensure_fmu(2), 3: ensure_fmu(3)}


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def plant(request: pytest.FixtureRequest, fmu_paths: dict[int, Path]) -> Iterator[Plant]:
    """One loaded plant per FMI version, reused by every test (as episodes reuse it)."""
    p = Plant(fmu_paths[request.param])
    yield p
    p.close()


@pytest.fixture(scope="session")
def rig_run_log(tmp_path_factory: pytest.TempPathFactory, fmu_paths: dict[int, Path]
                ) -> tuple[EpisodeResult, Path]:
    """One real rig run (rig_run.make_rig_log) and its log, for the tests that read logs back;
    they must not change it."""
    path = tmp_path_factory.mktemp("rig-run") / "run.mcap"
    with Plant(fmu_paths[2]) as plant:
        return make_rig_log(path, plant), path


@pytest.fixture(scope="session")
def rig_log(rig_run_log: tuple[EpisodeResult, Path]) -> Path:
    return rig_run_log[1]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # The real-SocketCAN run inside User-Mode Linux goes first: it judges real time, and
    # nothing the other tests start (process pools, clusters, threads) may still be busy then.
    items.sort(key=lambda item: item.nodeid.split("::")[0] != "tests/test_uml_vcan.py")


def pytest_collection_finish(session: pytest.Session) -> None:
    # A suite that collects nothing must never look like a pass (pytest's exit code 5 could be
    # swallowed by a wrapper): say so loudly.
    if not session.items and not session.config.option.collectonly:
        raise pytest.UsageError("no tests were collected: check the test paths and markers")
