"""Dask distributed evaluation: the engine's ``map`` on a cluster.

Engines pickle as their C source, so each worker compiles (or finds in its cache)
the same library; chunks come back in order, so results equal the local pool's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from .errors import ConfigError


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

    def _map(fn: Callable[..., Any], *iterables: Iterable[Any]) -> list[Any]:
        futures = client.map(fn, *(list(it) for it in iterables), pure=False)
        return list(client.gather(futures))

    return _map, client
