"""The plant FMU behind one small interface, loaded once and reused for many episodes.

Call sequence::

    plant = Plant()                       # loads the FMU (dlopen, ~1 ms) once
    plant.start(params, x0)               # reset + parameters + start values + initialization
    for each step: plant.step(force_n)    # one communication step; read plant.state()
    plant.start(other_params, other_x0)   # next episode on the same instance
    plant.close()

``start`` raises PlantError (with the FMU's own message, e.g. the offending parameter) when the
FMU refuses. ``step`` is the hot path: raw ctypes calls on preallocated buffers, no fmpy wrapper
layers, no allocation. Time is kept as an integer count of nanoseconds.
"""

from __future__ import annotations

import ctypes
import importlib
import math
import shutil
import struct
import weakref
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Literal

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave
from mypy_extensions import mypyc_attr

from cosim.plant.fmu_build import ensure_fmu
from cosim.plant.fmu_variables import BY_NAME, OUTPUT_NAMES, START_NAMES
from rig.errors import ConfigError, PlantError
from rig.plant_params import PlantParams

_fmucall: Any = None
try:  # the fast calls without ctypes: an extension of the compiled build (rig.compiled)
    _fmucall = importlib.import_module("cosim.plant._fmucall")
except ImportError:
    pass

DEFAULT_STEP_NS: Final = 1_000_000  # 1 ms communication step
GRID_BATCH: Final = 64  # most steps of one Plant.step_grid call
#: ``GRID_STATE(plant.grid_states, 48 * k)``: the six states after step k of ``step_grid``
GRID_STATE: Final = struct.Struct("6d").unpack_from


@contextmanager
def plant_for(plant: Plant | None, step_ns: int) -> Iterator[Plant]:
    """``plant``, checked to step ``step_ns``; or, given None, a fresh one closed after the
    block (loading an FMU costs milliseconds: callers that run many episodes pass theirs)."""
    own = plant is None
    plant = plant or Plant(step_ns=step_ns)
    try:
        if plant.step_ns != step_ns:
            raise ConfigError(f"the plant's communication step ({plant.step_ns} ns) differs "
                              f"from the rig's plant step ({step_ns} ns)")
        yield plant
    finally:
        if own:
            plant.close()


def track_end_m(track_limit_m: float) -> float:
    """|x| (m) from which the cart counts as at its end stop (the FMU clamps x to the limit)."""
    return track_limit_m * (1 - 1e-9)


# fmpy's FMI 2 logger proxy (it formats the variadic message) keeps ONE target per process, so
# every Plant shares this one logger, which routes each message by componentEnvironment.
_MESSAGE_SINKS: dict[int, list[str]] = {}


def _route_fmi2_message(env: int | None, name: bytes, status: int, category: bytes,
                        msg: bytes) -> None:
    sink = _MESSAGE_SINKS.get(env or 0)
    if sink is not None:
        sink.append(msg.decode(errors="replace"))


_FMI2_LOGGER = fmi2CallbackLoggerTYPE(_route_fmi2_message)


@mypyc_attr(weakrefs=True)  # compiled (rig.compiled): weakref.finalize removes the unzipped FMU
class Plant:
    """A loaded plant FMU (FMI 2 or 3) that runs episodes with a fixed communication step."""

    def __init__(self, fmu: Path | None = None, *, fmi_version: Literal[2, 3] = 2,
                 step_ns: int = DEFAULT_STEP_NS, substep_s: float | None = None) -> None:
        if step_ns <= 0:
            raise ConfigError(f"communication step must be positive, got {step_ns} ns")
        self.path = Path(fmu) if fmu else ensure_fmu(fmi_version)
        self.step_ns = step_ns
        self.substep_s = substep_s
        self._messages: list[str] = []
        md = read_model_description(str(self.path))
        self.fmi_version: Literal[2, 3] = 3 if md.fmiVersion.startswith("3") else 2
        self._unzipped = extract(str(self.path))
        # the unpacked FMU goes when the Plant does: at close(), at garbage collection or at exit
        self._remove_unzipped = weakref.finalize(self, shutil.rmtree, self._unzipped, True)
        ident = md.coSimulation.modelIdentifier
        if self.fmi_version == 2:
            self._fmu: FMU2Slave | FMU3Slave | None = FMU2Slave(
                guid=md.guid, unzipDirectory=self._unzipped, modelIdentifier=ident,
                instanceName="plant")
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = _FMI2_LOGGER
            self._callbacks.componentEnvironment = id(self)
            _MESSAGE_SINKS[id(self)] = self._messages
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(self._callbacks))
            self._fmu.instantiate(callbacks=self._callbacks)
        else:
            self._fmu = FMU3Slave(
                guid=md.guid, unzipDirectory=self._unzipped, modelIdentifier=ident,
                instanceName="plant")
            self._fmu.instantiate(logMessage=self._log3)
        self._bind_fast_path()
        self._time_ns = 0
        self._started = False
        self.params = PlantParams()  # those of the episode begun last (start())

    # --- FMU log messages, kept for error reports ------------------------------------------
    def _log3(self, env: object, status: int, category: bytes, msg: bytes) -> None:
        self._messages.append(msg.decode(errors="replace"))

    def _bind_fast_path(self, native: bool = True) -> None:
        # Fresh function pointers (CDLL.__getitem__ does not share fmpy's) with exact argtypes.
        fmu = self.fmu
        dll, prefix = fmu.dll, f"fmi{self.fmi_version}"
        vp, dp, up, sz = ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), \
            ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t
        self._set_real = dll[f"{prefix}SetReal" if self.fmi_version == 2 else "fmi3SetFloat64"]
        self._get_real = dll[f"{prefix}GetReal" if self.fmi_version == 2 else "fmi3GetFloat64"]
        self._do_step = dll[f"{prefix}DoStep"]
        if self.fmi_version == 2:
            self._set_real.argtypes = [vp, up, sz, dp]
            self._get_real.argtypes = [vp, up, sz, dp]
            self._do_step.argtypes = [vp, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        else:
            self._set_real.argtypes = [vp, up, sz, dp, sz]
            self._get_real.argtypes = [vp, up, sz, dp, sz]
            bp = ctypes.POINTER(ctypes.c_bool)
            self._do_step.argtypes = [vp, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                      bp, bp, bp, dp]
            flags = [ctypes.c_bool() for _ in range(3)]
            self._step3_out = (*[ctypes.byref(f) for f in flags], ctypes.byref(ctypes.c_double()))
            self._step3_keep = flags  # the byref()s do not keep their targets alive
        self._get_bool = dll[f"{prefix}GetBoolean"]
        flag = ctypes.c_int if self.fmi_version == 2 else ctypes.c_bool
        self._limit = (flag * 1)()
        self._get_bool.argtypes = [vp, up, sz, ctypes.POINTER(flag)] + \
            ([] if self.fmi_version == 2 else [sz])
        self._vr_limit = (ctypes.c_uint * 1)(BY_NAME["at_limit"].vr)
        for fn in (self._set_real, self._get_real, self._do_step, self._get_bool):
            fn.restype = ctypes.c_int
        self._handle = fmu.component
        self._vr_force = (ctypes.c_uint * 1)(BY_NAME["F"].vr)
        self._force = (ctypes.c_double * 1)()  # setReal's buffer
        # the force the FMU holds (NaN: not known), a plain float: the fast calls take the
        # force as an argument, and a ctypes item set was 1 % of an episode
        self._sent_force = math.nan
        self._vr_state = (ctypes.c_uint * 6)(*[BY_NAME[n].vr for n in OUTPUT_NAMES])
        self._state = (ctypes.c_double * 6)()
        #: step_grid's answers: six states (STATE_FIELDS order) per step, read with
        #: ``GRID_STATE(grid_states, 48 * k)``, and the at_limit of each step
        self.grid_states = (ctypes.c_double * (6 * GRID_BATCH))()
        self.grid_limits = (ctypes.c_int * GRID_BATCH)()
        # The fast calls take these buffers as plain addresses (c_void_p): a third cheaper a
        # call than ctypes checking array arguments (the Plant keeps the buffers alive).
        self._state_at = ctypes.addressof(self._state)
        self._grid_at = (ctypes.addressof(self.grid_states), ctypes.addressof(self.grid_limits))
        # This project's FMU also exports dipStepState (fmu/src/instance.h): setFloat64(F),
        # doStep and getFloat64(states) in one foreign call; another FMU goes the FMI way.
        try:
            fast = dll["dipStepState"]
        except AttributeError:
            fast = None
        else:
            fast.argtypes = [vp, ctypes.c_double, ctypes.c_double, ctypes.c_double, vp]
            fast.restype = ctypes.c_int
        # and dipStepGrid: several such steps in one call (the stepper's whole grid steps)
        grid: Any = None
        if fast is not None:
            try:
                grid = dll["dipStepGrid"]
            except AttributeError:
                grid = None
            else:
                ll = ctypes.c_longlong
                grid.argtypes = [vp, ll, ll, ll, ctypes.c_int, ctypes.c_double, vp, vp, vp]
                grid.restype = ctypes.c_int
        if native and _fmucall is not None and grid is not None:
            # the same two calls, the same arguments, without ctypes' per-call machinery
            fast = partial(_fmucall.step_state, ctypes.cast(fast, vp).value)
            grid = partial(_fmucall.step_grid, ctypes.cast(grid, vp).value)
        self._step_fast = fast
        self._step_grid = grid
        self._stale = False  # the FMU has stepped since _state was read
        self._limit_guard = 0.0  # |x| from which at_limit asks the FMU (set by start)
        self._step_s = self.step_ns * 1e-9

    # --- episodes ---------------------------------------------------------------------------
    def start(self, params: PlantParams | None = None, x0: Sequence[float] = (0.0,) * 6) -> None:
        """Begin an episode at t = 0: reset, set parameters and start state, initialize.

        ``x0`` is [x, theta1, theta2, dx, dtheta1, dtheta2] in m, rad, m/s, rad/s.
        """
        if len(x0) != 6:
            raise ConfigError(f"start state needs 6 values, got {len(x0)}")
        params = params or PlantParams()
        self.params = params
        self._limit_guard = track_end_m(params.track_limit)
        fmu = self.fmu
        if self._started:
            fmu.reset()
        self._messages.clear()
        values = {**params.as_dict(), **dict(zip(START_NAMES, x0, strict=True))}
        if self.substep_s is not None:
            values["substep"] = self.substep_s
        vrs = [BY_NAME[name].vr for name in values]
        try:
            if self.fmi_version == 2:
                fmu.setupExperiment(startTime=0.0)
                fmu.setReal(vrs, list(values.values()))
                fmu.enterInitializationMode()
                fmu.exitInitializationMode()
            else:
                fmu.setFloat64(vrs, list(values.values()))
                fmu.enterInitializationMode(startTime=0.0)
                fmu.exitInitializationMode()
        except Exception as exc:  # fmpy raises FMICallException; report the FMU's reason
            detail = "; ".join(self._messages) or str(exc)
            raise PlantError(f"the plant FMU refused to initialize: {detail}") from exc
        finally:
            self._started = True
        self._time_ns = 0
        self._sent_force = math.nan  # the reset FMU holds its start value: send the first force
        self._read_state()

    def step(self, force_n: float, dt_ns: int | None = None) -> None:
        """Hold ``force_n`` (N) on the cart for ``dt_ns`` (default: one communication step).

        Then read the state. Shorter steps let a master stop exactly at an event between
        grid points; the FMU splits any step into RK6 sub-steps no longer than its sub-step.
        """
        if self._fmu is None:  # closed: the library's calls would crash the process
            raise self._closed()
        self._force[0] = force_n
        self._sent_force = force_n
        h = self._handle
        t_s = self._time_ns * 1e-9
        if dt_ns is None:
            dt_ns = self.step_ns
        elif dt_ns <= 0:
            raise ConfigError(f"a plant step must be positive, got {dt_ns} ns")
        dt_s = dt_ns * 1e-9
        if self.fmi_version == 2:
            self._set_real(h, self._vr_force, 1, self._force)
            status = self._do_step(h, t_s, dt_s, 1)
        else:
            self._set_real(h, self._vr_force, 1, self._force, 1)
            status = self._do_step(h, t_s, dt_s, True, *self._step3_out)
        if status > 1:
            raise PlantError(f"doStep failed at t={t_s:.6f} s: {'; '.join(self._messages)}")
        self._time_ns += dt_ns
        self._read_state()

    def step_held(self, force_n: float, dt_ns: int) -> None:
        """``step`` for a caller that alone drives the FMU (the stepper): the force is sent
        only when it differs from the one last sent (an FMU input keeps its value), and the
        state is read only when asked for (``state``, ``at_limit``). The FMU's answers are
        those of ``step``; after touching ``fmu`` directly (FMU state), use ``step``."""
        if self._fmu is None:  # closed: the library's calls would crash the process
            raise self._closed()
        if dt_ns <= 0:
            raise ConfigError(f"a plant step must be positive, got {dt_ns} ns")
        if self._step_fast is not None:
            self._step_both(force_n, dt_ns)
            return
        if force_n != self._sent_force or force_n == 0.0:  # 0.0: -0.0 is sent as given
            self._send_force(force_n)
        t_s = self._time_ns * 1e-9
        if self.fmi_version == 2:
            status = self._do_step(self._handle, t_s, dt_ns * 1e-9, 1)
        else:
            status = self._do_step(self._handle, t_s, dt_ns * 1e-9, True, *self._step3_out)
        if status > 1:
            raise PlantError(f"doStep failed at t={t_s:.6f} s: {'; '.join(self._messages)}")
        self._time_ns += dt_ns
        self._stale = True

    def step_state(self, force_n: float, dt_ns: int) -> tuple[float, float, float, float,
                                                              float, float]:
        """``step_held(force_n, dt_ns)`` (``dt_ns`` > 0), then the state: the stepper's hot
        path, with ``step_held``'s caveat."""
        if self._fmu is None:  # closed: the library's calls would crash the process
            raise self._closed()
        fast = self._step_fast
        if fast is not None:  # _step_both, inlined
            t_s = self._time_ns * 1e-9
            s = self._state
            if fast(self._handle, t_s, dt_ns * 1e-9, force_n, self._state_at) > 1:
                self._sent_force = math.nan
                self._stale = True
                raise PlantError(f"doStep failed at t={t_s:.6f} s: {'; '.join(self._messages)}")
            self._sent_force = force_n
            self._time_ns += dt_ns
            return (s[0], s[1], s[2], s[3], s[4], s[5])
        if force_n != self._sent_force or force_n == 0.0:
            self._send_force(force_n)
        h, t_s = self._handle, self._time_ns * 1e-9
        if self.fmi_version == 2:
            status = self._do_step(h, t_s, dt_ns * 1e-9, 1)
            self._get_real(h, self._vr_state, 6, self._state)
        else:
            status = self._do_step(h, t_s, dt_ns * 1e-9, True, *self._step3_out)
            self._get_real(h, self._vr_state, 6, self._state, 6)
        if status > 1:
            raise PlantError(f"doStep failed at t={t_s:.6f} s: {'; '.join(self._messages)}")
        self._time_ns += dt_ns
        self._stale = False
        s = self._state
        return (s[0], s[1], s[2], s[3], s[4], s[5])

    def step_grid(self, force_n: float, first_ns: int, n: int) -> tuple[int, PlantError | None]:
        """``n`` steps (1..GRID_BATCH) holding ``force_n`` (N): the first of ``first_ns``
        (> 0), then one communication step each; each exactly ``step_state``, in one foreign
        call where the FMU has dipStepGrid. The states after step k are in ``grid_states``,
        its at_limit in ``grid_limits[k]``. Returns how many steps were taken, and the
        PlantError of the one the FMU refused (then fewer than ``n``; the caller raises it
        once it has used the steps before it); ``step_held``'s caveat holds."""
        if self._fmu is None:  # closed: the library's calls would crash the process
            raise self._closed()
        if first_ns <= 0 or not 0 < n <= GRID_BATCH:
            raise ConfigError(f"grid steps need a positive first step and 1..{GRID_BATCH} "
                              f"steps, got {first_ns} ns and {n}")
        grid = self._step_grid
        if grid is None:  # the FMI way, a step at a time, into the same buffers
            states, limits = self.grid_states, self.grid_limits
            dt_ns = first_ns
            for k in range(n):
                try:
                    states[6 * k:6 * k + 6] = list(self.step_state(force_n, dt_ns))
                except PlantError as exc:
                    return k, exc
                limits[k] = self.at_limit()
                dt_ns = self.step_ns
            return n, None
        time_ns = self._time_ns
        states_at, limits_at = self._grid_at
        done: int = grid(self._handle, time_ns, first_ns, self.step_ns, n, force_n, states_at,
                         limits_at, self._state_at)  # typed: the arithmetic below is native
        self._time_ns = time_ns + (first_ns + (done - 1) * self.step_ns if done else 0)
        if done == n:
            self._sent_force = force_n
            self._stale = False
            return n, None
        self._sent_force = math.nan  # as _step_both after a refusal
        self._stale = True
        return done, PlantError(f"doStep failed at t={self._time_ns * 1e-9:.6f} s: "
                                f"{'; '.join(self._messages)}")

    def _step_both(self, force_n: float, dt_ns: int) -> None:
        """Set the force, step ``dt_ns`` and read the state in one call (dipStepState): the
        FMU sees the same setFloat64 / doStep / getFloat64 as on the FMI path."""
        t_s = self._time_ns * 1e-9
        status = self._step_fast(self._handle, t_s, dt_ns * 1e-9, force_n, self._state_at)
        if status > 1:
            self._sent_force = math.nan  # unknown: the FMI path sends the next one whatever
            self._stale = True
            raise PlantError(f"doStep failed at t={t_s:.6f} s: {'; '.join(self._messages)}")
        self._sent_force = force_n
        self._time_ns += dt_ns
        self._stale = False

    def _send_force(self, force_n: float) -> None:
        self._force[0] = force_n
        self._sent_force = force_n
        if self.fmi_version == 2:
            status = self._set_real(self._handle, self._vr_force, 1, self._force)
        else:
            status = self._set_real(self._handle, self._vr_force, 1, self._force, 1)
        if status > 1:
            self._sent_force = math.nan  # unknown: send the next one whatever it is
            raise PlantError(f"setting the force failed: {'; '.join(self._messages)}")

    def _read_state(self) -> None:
        if self.fmi_version == 2:
            self._get_real(self._handle, self._vr_state, 6, self._state)
        else:
            self._get_real(self._handle, self._vr_state, 6, self._state, 6)
        self._stale = False

    @property
    def time_ns(self) -> int:
        """Plant time, integer ns: the sum of the steps taken since ``start``."""
        return self._time_ns

    def state(self) -> tuple[float, float, float, float, float, float]:
        """[x, theta1, theta2, dx, dtheta1, dtheta2] after the last step (m, rad, m/s, rad/s)."""
        if self._stale:
            self._read_state()
        s = self._state
        return (s[0], s[1], s[2], s[3], s[4], s[5])

    def at_limit(self) -> bool:
        """Whether the cart is against an end stop (the FMU's ``at_limit`` output)."""
        if self._fmu is None:  # closed: the library's calls would crash the process
            raise self._closed()
        if self._stale:
            self._read_state()
        if abs(self._state[0]) < self._limit_guard:  # only there can it be: skip the call
            return False
        if self.fmi_version == 2:
            self._get_bool(self._handle, self._vr_limit, 1, self._limit)
        else:
            self._get_bool(self._handle, self._vr_limit, 1, self._limit, 1)
        return bool(self._limit[0])

    def messages(self) -> list[str]:
        """Log messages the FMU sent since the last ``start``."""
        return list(self._messages)

    @property
    def fmu(self) -> FMU2Slave | FMU3Slave:
        """The fmpy object, for calls outside the hot path (FMU state, serialization)."""
        if self._fmu is None:
            raise self._closed()
        return self._fmu

    def close(self) -> None:
        """Free the instance and unload the library; the Plant is unusable afterwards."""
        if self._fmu is not None:
            self._fmu.terminate()
            self._fmu.freeInstance()
            self._fmu = None
            _MESSAGE_SINKS.pop(id(self), None)
            self._stale = False  # state() keeps answering the last state read
        self._remove_unzipped()

    @staticmethod
    def _closed() -> PlantError:
        return PlantError("the plant is closed: make a new Plant")

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
