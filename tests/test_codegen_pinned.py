"""The engine's generated C of the two LQR laws, pinned by hash.

Refactorings of the symbolic layers (the ``care`` and ``controller`` modules, the loop)
must not change a single operation of the laws; the golden test checks the numbers,
this checks the C text itself.  The hashes were recorded with CasADi 3.8.2 on the
paper's arm under default settings; other CasADi versions print other C, so the test is
skipped there.  A deliberate change of a law updates the hash here, in the same commit.

Only the CasADi-generated part is hashed, not the hand-written driver
(``csrc/rollout.c``) appended to it: the driver changes with the loop's features (the
measurement-noise input), and its numbers are the golden test's to pin. These hashes
were carried over from the whole-source ones recorded before the split of ``care`` and
``plots`` (``cded85ff…``, ``be29e960…``): the law part of today's source with the old
driver appended gives exactly those.
"""

from __future__ import annotations

import hashlib
from importlib import resources

import casadi as ca
import pytest

from gflqr_cas.dynamics import System
from gflqr_cas.loop import ClosedLoop

CASADI_RECORDED = "3.8.2"
PINNED = {
    "gflqr": "06e3d8320ab2b5ff1c86d90f10bc52b6f4cf80e4bf5eefc77dbcac24694ce4b6",
    "static_q": "4c48f1635554db451d403173e86ad2cd29a6d0e1c65c1045b37bba8cf0b47877",
}


@pytest.mark.skipif(
    ca.__version__ != CASADI_RECORDED,
    reason=f"hashes recorded with CasADi {CASADI_RECORDED}, running {ca.__version__}",
)
@pytest.mark.parametrize("law", sorted(PINNED))
def test_generated_c_of_the_law_is_unchanged(system: System, law: str) -> None:
    loop = ClosedLoop.gflqr(system) if law == "gflqr" else ClosedLoop.static_q(system)
    driver = resources.files("gflqr_cas").joinpath("csrc/rollout.c").read_text()
    source = loop.c_source()
    assert source.endswith(driver)
    digest = hashlib.sha256(source[: -len(driver)].encode()).hexdigest()
    assert digest == PINNED[law], f"the generated C of the {law} law changed"
