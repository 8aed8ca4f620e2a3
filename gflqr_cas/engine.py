"""Compiled rollout engine: a :class:`~gflqr_cas.loop.ClosedLoop` generated as C, batched in C.

The loop's law and plant Functions are generated as C, appended to ``csrc/rollout.c``
(the batch loop: stop rule, fallback, delay line and cost, the C statement of
:mod:`gflqr_cas.loop`), compiled once with the system C compiler and loaded with
ctypes. Every setting of a run reaches the C loop in one struct filled from the loop
(:class:`_Settings`). The library is cached under a hash of its source and compiler
flags, so a second engine for the same law does not recompile. ctypes releases the
GIL during the call, so batches run on all cores with plain threads; each call has
its own buffers.

The evaluation ``map`` stays injectable: :meth:`Engine.run` takes any
``map(function, chunks)`` (a Dask client's, for instance), and an :class:`Engine`
pickles as its C source and its loop's :class:`~gflqr_cas.loop.RunSettings`, so a
worker compiles (or finds in its own cache) the same library and runs the same loop.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import itertools
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import platformdirs

from .errors import ToolchainError
from .loop import BatchResult, ClosedLoop, RunSettings

#: Flags: optimised, but no fast-math and no FMA contraction, so the compiled engine,
#: the CasADi VM and the FMU round identically.
CFLAGS = ("-O3", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")
#: Added for the engine alone: code for the processor that builds it, and ``sqrt``
#: inlined without setting ``errno`` (the same values). The engine's library lives in
#: this machine's cache (an FMU, which travels, gets CFLAGS only). Without fast-math or
#: FMA contraction the wider instructions round as the scalar ones, so the results
#: are the same bit for bit (tests/test_engine.py, tests/test_golden.py), 1.1 to 1.2
#: times as fast (docs/design.md, "Keeping both cores busy"). Set
#: ``GFLQR_CAS_NATIVE=0`` to build portable libraries.
NATIVE_FLAGS = ("-march=native", "-fno-math-errno")

_COL_STATUS, _COL_STEPS, _COL_TS, _COL_COST, _COL_IAC = range(5)

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def cache_dir() -> Path:
    """Where compiled engines live: ``$GFLQR_CAS_CACHE``, else the user cache folder.

    The user cache folder is :func:`platformdirs.user_cache_dir` (``~/.cache/gflqr-cas``
    on Linux, honouring ``XDG_CACHE_HOME``).
    """
    root = os.environ.get("GFLQR_CAS_CACHE")
    if root:
        return Path(root)
    return Path(platformdirs.user_cache_dir("gflqr-cas", appauthor=False))


def find_compiler() -> str:
    """The C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on PATH."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise ToolchainError(
        f"no C compiler found (looked for {', '.join(candidates)}); the compiled engine "
        "needs one: install gcc (Debian/Ubuntu: apt-get install gcc) or set CC"
    )


def _rename(f: ca.Function, name: str) -> ca.Function:
    """A copy of an SX Function under another name (codegen names C symbols after it)."""
    return ca.Function(name, f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out())


@functools.cache
def native_target(compiler: str) -> str | None:
    """What :data:`NATIVE_FLAGS` mean to ``compiler`` on this processor (the target
    options its driver expands them to, as ``-v`` prints them), or None if it does
    not take them. Part of the cache key: a cache shared between machines (a network
    home, a copied image) never hands one a library built for another's processor."""
    try:
        proc = subprocess.run(
            [compiler, *NATIVE_FLAGS, "-E", "-v", "-x", "c", "-"],
            input="",
            capture_output=True,
            text=True,
            timeout=120,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stderr if proc.returncode == 0 else None


def compile_library(
    source: str,
    compiler: str | None = None,
    flags: Sequence[str] = CFLAGS,
    *,
    native: bool = False,
) -> Path:
    """Compile ``source`` into a shared library, reusing a cached build of the same source.

    With ``native`` (and unless ``GFLQR_CAS_NATIVE=0``), :data:`NATIVE_FLAGS` are added
    where the compiler takes them. The cache key is the SHA-256 of source, compiler
    path, flags and, with native flags, what they mean on this processor. Builds are
    written to a temporary name and renamed, so concurrent builders never see a
    half-written library.
    """
    cc = compiler or find_compiler()
    portable = tuple(flags)
    target = None
    if native and os.environ.get("GFLQR_CAS_NATIVE", "1") != "0":
        target = native_target(cc)
    if target is not None:
        flags = (*portable, *NATIVE_FLAGS)
    parts = [source, cc, *flags] + ([target] if target is not None else [])
    key = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]
    out_dir = cache_dir() / "engine"
    lib = out_dir / f"gflqr_{key}.so"
    if lib.is_file():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        src = Path(tmp) / "engine.c"
        src.write_text(source)
        tmp_lib = Path(tmp) / "engine.so"
        proc = subprocess.run(
            [cc, *flags, "-o", str(tmp_lib), str(src), "-lm"],
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            if target is not None:
                # A compiler that names a target it cannot build for: the portable build.
                return compile_library(source, cc, portable)
            raise ToolchainError(
                f"compiling the rollout engine with {cc} failed:\n{proc.stderr.strip()[:2000]}"
            )
        os.replace(tmp_lib, lib)
    return lib


def concat(results: Iterable[BatchResult]) -> BatchResult:
    """Join batch results in order (trajectories are kept from the first chunk only)."""
    parts = list(results)
    first = parts[0]
    return BatchResult(
        status=np.concatenate([p.status for p in parts]),
        steps=np.concatenate([p.steps for p in parts]),
        ts=np.concatenate([p.ts for p in parts]),
        cost=np.concatenate([p.cost for p in parts]),
        iac=np.concatenate([p.iac for p in parts]),
        tau_var=np.concatenate([p.tau_var for p in parts]),
        cold_solves=np.concatenate([p.cold_solves for p in parts]),
        cost_smooth=np.concatenate([p.cost_smooth for p in parts]),
        states=first.states,
        torques=first.torques,
        aux=first.aux,
    )


class _Settings(ctypes.Structure):
    """``gf_settings`` of ``csrc/rollout.c``: every setting the C loop reads."""

    _fields_ = (
        ("dt", ctypes.c_double),
        ("t_max", ctypes.c_double),
        ("tol", ctypes.c_double),
        ("max_steps", ctypes.c_long),
        ("delay", ctypes.c_long),
        ("hold", ctypes.c_long),
        ("tau_max", _DOUBLE_P),
        ("tau0", _DOUBLE_P),
    )


def generate_source(loop: ClosedLoop) -> str:
    """The engine's C: the loop's law and plant Functions, then ``csrc/rollout.c``."""
    first, rest, plant = loop.functions
    gen = ca.CodeGenerator("gflqr_engine", {"with_header": False})
    gen.add(_rename(first, "cl_first"))
    gen.add(_rename(rest, "cl_rest"))
    gen.add(_rename(plant, "cl_plant"))
    driver = resources.files("gflqr_cas").joinpath("csrc/rollout.c").read_text()
    return gen.dump() + "\n" + driver


class Engine:
    """A compiled closed loop: batches of runs in C.

    Parameters
    ----------
    loop : ClosedLoop
        The law and every setting of the run (build engines with
        :meth:`ClosedLoop.engine`, which caches them).
    threads : int, optional
        Worker threads for :meth:`run` (default: the machine's cores).
    """

    def __init__(
        self,
        loop: ClosedLoop | None,
        *,
        threads: int | None = None,
        source: str | None = None,
        settings: RunSettings | None = None,
    ) -> None:
        if loop is not None:
            source = loop.c_source()
            settings = loop.settings
        if source is None or settings is None:
            raise ValueError("Engine needs a ClosedLoop (or generated source and settings)")
        self.source = source
        self.settings = settings
        self.sim = settings.sim
        self.tau_max = np.asarray(settings.tau_max, dtype=float)
        self._tau0 = np.ascontiguousarray(settings.initial_torque, dtype=float)
        self.max_run = settings.max_run
        self.threads = threads or os.cpu_count() or 1
        self.library_path = compile_library(source, native=True)
        self._load()
        s = settings.sim
        # Kept on the engine: the struct points into these arrays.
        self._c_settings = _Settings(
            s.dt,
            s.t_max,
            s.tol,
            s.max_steps,
            s.delay_steps,
            s.hold_steps,
            self.tau_max.ctypes.data_as(_DOUBLE_P),
            self._tau0.ctypes.data_as(_DOUBLE_P),
        )

    @property
    def _ncol(self) -> int:
        """Result columns: status, steps, Ts, J, IACs, torque variances, cold solves, J smooth."""
        return _COL_IAC + 2 * self.nu + 2

    def _load(self) -> None:
        lib = ctypes.CDLL(str(self.library_path))
        fn = lib.gf_rollouts
        fn.restype = ctypes.c_int
        fn.argtypes = [
            ctypes.POINTER(_Settings),
            ctypes.c_long,
            _DOUBLE_P,
            _DOUBLE_P,
            _DOUBLE_P,
            _DOUBLE_P,
            _DOUBLE_P,
            _DOUBLE_P,
            ctypes.c_long,
            _DOUBLE_P,
            _DOUBLE_P,
            _DOUBLE_P,
        ]
        sizes = (ctypes.c_longlong * 6)()
        lib.gf_sizes(sizes)
        self.nx, self.nu, self.nctrl, self.nplant, self.nmem, self.naux = (int(s) for s in sizes)
        lib.gf_columns.restype = ctypes.c_int
        if lib.gf_columns() != self._ncol:
            raise ToolchainError(
                f"the engine library {self.library_path} writes {lib.gf_columns()} result "
                f"columns, this gflqr_cas reads {self._ncol}: it was built from another "
                "version; delete it to rebuild"
            )
        self._lib = lib
        self._fn = fn

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickle as source: a worker on another machine compiles it (or hits its cache).
        return (_engine_from_source, (self.source, self.settings, self.threads))

    def _check(self, name: str, arr: np.ndarray, width: int, n: int) -> np.ndarray:
        a = np.ascontiguousarray(arr, dtype=np.float64)
        if a.ndim == 1:
            a = np.ascontiguousarray(np.broadcast_to(a, (n, a.size)))
        if a.shape != (n, width):
            raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
        return a

    def _check_noise(self, noise: np.ndarray | None, n: int) -> np.ndarray | None:
        """Measurement noise as the C loop reads it: ``(n, max_run, nx)``, or ``None``."""
        if noise is None:
            return None
        a = np.ascontiguousarray(noise, dtype=np.float64)
        if a.shape != (n, self.max_run, self.nx):
            raise ValueError(
                f"noise must have shape ({n}, {self.max_run}, {self.nx}) (runs, the most "
                f"steps a run can take, states), got {a.shape}"
            )
        return a

    def run_chunk(
        self,
        x0: np.ndarray,
        xstar: np.ndarray,
        ctrl: np.ndarray,
        plant: np.ndarray,
        n_traj: int = 0,
        noise: np.ndarray | None = None,
    ) -> BatchResult:
        """Run one batch in the calling thread (releases the GIL while in C).

        ``noise`` (optional, ``(n_runs, max_run, nx)``) is added to the state the law
        measures at each step; the stop rule judges the true state.
        """
        n = int(np.atleast_2d(x0).shape[0])
        x0a = self._check("x0", x0, self.nx, n)
        xsa = self._check("xstar", xstar, self.nx, n)
        ca_ = self._check("ctrl", ctrl, self.nctrl, n)
        pa = self._check("plant", plant, self.nplant, n)
        na = self._check_noise(noise, n)
        ncol = self._ncol
        out = np.zeros((n, ncol))
        ms = self.max_run
        nt = min(n_traj, n)
        tx = np.full((max(nt, 1), ms + 1, self.nx), np.nan)
        tt = np.full((max(nt, 1), ms, self.nu), np.nan)
        ta = np.full((max(nt, 1), ms, max(self.naux, 1)), np.nan)
        p = lambda a: a.ctypes.data_as(_DOUBLE_P)  # noqa: E731
        rc = self._fn(
            ctypes.byref(self._c_settings),
            n,
            p(x0a),
            p(xsa),
            p(ca_),
            p(pa),
            p(na) if na is not None else None,
            p(out),
            nt,
            p(tx),
            p(tt),
            p(ta),
        )
        if rc != 0:
            raise MemoryError("the rollout engine could not allocate its work buffers")
        nu = self.nu
        return BatchResult(
            status=out[:, _COL_STATUS].astype(np.int8),
            steps=out[:, _COL_STEPS].astype(np.int32),
            ts=out[:, _COL_TS].copy(),
            cost=out[:, _COL_COST].copy(),
            iac=out[:, _COL_IAC : _COL_IAC + nu].copy(),
            tau_var=out[:, _COL_IAC + nu : _COL_IAC + 2 * nu].copy(),
            cold_solves=out[:, _COL_IAC + 2 * nu].astype(np.int32),
            cost_smooth=out[:, _COL_IAC + 2 * nu + 1].copy(),
            states=tx[:nt] if nt else None,
            torques=tt[:nt] if nt else None,
            aux=ta[:nt, :, : self.naux] if nt else None,
        )

    def run(
        self,
        x0: np.ndarray,
        xstar: np.ndarray,
        ctrl: np.ndarray,
        plant: np.ndarray,
        *,
        n_traj: int = 0,
        chunk: int = 2048,
        map: Callable[..., Iterable[BatchResult]] | None = None,
        noise: np.ndarray | None = None,
    ) -> BatchResult:
        """Run a batch, split in chunks over threads (or over an injected ``map``).

        Arrays are ``(n_runs, width)``; a 1-D array is broadcast to every run. Results
        do not depend on the number of threads or chunks: runs are independent.
        ``noise``, optional ``(n_runs, max_run, nx)``: measurement noise added to the
        state the law sees at each step (docs/conventions.md §9); ``None``, none.
        """
        n = int(np.atleast_2d(x0).shape[0])
        arrays = [
            self._check("x0", x0, self.nx, n),
            self._check("xstar", xstar, self.nx, n),
            self._check("ctrl", ctrl, self.nctrl, n),
            self._check("plant", plant, self.nplant, n),
        ]
        na = self._check_noise(noise, n)
        bounds = [*range(0, n, chunk), n]
        pieces: list[Piece] = [
            (
                arrays[0][lo:hi],
                arrays[1][lo:hi],
                arrays[2][lo:hi],
                arrays[3][lo:hi],
                n_traj if lo == 0 else 0,
                na[lo:hi] if na is not None else None,
            )
            for lo, hi in itertools.pairwise(bounds)
        ]
        if map is not None:
            return concat(map(_run_piece, [self] * len(pieces), pieces))
        if self.threads == 1 or len(pieces) == 1:
            return concat(self.run_chunk(*piece) for piece in pieces)
        with ThreadPoolExecutor(max_workers=self.threads) as pool:
            return concat(pool.map(lambda piece: self.run_chunk(*piece), pieces))


Piece = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, np.ndarray | None]


def _run_piece(engine: Engine, piece: Piece) -> BatchResult:
    return engine.run_chunk(*piece)


_ENGINES: dict[tuple[str, RunSettings], Engine] = {}
_ENGINES_LOCK = threading.Lock()


def _engine_from_source(source: str, settings: RunSettings, threads: int) -> Engine:
    # One Engine per source and loop settings in a process: unpickling many chunks
    # reuses it, and another loop's settings (limits, horizon, rule) never do.
    key = (hashlib.sha256(source.encode()).hexdigest(), settings)
    with _ENGINES_LOCK:
        eng = _ENGINES.get(key)
        if eng is None:
            eng = Engine(None, threads=threads, source=source, settings=settings)
            _ENGINES[key] = eng
        return eng
