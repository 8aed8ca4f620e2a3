"""One FMU instance for the toolkit's master and checks: fmpy's own slave classes, thinly held.

:class:`FmuSlave` loads an FMU with fmpy's :class:`fmpy.fmi2.FMU2Slave` or
:class:`fmpy.fmi3.FMU3Slave` and calls their methods for the life cycle
(``instantiate``, ``setupExperiment``, ``enterInitializationMode``, ``terminate``,
``reset``, FMU states). It adds only what fmpy does not offer:

- the FMI status as a return value (fmpy raises on Discard and Error alike; a master
  must tell a discarded step from an error);
- the messages of *this* instance kept in :attr:`FmuSlave.messages` (fmpy prints them);
- ``free_instance`` without unloading the library (fmpy's ``freeInstance`` unloads it),
  so one load serves many instantiations;
- preallocated value-reference and value buffers for the per-step calls (fmpy's
  ``getReal``/``setReal`` build new ctypes arrays on every call).
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .layout import FmuError

#: fmpy changes the working directory while it loads a library: one load at a time.
_LOAD_LOCK = threading.Lock()


class FmuSlave:
    """One co-simulation FMU: fmpy's ``FMU2Slave``/``FMU3Slave`` (:attr:`fmu`), FMI 2 or 3.

    The life cycle is fmpy's own; the calls a master makes every step use fmpy's
    ctypes functions of the same slave object directly. The library is loaded once;
    :meth:`instantiate` / :meth:`free_instance` can be repeated. Value-reference
    arrays and value buffers are preallocated ctypes arrays, so the per-step calls do
    not allocate. Calls return the FMI status
    instead of raising, and every message the FMU logs is kept in :attr:`messages`.

    Parameters
    ----------
    path:
        An ``.fmu`` file (extracted to a temporary directory) or an extracted FMU.
    instance_name:
        The instance name passed to instantiate.
    """

    def __init__(self, path: str | Path, instance_name: str = "instance") -> None:
        import fmpy

        p = Path(path)
        self._tmp: str | None = None
        if p.is_dir():
            self.unzip_dir = p
        else:
            self._tmp = tempfile.mkdtemp(prefix="gflqr-fmu-run-")
            self.unzip_dir = Path(fmpy.extract(str(p), self._tmp))
        self.md = fmpy.read_model_description(str(self.unzip_dir))
        self.version = 2 if self.md.fmiVersion == "2.0" else 3
        self.vr = {v.name: int(v.valueReference) for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        ident = self.md.coSimulation.modelIdentifier
        kw = {
            "guid": self.md.guid,
            "modelIdentifier": ident,
            "unzipDirectory": str(self.unzip_dir),
            "instanceName": instance_name,
        }
        if self.version == 2:
            from fmpy import fmi2

            with _LOAD_LOCK:
                self.fmu: Any = fmi2.FMU2Slave(**kw)
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(self._log2)
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
            self._callbacks = cb
        else:
            from fmpy import fmi3

            with _LOAD_LOCK:
                self.fmu = fmi3.FMU3Slave(**kw)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last = ctypes.c_double()
        self._loaded = True

    # logging --------------------------------------------------------------

    def _log2(self, env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
        # Messages are literal: the wrapper doubled every '%' for the printf-style logger.
        self.messages.append(
            (int(status), (category or b"").decode(), (message or b"").decode().replace("%%", "%"))
        )

    def _log3(self, env: Any, status: int, category: bytes, message: bytes) -> None:
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    # life cycle -----------------------------------------------------------

    def _status(self, call: Any, *args: Any) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            return int(call(*args) or 0)
        except FMICallException as exc:
            return int(exc.status)

    def instantiate(self, logging_on: bool = True) -> None:
        """Create an instance with fmpy's ``instantiate`` (messages go to :attr:`messages`)."""
        self.fmu.guid = self.md.guid  # the token instantiate passes: the description's
        try:
            if self.version == 2:
                self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
            else:
                self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        except Exception as exc:  # fmpy raises a bare Exception when the FMU returns NULL
            self.fmu.component = None
            raise FmuError(
                f"instantiating {self.md.coSimulation.modelIdentifier} failed: "
                f"{self.last_message() or exc}"
            ) from exc

    def enter_initialization(self, start_time: float = 0.0) -> int:
        """setupExperiment (FMI 2) and enterInitializationMode; returns the status."""
        if self.version == 2:
            s = self._status(self.fmu.setupExperiment, None, start_time)
            return max(s, self._status(self.fmu.enterInitializationMode))
        return self._status(self.fmu.enterInitializationMode, None, start_time)

    def exit_initialization(self) -> int:
        """exitInitializationMode; returns the status."""
        return self._status(self.fmu.exitInitializationMode)

    def reset(self) -> int:
        """reset; returns the status."""
        return self._status(self.fmu.reset)

    def terminate(self) -> int:
        """terminate; returns the status."""
        return self._status(self.fmu.terminate)

    def free_instance(self) -> None:
        """Free the instance (the library stays loaded)."""
        if self.fmu.component:
            getattr(self.fmu, f"fmi{self.version}FreeInstance")(self.fmu.component)
            self.fmu.component = None

    def close(self) -> None:
        """Free the instance, unload the library, remove the extracted files."""
        if self._loaded:
            self.free_instance()
            self.fmu.freeLibrary()
            self._loaded = False
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> FmuSlave:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # values ---------------------------------------------------------------

    def refs(self, names: Sequence[str]) -> Any:
        """A ctypes array of the value references of ``names``."""
        return (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])

    @staticmethod
    def buffer(n: int) -> Any:
        """A ctypes array of ``n`` doubles (use ``np.ctypeslib.as_array`` for a numpy view)."""
        return (ctypes.c_double * n)()

    def set_buffer(self, refs: Any, values: Any) -> int:
        """Set the variables ``refs`` from the ctypes array ``values``; returns the status."""
        n = len(refs)
        if self.version == 2:
            return self._status(self.fmu.fmi2SetReal, self.fmu.component, refs, n, values)
        return self._status(self.fmu.fmi3SetFloat64, self.fmu.component, refs, n, values, n)

    def get_buffer(self, refs: Any, values: Any) -> int:
        """Read the variables ``refs`` into the ctypes array ``values``; returns the status."""
        n = len(refs)
        if self.version == 2:
            return self._status(self.fmu.fmi2GetReal, self.fmu.component, refs, n, values)
        return self._status(self.fmu.fmi3GetFloat64, self.fmu.component, refs, n, values, n)

    def set(self, values: dict[str, float]) -> int:
        """Set variables by name (convenient, allocates); returns the status."""
        names = list(values)
        buf = (ctypes.c_double * len(names))(*[float(values[k]) for k in names])
        return self.set_buffer(self.refs(names), buf)

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Read variables by name (convenient, allocates); raises on a refused call."""
        buf = self.buffer(len(names))
        status = self.get_buffer(self.refs(names), buf)
        if status > 1:
            raise FmuError(f"get {list(names)} returned status {status}: {self.last_message()}")
        return np.array(buf[:])

    def do_step(self, t: float, h: float) -> int:
        """One communication step ``[t, t + h]``; returns the status."""
        c = self.fmu.component
        if self.version == 2:
            return self._status(self.fmu.fmi2DoStep, c, t, h, 1)
        f = self._flags
        return self._status(
            self.fmu.fmi3DoStep,
            c,
            t,
            h,
            True,
            ctypes.byref(f[0]),
            ctypes.byref(f[1]),
            ctypes.byref(f[2]),
            ctypes.byref(self._last),
        )

    def call(self, function: str, *args: Any) -> int:
        """Call an FMI function on the instance (``fmi2...``/``fmi3...``); returns the status."""
        return self._status(getattr(self.fmu, function), self.fmu.component, *args)

    def get_state(self) -> Any:
        """getFMUstate: a new FMU state (raises on a refused call)."""
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_state(self, state: Any) -> None:
        """setFMUstate (raises on a refused call)."""
        if self.version == 2:
            self.fmu.setFMUstate(state)
        else:
            self.fmu.setFMUState(state)

    def free_state(self, state: Any) -> None:
        """freeFMUstate (raises on a refused call)."""
        if self.version == 2:
            self.fmu.freeFMUstate(state)
        else:
            self.fmu.freeFMUState(state)

    def serialize(self, state: Any) -> bytes:
        """serializeFMUstate: the state's bytes."""
        return bytes(self.fmu.serializeFMUState(state))

    def deserialize(self, data: bytes) -> Any:
        """deSerializeFMUstate: a new FMU state from bytes (raises on a refused call)."""
        return self.fmu.deserializeFMUState(data)

    def last_message(self) -> str:
        """The last logged message (empty if none)."""
        return self.messages[-1][2] if self.messages else ""
