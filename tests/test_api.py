"""The Python API: every name ``gflqr_cas`` exports resolves, and import stays light."""

from __future__ import annotations

import subprocess
import sys

import gflqr_cas


def test_every_exported_name_resolves() -> None:
    assert set(gflqr_cas.__all__) == {"SHIPPED_CONTROLLER", "__version__", *gflqr_cas._EXPORTS}
    for name in gflqr_cas.__all__:
        assert getattr(gflqr_cas, name) is not None, name
    assert gflqr_cas.SHIPPED_CONTROLLER.is_file()


def test_unknown_name_is_an_attribute_error() -> None:
    try:
        gflqr_cas.no_such_thing  # type: ignore[attr-defined]  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("no AttributeError")


def test_import_loads_no_numerics() -> None:
    code = (
        "import sys, gflqr_cas; "
        "print(sorted(m for m in ('casadi', 'pinocchio', 'numpy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
