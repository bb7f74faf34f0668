"""The optimal full-order H-infinity level of a plant as an LMI problem (projected LMIs in X, Y).

Method: Gahinet & Apkarian (1994, "A linear matrix inequality approach to H-infinity control"),
equivalently Iwasaki & Skelton (1994, "All controllers for the general H-infinity control problem:
LMI existence conditions and state space formulas"). A controller of the plant's order with
``||T_zw||_inf < gamma`` exists exactly when symmetric ``R``, ``S`` satisfy::

    diag(N_R, I)^T [[A R + R A^T, R C1^T, B1], [C1 R, -gamma I, D11], [B1^T, D11^T, -gamma I]]
        diag(N_R, I) < 0
    diag(N_S, I)^T [[A^T S + S A, S B1, C1^T], [B1^T S, -gamma I, D11^T], [C1, D11, -gamma I]]
        diag(N_S, I) < 0
    [[R, I], [I, S]] >= 0

with ``N_R`` an orthonormal basis of the kernel of ``[B2^T, D12^T]`` and ``N_S`` one of
``[C2, D21]``. No rank condition on D12, D21 is needed, so this covers the singular problems
SB10AD refuses. The optimal level is the minimum of ``gamma`` over these LMIs (a semidefinite
program, solved here with cvxpy and Clarabel).

Numerics:

- the plant is scaled first: frequency normalised by the median pole magnitude (``s -> w0 s``
  leaves the H-infinity norm unchanged), controls and measurements normalised (unit column norms
  of ``[B2; D12]``, row norms of ``[C2, D21]``), and the state diagonally balanced (LAPACK's
  ``gebal`` on ``[[A, B], [C, 0]]``, as SLICOT TB01ID does);
- on singular problems the optimum is an infimum approached as ``R`` or ``S`` grows without bound,
  which costs an interior-point solver accuracy; the problem is therefore solved again
  (``passes``) with ``R = T_R R~ T_R^T``, ``S = T_S S~ T_S^T`` re-centred on the previous solution
  (``T`` its Cholesky factor), which is the same problem in better scaled variables, and the lowest
  level is kept. ``tol`` of the result is the relative spread of the last passes' levels plus the
  solver's tolerance: an accuracy estimate, not a certificate.

Accuracy and cost: on the shipped beam FEM with the lab's weights (regular, lightly damped, 13
states) the first solve is 5 % high and the second agrees with the exact Riccati bisection to
1e-6; on COMPleib's singular AC7 the passes stay 3e-3 high. The KKT systems of the three PSD
cones grow like ``n^6``: one solve takes about 1.5 s at 13 states, 3-5 s at 19, 28 s at 29 and more
than 10 minutes at 48 (the plate's design plant, measured on a loaded two-core machine), which is
why :func:`hinfsyn_reference` uses this route only up to ``LMI_MAX_STATES`` states.

Example::

    >>> import control
    >>> from labrig.synthesis.lft import split_plant
    >>> # x' = -x + w + u, z = [x; u], y = x (noise free, D21 = 0): optimum 1/sqrt(2)
    >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
    >>> round(lmi_bound(split_plant(P, 1, 1)).gamma, 5)
    0.70711
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np
import scipy.linalg

from labrig.synthesis.lft import PlantParts

LMI_MAX_STATES = 20
"""Largest plant order :func:`~labrig.synthesis.reference.hinfsyn_reference` solves by LMIs."""

SOLVER_TOL = 1e-8
"""Clarabel's feasibility and relative gap tolerance used here."""

AGREE = 1e-6
"""Two consecutive passes whose levels agree to this relative difference end the passes."""


@dataclass(frozen=True)
class LmiBound:
    """``gamma``: the lowest level over the passes; ``tol``: its estimated relative accuracy;
    ``levels``: the level of each pass; ``R``, ``S`` (shape (n, n)): the solution of the pass that
    reached ``gamma``, in the coordinates of the plant as given; ``solve_time_s``: wall time.

    Example::

        >>> import control
        >>> from labrig.synthesis.lft import split_plant
        >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
        >>> res = lmi_bound(split_plant(P, 1, 1))
        >>> res.R.shape, len(res.levels) >= 1
        ((1, 1), True)
    """

    gamma: float
    tol: float
    levels: tuple[float, ...]
    R: np.ndarray
    S: np.ndarray
    solve_time_s: float


def _complement_basis(M: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the orthogonal complement of the range of M (m x k)."""
    U, s, _ = np.linalg.svd(M)
    rank = int(np.sum(s > 1e-10 * max(1.0, float(s[0]) if s.size else 0.0)))
    return U[:, rank:]


def _scale(parts: PlantParts) -> tuple[PlantParts, np.ndarray]:
    """The plant in scaled coordinates ``x = T x~`` (``T = diag(t)``, returned too), time scaled
    by the median pole magnitude, controls and measurements normalised."""
    A = parts.A
    poles = np.abs(np.linalg.eigvals(A)) if A.size else np.zeros(0)
    w0 = float(np.median(poles)) if poles.size and np.median(poles) > 0 else 1.0
    r = 1.0 / np.sqrt(w0)
    # controls and measurements to unit column norms of [B2; D12] and row norms of [C2, D21]: the
    # kernels the LMIs use are those of the scaled matrices times a diagonal, the level unchanged
    col = np.linalg.norm(np.vstack([parts.B2 * r, parts.D12]), axis=0)
    su = 1.0 / np.where(col > 0, col, 1.0)
    row = np.linalg.norm(np.hstack([parts.C2 * r, parts.D21]), axis=1)
    sy = 1.0 / np.where(row > 0, row, 1.0)
    A, B1, C1 = A / w0, parts.B1 * r, parts.C1 * r
    B2, C2 = parts.B2 * r * su, sy[:, None] * parts.C2 * r
    D12, D21 = parts.D12 * su, sy[:, None] * parts.D21
    n = A.shape[0]
    B = np.hstack([B1, B2])
    C = np.vstack([C1, C2])
    m = max(B.shape[1], C.shape[0])
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n : n + B.shape[1]], M[n : n + C.shape[0], :n] = A, B, C
    _, (scaling, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    t = scaling[:n]
    return replace(
        parts, A=A * t[None, :] / t[:, None], B1=B1 / t[:, None], B2=B2 / t[:, None],
        C1=C1 * t[None, :], C2=C2 * t[None, :], D12=D12, D21=D21,
    ), t


def _solve(p: PlantParts, TR: np.ndarray, TS: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """One SDP in R = TR R~ TR^T, S = TS S~ TS^T; returns (gamma, R, S) or raises RuntimeError."""
    A, B1, C1 = p.A, p.B1, p.C1
    n, nw, nz = A.shape[0], B1.shape[1], C1.shape[0]
    NR = _complement_basis(np.vstack([p.B2, p.D12]))
    NS = _complement_basis(np.vstack([p.C2.T, p.D21.T]))
    Rt = cp.Variable((n, n), symmetric=True)
    St = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    R = TR @ Rt @ TR.T
    S = TS @ St @ TS.T
    N1, N2 = NR[:n], NR[n:]
    ARC = N1.T @ (A @ R) @ N1 + N2.T @ (C1 @ R) @ N1
    top = ARC + ARC.T - g * (N2.T @ N2)
    off = N1.T @ B1 + N2.T @ p.D11
    M1 = cp.bmat([[top, off], [off.T, -g * np.eye(nw)]])
    M1s, M2s = NS[:n], NS[n:]
    SAB = M1s.T @ (S @ A) @ M1s + M1s.T @ (S @ B1) @ M2s
    top2 = SAB + SAB.T - g * (M2s.T @ M2s)
    off2 = M1s.T @ C1.T + M2s.T @ p.D11.T
    M2 = cp.bmat([[top2, off2], [off2.T, -g * np.eye(nz)]])
    # the coupling [[R, I], [I, S]] >= 0 by the congruence diag(TR^-1, TS^-1)
    X = np.linalg.solve(TR, np.linalg.inv(TS).T)
    coupling = cp.bmat([[Rt, X], [X.T, St]])
    constraints = [
        0.5 * (M1 + M1.T) << 0,
        0.5 * (M2 + M2.T) << 0,
        0.5 * (coupling + coupling.T) >> 0,
    ]
    problem = cp.Problem(cp.Minimize(g), constraints)
    with warnings.catch_warnings():
        # cvxpy warns on "optimal_inaccurate"; such a pass is kept and its level judged by the
        # spread over the passes (LmiBound.tol)
        warnings.simplefilter("ignore", UserWarning)
        try:
            problem.solve(
                solver=cp.CLARABEL, tol_feas=SOLVER_TOL, tol_gap_rel=SOLVER_TOL,
                tol_gap_abs=SOLVER_TOL,
            )
        except cp.error.SolverError as exc:
            raise RuntimeError(f"the LMI solver failed: {exc}") from exc
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or g.value is None:
        raise RuntimeError(f"the LMI solver stopped with status {problem.status!r}")
    Rv = TR @ Rt.value @ TR.T
    Sv = TS @ St.value @ TS.T
    return float(g.value), 0.5 * (Rv + Rv.T), 0.5 * (Sv + Sv.T)


def _factor(M: np.ndarray) -> np.ndarray:
    """A well conditioned square factor ``T`` with ``T T^T ~ M`` (eigenvalues floored)."""
    w, V = np.linalg.eigh(M)
    w = np.maximum(w, 1e-8 * max(float(w.max()), 1e-300))
    return V * np.sqrt(w)[None, :]


def lmi_bound(parts: PlantParts, passes: int = 4) -> LmiBound:
    """Minimum level of the Gahinet-Apkarian LMIs of a continuous plant (see the module docstring).

    ``parts``: :class:`~labrig.synthesis.lft.PlantParts` (any D12, D21; D22 plays no role);
    ``passes``: the most solves (1: a single solve; they stop when two consecutive levels agree
    to ``AGREE``). Raises ``ValueError`` for a
    discrete plant and ``RuntimeError`` when the solver fails.

    Example::

        >>> import control
        >>> from labrig.synthesis.lft import split_plant
        >>> P = control.ss([[1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
        >>> res = lmi_bound(split_plant(P, 1, 1))   # unstable pole: optimum 1, not attained
        >>> abs(res.gamma - 1.0) < 1e-3
        True
    """
    if parts.dt != 0:
        raise ValueError("lmi_bound needs a continuous-time plant (parts.dt == 0)")
    if passes < 1:
        raise ValueError(f"passes must be at least 1, got {passes}")
    started = time.perf_counter()
    p, t = _scale(parts)
    n = p.A.shape[0]
    TR = TS = np.eye(n)
    levels: list[float] = []
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for _ in range(passes):
        try:
            g, R, S = _solve(p, TR, TS)
        except RuntimeError:
            if best is None:
                raise
            break
        levels.append(g)
        if best is None or g < best[0]:
            best = (g, R, S)
        if len(levels) > 1 and abs(levels[-1] - levels[-2]) <= AGREE * abs(levels[-1]):
            break
        TR, TS = _factor(R), _factor(S)
    gamma, R, S = best  # type: ignore[misc] - the first pass either succeeded or raised
    spread = (max(levels[-2:]) - min(levels[-2:])) / gamma if len(levels) > 1 else 0.0
    # back to the plant's coordinates x = T x~ (the frequency scaling leaves R and S unchanged)
    Tm = np.diag(t)
    return LmiBound(
        gamma=gamma,
        tol=spread + 10 * SOLVER_TOL,
        levels=tuple(levels),
        R=Tm @ R @ Tm,
        S=np.diag(1.0 / t) @ S @ np.diag(1.0 / t),
        solve_time_s=time.perf_counter() - started,
    )
