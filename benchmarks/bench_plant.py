"""Per-step cost of the plant wrapper's fast path against plain fmpy, side by side.

    .venv/bin/python benchmarks/bench_plant.py

Same FMU (FMI 2), same 10 s at a 1 ms communication step, same 3 degree fall. Ratios are to
the fast path (cosim.plant.fmu_plant.Plant.step: raw ctypes on preallocated buffers).
"""

from __future__ import annotations

import math
import tempfile

from _timing import best_of, table
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave

from cosim.plant.fmu_build import ensure_fmu
from cosim.plant.fmu_plant import Plant
from cosim.plant.fmu_variables import BY_NAME, OUTPUT_NAMES
from rig.plant_params import PlantParams

STEPS, STEP_S = 10_000, 1e-3
X0 = (0.0, math.radians(3), math.radians(3), 0.0, 0.0, 0.0)


def main() -> None:
    path = ensure_fmu(2)
    plant = Plant(path)

    def fast_path() -> None:
        plant.start(PlantParams(track_limit=100.0), X0)
        for _ in range(STEPS):
            plant.step(0.0)

    md = read_model_description(str(path))
    unzipped = tempfile.TemporaryDirectory(prefix="bench-fmu-")
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=unzipped.name),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    slave.instantiate()
    vr_f, vr_out = [BY_NAME["F"].vr], [BY_NAME[n].vr for n in OUTPUT_NAMES]
    vr_start = [BY_NAME[n].vr for n in ("theta1_0", "theta2_0", "track_limit")]

    def plain_fmpy() -> None:
        slave.reset()
        slave.setupExperiment(startTime=0.0)
        slave.setReal(vr_start, [X0[1], X0[2], 100.0])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for k in range(STEPS):
            slave.setReal(vr_f, [0.0])
            slave.doStep(k * STEP_S, STEP_S)
            slave.getReal(vr_out)

    def whole_simulate() -> None:
        simulate_fmu(str(path), stop_time=STEPS * STEP_S, output_interval=STEP_S,
                     start_values={"theta1_0": X0[1], "theta2_0": X0[2], "track_limit": 100.0},
                     output=OUTPUT_NAMES)

    fast = best_of(fast_path) / STEPS * 1e6
    plain = best_of(plain_fmpy) / STEPS * 1e6
    sim = best_of(whole_simulate, repeats=3) / STEPS * 1e6
    print(f"Plant FMU, FMI 2, {STEPS} steps of {STEP_S * 1e3:g} ms (best of several runs)")
    table([("Plant.step fast path (setReal+doStep+getReal)", fast, "baseline"),
           ("fmpy FMU2Slave setReal + doStep + getReal", plain, ""),
           ("fmpy.simulate_fmu, same 10 s and step", sim, "includes load + instantiate")],
          baseline=fast)
    plant.close()
    slave.terminate()
    slave.freeInstance()
    unzipped.cleanup()


if __name__ == "__main__":
    main()
