"""Poly-reference least-squares complex frequency-domain estimator (pLSCF, "PolyMAX").

Peeters, Van der Auweraer, Guillaume and Leuridan (2004), "The PolyMAX frequency-domain method: a
new standard for modal parameter estimation?", Shock and Vibration 11; Guillaume, Verboven,
Vanlanduit, Van der Auweraer and Peeters (2003), "A poly-reference implementation of the
least-squares complex frequency-domain estimator", IMAC XXI.

The FRF matrix (outputs x inputs) is modelled as a right matrix-fraction ``H = B(z) A(z)^-1`` in
the z-domain, ``z = exp(j w dt)`` with ``dt = 1 / (2 f_max)`` (the band mapped onto the upper half
of the unit circle), real matrix coefficients, ``A(z) = sum_r z^r alpha_r`` (inputs x inputs),
one numerator row ``B_o(z) = sum_r z^r beta_or`` per output. The equation error
``W_o(w) (B_o - H_o A)`` is linear in the coefficients; the numerator coefficients are eliminated
from the normal equations output by output, which leaves the reduced normal matrix
``M = 2 sum_o (T_o - S_o^T R_o^-1 S_o)`` for the denominator alone. R, S, T are block-Toeplitz
(they depend on ``s - r`` only), so they are built once at the highest order from ``2 n + 1``
lags and every lower order uses their leading blocks. With ``alpha_n = I`` the least-squares
denominator follows, and the poles ``z_k`` and participation factors ``l_k`` are the eigenvalues
and the last block of the eigenvectors of the companion matrix; continuous poles are
``log(z_k) / dt``. The z-domain model is not the s-domain one: a continuous system needs a few
orders more than its number of modes (over-modelling), which the stabilisation diagram shows.

Example:
    >>> from labrig.ident import modal_statespace
    >>> import control
    >>> sys = modal_statespace([10.0, 25.0], [0.02, 0.01], [[1.0, 0.5], [0.3, -1.0]],
    ...                        [[1.0, 0.2], [0.4, 1.0]])
    >>> f = np.linspace(2.0, 40.0, 400)
    >>> h = control.frequency_response(sys, 2 * np.pi * f).complex
    >>> poles = plscf(f, h, orders=[8]).poles[0]
    >>> wn = np.abs(poles) / (2 * np.pi)
    >>> zeta = -poles.real / np.abs(poles)
    >>> keep = (poles.imag > 0) & (zeta > 0.001) & (zeta < 0.1) & (wn < 40)
    >>> sorted(zip(wn[keep].round(4).tolist(), zeta[keep].round(4).tolist()))
    [(10.0, 0.02), (25.0, 0.01)]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["LscfPoles", "plscf"]


@dataclass(frozen=True)
class LscfPoles:
    """The poles of pLSCF at each model order (the raw material of a stabilisation diagram).

    Attributes
    ----------
    orders : tuple of int
        Polynomial orders n; order n has ``n * n_inputs`` poles.
    poles : list of numpy.ndarray
        Per order, the continuous poles (rad/s), all of them (both half planes, unstable too).
    participation : list of numpy.ndarray
        Per order, (n_inputs, n_poles) complex participation factors (the left null vectors of
        the denominator at each pole).
    dt : float
        The z-domain's sampling time ``1 / (2 f_max)`` (s).
    band_hz : (float, float)
        Lowest and highest frequency used.
    """

    orders: tuple[int, ...]
    poles: list[np.ndarray]
    participation: list[np.ndarray]
    dt: float
    band_hz: tuple[float, float]


def _lag_sums(omega_dt: np.ndarray, g: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """``Re sum_f g[f, ...] exp(j omega_dt[f] d)`` for every lag d: (n_lags, ...)."""
    e = np.exp(1j * np.outer(lags, omega_dt))            # (n_lags, n_f)
    return np.real(e @ g.reshape(g.shape[0], -1)).reshape((lags.size,) + g.shape[1:])


def plscf(
    frequencies_hz: ArrayLike,
    frf: ArrayLike,
    *,
    orders: Sequence[int] = tuple(range(1, 21)),
    weights: ArrayLike | None = None,
) -> LscfPoles:
    """Poles and participation factors of pLSCF at each model order (module docstring).

    Parameters
    ----------
    frequencies_hz : array_like
        (n_f,) frequencies of the FRF lines (Hz), ascending, all in the band to be fitted.
    frf : array_like
        (n_outputs, n_inputs, n_f) complex FRF matrix (python-control's layout).
    orders : sequence of int
        Polynomial orders to solve (each >= 1); the work is dominated by the highest.
    weights : array_like, optional
        (n_outputs, n_f) positive weights ``W_o(f)`` of the equation error, e.g. one over the
        FRF's standard deviation; default 1.

    Returns
    -------
    LscfPoles

    Raises
    ------
    ValueError
        For inconsistent shapes, non-positive orders, or too few lines for the highest order.

    Examples
    --------
    >>> f = np.linspace(1.0, 20.0, 200)
    >>> s = 2j * np.pi * f
    >>> p = -0.5 + 2j * np.pi * 8.0
    >>> h = (1.0 / (s - p) + 1.0 / (s - np.conj(p)))[None, None, :]
    >>> res = plscf(f, h, orders=[2, 10])      # a z-domain model needs some over-modelling
    >>> [complex(np.round(z[np.argmin(np.abs(z - p))], 3)) for z in res.poles]
    [(-0.7+50.386j), (-0.5+50.265j)]
    """
    f = np.asarray(frequencies_hz, dtype=float).ravel()
    h = np.asarray(frf, dtype=complex)
    if h.ndim != 3 or h.shape[2] != f.size:
        raise ValueError(f"frf must be (n_outputs, n_inputs, n_f={f.size}), got {h.shape}")
    if f.size < 2 or np.any(np.diff(f) <= 0) or f[0] < 0:
        raise ValueError("frequencies_hz must be non-negative and strictly ascending")
    ords = sorted({int(n) for n in orders})
    if not ords or ords[0] < 1:
        raise ValueError(f"orders must be integers >= 1, got {list(orders)}")
    n_o, n_i, n_f = h.shape
    n = ords[-1]
    if n_f * n_o < (n + 1) * (1 + n_i):
        raise ValueError(f"{n_f} lines are too few for order {n} with {n_i} inputs")
    if weights is None:
        w2 = np.ones((n_o, n_f))
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (n_o, n_f) or np.any(~np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"weights must be positive, finite, shape {(n_o, n_f)}, got "
                             f"{w.shape}")
        w2 = w**2
    dt = 1.0 / (2.0 * f[-1])
    omega_dt = 2 * np.pi * f * dt
    lags = np.arange(-n, n + 1)
    # r_o(d) = Re sum w^2 e^{j w dt d};  s_oi(d) = -Re sum w^2 H_oi e^{...};
    # t_ij(d) = Re sum_f e^{...} sum_o w^2 conj(H_oi) H_oj
    r_lag = _lag_sums(omega_dt, w2.T, lags)                               # (lags, o)
    s_lag = -_lag_sums(omega_dt, np.transpose(w2[:, None, :] * h, (2, 0, 1)), lags)  # (lags,o,i)
    hw = np.transpose(h * np.sqrt(w2)[:, None, :], (2, 0, 1))            # (f, o, i)
    q = np.conj(np.swapaxes(hw, 1, 2)) @ hw                               # (f, i, j)
    t_lag = _lag_sums(omega_dt, q, lags)                                  # (lags, i, j)
    full = n + 1
    idx = np.arange(full)
    d = idx[None, :] - idx[:, None] + n                                    # s - r, shifted
    R = np.transpose(r_lag[d], (2, 0, 1))                                  # (o, r, s)
    S = np.transpose(s_lag[d], (2, 0, 1, 3)).reshape(n_o, full, full * n_i)  # (o, r, (s,i))
    T = np.transpose(t_lag[d], (0, 2, 1, 3)).reshape(full * n_i, full * n_i)  # ((r,i),(s,j))
    poles, parts = [], []
    for order in ords:
        m = order + 1
        Rn = R[:, :m, :m]
        Sn = S[:, :m, : m * n_i]
        Tn = T[: m * n_i, : m * n_i]
        L = np.linalg.cholesky(Rn)                                         # (o, m, m)
        Z = np.linalg.solve(L, Sn)                                         # L^-1 S_o
        Zr = Z.reshape(n_o * m, m * n_i)
        M = Tn - Zr.T @ Zr
        k = order * n_i
        alpha = np.linalg.solve(M[:k, :k], -M[:k, k:])                     # (order n_i, n_i)
        comp = np.zeros((k, k))
        # top block row: -alpha_{n-1}^T ... -alpha_0^T; identity below
        blocks = alpha.reshape(order, n_i, n_i)
        comp[:n_i] = -np.concatenate([blocks[r].T for r in range(order - 1, -1, -1)], axis=1)
        if order > 1:
            comp[n_i:, : k - n_i] = np.eye(k - n_i)
        z, vec = np.linalg.eig(comp)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log(z.astype(complex)) / dt
        poles.append(lam)
        parts.append(vec[k - n_i:])
    return LscfPoles(tuple(ords), poles, parts, dt, (float(f[0]), float(f[-1])))
