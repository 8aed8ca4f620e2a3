"""Shared fixtures: the paper's arm and its dynamics are built once per session."""

from __future__ import annotations

import numpy as np
import pytest

from gflqr_cas.config import Config
from gflqr_cas.dynamics import System, build_system


@pytest.fixture(scope="session")
def system() -> System:
    """The paper's arm in space (no gravity), the defaults of docs/conventions.md."""
    return build_system(Config())


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: tests are deterministic."""
    return np.random.default_rng(20261212)
