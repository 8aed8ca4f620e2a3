"""A checkpoint format that cannot execute code: ``.npy`` arrays and JSON in one zip.

A checkpoint is one ``.npz`` file (a zip, written atomically through
:mod:`gflqr_cas.files`) holding

- one ``.npy`` member per array field of the saved dataclasses (read back with
  ``allow_pickle=False``, after checking the header's size against the member), and
- ``state.json``: every other field (ints, floats, strings, lists, dicts such as
  numpy's ``bit_generator.state``; non-finite floats spelt ``{"float": "inf"}``),
  the settings the state belongs to and their digest, and a SHA-256 over the JSON
  and every array's dtype, shape and bytes.

Dataclasses are encoded generically over their fields (nested dataclasses and lists
of them included), so a field added later round-trips without code here, provided it
holds arrays and JSON-able scalars. Unpickling never happens: a ``.pkl`` file is not
even opened.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import typing
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .errors import ArtifactError
from .files import atomic_writer

SCHEMA = "gflqr-cas/checkpoint"
SCHEMA_VERSION = 2
STATE_MEMBER = "state.json"
#: Larger files are refused unread (a paper-size GA state is well under 1 MB).
MAX_BYTES = 256 * 1024 * 1024

T = TypeVar("T")


def _enc_scalar(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return {"float": repr(v)}
    return v


def _dec_scalar(v: Any) -> Any:
    if isinstance(v, dict) and set(v) == {"float"} and v["float"] in ("inf", "-inf", "nan"):
        return float(v["float"])
    return v


def _encode(value: Any, key: str, arrays: dict[str, np.ndarray]) -> Any:
    """JSON for ``value``; arrays go to ``arrays`` under ``key`` and JSON refers to them."""
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise ArtifactError(f"checkpoint field '{key}' is an object array; refusing to save it")
        arrays[key] = value
        return {"array": key}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _encode(getattr(value, f.name), f"{key}.{f.name}", arrays)
            for f in dataclasses.fields(value)
        }
    if isinstance(value, np.generic):
        return _enc_scalar(value.item())
    if isinstance(value, (list, tuple)):
        return [_encode(v, f"{key}.{i}", arrays) for i, v in enumerate(value)]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise ArtifactError(f"checkpoint field '{key}' has non-string keys")
        return {k: _encode(v, f"{key}.{k}", arrays) for k, v in value.items()}
    if value is None or isinstance(value, (bool, int, float, str)):
        return _enc_scalar(value)
    raise ArtifactError(f"checkpoint field '{key}' has unsupported type {type(value).__name__}")


def _decode(tp: Any, data: Any, arrays: Mapping[str, np.ndarray], where: str) -> Any:
    """Inverse of :func:`_encode`, guided by the field's type annotation ``tp``."""
    origin = typing.get_origin(tp)
    if isinstance(data, dict) and set(data) == {"array"}:
        name = data["array"]
        if name not in arrays:
            raise ArtifactError(f"{where}: array '{name}' is missing")
        return arrays[name]
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(data, dict):
            raise ArtifactError(f"{where}: expected a {tp.__name__} record")
        return _build(tp, data, arrays, where)
    if origin in (list, tuple):
        if not isinstance(data, list):
            raise ArtifactError(f"{where}: expected a list")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            # A fixed-layout tuple such as Python random's state, (int, tuple, None).
            if len(args) != len(data):
                raise ArtifactError(f"{where}: expected {len(args)} items, got {len(data)}")
            return tuple(_decode(t, v, arrays, where) for t, v in zip(args, data, strict=True))
        inner = args[0] if args else Any
        items = [_decode(inner, v, arrays, where) for v in data]
        return tuple(items) if origin is tuple else items
    if isinstance(data, list):
        return [_decode(Any, v, arrays, where) for v in data]
    if isinstance(data, dict):
        scalar = _dec_scalar(data)
        if scalar is not data:
            return scalar
        return {k: _decode(Any, v, arrays, where) for k, v in data.items()}
    if tp is float and isinstance(data, int) and not isinstance(data, bool):
        return float(data)
    return data


def _build(
    cls: type[T],
    data: dict[str, Any],
    arrays: Mapping[str, np.ndarray],
    where: str,
    extra: Mapping[str, Any] | None = None,
) -> T:
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = dict(extra or {})
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in data and f.name not in kwargs:
            kwargs[f.name] = _decode(hints.get(f.name, Any), data[f.name], arrays, where)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ArtifactError(f"{where}: {exc}") from exc


def _digest(meta_json: bytes, arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256(meta_json)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"|{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def settings_digest(settings: Mapping[str, Any]) -> str:
    """SHA-256 of settings (canonical JSON): what a checkpoint says it belongs to."""
    blob = json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def save(
    path: Path,
    state: Any,
    settings: Mapping[str, Any],
    *,
    exclude: frozenset[str] = frozenset(),
) -> None:
    """Write dataclass ``state`` (minus fields in ``exclude``) and its settings to ``path``."""
    arrays: dict[str, np.ndarray] = {}
    fields = {
        f.name: _encode(getattr(state, f.name), f.name, arrays)
        for f in dataclasses.fields(state)
        if f.name not in exclude
    }
    meta = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "type": type(state).__name__,
        "settings": dict(settings),
        "settings_sha256": settings_digest(settings),
        "fields": fields,
    }
    body = json.dumps(meta, sort_keys=True, allow_nan=False, default=str).encode()
    meta["sha256"] = _digest(body, arrays)
    with atomic_writer(path, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(STATE_MEMBER, json.dumps(meta, sort_keys=True, allow_nan=False, default=str))
        for name, arr in arrays.items():
            with zf.open(name + ".npy", "w") as member:
                np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)


def _read_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> np.ndarray:
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        if dtype.hasobject:
            raise ArtifactError(f"{where}: member '{info.filename}' holds Python objects")
        # A crafted header could claim an enormous shape: check it against the member.
        if math.prod(shape) * dtype.itemsize > info.file_size:
            raise ArtifactError(f"{where}: member '{info.filename}' is truncated or inconsistent")
    with zf.open(info) as fh:
        return np.lib.format.read_array(fh, allow_pickle=False)


def read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The checked JSON record and arrays of a checkpoint file (no object is built yet).

    Raises :class:`ArtifactError` naming the file when it is missing, too large, not
    a zip of the expected members, or its checksum does not match its contents.
    """
    where = f"checkpoint '{path}'"
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ArtifactError(f"{where} cannot be read: {exc.strerror}") from exc
    if not path.is_file():
        raise ArtifactError(f"{where} is not a regular file")
    if size > MAX_BYTES:
        raise ArtifactError(f"{where} is {size} bytes, more than a checkpoint can be")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename: i for i in zf.infolist()}
            if STATE_MEMBER not in infos:
                raise ArtifactError(f"{where} is not a gflqr-cas training checkpoint")
            if infos[STATE_MEMBER].file_size > MAX_BYTES // 4:
                raise ArtifactError(f"{where}: {STATE_MEMBER} is too large")
            meta = json.loads(zf.read(STATE_MEMBER).decode("utf-8"))
            arrays = {
                name[: -len(".npy")]: _read_array(zf, info, where)
                for name, info in infos.items()
                if name.endswith(".npy")
            }
    except ArtifactError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, zlib.error) as exc:
        # zlib.error: a flipped bit inside a member's deflated data (not an OSError).
        raise ArtifactError(f"{where} is damaged: {exc}") from exc
    except (ValueError, RecursionError, MemoryError) as exc:  # JSON, UTF-8, npy headers
        raise ArtifactError(f"{where} is damaged: {type(exc).__name__}") from exc
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise ArtifactError(f"{where} is not a gflqr-cas training checkpoint")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise ArtifactError(
            f"{where} has format version {meta.get('schema_version')!r}; "
            f"this gflqr-cas reads version {SCHEMA_VERSION}"
        )
    stored = meta.pop("sha256", None)
    body = json.dumps(meta, sort_keys=True, allow_nan=False, default=str).encode()
    if stored != _digest(body, arrays):
        raise ArtifactError(f"{where} fails its SHA-256 check: it was damaged or edited")
    if not isinstance(meta.get("fields"), dict) or not isinstance(meta.get("settings"), dict):
        raise ArtifactError(f"{where} is not a gflqr-cas training checkpoint")
    return meta, arrays


def differences(
    saved: Mapping[str, Any], current: Mapping[str, Any], prefix: str = ""
) -> list[str]:
    """Dotted names of the settings that differ between two nested mappings."""
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += differences(a, b, name + ".")
        elif json.dumps(a, default=str) != json.dumps(b, default=str):
            out.append(f"{name} (checkpoint: {a!r}, run: {b!r})")
    return out


def load(
    path: Path,
    cls: type[T],
    settings: Mapping[str, Any] | None = None,
    **extra: Any,
) -> tuple[T, dict[str, Any]]:
    """Read a checkpoint of dataclass ``cls``; return the object and its JSON record.

    ``settings``, when given, must equal the ones the checkpoint was saved with (the
    differing names are in the error). ``extra`` supplies fields left out on save.
    """
    meta, arrays = read(path)
    where = f"checkpoint '{path}'"
    if meta.get("type") != cls.__name__:
        raise ArtifactError(f"{where} holds a {meta.get('type')!r}, not a {cls.__name__}")
    if settings is not None:
        if meta.get("settings_sha256") != settings_digest(settings):
            diff = differences(
                meta["settings"], json.loads(json.dumps(dict(settings), default=str))
            )
            raise ArtifactError(
                f"{where} belongs to other settings: {'; '.join(diff) or 'digest differs'}"
            )
    return _build(cls, dict(meta["fields"]), arrays, where, extra), meta
