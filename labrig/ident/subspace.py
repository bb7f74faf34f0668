"""Subspace identification of combined deterministic-stochastic state-space models.

The MOESP / N4SID / CVA family in the unifying framework of Van Overschee & De Moor (1996),
"Subspace Identification for Linear Systems", with the LQ implementation of past-output MOESP by
Verhaegen (1994), "Identification of the deterministic part of MIMO state space models given in
innovations form from input-output data" (Automatica 30(1)).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import control
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import linalg

from labrig.ident._filter import ModalFilter, regress_bdx0, simulate
from labrig.ident.data import IdData

__all__ = ["SubspaceResult", "add_innovations_gain", "choose_order", "n4sid"]


@dataclass(frozen=True)
class SubspaceResult:
    """Result of :func:`n4sid`.

    Attributes
    ----------
    sys
        discrete ``control.StateSpace`` (dt = data.dt) with the data's channel names.
    K
        (nx, ny) Kalman gain of the innovations form ``x+ = A x + B u + K e``.
    x0
        (nx,) initial state that best explains the estimation data.
    singular_values
        all singular values of the weighted projection, for the order choice.
    nx
        model order used.
    horizon
        (past, future) block rows of the Hankel matrices.
    weighting
        ``"moesp"``, ``"n4sid"`` or ``"cva"``.
    """

    sys: control.StateSpace
    K: np.ndarray
    x0: np.ndarray
    singular_values: np.ndarray
    nx: int
    horizon: tuple[int, int]
    weighting: str


def _block_rows(a: np.ndarray, start: int, rows: int, cols: int) -> np.ndarray:
    """(cols, rows * k) matrix whose column block i is a[start + i : start + i + cols]."""
    win = sliding_window_view(a[start: start + rows + cols - 1], rows, axis=0)  # (cols, k, rows)
    return win.transpose(0, 2, 1).reshape(cols, rows * a.shape[1])


def _scales(a: np.ndarray) -> np.ndarray:
    s = a.std(axis=0)
    return np.where(s > 0, s, 1.0)


def choose_order(singular_values: np.ndarray, max_order: int) -> int:
    """Order at the largest drop of ``log(s_n / s_(n+1))`` for n = 1..max_order.

    Examples
    --------
    >>> choose_order(np.array([10.0, 9.0, 1e-3, 1e-4]), 3)
    2
    """
    s = np.maximum(np.asarray(singular_values, dtype=float), 1e-300)
    top = min(max_order, s.size - 1)
    gaps = np.log(s[:top]) - np.log(s[1: top + 1])
    return int(np.argmax(gaps)) + 1


def n4sid(
    data: IdData,
    nx: int | None = None,
    *,
    horizon: int | tuple[int, int] | None = None,
    weighting: str = "moesp",
    feedthrough: bool = True,
    estimate_x0: bool = True,
    decimation: int = 1,
    max_order: int = 30,
    stable: bool = True,
    innovations: bool = True,
    fit_samples: int | None = None,
) -> SubspaceResult:
    """Subspace estimate of ``x+ = A x + B u + K e, y = C x + D u + e`` from ``data``.

    Block Hankel matrices of past inputs/outputs ``Wp`` and future inputs ``Uf`` / outputs ``Yf``
    are reduced by one LQ factorisation of ``[Uf; Wp; Yf]``. The column space of the extended
    observability matrix comes from the SVD of the weighted projection:
    ``"moesp"``: ``L32`` (PO-MOESP, Verhaegen 1994); ``"n4sid"``: the oblique projection
    ``Yf /_Uf Wp`` (Van Overschee & De Moor 1994); ``"cva"``: ``L32`` weighted on the left by the
    inverse square root of the future-output covariance (Larimore 1990). ``A`` and ``C`` follow
    from its shift invariance; ``B``, ``D`` and ``x0`` from linear least squares on the simulation
    error; ``K`` by the two-stage regression of Hannan & Rissanen on the simulation error. Data
    are scaled to unit variance per channel internally.

    Sampling much faster than the slowest mode puts its poles near ``z = 1``, where a short
    horizon cannot tell them apart from noise. ``decimation = q > 1`` estimates ``A`` and ``C``
    from the data low-pass filtered and decimated by ``q`` (:meth:`IdData.decimate`), maps the
    poles back with the principal ``q``-th matrix root, and then fits ``B``, ``D``, ``x0`` and ``K``
    at the full rate. Modes above 0.8 of the decimated Nyquist frequency are lost.

    Parameters
    ----------
    data
        estimation record.
    nx
        model order; ``None`` picks it at the largest gap of the singular values.
    horizon
        block rows (past, future), or one number for both; default
        ``max(10, 2 * ceil(nx / ny) + 2)``.
    weighting
        ``"moesp"``, ``"n4sid"`` or ``"cva"``.
    feedthrough
        estimate ``D`` (else ``D = 0``).
    estimate_x0
        estimate the initial state (else ``x0 = 0``).
    decimation
        integer factor applied for the estimation of ``A`` and ``C``.
    max_order
        largest order considered when ``nx`` is ``None``.
    stable
        reflect poles outside the unit circle to ``1 / conj(z)`` (same frequency).
    innovations
        estimate ``K`` (else ``K = 0``; see :func:`add_innovations_gain`).
    fit_samples
        fit ``B``, ``D``, ``x0`` on the first ``fit_samples`` samples only (all by
        default); ``A`` and ``C`` always use all of them.

    Returns
    -------
    SubspaceResult
        A :class:`SubspaceResult`; ``result.singular_values`` shows the order.

    Examples
    --------
    >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    >>> u = np.random.default_rng(0).normal(size=(2000, 1))
    >>> data = IdData(u, control.forced_response(sys, U=u.T).outputs, 1.0)
    >>> est = n4sid(data, 2)
    >>> np.abs(np.linalg.eigvals(est.sys.A)).round(3).tolist()
    [0.949, 0.949]
    """
    if not isinstance(data, IdData):
        raise TypeError(f"data must be an IdData, got {type(data).__name__}")
    if weighting not in ("moesp", "n4sid", "cva"):
        raise ValueError(f"weighting must be 'moesp', 'n4sid' or 'cva', got {weighting!r}")
    if isinstance(decimation, bool) or not isinstance(decimation, (int, np.integer)) \
            or decimation < 1:
        raise ValueError(f"decimation must be an integer >= 1, got {decimation!r}")
    ny = data.n_outputs
    if nx is not None and (isinstance(nx, bool) or not isinstance(nx, (int, np.integer)) or nx < 1):
        raise ValueError(f"nx must be a positive integer or None, got {nx!r}")
    if horizon is None:
        ref = nx if nx is not None else max_order
        p = f = max(10, 2 * int(np.ceil(ref / ny)) + 2)
    elif isinstance(horizon, (int, np.integer)):
        p = f = int(horizon)
    else:
        p, f = (int(h) for h in horizon)
    if min(p, f) < 1:
        raise ValueError(f"horizon must be positive, got {horizon!r}")
    if nx is not None and nx > f * ny:
        raise ValueError(f"nx = {nx} exceeds future horizon * outputs = {f * ny}; raise horizon")

    su, sy = _scales(data.u), _scales(data.y)
    u, y = data.u / su, data.y / sy
    if decimation > 1:
        slow = IdData(u, y, data.dt).decimate(int(decimation))
        A, C, s, nx = _observability(slow.u, slow.y, p, f, nx, weighting, max_order)
        A = _matrix_root(A, int(decimation))
    else:
        A, C, s, nx = _observability(u, y, p, f, nx, weighting, max_order)
    if stable:
        A = _reflect_unstable(A)
    m = data.n_samples if fit_samples is None else max(1, min(int(fit_samples), data.n_samples))
    B, D, x0 = regress_bdx0(A, C, u[:m], y[:m], feedthrough=feedthrough, estimate_x0=estimate_x0)
    sys = control.ss(A, B / su[None, :], C * sy[:, None], D * sy[:, None] / su[None, :], data.dt,
                     inputs=list(data.input_names), outputs=list(data.output_names))
    result = SubspaceResult(sys, np.zeros((nx, ny)), x0, s, int(nx), (p, f), weighting)
    return add_innovations_gain(result, data) if innovations else result


def add_innovations_gain(result: SubspaceResult, data: IdData) -> SubspaceResult:
    """``result`` with its innovations gain ``K`` estimated on ``data`` for its (A, B, C, D, x0).

    Examples
    --------
    >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    >>> u = np.random.default_rng(0).normal(size=(2000, 1))
    >>> data = IdData(u, control.forced_response(sys, U=u.T).outputs, 1.0)
    >>> add_innovations_gain(n4sid(data, 2, innovations=False), data).K.shape
    (2, 1)
    """
    su, sy = _scales(data.u), _scales(data.y)
    A = np.asarray(result.sys.A)
    B = np.asarray(result.sys.B) * su[None, :]
    C = np.asarray(result.sys.C) / sy[:, None]
    D = np.asarray(result.sys.D) * su[None, :] / sy[:, None]
    K = _innovations_gain(A, B, C, D, result.x0, data.u / su, data.y / sy,
                          ar_order=2 * result.horizon[0])
    return dataclasses.replace(result, K=K / sy[None, :])


def _reflect_unstable(A: np.ndarray) -> np.ndarray:
    """A with every eigenvalue z, |z| > 1, replaced by 1 / conj(z) (and |z| = 1 pulled inside)."""
    lam, V = np.linalg.eig(A)
    mag = np.abs(lam)
    if np.all(mag < 1.0):
        return A
    fixed = np.where(mag > 1.0, lam / np.maximum(mag, 1e-300) ** 2, lam)
    fixed = np.where(np.abs(fixed) >= 1.0, fixed * (1.0 - 1e-6), fixed)
    return np.real(V @ np.diag(fixed) @ np.linalg.inv(V))


def _lower_factor(h: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L L^T = h^T h / n (the R factor of the LQ factorisation).

    Cholesky of the Gram matrix (one BLAS product, fast for tall data). Band-limited data (e.g.
    after decimation) make the Gram matrix numerically singular; a ridge of 1e-12 .. 1e-8 of its
    mean diagonal is then added, a perturbation far below the noise of any measured record; the QR
    factorisation of ``h`` is the last resort.
    """
    n = h.shape[0]
    gram = h.T @ h / n
    scale = float(np.mean(np.diag(gram)))
    for ridge in (0.0, 1e-12, 1e-10, 1e-8):
        try:
            return linalg.cholesky(gram + ridge * scale * np.eye(gram.shape[0]), lower=True,
                                   check_finite=False)
        except linalg.LinAlgError:
            continue
    r = linalg.qr(h, mode="r", check_finite=False)[0]
    return r.T / np.sqrt(n)


def _observability(u, y, p, f, nx, weighting, max_order):
    """A, C, singular values and order from scaled data."""
    nu, ny = u.shape[1], y.shape[1]
    j = u.shape[0] - p - f + 1
    rows = (p + f) * (nu + ny)
    if j < 2 * rows:
        raise ValueError(f"data has {u.shape[0]} samples; horizon ({p}, {f}) needs at least "
                         f"{2 * rows + p + f - 1}")
    uf = _block_rows(u, p, f, j)
    wp = np.concatenate([_block_rows(u, 0, p, j), _block_rows(y, 0, p, j)], axis=1)
    yf = _block_rows(y, p, f, j)
    L = _lower_factor(np.concatenate([uf, wp, yf], axis=1))
    a, b = f * nu, f * nu + p * (nu + ny)
    l21, l22 = L[a:b, :a], L[a:b, a:b]
    l32, l33 = L[b:, a:b], L[b:, b:]
    theta = linalg.lstsq(l22.T, l32.T, check_finite=False)[0].T  # L32 L22^-1
    w1_inv = None
    if weighting == "moesp":
        m = l32
    elif weighting == "n4sid":
        m = np.concatenate([theta @ l21, l32], axis=1)
    else:
        cov = l32 @ l32.T + l33 @ l33.T
        ev, evec = linalg.eigh(cov)
        ev = np.maximum(ev, ev.max() * 1e-12)
        m = (evec / np.sqrt(ev)) @ evec.T @ l32
        w1_inv = (evec * np.sqrt(ev)) @ evec.T
    uu, s, _ = linalg.svd(m, full_matrices=False, check_finite=False)
    if nx is None:
        nx = choose_order(s, min(max_order, f * ny - 1))
    gamma = uu[:, :nx] * np.sqrt(s[:nx])
    if w1_inv is not None:
        gamma = w1_inv @ gamma
    C = gamma[:ny]
    A = linalg.lstsq(gamma[:-ny], gamma[ny:], check_finite=False)[0]
    return A, C, s, int(nx)


def _matrix_root(A: np.ndarray, q: int) -> np.ndarray:
    """Principal q-th root of A through its eigenvalues (a negative real pole maps to |z|^(1/q))."""
    lam, V = np.linalg.eig(A)
    real_neg = (np.abs(lam.imag) <= 1e-12 * np.maximum(1.0, np.abs(lam))) & (lam.real < 0)
    root = np.where(real_neg, np.abs(lam) ** (1.0 / q), lam.astype(complex) ** (1.0 / q))
    return np.real(V @ np.diag(root) @ np.linalg.inv(V))


def _innovations_gain(A, B, C, D, x0, u, y, ar_order: int) -> np.ndarray:
    """Innovations gain K for fixed (A, B, C, D) by the two-stage method of Hannan & Rissanen
    (1982), "Recursive estimation of mixed autoregressive-moving average order": a long vector AR
    model of the simulation error ``v = y - y_sim`` estimates the innovations ``e``; then
    ``v = C (qI - A)^-1 K e + e`` is linear in K. K is halved until ``A - K C`` is stable."""
    n, ny = y.shape
    nx = A.shape[0]
    v = y - simulate(A, B, C, D, u, x0)
    na = int(ar_order)
    if n < 4 * na * ny + 10:
        return np.zeros((nx, ny))
    lagged = np.concatenate([v[na - k - 1: n - k - 1] for k in range(na)], axis=1)
    coef = linalg.lstsq(lagged, v[na:], check_finite=False)[0]
    e = np.zeros_like(v)
    e[na:] = v[na:] - lagged @ coef
    mf = ModalFilter(A, C)
    blocks = [mf.responses(e[:, o]) for o in range(ny)]  # each (ny, n, nx): column m -> K[m, o]
    phi = np.concatenate(blocks, axis=2)[:, na:, :]  # (ny, n - na, nx * ny)
    target = (v - e)[na:]
    theta = linalg.lstsq(phi.transpose(1, 0, 2).reshape(-1, nx * ny), target.reshape(-1),
                         check_finite=False)[0]
    K = theta.reshape(ny, nx).T
    for _ in range(30):
        if np.all(np.isfinite(K)) and np.max(np.abs(np.linalg.eigvals(A - K @ C))) < 1.0:
            return K
        K = 0.5 * K
    return np.zeros((nx, ny))
