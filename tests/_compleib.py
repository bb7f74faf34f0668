"""The COMPleib problems of tests/data/compleib as plants with inputs [w; u], outputs [z; y]."""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import scipy.io

DATA = Path(__file__).parent / "data" / "compleib"


def load_compleib(name: str) -> tuple[control.StateSpace, int, int]:
    """``(P, nmeas, ncon)`` of a COMPleib problem (D22 = 0), as described in its README."""
    d = scipy.io.loadmat(DATA / f"{name}.mat")
    A, B1, B, C1, C, D11, D12, D21 = (
        np.asarray(d[k], dtype=float) for k in ("A", "B1", "B", "C1", "C", "D11", "D12", "D21")
    )
    ny, nu = C.shape[0], B.shape[1]
    P = control.ss(
        A, np.hstack([B1, B]), np.vstack([C1, C]),
        np.block([[D11, D12], [D21, np.zeros((ny, nu))]]),
    )
    return P, ny, nu
