"""FMU export of a trained controller (and of the plant), FMI 2.0 and 3.0 co-simulation.

One job a module:

:mod:`~gflqr_cas.fmu.layout`
    The FMU variables, ``modelDescription.xml`` and the generated C headers.
:mod:`~gflqr_cas.fmu.build`
    CasADi code generation of the law, compilation, the archive:
    :func:`export_fmu`, :func:`export_plant_fmu`, :func:`export_controller_file`.
:mod:`~gflqr_cas.fmu.slave`
    :class:`FmuSlave`: fmpy's ``FMU2Slave``/``FMU3Slave`` with status codes and messages.
:mod:`~gflqr_cas.fmu.master`
    The co-simulation master, orders ``sequential`` and ``jacobi``: :func:`cosimulate`.
:mod:`~gflqr_cas.fmu.libcosim`
    The same closed loop in libcosim, a third-party parallel master (optional
    ``libcosimpy``): :func:`cosimulate_libcosim`, :func:`libcosim_cases`.
:mod:`~gflqr_cas.fmu.validate`
    :func:`check_fmu` (a :class:`FmuReport`; ``master="libcosim"`` too) and
    :func:`validate_fmu` (problems only).

Sequencing and the C side are described in ``export/README.md``.
"""

from .build import (
    REFERENCE_START_DEG,
    REFERENCE_TARGET_DEG,
    export_controller_file,
    export_fmu,
    export_plant_fmu,
    fmu_law,
    plant_functions,
    reference_csv,
)
from .layout import (
    FMU_CFLAGS,
    FmuError,
    Layout,
    Variable,
    controller_layout,
    deployment_settings,
    export_dir,
    fmi_headers_dir,
    plant_layout,
    platform_dir,
    state_names,
)
from .libcosim import LibcosimCases, cosimulate_libcosim, libcosim_cases
from .master import MASTER_ORDERS, CoSimRun, cosimulate, run_cost, setup
from .slave import FmuSlave
from .validate import (
    CHECK_MASTERS,
    STATE_TOLERANCE,
    FmuReport,
    archive_paths,
    check_fmu,
    library_dependencies,
    library_path,
    read_reference,
    validate_fmu,
)

__all__ = [
    "CHECK_MASTERS",
    "FMU_CFLAGS",
    "MASTER_ORDERS",
    "REFERENCE_START_DEG",
    "REFERENCE_TARGET_DEG",
    "STATE_TOLERANCE",
    "CoSimRun",
    "FmuError",
    "FmuReport",
    "FmuSlave",
    "Layout",
    "LibcosimCases",
    "Variable",
    "archive_paths",
    "check_fmu",
    "controller_layout",
    "cosimulate",
    "cosimulate_libcosim",
    "deployment_settings",
    "export_controller_file",
    "export_dir",
    "export_fmu",
    "export_plant_fmu",
    "fmi_headers_dir",
    "fmu_law",
    "libcosim_cases",
    "library_dependencies",
    "library_path",
    "plant_functions",
    "plant_layout",
    "platform_dir",
    "read_reference",
    "reference_csv",
    "run_cost",
    "setup",
    "state_names",
    "validate_fmu",
]
