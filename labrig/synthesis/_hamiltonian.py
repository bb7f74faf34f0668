"""Imaginary-axis eigenvalues of the H-infinity Hamiltonian: the level test of the H-infinity norm.

For a stable continuous system ``G(s) = C (sI - A)^-1 B + D`` and a level ``gamma > sigma_max(D)``,
``gamma`` is a singular value of ``G(j w)`` exactly when ``j w`` is an eigenvalue of the Hamiltonian
(Boyd, Balakrishnan & Kabamba 1989, "A bisection method for computing the H-infinity norm of a
transfer matrix and related problems")::

    H = [[F, G], [Q, -F^T]],   R = gamma^2 I - D^T D,   F = A + B R^-1 D^T C,
    G = B R^-1 B^T,            Q = -C^T (I + D R^-1 D^T) C.

The eigenvalues come either from a dense eigenvalue solve of the 2n x 2n matrix or, for larger n,
from Van Loan's squared-Hamiltonian idea (Van Loan 1984, "A symplectic method for approximating all
the eigenvalues of a Hamiltonian matrix"): ``W = H^2`` is skew-Hamiltonian, each of its eigenvalues
``lambda^2`` is double, and one copy of each is the spectrum of an n x n Hessenberg matrix. That
matrix is built here by an isotropic Arnoldi process on ``W`` (Mehrmann & Watkins 2001,
"Structure-preserving methods for computing eigenpairs of large sparse skew-Hamiltonian/Hamiltonian
pencils"): a Krylov basis that is kept orthogonal to both itself and its image under ``J``, so that
after n steps it spans an invariant Lagrangian subspace. This halves the dimension of the dense
eigenvalue problem (an eighth of the work) at the price of ``O(eps ||H||^2)`` absolute errors in
``lambda^2``, which only matters for eigenvalues far smaller than ``||H||`` (and those are then only
flagged for a direct evaluation of ``sigma_max``, never trusted blindly).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

#: Below this state dimension the dense 2n x 2n eigenvalue solve is faster than the Arnoldi process.
ARNOLDI_MIN_STATES = 48


def balance(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A diagonal state scaling ``T`` that balances ``A`` (``T^-1 A T``, ``T^-1 B``, ``C T``).

    The transfer function is unchanged; the Hamiltonian of the scaled realisation is related to the
    original one by the symplectic similarity ``diag(T, T^-1)``, so its eigenvalues are unchanged
    too, but they are computed more accurately (modal blocks ``[[0, 1], [-w^2, -2 z w]]`` become
    ``[[0, w], [-w, -2 z w]]``).
    """
    if A.shape[0] == 0:
        return A, B, C
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    scale = np.asarray(scale, dtype=float)
    return A * (1.0 / scale)[:, None] * scale[None, :], B / scale[:, None], C * scale[None, :]


def hamiltonian_blocks(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Low-rank pieces of the Hamiltonian at level ``gamma`` (> sigma_max(D)).

    Returns ``(F, Bg, Cg, G_scale, Q_scale)`` such that ``G = Bg Bg^T`` and ``Q = -Cg^T Cg`` with
    ``Bg`` (n, m) and ``Cg`` (p, n), plus the dense ``F`` (n, n); the last two entries are the
    factors ``R^-1`` and ``I + D R^-1 D^T`` for reference.
    """
    m = B.shape[1]
    R = gamma * gamma * np.eye(m) - D.T @ D
    Rc = np.linalg.cholesky(R)
    Rinv = np.linalg.inv(R)
    F = A + B @ (Rinv @ (D.T @ C))
    Bg = scipy.linalg.solve_triangular(Rc, B.T, lower=True, check_finite=False).T
    S = np.eye(D.shape[0]) + D @ Rinv @ D.T
    Sc = np.linalg.cholesky(S)
    Cg = Sc.T @ C
    return F, Bg, Cg, R, Rinv, S


def hamiltonian(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float
) -> np.ndarray:
    """The dense 2n x 2n Hamiltonian at level ``gamma`` (see the module docstring).

    Example::

        >>> import numpy as np
        >>> H = hamiltonian(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]),
        ...                 np.zeros((1, 1)), 2.0)
        >>> np.sort(np.linalg.eigvals(H).real).round(4).tolist()   # +-sqrt(1 - 1/4)
        [-0.866, 0.866]
    """
    F, Bg, Cg, *_ = hamiltonian_blocks(A, B, C, D, gamma)
    n = A.shape[0]
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = F
    H[:n, n:] = Bg @ Bg.T
    H[n:, :n] = -(Cg.T @ Cg)
    H[n:, n:] = -F.T
    return H


def _symplectic_scale(Bg: np.ndarray, Cg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``Bg`` by ``a`` and ``Cg`` by ``1/a`` (a symplectic similarity) to equal norms."""
    nb = np.linalg.norm(Bg)
    nc = np.linalg.norm(Cg)
    if nb == 0.0 or nc == 0.0:
        return Bg, Cg
    a = np.sqrt(nc / nb)
    return Bg * a, Cg / a


def _eigvals_squared(F: np.ndarray, Bg: np.ndarray, Cg: np.ndarray) -> np.ndarray:
    """Eigenvalues ``mu = lambda^2`` of ``H^2`` (one copy each) by isotropic Arnoldi, (n,)."""
    n = F.shape[0]
    Ft = np.ascontiguousarray(F.T)
    G = Bg @ Bg.T
    Q = Cg.T @ Cg

    def apply_h(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return F @ x + G @ y, -(Q @ x) - Ft @ y

    V = np.zeros((n, 2 * n))  # columns [x-part | y-part] of each basis vector, stored by rows
    Hk = np.zeros((n, n))
    rng = np.random.default_rng(12345)
    start = rng.standard_normal(2 * n)
    w = start / np.linalg.norm(start)
    k = 0
    scale = np.linalg.norm(F, 1) ** 2 + np.linalg.norm(G, 1) * np.linalg.norm(Q, 1)
    while k < n:
        V[k] = w
        x, y = apply_h(w[:n], w[n:])
        x, y = apply_h(x, y)
        w = np.concatenate((x, y))
        Vk = V[: k + 1]
        # J v = [y; -x]: orthogonalise against V and J V (classical Gram-Schmidt, twice)
        for _ in range(2):
            c1 = Vk @ w
            wj = np.concatenate((-w[n:], w[:n]))  # J^T w, so that (J v)^T w = v^T J^T w
            c2 = Vk @ wj
            w = w - c1 @ Vk
            corr = c2 @ Vk
            w[:n] -= corr[n:]
            w[n:] += corr[:n]
            Hk[: k + 1, k] += c1
        k += 1
        if k == n:
            break
        beta = np.linalg.norm(w)
        if beta > 1e-13 * scale:
            Hk[k, k - 1] = beta
            w = w / beta
        else:
            # invariant subspace found: restart with a random vector in the complement
            w = rng.standard_normal(2 * n)
            Vk = V[:k]
            for _ in range(2):
                w = w - (Vk @ w) @ Vk
                wj = np.concatenate((-w[n:], w[:n]))
                corr = (Vk @ wj) @ Vk
                w[:n] -= corr[n:]
                w[n:] += corr[:n]
            w = w / np.linalg.norm(w)
    return np.linalg.eigvals(Hk)


def hamiltonian_eigvals(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float
) -> np.ndarray:
    """Eigenvalues with nonnegative imaginary part... of the Hamiltonian at level ``gamma``.

    Returns the eigenvalues ``lambda`` (complex, shape (k,)), from the dense solve for small n
    and ``sqrt(mu)`` of the squared Hamiltonian for large n (then only one of each ``+-lambda``).
    """
    F, Bg, Cg, *_ = hamiltonian_blocks(A, B, C, D, gamma)
    Bg, Cg = _symplectic_scale(Bg, Cg)
    n = A.shape[0]
    if n < ARNOLDI_MIN_STATES:
        H = np.empty((2 * n, 2 * n))
        H[:n, :n] = F
        H[:n, n:] = Bg @ Bg.T
        H[n:, :n] = -(Cg.T @ Cg)
        H[n:, n:] = -F.T
        return np.linalg.eigvals(H)
    return np.sqrt(_eigvals_squared(F, Bg, Cg).astype(complex))


def imaginary_axis_frequencies(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float,
    rtol: float = 1e-6,
) -> np.ndarray:
    """Frequencies ``w >= 0`` (sorted) of the eigenvalues of the Hamiltonian on or near the
    imaginary axis at level ``gamma``: every ``w`` where ``gamma`` is a singular value of
    ``G(j w)`` is among them (plus possibly some spurious ones near lightly damped eigenvalues,
    which the caller rules out by evaluating ``sigma_max``).

    ``(A, B, C, D)`` must be a stable continuous realisation (balanced for accuracy) and
    ``gamma > sigma_max(D)``.
    """
    lam = hamiltonian_eigvals(A, B, C, D, gamma)
    mag = np.abs(lam)
    near = np.abs(lam.real) <= rtol * mag + 1e-14 * (mag.max(initial=0.0) + 1.0)
    return np.unique(np.abs(lam.imag[near]))
