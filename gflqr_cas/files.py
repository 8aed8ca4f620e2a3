"""Safe output files: every file the toolkit writes goes through here.

Three promises, for outputs a user names and for run/study directories people share:

- **Atomic**: a file is written to a temporary name beside the target, flushed to disk
  and renamed over the target, so a kill at any moment leaves the old file or the new
  one, never half of either.
- **No planted links**: the temporary file is created exclusively (``O_CREAT|O_EXCL``
  with a random name, via :func:`tempfile.mkstemp`), so a symlink planted at a
  predictable temporary name cannot redirect the write; a target that is a symlink, a
  directory, a device or a pipe is refused instead of replaced (``-o /dev/null`` must
  not turn the device into a regular file).
- **One writer per directory**: :class:`DirectoryLock` holds an exclusive ``flock`` on a
  lock file inside a run or study directory, so two processes never interleave their
  writes there.

Errors are :class:`~gflqr_cas.errors.ArtifactError` with one sentence naming the path.
POSIX only (``fcntl``), like the compiled engine.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from .errors import ArtifactError

#: Name of the lock file inside a locked directory.
LOCK_NAME = ".gflqr-cas.lock"


def _umask() -> int:
    # The process umask, read once: os.umask can only be read by setting it.
    old = os.umask(0o022)
    os.umask(old)
    return old


_UMASK = _umask()


def check_output_path(path: str | Path) -> Path:
    """Check that ``path`` can be written as a regular file; return it as a :class:`Path`.

    Raises :class:`ArtifactError` naming the path when it is a symlink, exists as
    anything but a regular file, or its folder is missing or not writable.
    """
    p = Path(path)
    if p.name in ("", ".", ".."):
        raise ArtifactError(f"'{path}' names a folder, not a file to write")
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ArtifactError(f"cannot write '{p}': {exc.strerror}") from exc
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise ArtifactError(f"'{p}' is a symbolic link; refusing to write through it")
        if not stat.S_ISREG(st.st_mode):
            raise ArtifactError(
                f"'{p}' exists and is not a regular file (a folder, device or pipe); "
                "refusing to replace it"
            )
    parent = p.parent
    if not parent.is_dir():
        raise ArtifactError(f"cannot write '{p}': folder '{parent}' does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ArtifactError(f"cannot write '{p}': folder '{parent}' is not writable")
    return p


@contextmanager
def atomic_writer(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on a clean exit it replaces ``path``.

    ``mode`` is ``"wb"`` or ``"w"`` (text, UTF-8, ``newline=""`` left to the caller's
    writes). On an exception the temporary file is removed and the target is untouched.
    The new file gets the usual permissions (``0o666`` less the umask), not ``mkstemp``'s
    private ``0o600``.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_writer mode must be 'wb' or 'w', not {mode!r}")
    p = check_output_path(path)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    except OSError as exc:
        raise ArtifactError(f"cannot write '{p}': {exc.strerror}") from exc
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        kwargs: dict[str, Any] = {} if mode == "wb" else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        # Checked again just before the rename: the target may have changed meanwhile.
        check_output_path(p)
        os.replace(tmp, p)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, ArtifactError):
            raise ArtifactError(f"cannot write '{p}': {exc.strerror or exc}") from exc
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_writer`)."""
    with atomic_writer(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_writer`)."""
    with atomic_writer(path, "w") as fh:
        fh.write(text)
    return Path(path)


def atomic_write_json(path: str | Path, obj: Any, *, indent: int = 1) -> Path:
    """Write ``obj`` as JSON (one trailing newline) atomically.

    Numpy scalars are written as floats; NaN and infinities are refused, since they
    are not JSON and a reader in another language would choke on them.
    """
    try:
        text = json.dumps(obj, indent=indent, default=float, allow_nan=False)
    except ValueError as exc:
        raise ArtifactError(f"cannot write '{path}': {exc}") from exc
    return atomic_write_text(path, text + "\n")


class DirectoryLock:
    """An exclusive lock on a run or study directory, held for a ``with`` block.

    The lock is an ``flock`` on ``LOCK_NAME`` inside the directory (opened without
    following a planted symlink). The kernel releases it when the process dies, so a
    killed run never leaves a stale lock; a second process gets an
    :class:`ArtifactError` naming the directory at once instead of waiting.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`ArtifactError` if another process holds it."""
        if not self.directory.is_dir():
            raise ArtifactError(f"'{self.directory}' is not a folder")
        path = self.directory / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise ArtifactError(f"'{path}' is a symbolic link; refusing to use it") from exc
            raise ArtifactError(f"cannot lock '{self.directory}': {exc.strerror}") from exc
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise ArtifactError(f"'{path}' is not a regular file; refusing to use it as a lock")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            raise ArtifactError(
                f"'{self.directory}' is in use by another gflqr-cas process; "
                "wait for it to finish or use another folder"
            ) from exc
        self._fd = fd

    def release(self) -> None:
        """Release the lock (the lock file stays: removing it would race a new holder)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DirectoryLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
