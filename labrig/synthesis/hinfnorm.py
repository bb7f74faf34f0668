"""H-infinity norm of a stable LTI system, its peak frequency and the peak singular vectors.

Method: the level-set algorithm of Bruinsma & Steinbuch (1990, "A fast algorithm to compute the
H-infinity norm of a transfer function matrix") and Boyd & Balakrishnan (1990, "A regularity result
for the singular values of a transfer matrix and a quadratically convergent algorithm for computing
its L-infinity norm"), organised for lightly damped systems:

1. every pole's frequency (``|Im p|`` in continuous time, ``|arg z|`` in discrete time; also
   ``|p|`` for well damped poles), zero, the Nyquist frequency or infinity, and the caller's
   warm-start frequencies are candidates; ``G`` is evaluated at all of them at once from a modal
   (closed form for a real modal ``A``) or Schur factorisation of ``A`` computed once, and only the
   candidates whose ``||G||_F`` reaches 90 % of the best lower bound get an SVD;
2. the best candidates are refined by a safeguarded Newton iteration on ``d sigma_max / d w = 0``
   (the derivative from the top singular vectors, the curvature from secants);
3. one eigenvalue solve of the Hamiltonian at the level ``gamma (1 + tol)`` certifies that no
   frequency exceeds it (dense for small n, Van Loan's squared Hamiltonian by an isotropic Arnoldi
   process for large n: :mod:`labrig.synthesis._hamiltonian`); if it finds eigenvalues on or near
   the imaginary axis, ``sigma_max`` is evaluated (and refined) there and at the midpoints of the
   intervals they delimit, as in Bruinsma-Steinbuch, and the test is repeated at the new level.

Discrete systems are tested on their bilinear transform ``z = (1 + s) / (1 - s)``, which preserves
the H-infinity norm and maps ``s = j v`` to ``theta = 2 arctan(v)``; their values are evaluated on
the unit circle directly. The transform's D is ``G(-1)``, the value at the Nyquist frequency, as
its LU route computes it: a lower bound like ``sigma_max(D)`` of a continuous system, so that the
level is above it even when the direct evaluation at ``z = -1`` comes out lower by rounding (an
ill-conditioned modal basis: 1e-9 relative at a condition number of 1e4).

Frequency convention (the same as :func:`control.linfnorm`): ``omega`` in rad/s; for a discrete
system with sampling period ``dt`` the point on the unit circle is ``z = exp(j omega dt)``, so
``0 <= omega <= pi / dt``. A peak at infinite frequency (continuous, ``sigma_max(D)`` is the
supremum) is reported as ``math.inf``. Unlike :func:`control.linfnorm` (the L-infinity norm), an
unstable system has an infinite norm here.

The gradient of the norm at a simple peak: ``d gamma = Re(u^H dG v)`` with the top singular vectors
``u, v`` of :func:`peak_singular_vectors` (:func:`sigma_max_derivative`), or directly with respect
to the entries of ``A, B, C, D`` (:func:`sigma_max_gradient`).

Example::

    >>> import control
    >>> G = control.tf([1.0], [1.0, 0.02, 1.0])          # a 1 % damped mode at 1 rad/s
    >>> gamma, omega = hinfnorm(control.ss(G))
    >>> round(gamma, 4), round(omega, 4)
    (50.0025, 0.9999)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import control
import numpy as np
import scipy
import scipy.linalg

from labrig.blas import one_blas_thread
from labrig.synthesis._hamiltonian import (
    ARNOLDI_MIN_STATES,
    balance,
    imaginary_axis_frequencies,
    is_tridiagonal,
)

__all__ = [
    "FrequencyResponse",
    "freqresp",
    "hinfnorm",
    "peak_singular_vectors",
    "sigma_max_derivative",
    "sigma_max_gradient",
]

#: Eigenvector matrices with a 1-norm condition number above this use the Schur form instead.
_MODAL_COND_MAX = 1e8
#: At most this many pole frequencies (the highest isolated resonances) are evaluated as candidates
#: (on 60 random lightly damped modal systems of 50-400 states the peak was always at the first or
#: second; a peak elsewhere is found by the level test, at the price of a second one).
_MAX_POLE_CANDIDATES = 8
#: From this state dimension on, the factorisation tries the closed-form real modal route and uses
#: an LU-based condition estimate (below it, plain dense calls have less overhead).
_LARGE_STATES = 40
#: Candidates within this fraction of the best value are refined locally.
_KEEP = 0.9
#: The Hamiltonian level is at least this fraction above sigma_max of its D (``gamma^2 I - D^T D``
#: then has a smallest eigenvalue of 2e-12 gamma^2, far above its rounding errors, ~eps gamma^2).
_LEVEL_GAP = 1e-12

_ztrsm = scipy.linalg.blas.ztrsm


def _system_arrays(sys: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    if not isinstance(sys, control.StateSpace):
        if isinstance(sys, control.TransferFunction):
            sys = control.ss(sys)
        else:
            raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    A = np.asarray(sys.A, dtype=float)
    D = np.asarray(sys.D, dtype=float)
    n = A.shape[0] if A.ndim == 2 else 0
    if n:
        B = np.asarray(sys.B, dtype=float)
        C = np.asarray(sys.C, dtype=float)
    else:
        A = np.zeros((0, 0))
        B = np.zeros((0, D.shape[1]))
        C = np.zeros((D.shape[0], 0))
    dt = sys.dt
    if dt is None or dt is False or dt == 0:
        dt = 0.0
    elif dt is True:
        dt = 1.0
    return A, B, C, D, float(dt)


def _block_diagonal_eig(
    A: np.ndarray,
) -> tuple[np.ndarray, tuple[np.ndarray, ...]] | None:
    """Eigenvalues and eigenvectors of a real block-diagonal ``A`` with 1 x 1 and 2 x 2 blocks
    (the real modal form), block by block in closed form: ``(poles, blocks)`` with ``blocks`` the
    2 x 2 eigenvector pieces (for :func:`_block_products` and :func:`_block_matrices`), or None
    when ``A`` is not of that form or a block is (nearly) defective."""
    n = A.shape[0]
    if n < 2 or not is_tridiagonal(A):
        return None
    up, lo = np.diag(A, 1), np.diag(A, -1)
    coupled = (up != 0.0) | (lo != 0.0)
    if np.any(coupled[1:] & coupled[:-1]):
        return None
    i = np.flatnonzero(coupled)
    j = i + 1
    a, b, c, d = A[i, i], A[i, j], A[j, i], A[j, j]
    half_tr = 0.5 * (a + d)
    root = np.sqrt((0.25 * (a - d) ** 2 + b * c).astype(complex))
    l1, l2 = half_tr + root, half_tr - root
    use_b = np.abs(b) >= np.abs(c)
    # eigenvector of [[a, b], [c, d]] for l: [b, l - a] or [l - d, c]
    v11 = np.where(use_b, b, l1 - d)
    v21 = np.where(use_b, l1 - a, c)
    v12 = np.where(use_b, b, l2 - d)
    v22 = np.where(use_b, l2 - a, c)
    n1 = np.sqrt(np.abs(v11) ** 2 + np.abs(v21) ** 2)
    n2 = np.sqrt(np.abs(v12) ** 2 + np.abs(v22) ** 2)
    v11, v21, v12, v22 = v11 / n1, v21 / n1, v12 / n2, v22 / n2
    det = v11 * v22 - v12 * v21
    if np.any(np.abs(det) < 1e-8):
        return None
    poles = np.diag(A).astype(complex)
    poles[i], poles[j] = l1, l2
    return poles, (i, j, v11, v21, v12, v22, det)


def _block_matrices(n: int, blocks: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Dense eigenvector matrix ``V`` (n, n) and its inverse from :func:`_block_diagonal_eig`."""
    i, j, v11, v21, v12, v22, det = blocks
    V = np.eye(n, dtype=complex)
    V[i, i], V[j, i], V[i, j], V[j, j] = v11, v21, v12, v22
    Vinv = np.eye(n, dtype=complex)
    Vinv[i, i], Vinv[i, j], Vinv[j, i], Vinv[j, j] = v22 / det, -v12 / det, -v21 / det, v11 / det
    return V, Vinv


def _block_products(
    B: np.ndarray, C: np.ndarray, blocks: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """``C V`` and ``V^-1 B`` for the block-diagonal eigenvector matrix of
    :func:`_block_diagonal_eig`, in ``O(n (p + m))``."""
    i, j, v11, v21, v12, v22, det = blocks
    Ct = C.astype(complex)
    Ct[:, i] = C[:, i] * v11 + C[:, j] * v21
    Ct[:, j] = C[:, i] * v12 + C[:, j] * v22
    Bt = B.astype(complex)
    Bt[i] = (v22 / det)[:, None] * B[i] - (v12 / det)[:, None] * B[j]
    Bt[j] = (v11 / det)[:, None] * B[j] - (v21 / det)[:, None] * B[i]
    return Ct, Bt


class FrequencyResponse:
    """``G`` at many frequencies from one factorisation of ``A`` (modal, or complex Schur).

    ``A = V diag(p) V^-1`` when the eigenvectors are well conditioned (closed form for a real
    modal form), so that each frequency costs ``O(n p m)`` and a batch of frequencies is one
    matrix product; otherwise ``A = U T U^H`` and each frequency is a triangular solve.
    Frequencies ``omega`` are in rad/s (``s = j omega``, or ``z = exp(j omega dt)`` for a discrete
    system with sampling period ``dt``).

    Attributes: ``poles`` (n,) complex, ``dt`` (0 for continuous), ``shape`` ``(p, m)``,
    ``modal`` (True for the eigenvector route), ``real_modal`` (True when ``A`` is block diagonal
    with 1 x 1 and 2 x 2 blocks).

    Example::

        >>> import control, numpy as np
        >>> fr = FrequencyResponse(control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]]))
        >>> np.abs(fr.response([0.0, 1.0])[:, 0, 0]).round(4).tolist()
        [2.0, 1.4142]
    """

    def __init__(self, sys: control.StateSpace) -> None:
        with one_blas_thread():
            self._setup(*_system_arrays(sys))

    @classmethod
    def from_arrays(
        cls, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float = 0.0
    ) -> FrequencyResponse:
        """Build from plain arrays ``A`` (n, n), ``B`` (n, m), ``C`` (p, n), ``D`` (p, m);
        ``dt`` the sampling period in s (0 for continuous time)."""
        self = cls.__new__(cls)
        with one_blas_thread():
            self._setup(
                np.asarray(A, dtype=float), np.asarray(B, dtype=float),
                np.asarray(C, dtype=float), np.asarray(D, dtype=float), float(dt),
            )
        return self

    def _setup(
        self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float
    ) -> None:
        for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
            if not np.isfinite(M).all():
                raise ValueError(f"sys.{name} must have finite entries")
        if A.shape != (A.shape[0], A.shape[0]) or B.shape[0] != A.shape[0] or (
            C.shape[1] != A.shape[0] or D.shape != (C.shape[0], B.shape[1])
        ):
            raise ValueError(
                f"inconsistent shapes A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}"
            )
        self.A, self.B, self.C, self.D, self.dt = A, B, C, D, dt
        self.shape = D.shape
        n = A.shape[0]
        self.modal = True
        self.real_modal = False
        self._vlu = None
        self._right: np.ndarray | None = None
        self._vinv: np.ndarray | None = None
        if n == 0:
            self.poles = np.zeros(0, dtype=complex)
            self._ct = np.zeros((D.shape[0], 0), dtype=complex)
            self._bt = np.zeros((0, D.shape[1]), dtype=complex)
            self._right = self._vinv = np.zeros((0, 0), dtype=complex)
            return
        blocks = _block_diagonal_eig(A) if n >= _LARGE_STATES else None
        self.real_modal = blocks is not None
        if blocks is not None:
            poles, pairs = blocks
            V = Vinv = None
            cond = 1.0
        elif n < _LARGE_STATES:
            poles, V = np.linalg.eig(A)
            try:
                Vinv = np.linalg.inv(V)
                cond = math.sqrt(float(np.sum(np.abs(V) ** 2) * np.sum(np.abs(Vinv) ** 2)))
            except np.linalg.LinAlgError:
                cond = math.inf
        else:
            poles, V = np.linalg.eig(A)
            Vinv = None
            try:
                with warnings.catch_warnings():
                    # an exactly singular V (a defective A: a chain of delays) gets rcond = 0
                    warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
                    self._vlu = scipy.linalg.lu_factor(V, check_finite=False)
                rcond = scipy.linalg.lapack.zgecon(
                    self._vlu[0], np.linalg.norm(V, 1), norm="1"
                )[0]
                cond = 1.0 / rcond if rcond > 0.0 else math.inf
            except (np.linalg.LinAlgError, ValueError):
                cond = math.inf
        self.poles = poles.astype(complex, copy=False)
        if blocks is not None:
            self._ct, self._bt = _block_products(B, C, pairs)
            self._pairs = pairs
        elif cond <= _MODAL_COND_MAX:
            self._ct = C @ V
            if Vinv is None:
                self._bt = scipy.linalg.lu_solve(self._vlu, B.astype(complex), check_finite=False)
            else:
                self._bt = Vinv @ B
            self._right, self._vinv = V, Vinv
        else:
            self.modal = False
            T, U = scipy.linalg.schur(A.astype(complex), output="complex")
            self.poles = np.diag(T).copy()
            self._minus_t = np.asfortranarray(-T)
            self._ct = C @ U
            self._bt = U.conj().T @ B
            self._right = U
            self._vinv = U.conj().T

    # -- frequency points ---------------------------------------------------------------------
    def points(self, omega: np.ndarray | float) -> np.ndarray:
        """Complex points ``s = j omega`` (or ``z = exp(j omega dt)``), shape of ``omega``."""
        w = np.asarray(omega, dtype=float)
        if self.dt:
            return np.exp(1j * self.dt * w)
        return 1j * w

    def _modal_product(self, d: np.ndarray) -> np.ndarray:
        """``Ct diag(d_k) Bt`` for each row ``d_k`` of ``d`` (K, n), by one product: (K, p, m)."""
        K, n = d.shape
        p, m = self.shape
        if p <= m:
            X = (self._ct * d[:, None, :]).reshape(K * p, n) @ self._bt
            return X.reshape(K, p, m)
        X = self._ct @ (d[:, :, None] * self._bt).transpose(1, 0, 2).reshape(n, K * m)
        return X.reshape(p, K, m).transpose(1, 0, 2)

    def _schur_solves(self, s: np.ndarray, power: int) -> np.ndarray:
        """``Ct (sI - T)^-power Bt`` for each point (Schur factorisation), (K, p, m).

        The triangular solves call BLAS ``ztrsm`` directly: LAPACK ``ztrtrs`` (behind
        ``scipy.linalg.solve_triangular``) is threaded by OpenBLAS even for tiny matrices and
        stalls for milliseconds per call on a busy machine."""
        out = np.empty((s.size, *self.shape), dtype=complex)
        minus_t = self._minus_t
        diag = np.diag_indices(minus_t.shape[0])
        for k, sk in enumerate(s):
            M = minus_t.copy(order="F")
            M[diag] += sk
            X = _ztrsm(1.0, M, self._bt)
            if power == 2:
                X = _ztrsm(1.0, M, X, overwrite_b=1)
            out[k] = self._ct @ X
        return out

    def response_at_points(self, s: np.ndarray) -> np.ndarray:
        """``G(s)`` at complex points ``s`` (K,), finite: shape (K, p, m)."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        if self.poles.size == 0:
            return np.broadcast_to(self.D.astype(complex), (s.size, *self.shape)).copy()
        if self.modal:
            return self._modal_product(1.0 / (s[:, None] - self.poles)) + self.D
        return self._schur_solves(s, 1) + self.D

    def response(self, omega: Sequence[float] | np.ndarray | float) -> np.ndarray:
        """Frequency response at ``omega`` (rad/s), shape (K, p, m) for K frequencies.

        An infinite frequency of a continuous system gives ``D``.
        """
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        fin = np.isfinite(w)
        if fin.all():
            return self.response_at_points(self.points(w))
        out = np.empty((w.size, *self.shape), dtype=complex)
        out[~fin] = self.D
        if fin.any():
            out[fin] = self.response_at_points(self.points(w[fin]))
        return out

    def response_and_derivative(
        self, omega: Sequence[float] | np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``G`` and ``dG/d omega`` (per rad/s) at finite frequencies ``omega``, both (K, p, m)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        s = self.points(w)
        if self.poles.size == 0:
            G = np.broadcast_to(self.D.astype(complex), (w.size, *self.shape)).copy()
            return G, np.zeros_like(G)
        if self.modal:
            d = 1.0 / (s[:, None] - self.poles)
            G = self._modal_product(d) + self.D
            dG = self._modal_product(d * d)
        else:
            G = self._schur_solves(s, 1) + self.D
            dG = self._schur_solves(s, 2)
        # dG/ds = -Ct (sI - L)^-2 Bt; ds/domega = j (continuous) or j dt z (discrete)
        ds = (-1j * self.dt) * s[:, None, None] if self.dt else -1j
        return G, dG * ds

    def _derivative(self, w: np.ndarray) -> np.ndarray:
        """``dG/d omega`` alone at finite frequencies ``w`` (K,) of a system with poles (the
        second half of :meth:`response_and_derivative`, for points whose ``G`` is known)."""
        s = self.points(w)
        if self.modal:
            d = 1.0 / (s[:, None] - self.poles)
            dG = self._modal_product(d * d)
        else:
            dG = self._schur_solves(s, 2)
        ds = (-1j * self.dt) * s[:, None, None] if self.dt else -1j
        return dG * ds

    def sigma_max(self, omega: Sequence[float] | np.ndarray | float) -> np.ndarray:
        """Largest singular value of ``G`` at each frequency (rad/s), shape (K,)."""
        return _sigma_max(self.response(omega))

    def peak_singular_vectors(
        self, omega: float
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """``(sigma_max, u, v)`` of ``G`` at ``omega`` (rad/s) with ``G v = sigma_max u``;
        ``u`` (p,) and ``v`` (m,) unit vectors."""
        G = self.response(omega)[0]
        U, S, Vh = np.linalg.svd(G)
        return float(S[0]), U[:, 0], Vh[0].conj()

    def resolvent_vectors(
        self, omega: float, u: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``x = (sI - A)^-1 B v`` and ``y = (sI - A)^-H C^H u`` at finite ``omega``, (n,) each."""
        s = complex(self.points(omega))
        if self._right is None:
            self._right, self._vinv = _block_matrices(self.poles.size, self._pairs)
        if self.modal:
            d = 1.0 / (s - self.poles)
            x = self._right @ (d * (self._bt @ v))
            z = np.conj(d) * (self._ct.conj().T @ u)
            if self._vinv is not None:
                return x, self._vinv.conj().T @ z
            return x, scipy.linalg.lu_solve(self._vlu, z, trans=2, check_finite=False)
        M = self._minus_t.copy(order="F")
        M[np.diag_indices(M.shape[0])] += s
        x = self._right @ _ztrsm(1.0, M, (self._bt @ v)[:, None])[:, 0]
        yt = _ztrsm(1.0, M, (self._ct.conj().T @ u)[:, None], trans_a=2)[:, 0]
        return x, self._right @ yt

    def peak_estimates(self) -> np.ndarray:
        """Each pole's isolated resonance height ``||c_k|| ||b_k|| / distance to the axis`` (n,),
        a cheap ranking of the pole frequencies (modal factorisation only)."""
        if self.dt:
            dist = np.maximum(1.0 - np.abs(self.poles), 1e-300)
        else:
            dist = np.maximum(np.abs(self.poles.real), 1e-300)
        return np.linalg.norm(self._ct, axis=0) * np.linalg.norm(self._bt, axis=1) / dist


def _top_singular(G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top singular value (K,) and unit singular vectors ``u`` (K, p), ``v`` (K, m) with
    ``G v = sigma u`` of each matrix of a stack (K, p, m): a row or a column in closed form (its
    norm and direction, no LAPACK call); a single matrix of 8 x 8 or more from the top
    eigenvector of its smaller Gram matrix (LAPACK ``zheevr`` for that one eigenpair, half the
    time of an SVD) with ``sigma = ||G v||``; otherwise one batched SVD."""
    K, p, m = G.shape
    if K == 1 and min(p, m) >= 8:
        M = G[0]
        if p >= m:
            X = scipy.linalg.eigh(M.conj().T @ M, subset_by_index=[m - 1, m - 1],
                                  check_finite=False)[1]
            v = X[:, 0]
            u = M @ v
        else:
            X = scipy.linalg.eigh(M @ M.conj().T, subset_by_index=[p - 1, p - 1],
                                  check_finite=False)[1]
            u = X[:, 0]
            v = M.conj().T @ u
        sigma = float(np.linalg.norm(u if p >= m else v))
        if sigma > 0.0:
            if p >= m:
                u = u / sigma
            else:
                v = v / sigma
        return np.array([sigma]), u[None], v[None]
    if min(p, m) != 1:
        U, S, Vh = np.linalg.svd(G)
        return S[:, 0], U[:, :, 0], Vh[:, 0, :].conj()
    sigma = np.sqrt(np.einsum("kij,kij->k", G.real, G.real)
                    + np.einsum("kij,kij->k", G.imag, G.imag))
    safe = np.where(sigma > 0.0, sigma, 1.0)
    unit = np.ones((K, 1), dtype=complex)
    if m == 1:
        return sigma, G[:, :, 0] / safe[:, None], unit
    return sigma, unit, G[:, 0, :].conj() / safe[:, None]


def _sigma_max(G: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix of a stack (K, p, m): (K,)."""
    K, p, m = G.shape
    if p == 0 or m == 0:
        return np.zeros(K)
    if p == 1 or m == 1:
        return np.sqrt(np.einsum("kij,kij->k", G.real, G.real)
                       + np.einsum("kij,kij->k", G.imag, G.imag))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def freqresp(sys: control.StateSpace, omega: Sequence[float] | np.ndarray) -> np.ndarray:
    """Frequency response ``G(j omega)`` (or ``G(exp(j omega dt))``), shape (K, p, m).

    ``omega`` in rad/s, K values. For repeated use build a :class:`FrequencyResponse` once.

    Example::

        >>> import control
        >>> float(freqresp(control.ss([[-2.0]], [[1.0]], [[1.0]], [[0.0]]), [0.0])[0, 0, 0].real)
        0.5
    """
    return FrequencyResponse(sys).response(omega)


def peak_singular_vectors(
    sys: control.StateSpace | FrequencyResponse, omega: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """Top singular value and singular vectors of ``G(j omega)`` (or ``G(exp(j omega dt))``).

    Returns ``(sigma_max, u, v)`` with ``u`` (p,) and ``v`` (m,) unit vectors such that
    ``G v = sigma_max u``; ``omega`` in rad/s (``math.inf`` gives ``D``). Together with
    :func:`sigma_max_derivative` this gives the gradient of the H-infinity norm at a simple peak.

    Example::

        >>> import control, numpy as np
        >>> sigma, u, v = peak_singular_vectors(control.ss([], [], [], np.diag([1.0, 3.0])), 0.0)
        >>> round(sigma, 6), np.abs(u).round(6).tolist()
        (3.0, [0.0, 1.0])
    """
    fr = sys if isinstance(sys, FrequencyResponse) else FrequencyResponse(sys)
    return fr.peak_singular_vectors(omega)


def sigma_max_derivative(u: np.ndarray, v: np.ndarray, dG: np.ndarray) -> np.ndarray:
    """Derivative of a simple top singular value: ``d sigma_max = Re(u^H dG v)``.

    ``u`` (p,), ``v`` (m,) from :func:`peak_singular_vectors`; ``dG`` (..., p, m) the derivatives
    of ``G`` at that frequency with respect to any number of parameters. Returns the shape
    ``dG.shape[:-2]``.

    Example::

        >>> import numpy as np
        >>> u, v = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        >>> float(sigma_max_derivative(u, v, np.array([[0.0, 2.0], [5.0, 0.0]])))
        2.0
    """
    return np.real(np.einsum("i,...ij,j->...", np.conj(u), dG, v))


def sigma_max_gradient(
    sys: control.StateSpace | FrequencyResponse, omega: float
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``sigma_max(G(j omega))`` and its partial derivatives with respect to ``A, B, C, D``.

    Returns ``(sigma, dA, dB, dC, dD)`` with the shapes of ``A, B, C, D``: with ``u, v`` the top
    singular vectors, ``x = (sI - A)^-1 B v`` and ``y = (sI - A)^-H C^H u``,
    ``dA = Re(conj(y) x^T)``, ``dB = Re(conj(y) v^T)``, ``dC = Re(conj(u) x^T)``,
    ``dD = Re(conj(u) v^T)``. Valid where the top singular value is simple; ``omega`` in rad/s
    (``math.inf`` for a continuous system gives zero ``dA, dB, dC``).

    Example::

        >>> import control
        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], 0)         # 1/(s + 1)
        >>> sigma, dA, dB, dC, dD = sigma_max_gradient(G, 0.0)
        >>> round(sigma, 6), round(float(dA[0, 0]), 6)            # d(-1/a)/da = 1/a^2 at a = -1
        (1.0, 1.0)
    """
    fr = sys if isinstance(sys, FrequencyResponse) else FrequencyResponse(sys)
    sigma, u, v = fr.peak_singular_vectors(omega)
    n = fr.poles.size
    dD = np.real(np.outer(np.conj(u), v))
    if not np.isfinite(omega) or n == 0:
        p, m = fr.shape
        return sigma, np.zeros((n, n)), np.zeros((n, m)), np.zeros((p, n)), dD
    x, y = fr.resolvent_vectors(omega, u, v)
    return (
        sigma,
        np.real(np.outer(np.conj(y), x)),
        np.real(np.outer(np.conj(y), v)),
        np.real(np.outer(np.conj(u), x)),
        dD,
    )


# ----------------------------------------------------------------------------------------------
# the norm


def _unstable(poles: np.ndarray, dt: float, A: np.ndarray) -> int | None:
    """Index of the least stable pole if the system is not strictly stable, else None."""
    if poles.size == 0:
        return None
    if dt:
        measure = np.abs(poles) - 1.0
        margin = 100 * np.finfo(float).eps
    else:
        measure = poles.real
        margin = 100 * np.finfo(float).eps * max(1.0, np.linalg.norm(A, 1))
    i = int(np.argmax(measure))
    return i if measure[i] >= -margin else None


class _Peak:
    """Local maximisation of ``sigma_max`` in the internal frequency variable ``w`` (rad/s for
    continuous systems, rad/sample ``theta = omega dt`` in [0, pi] for discrete ones), vectorised
    over candidates."""

    def __init__(self, fr: FrequencyResponse, tol: float) -> None:
        self.fr = fr
        self.dt = fr.dt
        self.wmax = math.pi if fr.dt else math.inf
        # continuous time: far above every pole G(j w) = D + O(|p| / w) tends monotonically to
        # D, whose sigma_max the caller compares anyway, so a candidate climbing towards a value
        # below it there is stopped (set by the caller: frequency above which, and sigma_max(D))
        self.tail = (math.inf, 0.0)
        # sigma_max is quadratic at a smooth peak: a step below sqrt(tol / 10) of the peak's
        # half-width changes it by less than tol / 10
        self.step_tol = math.sqrt(0.1 * tol)

    def values(self, w: np.ndarray) -> np.ndarray:
        """``sigma_max`` at internal frequencies ``w`` (K,)."""
        return self.fr.sigma_max(w / self.dt if self.dt else w)

    def _response_and_slope_matrices(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.dt:
            G, dG = self.fr.response_and_derivative(w / self.dt)
            dG /= self.dt
            return G, dG
        return self.fr.response_and_derivative(w)

    @staticmethod
    def _top_and_slope(G: np.ndarray, dG: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sigma, u, v = _top_singular(G)
        # Re(u^H dG v)
        return sigma, np.einsum("ki,kij,kj->k", u.conj(), dG, v).real

    def values_and_slopes(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``sigma_max`` and ``d sigma_max / d w`` at internal frequencies ``w`` (K,)."""
        return self._top_and_slope(*self._response_and_slope_matrices(w))

    def screened_values_and_slopes(
        self, w: np.ndarray, keep: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(indices, sigma_max, slopes, upper)`` for the candidates ``w`` whose ``sigma_max``
        may be within ``keep`` of the largest: ``||G||_F >= sigma_max`` is compared with the
        lower bound ``||G^H u0||`` (u0 the largest column of G, normalised), tight for the nearly
        rank-one ``G`` of a resonance; only those candidates get a derivative and an SVD (small
        systems skip the screening). ``upper`` (K,) bounds ``sigma_max`` at every candidate
        (``||G||_F``, or ``sigma_max`` itself without screening)."""
        K = w.size
        if K > 4 and self.fr.poles.size >= _LARGE_STATES:
            G = self.fr.response(w / self.dt if self.dt else w)
            P = G.real**2 + G.imag**2
            cols = P.sum(axis=1)
            fro = np.sqrt(cols.sum(axis=1))
            k = np.arange(K)
            j = np.argmax(cols, axis=1)
            u0 = G[k, :, j] / np.sqrt(np.maximum(cols[k, j], 1e-300))[:, None]
            lower = np.linalg.norm(np.einsum("kp,kpm->km", u0.conj(), G), axis=1)
            sel = np.flatnonzero(fro >= keep * lower.max())
            # the selected candidates' G is at hand: only their derivative is computed
            dG = self.fr._derivative(w[sel] / self.dt if self.dt else w[sel])
            if self.dt:
                dG /= self.dt
            f, g = self._top_and_slope(G[sel], dG)
            fro[sel] = f
            return sel, f, g, fro
        f, g = self.values_and_slopes(w)
        return np.arange(K), f, g, f

    def refine(
        self, w: np.ndarray, width: np.ndarray, f: np.ndarray, g: np.ndarray, iters: int = 30
    ) -> tuple[np.ndarray, np.ndarray]:
        """Safeguarded Newton iteration on the slope, from starting points ``w`` (with values
        ``f`` and slopes ``g``) and length scales ``width`` (each peak's expected half-width); the
        curvature comes from secants of the slope. Returns the local maxima ``(w, sigma)``."""
        width = np.maximum(width, 1e-12 * np.maximum(w, 1.0))
        curv = -f / (width * width)
        step_max = 4.0 * width
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(iters):
                step = np.minimum(np.maximum(-g / curv, -step_max), step_max)
                step[(w > self.tail[0]) & (g > 0.0) & (f <= self.tail[1])] = 0.0
                wn = np.minimum(np.maximum(w + step, 0.0), self.wmax)
                dw = wn - w
                if not (np.abs(dw) > self.step_tol * np.sqrt(f / -curv)).any():
                    break
                fn, gn = self.values_and_slopes(wn)
                ok = fn >= f
                sec = (gn - g) / dw
                # an accepted step in a convex stretch (the peak is further on) halves the
                # curvature, i.e. doubles the next step; a rejected one quarters the step
                curv = np.where(ok, np.where(sec < 0.0, sec, 0.5 * curv), 4.0 * curv)
                # a trust region on the step: halved after a failure, doubled after a full
                # accepted step (a warm start far down a broad peak gets there in a few steps)
                grow = np.where(np.abs(dw) >= 0.999 * step_max, 2.0 * step_max, step_max)
                step_max = np.where(ok, grow, 0.5 * np.abs(dw))
                w = np.where(ok, wn, w)
                f = np.where(ok, fn, f)
                g = np.where(ok, gn, g)
        return w, f


def _balance_real_modal(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balance each 2 x 2 block ``[[a, b], [c, d]]`` of a real modal form to ``|b'| = |c'|`` by a
    diagonal state scaling (the closed form of what :func:`balance` does for such an ``A``).
    ``A`` is tridiagonal: ``T^-1 A T`` is formed on its three diagonals only."""
    n = A.shape[0]
    up, lo = np.diag(A, 1), np.diag(A, -1)
    i = np.flatnonzero((up != 0.0) & (lo != 0.0))
    t = np.ones(n)
    t[i + 1] = np.sqrt(np.abs(lo[i] / up[i]))
    inv = 1.0 / t
    As = A.copy()
    flat = As.reshape(-1)
    flat[:: n + 1] = np.diag(A) * inv * t
    flat[1 :: n + 1] = up * inv[:-1] * t[1:]
    flat[n :: n + 1] = lo * inv[1:] * t[:-1]
    return As, B / t[:, None], C * t[None, :]


def _bilinear(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous realisation of ``G((1 + s) / (1 - s))`` (same H-infinity norm)."""
    n = A.shape[0]
    lu = scipy.linalg.lu_factor(A + np.eye(n), check_finite=False)
    X = scipy.linalg.lu_solve(lu, np.hstack((A - np.eye(n), B)), check_finite=False)
    Ac = X[:, :n]
    Bc = math.sqrt(2.0) * X[:, n:]
    CinvT = scipy.linalg.lu_solve(lu, C.T, trans=1, check_finite=False)
    Cc = math.sqrt(2.0) * CinvT.T
    Dc = D - C @ X[:, n:]
    return Ac, Bc, Cc, Dc


def hinfnorm(
    sys: control.StateSpace | FrequencyResponse,
    tol: float = 1e-8,
    omega0: float | Sequence[float] | np.ndarray | None = None,
) -> tuple[float, float]:
    """H-infinity norm ``gamma = sup_w sigma_max(G(j w))`` and a peak frequency (rad/s).

    ``sys`` is a continuous or discrete ``control.StateSpace`` (or a :class:`FrequencyResponse`
    already built from it, e.g. with :meth:`FrequencyResponse.from_arrays`, to reuse its
    factorisation for :func:`sigma_max_gradient` afterwards); ``tol`` the relative accuracy of
    ``gamma`` (the returned value is attained at ``omega_peak`` and no frequency exceeds
    ``gamma (1 + tol)``); ``omega0`` a previous peak frequency in rad/s, or an array of candidates,
    used as warm start. Returns ``(gamma, omega_peak)`` as floats: ``omega_peak`` in rad/s (a
    discrete system with period ``dt`` is evaluated at ``exp(j omega dt)``, ``0 <= omega <= pi /
    dt``), ``math.inf`` when the supremum is reached at infinite frequency. An internally unstable
    system (a pole with ``Re p >= 0``, or ``|z| >= 1``, up to rounding) gives ``(math.inf, w)``
    with ``w`` the frequency of that pole.

    Accuracy and method: see the module docstring (Bruinsma & Steinbuch 1990). It runs inside
    :func:`labrig.blas.one_blas_thread` (OpenBLAS on one thread, restored afterwards): threaded
    BLAS calls of this size only cost time, and on a busy machine a great deal of it.

    Example::

        >>> import control
        >>> hinfnorm(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
        (1.0, 0.0)
    """
    if not (isinstance(tol, (int, float)) and 0.0 < tol < 1.0):
        raise ValueError(f"tol must be a relative tolerance in (0, 1), got {tol!r}")
    with one_blas_thread():
        fr = sys if isinstance(sys, FrequencyResponse) else FrequencyResponse(sys)
        return _hinfnorm(fr, tol, omega0)


def _hinfnorm(
    fr: FrequencyResponse, tol: float, omega0: float | Sequence[float] | np.ndarray | None
) -> tuple[float, float]:
    A, B, C, D, dt = fr.A, fr.B, fr.C, fr.D, fr.dt
    poles = fr.poles
    bad = _unstable(poles, dt, A)
    if bad is not None:
        p = poles[bad]
        w = abs(math.atan2(p.imag, p.real)) / dt if dt else abs(p.imag)
        return math.inf, float(w)
    p, m = D.shape
    d_norm = float(_sigma_max(D[None].astype(complex))[0]) if D.any() else 0.0
    if poles.size == 0 or p == 0 or m == 0 or not B.any() or not C.any():
        return d_norm, 0.0

    peak = _Peak(fr, tol)
    if not dt:
        peak.tail = (10.0 * float(np.max(np.abs(poles))), d_norm)
    # --- candidates: pole frequencies, zero (and Nyquist), warm start
    upper = poles.imag >= 0.0
    cp = poles[upper]
    # discrete poles enter through log z (a pole at z = 0, a delay, as if at |z| = 1e-300)
    logp = np.log(np.where(np.abs(poles) > 1e-300, poles, 1e-300)) if dt else poles
    lcp = logp[upper]
    if dt:
        wp = np.abs(np.angle(cp))
        width = np.minimum(np.maximum(-lcp.real, 1e-12), math.pi)
        edges = [0.0, math.pi]
    else:
        wp = np.abs(cp.imag)
        width = np.maximum(np.abs(cp.real), 1e-12 * np.abs(cp))
        edges = [0.0]
    if fr.modal and wp.size > _MAX_POLE_CANDIDATES:
        keep = np.argsort(fr.peak_estimates()[upper])[::-1][:_MAX_POLE_CANDIDATES]
        cp, lcp, wp, width = cp[keep], lcp[keep], wp[keep], width[keep]
    # well damped poles (real ones included) also at their magnitude: a band-pass made of real
    # poles peaks near |p|, not at Im p = 0
    mag = np.abs(lcp)
    damped = np.abs(lcp.real) > 0.2 * mag
    wd = np.minimum(mag[damped], math.pi) if dt else mag[damped]
    min_pole = float(np.min(np.abs((poles - 1.0) / (poles + 1.0) if dt else poles)))
    typical = float(np.min(width))
    cw = [wp, wd, edges]
    ch = [width, 0.5 * wd, [typical] * len(edges)]
    if omega0 is not None:
        w0 = np.abs(np.atleast_1d(np.asarray(omega0, dtype=float)))
        w0 = w0[np.isfinite(w0)]
        if dt:
            w0 = np.minimum(w0 * dt, math.pi)
        cw.append(w0)
        # length scale of a warm start: its distance to the nearest pole (on which G varies)
        ch.append(np.maximum(np.min(np.abs(1j * w0[:, None] - logp[None, :]), axis=1), typical))
        warm = w0.size
    else:
        warm = 0
    cw = np.concatenate(cw)
    ch = np.concatenate(ch)
    sel, cf, cg, bound = peak.screened_values_and_slopes(cw, _KEEP)
    keep = _KEEP
    if warm and A.shape[0] < ARNOLDI_MIN_STATES and sel.size == cw.size:
        # warm start of a small system: refine only the candidates that start at least as high
        # as the warm start (the Newton iterations last as long as the slowest candidate); a
        # higher peak elsewhere is found by the dense Hamiltonian test below
        keep = max(_KEEP, float(np.max(cf[-warm:])) / max(float(np.max(cf)), 1e-300))
    # the level test runs on a continuous realisation (the bilinear transform of a discrete
    # system): its level must exceed sigma_max of that realisation's D, the value at infinity,
    # which for a discrete system is G(-1) computed another way (by the LU factors of A + I)
    if dt:
        Ah, Bh, Ch, Dh = _bilinear(A, B, C, D)
        d_floor = float(np.linalg.svd(Dh, compute_uv=False)[0]) if Dh.any() else 0.0
        w_floor = math.pi
    else:
        Ah, Bh, Ch, Dh = A, B, C, D
        d_floor, w_floor = d_norm, math.inf
    best_w, best_f = _refine_best(peak, cw[sel], ch[sel], cf, cg, keep)
    if keep > _KEEP and d_floor >= best_f * (1.0 - 1e-6):
        # the level test is ill conditioned next to sigma_max(D): refine every candidate
        best_w, best_f = _refine_best(peak, cw[sel], ch[sel], cf, cg)
    if best_f == 0.0 and d_norm == 0.0:
        # G vanishes at every candidate: look on a grid before concluding that G = 0
        if dt:
            grid = np.linspace(0.0, math.pi, 257)
        else:
            mags = np.abs(poles)
            grid = np.geomspace(1e-3 * mags.min(), 1e3 * mags.max(), 257)
        fg = peak.values(grid)
        if fg.max() == 0.0:
            return 0.0, 0.0
        best_w, best_f = _refine_best(peak, grid, np.gradient(grid), fg, None)
    if d_floor > best_f:
        # the supremum at infinity (continuous), or the Nyquist value as the bilinear transform
        # gives it, above the directly evaluated one by rounding (a few 1e-9 relative for an
        # ill-conditioned modal basis): the lower bound, so that the level is above it
        best_w, best_f = w_floor, d_floor

    # --- certification: Hamiltonian level test, Bruinsma-Steinbuch iteration when it fails
    if Ah.shape[0] >= ARNOLDI_MIN_STATES:
        Ah, Bh, Ch = _balance_real_modal(Ah, Bh, Ch) if fr.real_modal and not dt else balance(
            Ah, Bh, Ch
        )
    for _ in range(100):
        # the Hamiltonian needs level > sigma_max of its D (best_f >= d_floor), with a margin
        # that its factorisation of level^2 I - D^T D resolves even when tol is tiny
        level = max(best_f * (1.0 + tol), d_floor * (1.0 + _LEVEL_GAP))
        if level <= 0.0:
            break
        nu = imaginary_axis_frequencies(Ah, Bh, Ch, Dh, level, min_pole)
        if nu.size == 0:
            break
        w_cross = 2.0 * np.arctan(nu) if dt else nu
        pts = np.unique(np.concatenate((w_cross, edges)))
        if pts.size < 2:
            break
        # the midpoints of the intervals the crossings delimit (Bruinsma-Steinbuch), and the
        # flagged frequencies themselves: a crossing pair too close to be resolved shows up as
        # one near-imaginary eigenvalue at the top of its narrow peak. sigma_max - level keeps
        # its sign between crossings, so an interval holding a candidate whose upper bound is
        # below the level needs no midpoint, and neither does a point that is such a candidate
        half = 0.5 * (pts[1:] - pts[:-1])
        wm = np.concatenate((pts[:-1] + half, pts))
        hm = np.concatenate((half, np.minimum(np.append(half, half[-1]), np.append(half[0], half))))
        low = cw[bound < level]
        i = np.searchsorted(pts, low)  # pts[i - 1] < low <= pts[i]
        ok = (i > 0) & (i < pts.size)
        low, i = low[ok], i[ok]
        a, b = pts[i - 1], pts[i]
        # clear of both ends (a computed crossing is accurate far below this)
        clear = np.minimum(low - a, b - low) > np.maximum(1e-3 * (b - a), 1e-8 * b)
        proven = np.zeros(pts.size - 1, dtype=bool)
        proven[i[clear] - 1] = True
        todo = np.concatenate((~proven, ~np.isin(pts, cw[bound < level])))
        if not todo.any():
            break
        wm, hm = wm[todo], hm[todo]
        fm = peak.values(wm)
        if fm.max() <= level:
            break
        w_new, f_new = _refine_best(peak, wm, hm, fm, None)
        if f_new <= best_f:
            break
        best_w, best_f = w_new, f_new
    omega = best_w / dt if (dt and math.isfinite(best_w)) else best_w
    return float(best_f), float(omega)


def _refine_best(
    peak: _Peak, w: np.ndarray, width: np.ndarray, f: np.ndarray, g: np.ndarray | None,
    keep: float = _KEEP, max_refine: int = 16,
) -> tuple[float, float]:
    """Refine the candidates ``w`` (values ``f``, slopes ``g`` if known) within ``keep`` of the
    best value, at most ``max_refine`` of them; return the best local maximum ``(w, sigma)``."""
    order = np.argsort(f)[::-1][:max_refine]
    top = f[order[0]]
    sel = order[f[order] >= keep * top]
    if g is None:
        fs, gs = peak.values_and_slopes(w[sel])
    else:
        fs, gs = f[sel], g[sel]
    wr, fr_ = peak.refine(w[sel], width[sel], fs, gs)
    i = int(np.argmax(fr_))
    if fr_[i] >= top:
        return float(wr[i]), float(fr_[i])
    return float(w[order[0]]), float(top)
