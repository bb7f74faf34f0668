"""Imaginary-axis eigenvalues of the H-infinity Hamiltonian: the level test of the H-infinity norm.

For a stable continuous system ``G(s) = C (sI - A)^-1 B + D`` and a level ``gamma > sigma_max(D)``,
``gamma`` is a singular value of ``G(j w)`` exactly when ``j w`` is an eigenvalue of the Hamiltonian
(Boyd, Balakrishnan & Kabamba 1989, "A bisection method for computing the H-infinity norm of a
transfer matrix and related problems")::

    H = [[F, G], [Q, -F^T]],   R = gamma^2 I - D^T D,   F = A + B R^-1 D^T C,
    G = B R^-1 B^T,            Q = -C^T (I + D R^-1 D^T) C,

that is ``H = blockdiag(A, -A^T) + L P`` with thin ``L`` and ``P`` (rank at most 3m + p).

The eigenvalues come from a dense solve of the 2n x 2n matrix for small n, and otherwise from Van
Loan's squared Hamiltonian (Van Loan 1984, "A symplectic method for approximating all the
eigenvalues of a Hamiltonian matrix"): ``W = H^2`` is skew-Hamiltonian, each of its eigenvalues
``lambda^2`` is double, and one copy of each is the spectrum of an n x n Hessenberg matrix, built
here by the isotropic Arnoldi process of Mehrmann & Watkins (2001, "Structure-preserving methods
for computing eigenpairs of large sparse skew-Hamiltonian/Hamiltonian pencils"): a Krylov basis of
``W`` kept orthogonal to itself and to its image under ``J``, which after n steps spans an
invariant Lagrangian subspace. Each step costs two structured products with ``H`` (``O(n (m + p))``
for a tridiagonal ``A`` such as a real modal form) and the reorthogonalisation, and the final dense
eigenvalue problem has half the size (an eighth of the work). The price is an absolute error of
order ``eps ||H||^2`` in ``lambda^2``, so the squared route is only used when the spread of the
spectrum keeps that small, and near-imaginary eigenvalues are flagged generously: the caller
evaluates ``sigma_max`` at every flagged frequency, so a spurious flag costs an evaluation, never a
wrong answer.
"""

from __future__ import annotations

import ctypes
import functools
import math

import numpy as np
import scipy.linalg
import scipy.linalg.cython_lapack

#: Below this state dimension the dense 2n x 2n eigenvalue solve is faster than the Arnoldi process.
ARNOLDI_MIN_STATES = 32
#: Up to this state dimension the Arnoldi process multiplies by an explicitly formed ``H^2``.
DENSE_SQUARE_MAX_STATES = 160
#: From this state dimension on, ``H^2`` of a tridiagonal ``A`` is assembled from its blocks.
_BLOCK_SQUARE_MIN_STATES = 64
#: The squared route is used only while ``||H|| / min |eig(A)|`` stays below this spread.
ARNOLDI_MAX_SPREAD = 1e4

_EPS = float(np.finfo(float).eps)


def _load_lapack(name: str, int_args: int, proto: type) -> object | None:
    """LAPACK routine ``name`` from scipy's public Cython LAPACK table
    (``scipy.linalg.cython_lapack``), callable through ctypes with the prototype ``proto``; None
    when unavailable or when its signature is not the expected LP64 one (``int_args`` ints)."""
    try:
        capsule = scipy.linalg.cython_lapack.__pyx_capi__[name]
        base = ctypes.pythonapi
        api = ctypes.PyDLL(base._name, handle=base._handle)  # private argtypes / restype
        api.PyCapsule_GetName.restype = ctypes.c_char_p
        api.PyCapsule_GetName.argtypes = [ctypes.py_object]
        api.PyCapsule_GetPointer.restype = ctypes.c_void_p
        api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        signature = api.PyCapsule_GetName(capsule)
        ptr = api.PyCapsule_GetPointer(capsule, signature)
    except (AttributeError, KeyError, TypeError, ValueError, OSError):
        return None
    if not ptr or signature.count(b"int *") != int_args or b"int64" in signature:
        return None
    return proto(ptr)


_IP = ctypes.POINTER(ctypes.c_int)
_DP = ctypes.POINTER(ctypes.c_double)
_DHSEQR = _load_lapack("dhseqr", 7, ctypes.CFUNCTYPE(
    None, ctypes.c_char_p, ctypes.c_char_p, _IP, _IP, _IP, _DP, _IP, _DP, _DP, _DP, _IP, _DP, _IP,
    _IP,
))
_DLAHQR = _load_lapack("dlahqr", 10, ctypes.CFUNCTYPE(
    None, _IP, _IP, _IP, _IP, _IP, _DP, _IP, _DP, _DP, _IP, _IP, _DP, _IP, _IP,
))
#: Up to this dimension the double-shift QR ``dlahqr`` is faster than ``dhseqr`` (whose
#: aggressive early deflation pays off only for larger matrices: 0.73 against 0.93 ms at 100,
#: 4.0 against 6.4 ms at 200, about even at 300).
_LAHQR_MAX = 256


def hessenberg_eigvals(Hk: np.ndarray) -> np.ndarray:
    """Eigenvalues of an upper Hessenberg matrix (n, n) by LAPACK ``dlahqr`` (up to 256) or
    ``dhseqr`` (no reduction)."""
    n = Hk.shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    h = np.array(Hk, dtype=float, order="F")
    wr = np.empty(n)
    wi = np.empty(n)
    z = np.empty(1)
    c = ctypes.c_int
    nn, one, info = c(n), c(1), c(0)
    ref = ctypes.byref
    if _DLAHQR is not None and n <= _LAHQR_MAX:
        no = c(0)
        _DLAHQR(
            ref(no), ref(no), ref(nn), ref(one), ref(nn), h.ctypes.data_as(_DP), ref(nn),
            wr.ctypes.data_as(_DP), wi.ctypes.data_as(_DP), ref(one), ref(nn),
            z.ctypes.data_as(_DP), ref(one), ref(info),
        )
    elif _DHSEQR is not None:
        lwork = 11 * n
        work = np.empty(lwork)
        lw = c(lwork)
        _DHSEQR(
            b"E", b"N", ref(nn), ref(one), ref(nn), h.ctypes.data_as(_DP), ref(nn),
            wr.ctypes.data_as(_DP), wi.ctypes.data_as(_DP), z.ctypes.data_as(_DP), ref(one),
            work.ctypes.data_as(_DP), ref(lw), ref(info),
        )
    else:
        info.value = -1
    if info.value != 0:
        return np.linalg.eigvals(Hk)
    return wr + 1j * wi


@functools.lru_cache(maxsize=8)
def _seeded_unit_vector(size: int) -> np.ndarray:
    w = np.random.default_rng(20011).standard_normal(size)
    w /= math.sqrt(w @ w)
    w.flags.writeable = False
    return w


def _start_vector(size: int) -> np.ndarray:
    """A fixed pseudo-random unit vector (size,) (the Arnoldi start: reproducible results)."""
    return _seeded_unit_vector(size).copy()


def balance(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A diagonal state scaling ``T`` that balances ``A``: returns ``(T^-1 A T, T^-1 B, C T)``.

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


def is_tridiagonal(A: np.ndarray) -> bool:
    """True when ``A`` (n, n) has no entry outside its three central diagonals."""
    n = A.shape[0]
    if n < 3:
        return True
    inside = sum(np.count_nonzero(np.diagonal(A, k)) for k in (-1, 0, 1))
    return np.count_nonzero(A) == inside


def _level_cholesky(R: np.ndarray, D: np.ndarray, gamma: float) -> np.ndarray:
    """Lower Cholesky factor of ``R = gamma^2 I - D^T D`` (m, m); ``ValueError`` when ``gamma`` is
    not above ``sigma_max(D)`` (the Hamiltonian of the level test needs it)."""
    try:
        return np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        raise ValueError(
            f"gamma must exceed sigma_max(D) = {np.linalg.norm(D, 2):.17g} (gamma^2 I - D^T D "
            f"positive definite), got gamma = {gamma:.17g}") from None


class Hamiltonian:
    """The Hamiltonian of ``(A, B, C, D)`` at a level ``gamma``, in low-rank form.

    ``(A, B, C, D)`` (shapes (n, n), (n, m), (p, n), (p, m)) is a stable continuous realisation,
    preferably balanced (:func:`balance`); ``gamma > sigma_max(D)`` (else ``ValueError``).

    Example::

        >>> import numpy as np
        >>> h = Hamiltonian(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]),
        ...                 np.zeros((1, 1)), 2.0)
        >>> np.sort(np.linalg.eigvals(h.dense()).real).round(4).tolist()   # +-sqrt(1 - 1/4)
        [-0.866, 0.866]
    """

    def __init__(
        self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float,
        tridiagonal: bool | None = None,
    ) -> None:
        n, m = B.shape
        has_d = bool(D.any())
        if has_d:
            p = C.shape[0]
            Rc = _level_cholesky(gamma * gamma * np.eye(m) - D.T @ D, D, gamma)
            Rinv_DtC = scipy.linalg.cho_solve((Rc, True), D.T @ C, check_finite=False)
            Bg = scipy.linalg.solve_triangular(Rc, B.T, lower=True, check_finite=False).T
            S = np.eye(p) + D @ scipy.linalg.cho_solve((Rc, True), D.T, check_finite=False)
            Cg = np.linalg.cholesky(S).T @ C
        else:
            Bg, Cg = B / gamma, C
        # symplectic scaling diag(a I, I / a): equal weight of the G and Q blocks
        nb, nc = math.sqrt(float(np.sum(Bg * Bg))), math.sqrt(float(np.sum(Cg * Cg)))
        if nb > 0.0 and nc > 0.0:
            a = math.sqrt(nc / nb)
            Bg, Cg = Bg * a, Cg / a
        self.n, self.A = n, A
        self._tridiagonal = tridiagonal
        # H = blockdiag(A, -A^T) + [[Lt], [Lb]] [Px x; Py y]:
        # top = A x + B (R^-1 D^T C x) + Bg (Bg^T y), bottom = -A^T y - Cg^T (Cg x) - (..)^T (B^T y)
        if has_d:
            self.Px = np.vstack((Rinv_DtC, Cg))
            self.Py = np.vstack((Bg.T, B.T))
            self.Lt = np.hstack((B, Bg))
            self.Lb = -np.hstack((Cg.T, Rinv_DtC.T))
        else:
            self.Px, self.Py, self.Lt, self.Lb = Cg, Bg.T, Bg, -Cg.T
        self._has_d = has_d
        self._m = m
        self._diagonals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._norm: float | None = None
        self._At: np.ndarray | None = None

    def _prepare_matvec(self) -> None:
        A, n = self.A, self.n
        if self._tridiagonal is None:
            self._tridiagonal = is_tridiagonal(A)
        if self._tridiagonal:
            d = np.diag(A)
            up = np.diag(A, 1) if n > 1 else np.zeros(0)
            lo = np.diag(A, -1) if n > 1 else np.zeros(0)
            self._diagonals = (
                np.concatenate((d, -d)),
                np.concatenate((up, [0.0], -lo)),
                np.concatenate((lo, [0.0], -up)),
            )
        else:
            self._At = np.ascontiguousarray(A.T)

    def dense(self) -> np.ndarray:
        """The 2n x 2n matrix."""
        n = self.n
        H = np.empty((2 * n, 2 * n))
        if self._has_d:
            m = self._m
            px = self.Px.shape[0]
            H[:n, :n] = self.A + self.Lt[:, :m] @ self.Px[:m]
            H[:n, n:] = self.Lt[:, m:] @ self.Py[:m]
            H[n:, :n] = self.Lb[:, : px - m] @ self.Px[m:]
            H[n:, n:] = self.Lb[:, px - m :] @ self.Py[m:] - self.A.T
        else:
            H[:n, :n] = self.A
            H[:n, n:] = self.Lt @ self.Py
            H[n:, :n] = self.Lb @ self.Px
            H[n:, n:] = -self.A.T
        return H

    def squared(self) -> np.ndarray:
        """The 2n x 2n matrix ``W = H^2``. Without ``D`` and with a tridiagonal ``A`` (a real modal
        form), from its blocks: with ``G = Bg Bg^T`` and ``Q = -Cg^T Cg``,
        ``W11 = A^2 + G Q``, ``W12 = A G - G A^T``, ``W21 = Q A - A^T Q``, ``W22 = W11^T``, where
        the products by ``A`` are three diagonals and the rest thin products (from 64 states on,
        where that halves the time of the dense product); otherwise the dense product."""
        if self._has_d or self.n < _BLOCK_SQUARE_MIN_STATES:
            H = self.dense()
            return H @ H
        if self._diagonals is None and self._At is None:
            self._prepare_matvec()
        if self._diagonals is None:
            H = self.dense()
            return H @ H
        n = self.n
        dd, up, lo = self._diagonals
        d, u, low = dd[:n], up[: n - 1], lo[: n - 1]

        def tri(M: np.ndarray, sup: np.ndarray, sub: np.ndarray) -> np.ndarray:
            out = d[:, None] * M
            out[:-1] += sup[:, None] * M[1:]
            out[1:] += sub[:, None] * M[:-1]
            return out

        Bg, Cg = self.Lt, self.Px
        X = tri(Bg, u, low)  # A Bg
        Y = tri(Cg.T, low, u).T  # Cg A = (A^T Cg^T)^T
        W = np.empty((2 * n, 2 * n))
        W11 = tri(self.A, u, low) - (Bg @ (Bg.T @ Cg.T)) @ Cg
        W[:n, :n] = W11
        W[:n, n:] = X @ Bg.T - Bg @ X.T
        W[n:, :n] = Y.T @ Cg - Cg.T @ Y
        W[n:, n:] = W11.T
        return W

    def norm_estimate(self) -> float:
        """An upper bound of ``||H||_2`` (Frobenius norms, cheap)."""
        if self._norm is None:
            thin = np.linalg.norm(self.Px) + np.linalg.norm(self.Py)
            self._norm = float(
                np.linalg.norm(self.A) + (np.linalg.norm(self.Lt) + np.linalg.norm(self.Lb)) * thin
            )
        return self._norm

    def matvec(self, w: np.ndarray) -> np.ndarray:
        """``H w`` for ``w`` (2n,)."""
        n = self.n
        x, y = w[:n], w[n:]
        if self._diagonals is None and self._At is None:
            self._prepare_matvec()
        if self._diagonals is not None:
            dd, up, lo = self._diagonals
            out = dd * w
            out[:-1] += up * w[1:]
            out[1:] += lo * w[:-1]
        else:
            out = np.empty(2 * n)
            out[:n] = self.A @ x
            out[n:] = self._At @ y
            out[n:] *= -1.0
        qx = self.Px @ x
        qy = self.Py @ y
        if self._has_d:
            m = self._m
            out[:n] += self.Lt @ np.concatenate((qx[:m], qy[:m]))
            out[n:] += self.Lb @ np.concatenate((qx[m:], qy[m:]))
        else:
            out[:n] += self.Lt @ qy
            out[n:] += self.Lb @ qx
        return out

    def squared_eigvals(self) -> np.ndarray:
        """Eigenvalues ``mu = lambda^2`` of ``H^2``, one copy of each, (n,): isotropic Arnoldi."""
        n = self.n
        Hk = np.zeros((n, n))
        w = _start_vector(2 * n)
        tiny = 1e3 * _EPS * self.norm_estimate() ** 2
        if n <= DENSE_SQUARE_MAX_STATES:
            self._arnoldi_cached(self.squared(), w, Hk, tiny)
        else:
            self._arnoldi_structured(w, Hk, tiny)
        return hessenberg_eigvals(Hk)

    def _arnoldi_cached(self, W: np.ndarray, w: np.ndarray, Hk: np.ndarray, tiny: float) -> None:
        """Isotropic Arnoldi with an explicit ``W`` and the basis small enough to stay in cache:
        rows 2k and 2k + 1 of ``U`` hold ``v_k`` and ``J v_k = [y_k; -x_k]`` (few numpy calls per
        step: at 100 states their overhead is as large as the arithmetic)."""
        n = self.n
        U = np.zeros((2 * n, 2 * n))
        coef = np.zeros((n, 2 * n))  # row k: the coefficients of W v_k on the rows of U
        dot = np.dot
        U[0] = w
        for k in range(n):
            r = 2 * k
            w = U[r]  # v_k, normalised into its row by the previous step
            Jw = U[r + 1]
            Jw[:n] = w[n:]
            np.negative(w[:n], out=Jw[n:])
            w = dot(W, w)
            Uk = U[: r + 2]
            # classical Gram-Schmidt against V and J V, twice ("twice is enough": Giraud, Langou
            # & Rozloznik 2005, "The loss of orthogonality in the Gram-Schmidt orthogonalization
            # process"; skipping the second pass when the first cancels little, even by a
            # criterion as loose as 1/4 of the vector, cost up to five digits of the eigenvalues
            # here); the rare breakdown is handled below
            c = dot(Uk, w)
            w -= dot(c, Uk)
            c2 = dot(Uk, w)
            w -= dot(c2, Uk)
            np.add(c, c2, out=coef[k, : r + 2])
            if k + 1 == n:
                break
            after = math.sqrt(float(dot(w, w)))
            if after > tiny:
                Hk[k + 1, k] = after
                np.divide(w, after, out=U[r + 2])
            else:
                # an invariant subspace: continue from a random vector of the complement
                w = np.random.default_rng((20011, k)).standard_normal(2 * n)
                for _ in range(2):
                    w -= dot(dot(Uk, w), Uk)
                np.divide(w, math.sqrt(dot(w, w)), out=U[r + 2])
        Hk += np.triu(coef[:, 0::2].T)

    def _arnoldi_structured(self, w: np.ndarray, Hk: np.ndarray, tiny: float) -> None:
        """Isotropic Arnoldi with two structured products by ``H`` per step and the basis read
        twice per Gram-Schmidt pass (for large n, where memory traffic dominates)."""
        n = self.n
        V = np.empty((n, 2 * n))
        M = np.empty((2, 2 * n))
        for k in range(n):
            V[k] = w
            w = self.matvec(self.matvec(w))
            Vk = V[: k + 1]
            before = math.sqrt(w @ w)
            # classical Gram-Schmidt against V and J V (J v = [y; -x]), repeated while it cancels
            for _ in range(3):
                M[0] = w
                M[1, :n] = -w[n:]
                M[1, n:] = w[:n]
                c = M @ Vk.T
                r = c @ Vk
                w -= r[0]
                w[:n] -= r[1, n:]
                w[n:] += r[1, :n]
                Hk[: k + 1, k] += c[0]
                after = math.sqrt(w @ w)
                if after > 0.5 * before:
                    break
                before = after
            if k + 1 == n:
                return
            if after > tiny:
                Hk[k + 1, k] = after
                w /= after
            else:
                w = self._complement_vector(Vk, np.random.default_rng((20011, k)))


    def _complement_vector(self, Vk: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A random unit vector orthogonal to the rows of ``Vk`` and to their images under J."""
        n = self.n
        w = rng.standard_normal(2 * n)
        for _ in range(2):
            w -= (Vk @ w) @ Vk
            r = (Vk @ np.concatenate((-w[n:], w[:n]))) @ Vk
            w[:n] -= r[n:]
            w[n:] += r[:n]
        return w / math.sqrt(w @ w)


def dense_hamiltonian(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float
) -> np.ndarray:
    """The 2n x 2n Hamiltonian at level ``gamma`` assembled directly (numpy only: small n).

    Example::

        >>> import numpy as np
        >>> H = dense_hamiltonian(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]),
        ...                       np.zeros((1, 1)), 2.0)
        >>> np.sort(np.linalg.eigvals(H).real).round(4).tolist()   # +-sqrt(1 - 1/4)
        [-0.866, 0.866]
    """
    n = A.shape[0]
    H = np.empty((2 * n, 2 * n))
    if D.any():
        R = gamma * gamma * np.eye(D.shape[1]) - D.T @ D
        _level_cholesky(R, D, gamma)  # the check (numpy's inv is the cheaper inverse here)
        Rinv = np.linalg.inv(R)
        BR = B @ Rinv
        F = A + BR @ (D.T @ C)
        H[:n, :n] = F
        H[:n, n:] = BR @ B.T
        H[n:, :n] = -(C.T @ (np.eye(D.shape[0]) + D @ Rinv @ D.T) @ C)
        H[n:, n:] = -F.T
    else:
        H[:n, :n] = A
        H[:n, n:] = (B / (gamma * gamma)) @ B.T
        H[n:, :n] = -(C.T @ C)
        H[n:, n:] = -A.T
    return H


def imaginary_axis_frequencies(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float,
    min_pole_magnitude: float, rtol: float = 1e-6, method: str = "auto",
) -> np.ndarray:
    """Frequencies ``w >= 0`` (sorted) of the Hamiltonian's eigenvalues on or near the imaginary
    axis at level ``gamma``: every ``w`` where ``gamma`` is a singular value of ``G(j w)`` is
    among them, plus possibly spurious ones (the caller evaluates ``sigma_max`` there).

    ``(A, B, C, D)``: a stable, balanced continuous realisation with ``gamma > sigma_max(D)``
    (else ``ValueError``);
    ``min_pole_magnitude`` the smallest ``|eig(A)|`` (decides whether the squared route is accurate
    enough); ``rtol`` the relative distance to the axis below which an eigenvalue is flagged;
    ``method`` ``"dense"``, ``"squared"`` or ``"auto"``.
    """
    if method not in ("auto", "dense", "squared"):
        raise ValueError(f"method must be 'auto', 'dense' or 'squared', got {method!r}")
    n = A.shape[0]
    if method == "dense" or (method == "auto" and n < ARNOLDI_MIN_STATES):
        lam = np.linalg.eigvals(dense_hamiltonian(A, B, C, D, gamma))
        mag = np.abs(lam)
        near = np.abs(lam.real) <= rtol * mag + 1e3 * _EPS * float(mag.max())
        return np.unique(np.abs(lam.imag[near]))
    ham = Hamiltonian(A, B, C, D, gamma)
    hnorm = ham.norm_estimate()
    spread = hnorm / max(min_pole_magnitude, 1e-300)
    if method == "squared" or spread <= ARNOLDI_MAX_SPREAD:
        mu = ham.squared_eigvals()
        # lambda = sqrt(mu): Re(lambda) = Im(mu) / (2 w); errors in mu are ~ eps ||H||^2
        err = 1e4 * _EPS * hnorm * hnorm
        near = (mu.real <= err) & (np.abs(mu.imag) <= 2.0 * rtol * np.abs(mu) + err)
        return np.unique(np.sqrt(np.maximum(-mu.real[near], 0.0)))
    lam = np.linalg.eigvals(ham.dense())
    near = np.abs(lam.real) <= rtol * np.abs(lam) + 1e3 * _EPS * hnorm
    return np.unique(np.abs(lam.imag[near]))
