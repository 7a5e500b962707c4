"""Where episodes run: in this process, in a local process pool, or on a Dask cluster.

Every choice is a ``concurrent.futures.Executor``, so the tuner's code is the same for all:

- ``auto`` (the default): ``process`` where the machine has more than one CPU, else
  ``inline``; the results are the same either way;
- ``inline``: in the calling process, one after another (on a one-core machine nothing is
  faster, and the loaded FMU is reused across episodes);
- ``process`` or ``process:N``: a local ``ProcessPoolExecutor`` with N workers (default: the
  CPU count); each worker loads the FMU once;
- ``dask://HOST:PORT``: a Dask distributed scheduler, through ``Client.get_executor()``
  (needs the ``dask`` extra: ``pip install 'dip-rig[dask]'``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any, ParamSpec, TypeVar

from rig.errors import ConfigError

P = ParamSpec("P")
T = TypeVar("T")


class InlineExecutor(Executor):
    """Runs each call at submit time, in this thread; exceptions land in the future."""

    def submit(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        future: Future[T] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # the caller sees it through future.result()
            future.set_exception(exc)
        return future


def make_executor(spec: str = "auto") -> tuple[Executor, Callable[[], None]]:
    """The executor named by ``spec`` and a function that releases it."""
    if spec == "auto":
        spec = "process" if usable_cpus() > 1 else "inline"
    if spec == "inline":
        return InlineExecutor(), lambda: None
    if spec == "process" or spec.startswith("process:"):
        _, _, count = spec.partition(":")
        try:
            workers = int(count) if count else usable_cpus()
        except ValueError as exc:
            raise ConfigError(f"process pool size must be an integer, got {count!r}") from exc
        if workers < 1:
            raise ConfigError("a process pool needs at least one worker")
        pool = ProcessPoolExecutor(max_workers=workers)
        return pool, lambda: pool.shutdown(wait=True)
    if spec.startswith("dask://"):
        return _dask_executor(spec[len("dask://"):])
    raise ConfigError(f"unknown executor {spec!r}: use auto, inline, process[:N] or "
                      "dask://HOST:PORT")


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS tells, else the count)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _dask_executor(address: str) -> tuple[Executor, Callable[[], None]]:
    try:
        from distributed import Client
    except ImportError as exc:
        raise ConfigError("the Dask executor needs dask[distributed]: "
                          "pip install 'dip-rig[dask]'") from exc
    try:
        client: Any = Client(f"tcp://{address}", timeout=10)
    except OSError as exc:
        raise ConfigError(f"no Dask scheduler answers at {address}: {exc}") from exc
    return client.get_executor(), client.close
