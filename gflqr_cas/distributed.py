"""Dask distributed evaluation: the engine's ``map`` on a cluster.

Engines pickle as their C source, so each worker compiles (or finds in its cache)
the same library; chunks come back in order, so results equal the local pool's. An
argument that is the same object for every task (the engine: 0.3 MB of C for the
paper's arm, 18.5 MB for a 6-joint arm) is scattered to the workers once per object
and reused by every later map, instead of travelling with each task of each batch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from .errors import ConfigError

_SCALARS = (int, float, complex, str, bytes, type(None))


def dask_map(address: str) -> tuple[Callable[..., Iterable[Any]], Any]:
    """A ``map(f, *iterables)`` running on the Dask scheduler at ``address``, and the client."""
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise ConfigError(
            "--dask needs the 'distributed' package (pip install distributed)"
        ) from exc
    try:
        client = Client(address, timeout=10)
    except OSError as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at '{address}': {exc}") from exc

    # id(object) -> (object, its future on the cluster); the object is held so that its
    # id cannot be reused by another while the entry exists.
    scattered: dict[int, tuple[Any, Any]] = {}

    def _shared(items: list[Any]) -> list[Any]:
        first = items[0] if items else None
        # Scalars repeat by identity too (equal constants are one object): not worth it.
        if not items or isinstance(first, _SCALARS) or any(x is not first for x in items[1:]):
            return items
        hit = scattered.get(id(first))
        if hit is None:
            if len(items) == 1:  # a one-off single task: its argument goes with it
                return items
            future = client.scatter(first, broadcast=True, hash=False)
            hit = scattered[id(first)] = (first, future)
        return [hit[1]] * len(items)

    def _map(fn: Callable[..., Any], *iterables: Iterable[Any]) -> list[Any]:
        args = [_shared(list(it)) for it in iterables]
        futures = client.map(fn, *args, pure=False)
        return list(client.gather(futures))

    return _map, client
