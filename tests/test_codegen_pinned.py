"""The engine's generated C of the two LQR laws, pinned by hash.

Refactorings of the symbolic layers (the ``care`` and ``controller`` modules, the loop)
must not change a single operation of the laws; the golden test checks the numbers,
this checks the C text itself.  The hashes were recorded with CasADi 3.8.2 on the
paper's arm under default settings; other CasADi versions print other C, so the test is
skipped there.  A deliberate change of a law updates the hash here, in the same commit.
"""

from __future__ import annotations

import hashlib

import casadi as ca
import pytest

from gflqr_cas.dynamics import System
from gflqr_cas.loop import ClosedLoop

CASADI_RECORDED = "3.8.2"
PINNED = {
    "gflqr": "cded85ffec14d0a536c24cd9ac87b7c54ebe78e9e7160f556b8901d9258ac1ce",
    "static_q": "be29e960939ea25970dce1ce80d86a31e4892d553a018c039b2a109c45a02b86",
}


@pytest.mark.skipif(
    ca.__version__ != CASADI_RECORDED,
    reason=f"hashes recorded with CasADi {CASADI_RECORDED}, running {ca.__version__}",
)
@pytest.mark.parametrize("law", sorted(PINNED))
def test_generated_c_of_the_law_is_unchanged(system: System, law: str) -> None:
    loop = ClosedLoop.gflqr(system) if law == "gflqr" else ClosedLoop.static_q(system)
    digest = hashlib.sha256(loop.c_source().encode()).hexdigest()
    assert digest == PINNED[law], f"the generated C of the {law} law changed"
