"""Exceptions of gflqr-cas.

Each derives from a builtin so callers can catch it generically, and each message
names the offending thing (file, joint, field) in one sentence, so the CLI can print
it as is instead of a traceback.
"""

from __future__ import annotations


class GflqrError(Exception):
    """Base class of the toolkit's own errors (the CLI prints these without a traceback)."""


class ModelError(GflqrError, ValueError):
    """A robot model (URDF file, example-robot-data name) that cannot be used."""


class ConfigError(GflqrError, ValueError):
    """A configuration value or file that is malformed or out of range."""


class CareError(GflqrError, ArithmeticError):
    """The Riccati equation could not be solved (non-finite data, no stabilising solution)."""


class ToolchainError(GflqrError, RuntimeError):
    """A required external tool (C compiler) is missing or failed."""


class ArtifactError(GflqrError, ValueError):
    """A saved controller or checkpoint file is malformed or belongs to another model."""
