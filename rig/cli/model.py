"""``dip-rig model`` (the plant's parameters and linear model) and ``dip-rig build-fmu``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from rig.cli.args import add_plant_arguments, plant_params
from rig.errors import ConfigError


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("model", help="parameters, open-loop eigenvalues and the linear model")
    add_plant_arguments(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser("build-fmu", help="build the plant FMUs (FMI 2.0 and 3.0) from fmu/src")
    p.add_argument("--fmi", type=int, choices=(2, 3), action="append",
                   help="only this FMI version (repeatable; default both)")


def _model(args: argparse.Namespace) -> int:
    import numpy as np

    from rig.control.linear_model import LinearModel
    from rig.plant_state import STATE_NAMES

    params = plant_params(args)
    model = LinearModel.upright(params)
    eig = model.open_loop_eigenvalues()
    if args.json:
        print(json.dumps({
            "parameters": params.as_dict(),
            "state": list(STATE_NAMES), "input": "F",
            "A": model.A.tolist(), "B": model.B.ravel().tolist(),
            "open_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
            "controllable": model.is_controllable,
        }, indent=2))
        return 0
    print("Plant parameters (SI units):")
    for name, value in params.as_dict().items():
        print(f"  {name:12s} {value:.6g}")
    print("Open-loop eigenvalues (rad/s): "
          + ", ".join(f"{e.real:+.3f}" + (f"{e.imag:+.3f}j" if abs(e.imag) > 1e-9 else "")
                      for e in eig))
    print(f"Controllable: {model.is_controllable} (rank {model.controllability_rank()} of 6)")
    print("State x = [" + ", ".join(STATE_NAMES) + "], input u = F (N)")
    with np.printoptions(precision=4, suppress=True, linewidth=100):
        print("A =")
        print(model.A)
        print("B^T =", model.B.ravel())
    return 0


def _build_fmu(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    from cosim.plant.fmu_build import build_fmu, sha256

    for version in args.fmi or (2, 3):
        path = build_fmu(version)
        problems = validate_fmu(str(path))
        if problems:
            raise ConfigError(f"{path} fails fmpy validate: {'; '.join(problems)}")
        print(f"{path}  (FMI {version}.0, sha256 {sha256(path)[:16]}, fmpy validate: clean)")
    return 0


HANDLERS = {"model": _model, "build-fmu": _build_fmu}
