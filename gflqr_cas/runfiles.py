"""Files of a training run directory: the checkpoint and the append-only history.

The checkpoint (:mod:`gflqr_cas.checkpoint`: ``.npz`` arrays + JSON, SHA-256, the
settings it belongs to) holds the GA state without its history; ``history.csv``
gets one row per generation appended, so neither write grows with the generation
number. :func:`load_checkpoint` checks the file against the run (settings, sizes,
gene ranges) and reads the history back, dropping rows past the checkpoint.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .baseline import Baseline
    from .cmaes import CMAOutcome, StageJournal
    from .dynamics import System
    from .fuzzy import TreeShape
    from .training import GASettings, GAState

CHECKPOINT = "checkpoint.npz"
#: The pickle checkpoints of earlier versions: never opened (unpickling runs code).
LEGACY_CHECKPOINT = "checkpoint.pkl"
HISTORY = "history.csv"
#: The CMA-ES stage's journal while the stage runs (gflqr_cas.cmaes.StageJournal);
#: removed once the checkpoint holds the finished stage.
JOURNAL = "cma_journal.npz"
#: The finished CMA-ES stage's trajectory: the best so far after every iteration, and
#: its restarts and race cuts (:func:`write_cma_history`).
CMA_HISTORY = "cma_history.csv"
_CMA_HISTORY_COLUMNS = ["evaluations", "best", "event"]
#: A stage's plateau: from where its best stays within this of its final best (the
#: seed study's tolerance, benchmarks/train_seeds.py).
PLATEAU_TOL = 1e-4
# The history lives in the append-only history.csv, not in the checkpoint, so the
# checkpoint's size does not grow with the generation number.
_NOT_CHECKPOINTED = frozenset({"history"})
_INT_COLUMNS = ("generation", "evaluations")


#: GASettings fields added after checkpoints existed, with the value they had before:
#: left out of a checkpoint's settings at that value, so older runs still resume.
_LATER_FIELDS = {
    "cma_evaluations": 0,
    "cma_popsize": 0,
    "cma_smooth": False,
    "cma_strategies": 1,
    "cma_sigma": 0.3,
    "cma_restart": "ipop",
}


def ga_record(settings: GASettings) -> dict[str, Any]:
    """The GA settings a checkpoint must match: all but the number of generations
    (and the later fields at their old meaning)."""
    from dataclasses import asdict

    return {
        k: v
        for k, v in asdict(settings).items()
        if k != "generations" and not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])
    }


def checkpoint_settings(
    system: System, shape: TreeShape, baseline: Baseline, settings: GASettings
) -> dict[str, Any]:
    """Everything a GA state's meaning depends on (what a checkpoint must match).

    The GA settings but the number of generations, the tree shape, the whole
    configuration (plant, simulation, LQR, cases) and the baseline's key (which also
    covers the subset of cases and the baseline's own settings).
    """
    from dataclasses import asdict

    return {
        "ga": ga_record(settings),
        "tree_shape": asdict(shape),
        "config": system.cfg.to_dict(),
        "baseline_key": baseline.key,
    }


def save_checkpoint(state: GAState, run_dir: Path, settings: dict[str, Any] | None = None) -> None:
    """Atomic checkpoint (``.npz`` arrays + JSON, :mod:`gflqr_cas.checkpoint`).

    A kill at any moment leaves the previous checkpoint or the new one. ``settings``
    (see :func:`checkpoint_settings`) are stored with their digest and checked on load.
    """
    from . import checkpoint

    checkpoint.save(run_dir / CHECKPOINT, state, settings or {}, exclude=_NOT_CHECKPOINTED)


def save_journal(journal: StageJournal, run_dir: Path, settings: dict[str, Any]) -> None:
    """Write the CMA-ES stage's journal atomically, as a checkpoint of ``settings``."""
    from . import checkpoint

    checkpoint.save(run_dir / JOURNAL, journal, settings)


def load_journal(run_dir: Path, settings: dict[str, Any]) -> StageJournal | None:
    """The run's CMA-ES journal, or ``None`` when it has none.

    Raises :class:`~gflqr_cas.errors.ArtifactError` naming the file when it is not a
    journal of this run's settings (checked like the checkpoint) or is inconsistent.
    """
    from . import checkpoint
    from .cmaes import StageJournal

    path = run_dir / JOURNAL
    if not os.path.lexists(path):
        return None
    journal, _ = checkpoint.load(path, StageJournal, settings)
    journal.check(f"CMA-ES journal '{path}'")
    return journal


def remove_journal(run_dir: Path) -> None:
    """Delete the journal of a finished stage (a regular file only; links are left)."""
    path = run_dir / JOURNAL
    if path.is_file() and not path.is_symlink():
        path.unlink()


def write_cma_history(outcome: CMAOutcome, run_dir: Path) -> Path:
    """``cma_history.csv``: one row per CMA-ES iteration (evaluations done, best so far)
    and one per event (a restart or a race cut, with the best at that moment), atomically.

    The stage is a deterministic function of its settings, so a resumed stage (its
    journal replayed) writes the same file as one never stopped.
    """
    import io

    from .files import atomic_write_text

    rows: list[tuple[int, float, str]] = [(d, b, "") for d, b in outcome.history]
    for d, text in outcome.events:
        before = [b for e, b in outcome.history if e <= d]
        rows.append((d, before[-1] if before else float("inf"), text))
    # Events sort before the iteration that follows them (same count, "" last).
    rows.sort(key=lambda r: (r[0], r[2] == ""))
    buf = io.StringIO()
    # Plain newlines (csv's default is \r\n), so the file reads well in any tool.
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CMA_HISTORY_COLUMNS)
    for d, b, text in rows:
        w.writerow([d, f"{b:.10g}", text])
    return atomic_write_text(run_dir / CMA_HISTORY, buf.getvalue())


def read_cma_history(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[tuple[int, str]]]:
    """A ``cma_history.csv``: evaluations and best per iteration, and the events.

    Raises :class:`~gflqr_cas.errors.ArtifactError` naming the file when it is not one.
    """
    from .errors import ArtifactError

    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            lines = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ArtifactError(f"cannot read CMA-ES stage history '{p}': {exc}") from exc
    if not lines or lines[0] != _CMA_HISTORY_COLUMNS:
        raise ArtifactError(
            f"'{p}' is not a CMA-ES stage history (its header is not "
            f"{','.join(_CMA_HISTORY_COLUMNS)})"
        )
    evals: list[int] = []
    best: list[float] = []
    events: list[tuple[int, str]] = []
    for k, row in enumerate(lines[1:], start=2):
        try:
            if len(row) != 3:
                raise ValueError(f"{len(row)} fields, expected 3")
            if row[2]:
                events.append((int(row[0]), row[2]))
            else:
                evals.append(int(row[0]))
                best.append(float(row[1]))
        except ValueError as exc:
            raise ArtifactError(f"'{p}' line {k} is not a stage history row: {exc}") from exc
    return np.asarray(evals, dtype=np.int64), np.asarray(best, dtype=np.float64), events


def stage_plateau(evaluations: np.ndarray, best: np.ndarray, tol: float = PLATEAU_TOL) -> int:
    """Evaluations done when a best-so-far trajectory (a CMA-ES stage's, or a run's
    history) first came within ``tol`` of its final best: the last point at which
    waiting longer still paid more than ``tol``. ``evaluations`` must increase."""
    if best.size == 0:
        return 0
    return int(evaluations[int(np.flatnonzero(best <= best[-1] + tol)[0])])


def _check_state(
    state: GAState, path: Path, shape: tuple[int, int, int] | None, card: np.ndarray | None
) -> None:
    """Refuse a checkpoint whose sizes or values cannot belong to the run, naming them."""
    from .errors import ArtifactError
    from .training import OPERATORS

    where = f"checkpoint '{path}'"
    if not isinstance(state.generation, int) or state.generation < 0:
        raise ArtifactError(f"{where}: generation {state.generation!r} is not a count")
    if not isinstance(state.islands, list) or not state.islands:
        raise ArtifactError(f"{where} holds no islands")
    n_isl = len(state.islands)
    pops = {isl.genes.shape[0] if isl.genes.ndim == 2 else -1 for isl in state.islands}
    n_genes = state.best_genes.shape[-1] if state.best_genes.ndim == 1 else -1
    if shape is not None:
        for name, have, want in zip(
            ("islands", "pop_size", "genes"),
            (n_isl, max(pops) if len(pops) == 1 else -1, n_genes),
            shape,
            strict=True,
        ):
            if have != want:
                raise ArtifactError(f"{where} has {name} = {have}; the run has {want}")
    for i, isl in enumerate(state.islands):
        pop = len(isl.genes)
        sizes = {
            "genes": (isl.genes.shape, (pop, n_genes)),
            "scores": (isl.scores.shape, (pop,)),
            "rates": (isl.rates.shape, (pop,)),
            "op_prob": (isl.op_prob.shape, (len(OPERATORS),)),
        }
        for field_name, (got, need) in sizes.items():
            if got != need:
                raise ArtifactError(f"{where}: island {i} {field_name} has shape {got}, not {need}")
        if isl.genes.dtype.kind not in "iu" or (
            card is not None and (isl.genes.min() < 0 or np.any(isl.genes >= card))
        ):
            raise ArtifactError(f"{where}: island {i} has genes out of range")
        if not np.all(np.isfinite(isl.scores)) or not np.all(np.isfinite(isl.rates)):
            raise ArtifactError(f"{where}: island {i} has non-finite scores or rates")
    start = state.start_genes
    if start.size and (
        start.dtype.kind not in "iu"
        or start.shape != (n_genes,)
        or start.min() < 0
        or (card is not None and np.any(start >= card))
    ):
        raise ArtifactError(f"{where}: its start chromosome does not fit the run's genes")


def _read_history_rows(path: Path) -> list[dict[str, float]]:
    """Rows of ``history.csv`` as floats; an unterminated last line (a kill) is dropped."""
    from .errors import ArtifactError

    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ArtifactError(f"'{path}' cannot be read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"'{path}' is not a training history (not UTF-8)") from exc
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.DictReader(lines))
    try:
        return [{k: float(v) for k, v in row.items()} for row in rows]
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"'{path}' is not a training history: {exc}") from exc


def load_checkpoint(
    run_dir: Path,
    settings: dict[str, Any] | None = None,
    *,
    shape: tuple[int, int, int] | None = None,
    cardinality: np.ndarray | None = None,
) -> GAState:
    """The last complete generation of a run, with its history read from ``history.csv``.

    Parameters
    ----------
    run_dir : pathlib.Path
        The run directory.
    settings : dict, optional
        :func:`checkpoint_settings` of the run: a checkpoint saved under other
        settings is refused, naming what differs.
    shape : (islands, pop_size, n_genes), optional
        Sizes the state must have.
    cardinality : numpy.ndarray, optional
        Values per gene: genes outside ``[0, cardinality)`` are refused.

    Raises
    ------
    ArtifactError
        No checkpoint, only a legacy pickle one (never opened), a damaged, edited or
        foreign file, or one that does not match ``settings``/``shape``.
    """
    from . import checkpoint
    from .errors import ArtifactError
    from .training import GAState

    path = run_dir / CHECKPOINT
    if not path.is_file():
        if (run_dir / LEGACY_CHECKPOINT).exists():
            raise ArtifactError(
                f"'{run_dir / LEGACY_CHECKPOINT}' is a pickle checkpoint of an older gflqr-cas; "
                "pickles can run code, so it is not loaded: start a new run"
            )
        raise ArtifactError(f"run directory '{run_dir}' has no {CHECKPOINT} to resume from")
    history_path = run_dir / HISTORY
    if not history_path.is_file():
        raise ArtifactError(f"run directory '{run_dir}' has no {HISTORY} beside its checkpoint")
    try:
        state, _ = checkpoint.load(path, GAState, settings, history=[])
        _check_state(state, path, shape, cardinality)
    except (RecursionError, AttributeError, TypeError, ValueError) as exc:
        if isinstance(exc, ArtifactError):
            raise
        raise ArtifactError(f"checkpoint '{path}' is malformed: {type(exc).__name__}") from exc
    all_rows = _read_history_rows(history_path)
    rows = [r for r in all_rows if r.get("generation", -1) <= state.generation]
    # A kill between the history append and the checkpoint leaves one row past it;
    # more means the checkpoint was replaced by an older one.
    if len(all_rows) - len(rows) > 1:
        raise ArtifactError(
            f"'{history_path}' runs {len(all_rows) - len(rows)} generations past checkpoint "
            f"'{path}' (generation {state.generation}): the checkpoint is older than its run"
        )
    if [int(r["generation"]) for r in rows] != list(range(state.generation + 1)):
        raise ArtifactError(
            f"'{history_path}' does not hold generations 0 to {state.generation} of the checkpoint"
        )
    state.history = rows
    return state


def _format_row(row: dict[str, float]) -> dict[str, Any]:
    return {k: (int(v) if k in _INT_COLUMNS else f"{v:.10g}") for k, v in row.items()}


def write_history(state: GAState, run_dir: Path) -> Path:
    """The whole history as CSV (best / mean / worst per island per generation), atomically.

    Used to start a run and to drop rows past a resumed checkpoint; every generation
    after that appends one row (:func:`append_history`).
    """
    import io

    from .files import atomic_write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(state.history[0].keys()))
    w.writeheader()
    for row in state.history:
        w.writerow(_format_row(row))
    return atomic_write_text(run_dir / HISTORY, buf.getvalue())


def append_history(state: GAState, run_dir: Path) -> Path:
    """Append the state's last history row to ``history.csv`` (cost independent of length).

    The file is opened without following a symlink and must be a regular file. A
    kill mid-append leaves at most an unterminated line, which the reader drops.
    """
    import io
    import stat

    from .errors import ArtifactError

    path = run_dir / HISTORY
    buf = io.StringIO()
    row = state.history[-1]
    csv.DictWriter(buf, fieldnames=list(row.keys())).writerow(_format_row(row))
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        raise ArtifactError(f"cannot append to '{path}': {exc.strerror}") from exc
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ArtifactError(f"'{path}' is not a regular file; refusing to write to it")
        os.write(fd, buf.getvalue().encode("utf-8"))
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def dump_json(obj: Any, path: Path) -> None:
    """Write JSON atomically (:func:`gflqr_cas.files.atomic_write_json`)."""
    from .files import atomic_write_json

    atomic_write_json(path, obj)
