"""Shared fixtures: the paper's arm and its dynamics, and the shipped controller's FMUs,
are built once per session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.artifacts import TrainedController, load_controller
from gflqr_cas.config import Config
from gflqr_cas.dynamics import System, build_system

#: The shipped controller of the paper's arm.
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "gflqr_planar2dof.json"


@pytest.fixture(scope="session")
def system() -> System:
    """The paper's arm in space (no gravity), the defaults of docs/conventions.md."""
    return build_system(Config())


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: tests are deterministic."""
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def shipped() -> tuple[TrainedController, System]:
    """The shipped controller and its arm."""
    ctrl = load_controller(SHIPPED)
    return ctrl, build_system(ctrl.config)


@pytest.fixture(scope="session")
def shipped_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shipped controller and its arm as FMUs, FMI 2 and 3, exported once for every
    test module of the third-party masters (``Ctrl2``, ``Ctrl3``, ``Plant2``, ``Plant3``)."""
    from gflqr_cas import fmu

    root = tmp_path_factory.mktemp("shipped-fmus")
    out = {}
    for v in (2, 3):
        out[f"Ctrl{v}"] = fmu.export_controller_file(SHIPPED, root / f"Ctrl{v}.fmu", v)
        out[f"Plant{v}"] = fmu.export_controller_file(
            SHIPPED, root / f"Plant{v}.fmu", v, plant=True
        )
    return out
