"""Files of a robustness study: named chunks, a manifest, a streamed merge, lazy reads.

A study directory holds ``chunks/manifest.json`` (the study's id, settings, cases and
the name of every chunk it needs), one ``.npz`` per chunk, named
``<study>_case<ccc>_draws<lo>-<hi>.npz`` so that only this study's complete chunks
count (a stray ``*.tmp.npz``, another study's chunk or a foreign file is never
read), and, once every chunk is there, ``runs.npz`` (one array per column, written
column by column so the merge holds one chunk's column at a time) with
``runs.json`` saying which study and chunks it merges.

Reading (:func:`read_study`) never writes; every damaged or foreign file is an
:class:`~gflqr_cas.errors.ArtifactError` naming it.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ArtifactError
from .files import atomic_write_json, atomic_writer

MANIFEST = "manifest.json"
RUNS = "runs.npz"
RUNS_META = "runs.json"
SCHEMA = "gflqr-cas/robustness-chunks"

#: The stored dtype of every column of a study of an ``n``-joint arm (what a chunk must
#: hold): the plant's scale factors, IAC and control variance are one column per joint.
def dtypes_for(n_joints: int = 2) -> dict[str, np.dtype[Any]]:
    """Column name to dtype for an ``n_joints`` arm (``n_joints = 2``: :data:`DTYPES`)."""
    _I32, _I8, _F64 = np.dtype(np.int32), np.dtype(np.int8), np.dtype(np.float64)
    joints = range(1, n_joints + 1)
    return {
        "case": _I32,
        "draw": _I32,
        **{c: _F64 for c in (*(f"k_m{i}" for i in joints), *(f"k_l{i}" for i in joints))},
        "controller": _I8,
        "status": _I8,
        "steps": _I32,
        **{
            c: _F64
            for c in ("Ts", *(f"IAC{i}" for i in joints), *(f"var{i}" for i in joints), "J")
        },
        "success": np.dtype(np.bool_),
    }


#: The columns of the paper's 2-joint arm (a manifest without ``n_joints``).
DTYPES: dict[str, np.dtype[Any]] = dtypes_for(2)
COLUMNS = tuple(DTYPES)
_NAME = re.compile(
    r"^(?P<study>[0-9a-f]{12})_case(?P<case>\d{3})_draws(?P<lo>\d{7})-(?P<hi>\d{7})\.npz$"
)


def study_id(settings: Any, *extra: str) -> str:
    """12 hex digits naming a study: a digest of its settings (and ``extra`` strings)."""
    blob = json.dumps(asdict(settings), sort_keys=True) + "|" + "|".join(extra)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def chunk_name(study: str, case: int, lo: int, hi: int) -> str:
    """File name of the chunk of ``study`` holding ``case``'s draws ``lo`` to ``hi - 1``."""
    return f"{study}_case{case:03d}_draws{lo:07d}-{hi:07d}.npz"


@dataclass(frozen=True)
class Chunk:
    """One expected chunk: its case, draw range and file name."""

    case: int
    lo: int
    hi: int
    name: str
    n_joints: int = 2

    @property
    def rows(self) -> int:
        """Rows in the file: both controllers on every draw."""
        return 2 * (self.hi - self.lo)


def plan(
    study: str,
    case_indices: Sequence[int],
    draws_per_case: int,
    chunk_draws: int,
    n_joints: int = 2,
) -> list[Chunk]:
    """Every chunk a study needs, in merge order (case by case, draws ascending)."""
    out = []
    for case in case_indices:
        for lo in range(0, draws_per_case, chunk_draws):
            hi = min(lo + chunk_draws, draws_per_case)
            out.append(Chunk(case, lo, hi, chunk_name(study, case, lo, hi), n_joints))
    return out


def write_manifest(
    chunk_dir: Path,
    study: str,
    settings: Any,
    case_indices: Sequence[int],
    n_joints: int = 2,
) -> None:
    """Record what the study needs (or check that an existing manifest says the same).

    ``n_joints`` is recorded only for an arm other than the paper's two joints, so a
    2-joint manifest is the one written before arms of more joints existed.
    """
    record: dict[str, Any] = {
        "schema": SCHEMA,
        "study": study,
        "settings": asdict(settings),
        "cases": [int(c) for c in case_indices],
    }
    if n_joints != 2:
        record["n_joints"] = int(n_joints)
    path = chunk_dir / MANIFEST
    if path.exists():
        old = read_manifest(chunk_dir)
        if old != record:
            raise ArtifactError(
                f"'{path}' belongs to another study (id {old.get('study')}, not {study}); "
                "use another output folder"
            )
        return
    atomic_write_json(path, record)


def read_manifest(chunk_dir: Path) -> dict[str, Any]:
    """The manifest of a study's chunk folder, checked."""
    from .artifacts import read_json_file

    path = chunk_dir / MANIFEST
    where = f"study manifest '{path}'"
    data = read_json_file(path, where, max_bytes=16 * 1024 * 1024)
    ok = (
        isinstance(data, dict)
        and data.get("schema") == SCHEMA
        and isinstance(data.get("study"), str)
        and re.fullmatch(r"[0-9a-f]{12}", data["study"]) is not None
        and isinstance(data.get("settings"), dict)
        and isinstance(data.get("cases"), list)
        and all(isinstance(c, int) and 0 <= c < 1000 for c in data["cases"])
    )
    if not ok:
        raise ArtifactError(f"{where} is not a gflqr-cas robustness manifest")
    s = data["settings"]
    for key in ("draws_per_case", "chunk_draws"):
        if not isinstance(s.get(key), int) or isinstance(s.get(key), bool) or s[key] < 1:
            raise ArtifactError(f"{where}: settings.{key} must be a positive integer")
    return data


def planned_chunks(chunk_dir: Path) -> tuple[dict[str, Any], list[Chunk]]:
    """The manifest and the chunks it needs."""
    m = read_manifest(chunk_dir)
    s = m["settings"]
    n = manifest_joints(m, chunk_dir)
    return m, plan(m["study"], m["cases"], s["draws_per_case"], s["chunk_draws"], n)


def manifest_joints(manifest: dict[str, Any], chunk_dir: Path) -> int:
    """The arm's joint count a manifest records (2 when it names none)."""
    n = manifest.get("n_joints", 2)
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ArtifactError(
            f"study manifest '{chunk_dir / MANIFEST}': n_joints must be an integer >= 2, "
            f"got {n!r}"
        )
    return n


def write_chunk(path: Path, columns: Mapping[str, np.ndarray]) -> None:
    """Write one chunk atomically (:mod:`gflqr_cas.files`), each column in its dtype.

    The joint count is read off the columns (one ``k_m<i>`` per joint).
    """
    dtypes = dtypes_for(sum(1 for c in columns if c.startswith("k_m")))
    with atomic_writer(path, "wb") as fh:
        np.savez(fh, **{c: np.asarray(columns[c], t) for c, t in dtypes.items()})  # type: ignore[arg-type]


def _header(zf: zipfile.ZipFile, member: str) -> tuple[tuple[int, ...], np.dtype[Any]]:
    with zf.open(member) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    return shape, dtype


def check_chunk(chunk_dir: Path, chunk: Chunk) -> None:
    """Refuse a chunk file whose columns, dtypes, row count or case/draw values are wrong."""
    path = chunk_dir / chunk.name
    where = f"robustness chunk '{path}'"
    dtypes = dtypes_for(chunk.n_joints)
    try:
        with zipfile.ZipFile(path) as zf:
            members = {i.filename: i for i in zf.infolist()}
            if set(members) != {c + ".npy" for c in dtypes}:
                raise ArtifactError(f"{where} does not hold the study's columns")
            for c, want in dtypes.items():
                shape, dtype = _header(zf, c + ".npy")
                if shape != (chunk.rows,) or dtype != want:
                    raise ArtifactError(
                        f"{where}: column '{c}' is {dtype}{list(shape)}, "
                        f"not {want}[{chunk.rows}]"
                    )
                if math.prod(shape) * dtype.itemsize > members[c + ".npy"].file_size:
                    raise ArtifactError(f"{where}: column '{c}' is truncated")
        with np.load(path, allow_pickle=False) as npz:
            k = chunk.hi - chunk.lo
            draws = np.arange(chunk.lo, chunk.hi)
            if not (
                np.all(npz["case"] == chunk.case)
                and np.array_equal(npz["draw"], np.concatenate([draws, draws]))
                and np.array_equal(npz["controller"], np.repeat([0, 1], k))
            ):
                raise ArtifactError(
                    f"{where}: its case/draw/controller columns do not match its name"
                )
    except ArtifactError:
        raise
    except (
        zipfile.BadZipFile,
        OSError,
        EOFError,
        ValueError,
        KeyError,
        MemoryError,
        zlib.error,
    ) as exc:
        raise ArtifactError(f"{where} is damaged: {type(exc).__name__}: {exc}") from exc


def chunk_is_good(chunk_dir: Path, chunk: Chunk) -> bool:
    """Whether the chunk file is there and passes :func:`check_chunk`."""
    path = chunk_dir / chunk.name
    if not path.is_file() or path.is_symlink():
        return False
    try:
        check_chunk(chunk_dir, chunk)
    except ArtifactError:
        return False
    return True


class StudyTable(Mapping[str, np.ndarray]):
    """The study's columns, each read on first access (from ``runs.npz`` or the chunks).

    ``missing`` names the expected chunk files that are absent; ``complete`` is
    whether there are none; ``n_joints`` the arm's joint count (its columns).
    """

    def __init__(
        self, source: Path | list[Path], missing: list[str], n_chunks: int, n_joints: int = 2
    ) -> None:
        self._source = source
        self.n_joints = n_joints
        self._dtypes = dtypes_for(n_joints)
        self._cache: dict[str, np.ndarray] = {}
        self.missing = missing
        self.n_chunks = n_chunks

    @property
    def complete(self) -> bool:
        """True when every chunk of the study is present."""
        return not self.missing

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._dtypes:
            raise KeyError(key)
        if key not in self._cache:
            try:
                if isinstance(self._source, Path):
                    with np.load(self._source, allow_pickle=False) as npz:
                        self._cache[key] = npz[key]
                else:
                    parts = []
                    for p in self._source:
                        with np.load(p, allow_pickle=False) as npz:
                            parts.append(npz[key])
                    empty = np.zeros(0, self._dtypes[key])
                    self._cache[key] = np.concatenate(parts) if parts else empty
            except (zipfile.BadZipFile, OSError, ValueError, KeyError, zlib.error) as exc:
                raise ArtifactError(f"study data '{self._source}' is damaged: {exc}") from exc
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._dtypes)

    def __len__(self) -> int:
        return len(self._dtypes)


def _runs_record(manifest: dict[str, Any], chunks: list[Chunk]) -> dict[str, Any]:
    return {
        "study": manifest["study"],
        "chunks": len(chunks),
        "rows": sum(c.rows for c in chunks),
        "plan": hashlib.sha256("|".join(c.name for c in chunks).encode()).hexdigest(),
    }


def _runs_current(out_dir: Path, record: dict[str, Any]) -> bool:
    meta = out_dir / RUNS_META
    if not meta.is_file() or not (out_dir / RUNS).is_file():
        return False
    try:
        return bool(json.loads(meta.read_text(encoding="utf-8")) == record)
    except (OSError, ValueError):
        return False


def merge(out_dir: Path) -> StudyTable:
    """Check every chunk and stream them into ``runs.npz`` column by column.

    Peak memory is one chunk's column, not the study. A ``runs.npz`` already
    merged from the same complete plan is reused, not rewritten. Raises
    :class:`ArtifactError` when chunks are missing or damaged, naming them.
    """
    chunk_dir = out_dir / "chunks"
    manifest, chunks = planned_chunks(chunk_dir)
    missing = [c.name for c in chunks if not (chunk_dir / c.name).is_file()]
    if missing:
        raise ArtifactError(_missing_message(out_dir, missing, len(chunks)))
    record = _runs_record(manifest, chunks)
    n = manifest_joints(manifest, chunk_dir)
    if _runs_current(out_dir, record):
        return StudyTable(out_dir / RUNS, [], len(chunks), n)
    for c in chunks:
        check_chunk(chunk_dir, c)
    total = record["rows"]
    big = total * 8 > (1 << 31) - (1 << 20)
    with (
        atomic_writer(out_dir / RUNS, "wb") as fh,
        zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED, allowZip64=True) as zf,
    ):
        for col, dtype in dtypes_for(n).items():
            with zf.open(col + ".npy", "w", force_zip64=big) as member:
                header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False}
                np.lib.format.write_array_header_2_0(member, {**header, "shape": (total,)})
                for c in chunks:
                    with np.load(chunk_dir / c.name, allow_pickle=False) as npz:
                        member.write(np.ascontiguousarray(npz[col], dtype).tobytes())
    atomic_write_json(out_dir / RUNS_META, record)
    return StudyTable(out_dir / RUNS, [], len(chunks), n)


def _missing_message(out_dir: Path, missing: list[str], n: int) -> str:
    return (
        f"robustness study '{out_dir}' is incomplete: {len(missing)} of {n} chunk files "
        f"missing (first: {missing[0]}); resume it with gflqr-cas robustness --resume {out_dir}"
    )


def read_study(out_dir: Path, *, allow_incomplete: bool = False) -> StudyTable:
    """The columns of a study, read lazily; never writes anything.

    From ``runs.npz`` when it is the merge of the study's complete plan, else from
    the chunks themselves (each checked). An incomplete study is an
    :class:`ArtifactError` naming the missing count, unless ``allow_incomplete``
    (then the table's ``missing`` lists them and the caller must say so).
    """
    chunk_dir = out_dir / "chunks"
    if not (chunk_dir / MANIFEST).is_file():
        raise ArtifactError(
            f"'{out_dir}' is not a robustness study directory (no chunks/{MANIFEST})"
        )
    manifest, chunks = planned_chunks(chunk_dir)
    missing = [c.name for c in chunks if not (chunk_dir / c.name).is_file()]
    if missing and not allow_incomplete:
        raise ArtifactError(_missing_message(out_dir, missing, len(chunks)))
    n = manifest_joints(manifest, chunk_dir)
    if not missing and _runs_current(out_dir, _runs_record(manifest, chunks)):
        return StudyTable(out_dir / RUNS, [], len(chunks), n)
    present = [c for c in chunks if c.name not in set(missing)]
    for c in present:
        check_chunk(chunk_dir, c)
    return StudyTable([chunk_dir / c.name for c in present], missing, len(chunks), n)
