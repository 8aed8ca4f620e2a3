"""gflqr-cas: Genetic Fuzzy-LQR control with Pinocchio, CasADi and FMI.

The objects a user scripts with, importable from here (loaded on first use, so
``import gflqr_cas`` stays fast)::

    import numpy as np
    import gflqr_cas as gf

    system = gf.build_system(gf.Config())            # the paper's arm from its URDF
    ctrl = gf.load_controller(gf.SHIPPED_CONTROLLER)  # the shipped GF-LQR tree
    loop = gf.ClosedLoop.gflqr(system, ctrl.shape)    # law + run settings, built once
    run = loop.simulate(np.radians([180, 0, 0, 0]), np.radians([90, 45, 0, 0]), ctrl.vector)

See the README's "Python API" section and each object's docstring.
"""

from __future__ import annotations

import importlib
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: The shipped controller for the paper's arm (``models/gflqr_planar2dof.json``).
SHIPPED_CONTROLLER: Path = Path(str(resources.files(__name__) / "data" / "gflqr_planar2dof.json"))

# name -> module that defines it
_EXPORTS: dict[str, str] = {
    # settings and the arm
    "Config": "config",
    "load_config": "config",
    "System": "dynamics",
    "build_system": "dynamics",
    # the closed loop: one law with its run settings, simulated or batch-run
    "ClosedLoop": "loop",
    "Status": "loop",
    "RolloutResult": "loop",
    "BatchResult": "loop",
    "Engine": "engine",
    # cases, the tree and its chromosome
    "Case": "scenarios",
    "training_cases": "scenarios",
    "case_arrays": "scenarios",
    "TreeShape": "fuzzy",
    "TreeParams": "fuzzy",
    "format_tree": "fuzzy",
    "Genome": "genome",
    "decode": "genome",
    "encode": "genome",
    # controller files
    "TrainedController": "artifacts",
    "load_controller": "artifacts",
    "save_controller": "artifacts",
    "make_controller": "artifacts",
    # studies
    "Baseline": "baseline",
    "compute_baseline": "baseline",
    "GASettings": "training",
    "Evaluator": "training",
    "run_training": "training",
    "TrainRequest": "jobs.train",
    "train": "jobs.train",
    # FMI
    "export_fmu": "fmu",
    "check_fmu": "fmu",
    "validate_fmu": "fmu",
    "cosimulate": "fmu",
}

# Spelt out (not built from _EXPORTS) so linters and IDEs read it; a test holds the two equal.
__all__ = [
    "SHIPPED_CONTROLLER",
    "Baseline",
    "BatchResult",
    "Case",
    "ClosedLoop",
    "Config",
    "Engine",
    "Evaluator",
    "GASettings",
    "Genome",
    "RolloutResult",
    "Status",
    "System",
    "TrainRequest",
    "TrainedController",
    "TreeParams",
    "TreeShape",
    "__version__",
    "build_system",
    "case_arrays",
    "check_fmu",
    "compute_baseline",
    "cosimulate",
    "decode",
    "encode",
    "export_fmu",
    "format_tree",
    "load_config",
    "load_controller",
    "make_controller",
    "run_training",
    "save_controller",
    "train",
    "training_cases",
    "validate_fmu",
]

if TYPE_CHECKING:  # what a type checker sees; at run time __getattr__ loads on demand
    from .artifacts import TrainedController, load_controller, make_controller, save_controller
    from .baseline import Baseline, compute_baseline
    from .config import Config, load_config
    from .dynamics import System, build_system
    from .engine import Engine
    from .fmu import check_fmu, cosimulate, export_fmu, validate_fmu
    from .fuzzy import TreeParams, TreeShape, format_tree
    from .genome import Genome, decode, encode
    from .jobs.train import TrainRequest, train
    from .loop import BatchResult, ClosedLoop, RolloutResult, Status
    from .scenarios import Case, case_arrays, training_cases
    from .training import Evaluator, GASettings, run_training


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gflqr_cas' has no attribute '{name}'")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
