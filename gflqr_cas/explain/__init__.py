"""Explanations of a trained GF-LQR controller: its rule base as text, and per-step traces.

Two views, both meant to be audited by a person:

* :func:`explain_text` — what the controller *is*: the model and settings it was
  trained for, a summary of its training metadata, then every fuzzy system's rule
  base as a table with linguistic labels and consequent values
  (:func:`gflqr_cas.fuzzy.format_tree`).
* :func:`trace` — what the controller *did* in one case: a CSV with one row per
  control step (state, the bid systems' normalised inputs, bids, Q weights, the
  strongest rule of each system, unsaturated and applied torque).

A trace is simulated by the same step Functions the training used (by default the
compiled engine, else the CasADi reference loop, which the engine tests hold equal to
it), and before anything is written the bids and Q weights the compiled law reported
are recomputed in numpy from the trajectory (:func:`check_trace`): a trace never
shows numbers the controller did not use.
"""

from __future__ import annotations

from .text import explain_text
from .tracing import (
    TRACE_TOLERANCE,
    Trace,
    TraceMismatchError,
    check_trace,
    compute_trace,
    trace,
    trace_columns,
    write_trace,
)

__all__ = [
    "TRACE_TOLERANCE",
    "Trace",
    "TraceMismatchError",
    "check_trace",
    "compute_trace",
    "explain_text",
    "trace",
    "trace_columns",
    "write_trace",
]
