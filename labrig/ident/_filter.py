"""Fast filtering by a discrete state equation through its eigen-decomposition.

``x(k+1) = F x(k) + f(k)`` is diagonalised, ``F = W diag(lam) W^-1``; each complex mode is then a
first-order recursion run by ``scipy.signal.lfilter`` (compiled), and only one eigenvalue of each
conjugate pair is filtered. This gives simulations and the sensitivities needed by the subspace
regression and by PEM in O(n_samples * n_states) per signal, with no Python loop over samples.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg, signal


class ModalFilter:
    """State equation ``x(k+1) = F x(k) + f(k)`` observed through ``C`` (ny x nx).

    Examples
    --------
    >>> mf = ModalFilter(np.array([[0.5]]), np.array([[1.0]]))
    >>> mf.states(np.ones((3, 1)), np.zeros(1))[:, 0].tolist()
    [0.0, 1.0, 1.5]
    """

    def __init__(self, F: np.ndarray, C: np.ndarray,
                 blocks: list[tuple[int, int]] | None = None):
        """``blocks``: (first state, size) of the diagonal blocks when F is block diagonal; each is
        then decomposed on its own, so that every mode touches only its block's states."""
        F = np.asarray(F, dtype=float)
        nx = F.shape[0]
        if blocks is None:
            lam, W = np.linalg.eig(F)
            winv = None
            owner = np.full(nx, -1)
        else:
            lam = np.empty(nx, dtype=complex)
            W = np.zeros((nx, nx), dtype=complex)
            winv = np.zeros((nx, nx), dtype=complex)
            owner = np.empty(nx, dtype=int)
            for b, (start, size) in enumerate(blocks):
                sl = slice(start, start + size)
                lb, wb = np.linalg.eig(F[sl, sl])
                lam[sl], W[sl, sl], winv[sl, sl] = lb, wb, np.linalg.inv(wb)
                owner[sl] = b
        if not np.all(np.isfinite(lam)):
            raise np.linalg.LinAlgError("the state matrix has non-finite eigenvalues")
        cond = np.linalg.cond(W)
        if not np.isfinite(cond) or cond > 1e10:
            raise np.linalg.LinAlgError(f"the state matrix is close to defective (cond {cond:.2g})")
        if winv is None:
            winv = np.linalg.inv(W)
        keep = lam.imag >= 0
        factor = np.where(lam[keep].imag > 0, 2.0, 1.0)
        self.lam = lam[keep]
        self.right = W[:, keep] * factor  # nx x nk: x = Re(right @ z)
        self.left = winv[keep]  # nk x nx: z = left @ x
        self.c_right = np.asarray(C, dtype=float) @ self.right  # ny x nk
        self.owner = owner[keep]  # block of each kept mode (-1: dense)
        self.blocks = blocks

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.lam))) if self.lam.size else 0.0

    def _filter_modes(self, g: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """z_l(k) = lam_l^k z0_l + sum_{i<k} lam_l^(k-1-i) g_l(i) for an (N, nk) complex forcing g
        (the initial value enters as the filter's initial condition)."""
        z = np.empty(g.shape, dtype=complex)
        for idx, lam in enumerate(self.lam):
            z[:, idx] = signal.lfilter([0.0, 1.0], [1.0, -lam], g[:, idx], zi=z0[idx:idx + 1])[0]
        return z

    def _real_modes(self, s: np.ndarray, modes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(real, imaginary) parts, each (N, len(modes)), of ``sum_{i<k} lam^(k-1-i) s(i)`` for a
        real signal ``s`` and each mode: ``q / (1 - lam q) = q (1 - conj(lam) q) / |1 - lam q|^2``,
        one real second-order recursion ``w`` per pair, then ``Re = w - Re(lam) w(k-1)`` and
        ``Im = Im(lam) w(k-1)``: real arithmetic only, no complex copy of the signal."""
        n = s.shape[0]
        re = np.zeros((modes.size, n))
        im = np.zeros((modes.size, n))
        s = np.ascontiguousarray(s, dtype=float)
        for row, mode in enumerate(modes):
            lam = self.lam[mode]
            if lam.imag == 0.0:
                re[row] = signal.lfilter([0.0, 1.0], [1.0, -lam.real], s)
                continue
            w = signal.lfilter([0.0, 1.0], [1.0, -2.0 * lam.real, abs(lam) ** 2], s)
            re[row] = w
            re[row, 1:] -= lam.real * w[:-1]
            im[row, 1:] = lam.imag * w[:-1]
        return re.T, im.T

    def states(self, forcing: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """(N, nx) real states for an (N, nx) forcing f and initial state x0."""
        g = forcing @ self.left.T
        z = self._filter_modes(g, self.left @ np.asarray(x0, dtype=float))
        return z.real @ self.right.real.T - z.imag @ self.right.imag.T

    def responses(self, s: np.ndarray, block: int | None = None) -> np.ndarray:
        """(ny, N, nx): output ``C x`` for ``x(k+1) = F x(k) + e_m s(k)``, x(0) = 0, per m.

        With ``block`` (block-diagonal F only), just the states of that block: (ny, N, size).
        """
        if block is None:
            modes = np.arange(self.lam.size)
            cols = slice(None)
        else:
            modes = np.flatnonzero(self.owner == block)
            start, size = self.blocks[block]
            cols = slice(start, start + size)
        return self._project(self._real_modes(s, modes), modes, cols)

    def filtered(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(real, imaginary) parts, each (N, nk), of ``sum_{i<k} lam_l^(k-1-i) s(i)`` for every
        kept mode l."""
        return self._real_modes(s, np.arange(self.lam.size))

    def forced_responses(self, phi: tuple[np.ndarray, np.ndarray], V: np.ndarray) -> np.ndarray:
        """(ny, N, q): output ``C x`` for ``x(k+1) = F x(k) + V[:, i] s(k)``, x(0) = 0, per column
        i of the (nx, q) ``V``, where ``phi = self.filtered(s)``."""
        w = self.left @ V  # (nk, q)
        ny = self.c_right.shape[0]
        pr, pi = phi
        out = np.empty((ny, pr.shape[0], V.shape[1]))
        for o in range(ny):
            m = self.c_right[o][:, None] * w
            out[o] = pr @ m.real - pi @ m.imag
        return out

    def initial_responses(self, n: int) -> np.ndarray:
        """(ny, N, nx): output ``C F^k e_m``, the free response from x(0) = e_m."""
        powers = self._filter_modes(np.zeros((n, self.lam.size), dtype=complex),
                                    np.ones(self.lam.size, dtype=complex))
        return self._project((powers.real, powers.imag), np.arange(self.lam.size), slice(None))

    def _project(self, phi: tuple[np.ndarray, np.ndarray], modes: np.ndarray,
                 cols: slice) -> np.ndarray:
        ny = self.c_right.shape[0]
        left = self.left[modes][:, cols]
        pr, pi = phi
        out = np.empty((ny, pr.shape[0], left.shape[1]))
        for o in range(ny):
            m = self.c_right[o, modes][:, None] * left
            out[o] = pr @ m.real - pi @ m.imag
        return out


def simulate(A, B, C, D, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
    """(N, ny) output of ``x+ = A x + B u, y = C x + D u`` for (N, nu) inputs ``u``.

    Examples
    --------
    >>> simulate(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1)),
    ...          np.ones((3, 1)))[:, 0].tolist()
    [0.0, 1.0, 1.5]
    """
    A = np.atleast_2d(A)
    x0 = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
    if A.shape[0] == 0:
        return u @ np.asarray(D).T
    x = ModalFilter(A, C).states(u @ np.asarray(B).T, x0)
    return x @ np.asarray(C).T + u @ np.asarray(D).T


def regress_bdx0(A, C, u: np.ndarray, y: np.ndarray, *, feedthrough: bool = True,
                 estimate_x0: bool = True):
    """Least-squares B, D and x0 for fixed A, C: minimises the simulation error of ``y``.

    The output is linear in (B, D, x0) given (A, C), so this is one linear least-squares problem;
    its regressors are filtered inputs (Verhaegen & Verdult, 2007, "Filtering and System
    Identification", section 9.2.4). Returns (B (nx x nu), D (ny x nu), x0 (nx,)).
    """
    n, nu = u.shape
    ny = y.shape[1]
    nx = A.shape[0]
    mf = ModalFilter(A, C)
    cols = []
    for j in range(nu):
        cols.append(mf.responses(u[:, j]))  # (ny, N, nx) for B[:, j]
    blocks = [np.concatenate(cols, axis=2)]  # (ny, N, nx*nu), column index j*nx + m
    if feedthrough:
        dcols = np.zeros((ny, n, ny * nu))
        for o in range(ny):
            dcols[o][:, o * nu:(o + 1) * nu] = u
        blocks.append(dcols)
    if estimate_x0:
        blocks.append(mf.initial_responses(n))
    phi = np.concatenate(blocks, axis=2)
    theta = linalg.lstsq(phi.transpose(1, 0, 2).reshape(n * ny, -1), y.reshape(-1),
                         lapack_driver="gelsy", check_finite=False)[0]
    B = theta[: nx * nu].reshape(nu, nx).T
    pos = nx * nu
    D = np.zeros((ny, nu))
    if feedthrough:
        D = theta[pos: pos + ny * nu].reshape(ny, nu)
        pos += ny * nu
    x0 = theta[pos: pos + nx] if estimate_x0 else np.zeros(nx)
    return B, D, x0
