"""Training run and robustness study directories: created, locked, resumed as they were.

A **training run directory** holds ``config.json`` (every setting the results depend
on), ``checkpoint.npz`` (:mod:`gflqr_cas.checkpoint`), the append-only
``history.csv``, ``baseline.json`` (the run's own J_LQR*), and the outputs. A
**study directory** holds ``study.json`` and the chunks of :mod:`gflqr_cas.study_files`.

Both are opened through this module, which

- refuses an existing file as the directory, and a new run where one already is;
- holds a :class:`~gflqr_cas.files.DirectoryLock` while the object is open (use it as
  a context manager), so two processes never write the same directory;
- on resume, refuses every setting that would change the results, naming it, and
  checks the checkpoint (format, checksum, sizes, settings) before any work starts.

Typical use by the ``train`` job::

    with create_run(out, settings=s, config=cfg, n_cases=n, baseline_generations=b) as run:
        ...                       # or: resume_run(dir, requested={...}, config=cfg_or_None)
        base = run.baseline() or compute_baseline(...); run.save_baseline(base)
        run_training(system, run.shape, cases, base, run.settings, run.path,
                     resume=run.resumed, ...)
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Self

import numpy as np

from .artifacts import read_json_file
from .baseline import Baseline
from .config import Config, config_from_dict
from .errors import ArtifactError, ConfigError
from .files import DirectoryLock, atomic_write_json
from .fuzzy import TreeShape
from .genome import Genome
from .jobs.presets import PRESETS
from .runfiles import CHECKPOINT, HISTORY, LEGACY_CHECKPOINT, ga_record, load_checkpoint
from .training import GASettings

CONFIG = "config.json"
BASELINE = "baseline.json"
STUDY = "study.json"
RUN_SCHEMA = "gflqr-cas/train-run"
STUDY_SCHEMA = "gflqr-cas/study"
#: GA settings a resumed run must keep (``generations`` alone may change).
FIXED_GA = ("pop_size", "islands", "seed", "symmetry", "cma_evaluations", "cma_sigma")


def _prepare_dir(path: Path, what: str) -> None:
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise ArtifactError(f"'{path}' exists and is not a folder; it cannot be the {what}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArtifactError(f"cannot create the {what} '{path}': {exc.strerror}") from exc


def _differ(a: Any, b: Any) -> bool:
    # Tuples and lists (TOML/JSON) compare alike.
    return json.dumps(a, sort_keys=True, default=str) != json.dumps(b, sort_keys=True, default=str)


class _Locked:
    """A directory held under its :class:`DirectoryLock` until closed (or ``with`` ends)."""

    _lock: DirectoryLock | None

    def close(self) -> None:
        """Release the directory lock."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class TrainRun(_Locked):
    """An open (locked) training run directory; close it, or use ``with``.

    ``settings``, ``config``, ``n_cases``, ``baseline_generations`` are what the run
    uses (on resume: what it was started with, plus the new ``generations``);
    ``generation`` is the checkpoint's (0 for a new run).
    """

    path: Path
    settings: GASettings
    config: Config
    shape: TreeShape
    n_cases: int | None
    baseline_generations: int | None
    resumed: bool
    generation: int = 0
    #: The delays the run trains for, when it trains for several (docs/conventions.md §9).
    delays: tuple[int, ...] = ()
    _lock: DirectoryLock | None = field(default=None, repr=False)

    @property
    def record(self) -> dict[str, Any]:
        """The ``config.json`` content."""
        return run_record(
            self.settings,
            self.config,
            self.shape,
            self.n_cases,
            self.baseline_generations,
            self.delays,
        )

    def baseline(self, name: str = "baseline") -> Baseline | None:
        """The run's own ``<name>.json`` (default ``baseline.json``), or ``None``."""
        path = self.path / f"{name}.json"
        if not path.exists():
            return None
        return read_baseline(path)

    def save_baseline(self, base: Baseline, name: str = "baseline") -> Path:
        """Write ``<name>.json`` (default ``baseline.json``) atomically."""
        return atomic_write_json(self.path / f"{name}.json", base.to_json())


def run_record(
    settings: GASettings,
    config: Config,
    shape: TreeShape,
    n_cases: int | None,
    baseline_generations: int | None,
    delays: tuple[int, ...] = (),
) -> dict[str, Any]:
    """What ``config.json`` holds: every setting the run's results depend on."""
    record: dict[str, Any] = {
        "schema": RUN_SCHEMA,
        "ga": asdict(settings),
        "config": config.to_dict(),
        "tree_shape": asdict(shape),
        "n_cases": n_cases,
        "baseline_generations": baseline_generations,
    }
    if len(delays) > 1:
        record["delay_steps"] = list(delays)
    return record


def read_baseline(path: Path) -> Baseline:
    """A ``baseline.json``; a damaged one is an :class:`ArtifactError` naming it."""
    where = f"baseline file '{path}'"
    data = read_json_file(path, where, max_bytes=64 * 1024 * 1024)
    try:
        base = Baseline.from_json(data)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ArtifactError(
            f"{where} is not a gflqr-cas baseline ({type(exc).__name__}: {exc})"
        ) from exc
    n = len(base.cost)
    shapes = (base.log10_q.shape, base.ts.shape, base.iac.shape, base.success.shape)
    # One IAC per joint, two weights (angle, rate) per joint, at least two joints.
    joints = base.iac.shape[1] if base.iac.ndim == 2 else 0
    if (
        joints < 2
        or shapes != ((n, 2 * joints), (n,), (n, joints), (n,))
        or len(base.labels) != n
    ):
        raise ArtifactError(f"{where} has inconsistent table sizes")
    if not (np.all(np.isfinite(base.cost)) and np.all(base.cost > 0)):
        raise ArtifactError(f"{where} has costs that are not finite and positive")
    return base


def _refuse_links(path: Path) -> None:
    """A planted symlink at a run file would redirect a write out of the run: refuse it."""
    for name in (CONFIG, CHECKPOINT, HISTORY, BASELINE, "best_controller.json", "summary.json"):
        if (path / name).is_symlink():
            raise ArtifactError(f"'{path / name}' is a symbolic link; refusing to write through it")


def _holds_run(path: Path) -> bool:
    return any((path / n).exists() for n in (CONFIG, CHECKPOINT, LEGACY_CHECKPOINT, HISTORY))


def create_run(
    path: str | Path,
    *,
    settings: GASettings,
    config: Config,
    shape: TreeShape | None = None,
    n_cases: int | None = None,
    baseline_generations: int | None = None,
    delays: tuple[int, ...] = (),
) -> TrainRun:
    """Create (or take an empty) run directory, lock it and write ``config.json``.

    ``delays``: the delays a run trains for when it trains for several (recorded).

    Raises :class:`ArtifactError` if ``path`` is a file or is locked by another
    process, :class:`ConfigError` if it already holds a run (resume it instead).
    """
    p = Path(path)
    _prepare_dir(p, "run directory")
    lock = DirectoryLock(p)
    lock.acquire()
    try:
        _refuse_links(p)
        if _holds_run(p):
            raise ConfigError(f"'{p}' already holds a run; use --resume {p} to continue it")
        run = TrainRun(
            p,
            settings,
            config,
            shape or TreeShape(),
            n_cases,
            baseline_generations,
            False,
            delays=tuple(delays) if len(delays) > 1 else (),
        )
        atomic_write_json(p / CONFIG, run.record)
    except BaseException:
        lock.release()
        raise
    run._lock = lock
    return run


def _saved_run(
    p: Path,
) -> tuple[GASettings, Config, TreeShape, int | None, int | None, tuple[int, ...]]:
    """The run record: settings, config, shape, case count, baseline budget, delays."""
    where = f"run settings '{p / CONFIG}'"
    if not (p / CONFIG).is_file():
        raise ConfigError(f"'{p}' is not a training run directory (no {CONFIG})")
    meta = read_json_file(p / CONFIG, where, max_bytes=1 << 20)
    if not isinstance(meta, dict) or not isinstance(meta.get("ga"), dict):
        raise ArtifactError(f"{where} is not a gflqr-cas run record")
    try:
        # A setting the record predates had its dataclass default then.
        ga = {k: v for k, v in meta["ga"].items() if k in {f.name for f in fields(GASettings)}}
        settings = GASettings(**ga)
        config = config_from_dict(meta.get("config") or {})
        shape = TreeShape(**(meta.get("tree_shape") or {}))
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"{where} is damaged: {exc}") from exc
    n_cases, bgen = meta.get("n_cases"), meta.get("baseline_generations")
    for name, v in (("n_cases", n_cases), ("baseline_generations", bgen)):
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise ArtifactError(f"{where}: {name} must be a positive integer, got {v!r}")
    # The delays a run trains for, when several (absent: the one of its [sim]).
    raw = meta.get("delay_steps", [])
    if not isinstance(raw, list) or not all(
        isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in raw
    ):
        raise ArtifactError(f"{where}: delay_steps must be integers >= 0")
    return settings, config, shape, n_cases, bgen, tuple(raw)


def _refuse_changes(
    p: Path,
    settings: GASettings,
    config: Config,
    n_cases: int | None,
    bgen: int | None,
    requested: Mapping[str, Any],
    asked_config: Config | None,
) -> None:
    changed: list[str] = []
    for key in FIXED_GA:
        if key in requested and requested[key] is not None:
            if requested[key] != getattr(settings, key):
                changed.append(f"{key} {getattr(settings, key)!r} (asked: {requested[key]!r})")
    preset = requested.get("preset")
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(f"unknown preset '{preset}'; known: {', '.join(PRESETS)}")
        ref = GASettings(**PRESETS[preset])  # type: ignore[arg-type]
        diff = [
            k
            for k in ("pop_size", "islands", "symmetry")
            if getattr(ref, k) != getattr(settings, k)
        ]
        if diff:
            changed.append(
                f"preset: its {', '.join(diff)} differ from the run's (--preset {preset})"
            )
    for key, saved in (("n_cases", n_cases), ("baseline_generations", bgen)):
        if requested.get(key) is not None and requested[key] != saved:
            changed.append(f"{key} {saved!r} (asked: {requested[key]!r})")
    for dotted in ("plant.urdf", "plant.gravity", "plant.tau_max"):
        if requested.get(dotted) is not None:
            section, name = dotted.split(".")
            saved = getattr(getattr(config, section), name)
            if _differ(saved, requested[dotted]):
                changed.append(f"[{section}] {name} {saved!r} (asked: {requested[dotted]!r})")
    if asked_config is not None:
        theirs, ours = config.to_dict(), asked_config.to_dict()
        for section in theirs:
            for name in theirs[section]:
                a, b = theirs[section][name], ours.get(section, {}).get(name)
                if _differ(a, b):
                    changed.append(f"[{section}] {name} {a!r} (asked: {b!r})")
    if changed:
        raise ConfigError(
            f"--resume continues run '{p}' as it was; it cannot change: " + "; ".join(changed)
        )


def resume_run(
    path: str | Path,
    *,
    requested: Mapping[str, Any] | None = None,
    config: Config | None = None,
) -> TrainRun:
    """Lock a run directory, check what the command asks against the run, check the checkpoint.

    Parameters
    ----------
    path : str or pathlib.Path
        The run directory.
    requested : mapping, optional
        Only the settings the user gave explicitly on this command line (absent or
        ``None`` means "as the run was"): ``generations``, ``pop_size``, ``islands``,
        ``seed``, ``symmetry``, ``preset``, ``n_cases``, ``baseline_generations``,
        ``plant.urdf``, ``plant.gravity``, ``plant.tau_max``.
    config : Config, optional
        The configuration of an explicit ``--config`` file, compared whole.

    Raises
    ------
    ConfigError
        Naming every setting that differs from the run's, or a ``generations`` below
        the checkpoint's generation.
    ArtifactError
        A missing, damaged, foreign or tampered run record, baseline or checkpoint
        (a legacy ``checkpoint.pkl`` is refused unopened), or a locked directory.
    """
    p = Path(path)
    req = dict(requested or {})
    if not p.is_dir():
        raise ConfigError(f"'{p}' is not a training run directory")
    lock = DirectoryLock(p)
    lock.acquire()
    try:
        _refuse_links(p)
        settings, cfg, shape, n_cases, bgen, delays = _saved_run(p)
        _refuse_changes(p, settings, cfg, n_cases, bgen, req, config)
        genome = Genome(shape, settings.symmetry)
        expect: dict[str, Any] | None = None
        base_path = p / BASELINE
        if base_path.exists():
            base = read_baseline(base_path)
            expect = {
                "ga": ga_record(settings),
                "tree_shape": asdict(shape),
                "config": cfg.to_dict(),
                "baseline_key": base.key,
            }
        state = load_checkpoint(
            p,
            expect,
            shape=(settings.islands, settings.pop_size, genome.n_genes),
            cardinality=genome.gene_cardinality,
        )
        generations = req.get("generations")
        if generations is not None:
            if not isinstance(generations, int) or generations < state.generation:
                raise ConfigError(
                    f"run '{p}' is already at generation {state.generation}; "
                    f"--generations {generations} is below it"
                )
            from dataclasses import replace

            settings = replace(settings, generations=generations)
        run = TrainRun(p, settings, cfg, shape, n_cases, bgen, True, state.generation, delays)
        if generations is not None:
            atomic_write_json(p / CONFIG, run.record)
    except BaseException:
        lock.release()
        raise
    run._lock = lock
    return run


@dataclass
class StudyDirectory(_Locked):
    """An open (locked) robustness study directory; close it, or use ``with``.

    ``study`` is the id its chunk names carry (pass it to
    :func:`gflqr_cas.robustness.run_study`).
    """

    path: Path
    settings: Any  # robustness.StudySettings
    study: str
    chromosome: list[int]
    resumed: bool
    _lock: DirectoryLock | None = field(default=None, repr=False)

    def write_statistics(self, stats: dict[str, Any], text: str) -> None:
        """``statistics.json`` and ``statistics.txt``, atomically."""
        from .files import atomic_write_text

        atomic_write_json(self.path / "statistics.json", stats)
        atomic_write_text(self.path / "statistics.txt", text)


def _study_record(
    settings: Any, study: str, chromosome: list[int], controller: str
) -> dict[str, Any]:
    return {
        "schema": STUDY_SCHEMA,
        "id": study,
        "settings": asdict(settings),
        "controller": Path(controller).name,
        "chromosome": chromosome,
    }


def read_study_record(path: Path) -> dict[str, Any]:
    """A study's ``study.json``, checked (settings usable as ``StudySettings``)."""
    from .robustness import StudySettings

    where = f"study settings '{path / STUDY}'"
    if not (path / STUDY).is_file():
        raise ConfigError(f"'{path}' is not a robustness study directory (no {STUDY})")
    meta = read_json_file(path / STUDY, where, max_bytes=4 << 20)
    if not isinstance(meta, dict) or not isinstance(meta.get("settings"), dict):
        raise ArtifactError(f"{where} is not a gflqr-cas study record")
    try:
        settings = StudySettings(**meta["settings"])
    except TypeError as exc:
        raise ArtifactError(f"{where} is damaged: {exc}") from exc
    for name in ("draws_per_case", "chunk_draws"):
        v = getattr(settings, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ArtifactError(f"{where}: {name} must be a positive integer, got {v!r}")
    chrom = meta.get("chromosome")
    if not isinstance(chrom, list) or not all(isinstance(g, int) for g in chrom):
        raise ArtifactError(f"{where}: chromosome must be a list of integers")
    meta["settings"] = settings
    return meta


def open_study(
    path: str | Path,
    *,
    settings: Any,
    chromosome: np.ndarray | list[int],
    controller: str | Path,
) -> StudyDirectory:
    """Create a study directory (or take one holding this very study) and lock it.

    A directory holding a study with other settings or another controller is
    refused, naming what differs.
    """
    from .study_files import study_id

    p = Path(path)
    _prepare_dir(p, "study directory")
    genes = [int(g) for g in np.asarray(chromosome).ravel()]
    lock = DirectoryLock(p)
    lock.acquire()
    try:
        sid = study_id(settings, json.dumps(genes))
        if (p / STUDY).exists():
            old = read_study_record(p)
            # Every study setting counts, the deployment ones (delay, rule, noise) too.
            diff = [
                f"{k} {getattr(old['settings'], k)!r} (asked: {getattr(settings, k)!r})"
                for k in asdict(settings)
                if _differ(getattr(old["settings"], k), getattr(settings, k))
            ]
            if old["chromosome"] != genes:
                diff.append("the controller's chromosome")
            if diff:
                raise ConfigError(
                    f"'{p}' holds another study ({'; '.join(diff)}); "
                    "use another --out folder or --resume it as it is"
                )
            # A record from before ids: its chunks carry run_study's default id.
            sid = old.get("id") or study_id(settings)
            resumed = True
        else:
            atomic_write_json(p / STUDY, _study_record(settings, sid, genes, str(controller)))
            resumed = False
        sd = StudyDirectory(p, settings, sid, genes, resumed)
    except BaseException:
        lock.release()
        raise
    sd._lock = lock
    return sd


def resume_study(
    path: str | Path,
    *,
    requested: Mapping[str, Any] | None = None,
    chromosome: np.ndarray | list[int] | None = None,
) -> StudyDirectory:
    """Lock an existing study and continue it with its own settings.

    ``requested`` holds only what the user gave explicitly (``draws_per_case``,
    ``seed``, ``spread``); any that differs from the study's is a
    :class:`ConfigError` naming it, as is another controller's ``chromosome``.
    """
    p = Path(path)
    if not p.is_dir():
        raise ConfigError(f"'{p}' is not a robustness study directory")
    lock = DirectoryLock(p)
    lock.acquire()
    try:
        meta = read_study_record(p)
        settings = meta["settings"]
        diff = [
            f"{k} {getattr(settings, k)!r} (asked: {v!r})"
            for k, v in (requested or {}).items()
            if v is not None and getattr(settings, k, None) != v
        ]
        genes = meta["chromosome"]
        if chromosome is not None and [int(g) for g in np.asarray(chromosome).ravel()] != genes:
            diff.append("the controller (another chromosome)")
        if diff:
            raise ConfigError(
                f"--resume continues study '{p}' as it was; it cannot change: " + "; ".join(diff)
            )
        from .study_files import study_id

        sid = meta.get("id") or study_id(settings)
        sd = StudyDirectory(p, settings, str(sid), genes, True)
    except BaseException:
        lock.release()
        raise
    sd._lock = lock
    return sd
