"""COMPleib static output feedback: hinfstruct with its defaults reaches the published values.

For every problem in tests/data/compleib (closed-loop convention and reference values in its
README): gamma at most 1 % above the reference static-feedback value and never below the optimal
full-order level (an independent LMI solution: no static gain can beat it).
"""

from __future__ import annotations

import numpy as np
import pytest
from _compleib import load_compleib

from labrig.synthesis import StaticGain, hinfnorm, hinfstruct, lft

# problem: (static K gamma reference, full-order gamma), from tests/data/compleib/README.md
COMPLEIB = {
    "AC2": (0.111489, 0.11149),
    "AC3": (3.43976, 2.9675),
    "AC4": (0.935467, 0.55845),
    "AC7": (0.0650907, 0.03787),
    "AC8": (2.00501, 1.6165),
    "HE1": (0.153856, 0.07362),
    "HE3": (0.807564, 0.79897),
    "REA1": (0.868958, 0.86172),
    "REA2": (1.14594, 1.1341),
    "DIS2": (1.02243, 0.94741),
    "DIS4": (0.737946, 0.73146),
    "EB2": (2.0201, 1.7676),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(COMPLEIB))
def test_static_output_feedback_reaches_the_reference(name):
    P, ny, nu = load_compleib(name)
    reference, full_order = COMPLEIB[name]
    res = hinfstruct(P, StaticGain(nu, ny), nmeas=ny, ncon=nu, seed=0)
    K = res.values()["K"]
    # the closed loop is the README's: Acl = A + B K C
    Acl = np.asarray(P.A) + np.asarray(P.B)[:, -nu:] @ K @ np.asarray(P.C)[-ny:, :]
    assert np.max(np.linalg.eigvals(Acl).real) < 0
    assert res.gamma == pytest.approx(hinfnorm(lft(P, res.controller, ny, nu))[0], rel=1e-12)
    assert res.gamma <= 1.01 * reference, f"{name}: {res.gamma} vs reference {reference}"
    # the full-order values are given to 5 digits
    assert res.gamma >= full_order * (1 - 1e-4), f"{name}: below the full-order level"
