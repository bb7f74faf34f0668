"""Prediction error method for MIMO state-space models in innovations form.

Ljung (1999), "System Identification: Theory for the User", 2nd ed., chapters 7 and 10: minimise
the sum of squared one-step prediction errors of ``x+ = A x + B u + K e, y = C x + D u + e``
(``focus="prediction"``) or of the simulation errors with ``K = 0`` (``focus="simulation"``, the
output-error model), by Levenberg-Marquardt or trust-region reflective least squares
(``scipy.optimize.least_squares``) with an analytic Jacobian from the sensitivity equations.

Parameterisation. ``A`` is kept in real block-diagonal modal form: each complex pair
``exp((sigma +- i omega_d) dt)`` is a 2 x 2 block parameterised by ``log(omega_d dt)`` and
``log(-sigma dt - c omega_d dt)``, each real pole ``+-exp(-d - exp(q))`` by ``q``, where the
floors ``c = zeta_min / sqrt(1 - zeta_min^2)`` and ``d = 2 pi zeta_min / N`` (``N`` samples) keep
every pair's damping ratio at or above ``min_damping`` and every real pole's time constant below
``N / (2 pi zeta_min)`` samples. This is (i) well conditioned for
lightly damped modes: each parameter moves one mode, by a relative amount, whereas the
coefficients of an observable-canonical form determine closely spaced poles near ``z = 1`` with a
sensitivity that grows like the inverse of the pole spacing to the power of the order (Wilkinson);
(ii) stable with a margin by construction, since every pole has ``|z| <= exp(-c omega_d dt) < 1``
for any parameter value (without the floor the decay of a mode the data do not damp runs to zero,
a pole on the unit circle to machine precision); (iii)
physically readable (frequency and damping of each mode). The redundancy ``B -> T^-1 B, C -> C T``
with ``T`` commuting with a block is removed by fixing the entries of ``C`` of each mode in its
best-observed output (``[1, 0]`` for a pair, ``1`` for a real pole). ``B``, the other entries of
``C``, ``D``, ``K`` and ``x0`` are free. Data are scaled to unit variance per channel, so the
criterion for several outputs is the sum of their normalised squared errors. Steps that would make
the predictor ``A - K C`` unstable are rejected.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import control
import numpy as np
from scipy import linalg, optimize
from scipy.sparse import linalg as sparse_linalg

from labrig.ident._filter import ModalFilter, regress_bdx0, simulate
from labrig.ident.data import IdData
from labrig.ident.modal import Mode, d2c, modal_table
from labrig.ident.subspace import (
    SubspaceResult,
    _innovations_gain,
    _scales,
    add_innovations_gain,
    n4sid,
)

__all__ = ["MIN_DAMPING", "PemResult", "initial_estimate", "pem"]


# Modal parameters are logarithms; above this (|z| < exp(-40), angle 40 rad) a pole is pinned:
# it is a pure delay for any practical purpose, and exp() must not overflow.
_MAX_LOG = np.log(40.0)
#: Default floor of a pole pair's damping ratio in :func:`pem` (see its ``min_damping``).
MIN_DAMPING = 1e-4
# Samples used to place the residual modes of a band start (linear least squares per candidate).
_PLACEMENT_SAMPLES = 10_000


@dataclass
class PemResult:
    """Result of :func:`pem`.

    Attributes:
        sys: discrete ``control.StateSpace`` (A in real modal form), with the data's channel names.
        K: (nx, ny) innovations gain (zeros for ``focus="simulation"``).
        x0: (nx,) estimated initial state of the estimation record.
        loss_history: criterion ``sum(e^2) / (2 N ny)`` on scaled data at each accepted iterate
            of the final stage, its start first (for ``focus="prediction"`` the search first
            refines the output-error model from the subspace start, then the prediction errors
            with K from the start of this history).
        initial: the subspace estimate the search started from.
        focus: ``"prediction"`` or ``"simulation"``.
        status: message of the least-squares solver.
        n_iterations: Jacobian evaluations (accepted iterates).
        noise_covariance: (ny, ny) covariance of the prediction errors on the estimation data.
        band_hz: (low, high) band of the data's excitation given to :func:`pem`, or ``None``.
        residual_states: indices of the states that carry the residual dynamics of modes outside
            ``band_hz`` (empty without a band); see :func:`initial_estimate`.
        min_damping: the damping-ratio floor of every pole pair given to :func:`pem`.
        bound_states: indices of the states whose mode ended at that floor (its damping is the
            bound's, not an estimate); see :meth:`modes_at_bound`.
    """

    sys: control.StateSpace
    K: np.ndarray
    x0: np.ndarray
    loss_history: list[float]
    initial: SubspaceResult
    focus: str
    status: str
    n_iterations: int
    noise_covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    band_hz: tuple[float, float] | None = None
    residual_states: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    min_damping: float = 0.0
    bound_states: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def continuous(self) -> control.StateSpace:
        """Continuous-time equivalent of ``sys`` (zero-order hold), see :func:`d2c`."""
        return d2c(self.sys)

    def modal_table(self) -> list[Mode]:
        """Modes the data support: frequency in Hz and damping ratio, by ascending frequency.

        Without a band, all modes of ``sys``; with ``band_hz``, those of every state except the
        ``residual_states`` (which stand for the modes above the band, see
        :meth:`residual_modes`)."""
        keep = np.setdiff1d(np.arange(self.sys.nstates), self.residual_states)
        return _block_modes(self.sys, keep)

    def residual_modes(self) -> list[Mode]:
        """Poles of the ``residual_states``: not modes the data resolve, but the in-band effect of
        the modes outside ``band_hz`` (empty without a band)."""
        return _block_modes(self.sys, self.residual_states)

    def modes_at_bound(self) -> list[Mode]:
        """Modes whose damping ratio sits at the ``min_damping`` floor (a pair) or whose decay
        sits at the real-pole floor: the data did not determine their damping. Empty when every
        mode's damping is an estimate.

        Examples
        --------
        >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
        >>> u = np.random.default_rng(0).normal(size=(2000, 1))
        >>> data = IdData(u, control.forced_response(sys, U=u.T).outputs, 1.0)
        >>> pem(data, 2, focus="simulation").modes_at_bound()
        []
        """
        return _block_modes(self.sys, self.bound_states)


def _block_modes(sys: control.StateSpace, states: np.ndarray) -> list[Mode]:
    """Modal table of the sub-matrix ``A[states][:, states]`` (a union of diagonal blocks)."""
    A = np.asarray(sys.A)[np.ix_(states, states)]
    sub = control.ss(A, np.zeros((A.shape[0], 1)), np.zeros((1, A.shape[0])), 0, sys.dt)
    return modal_table(sub)


@dataclass
class _Structure:
    """Where each parameter sits: modal blocks, free C entries and the optional blocks."""

    blocks: list[tuple[int, int]]  # (first state, size 1 or 2)
    signs: list[float]  # sign of each real pole (1.0 for pairs)
    gauge: list[int]  # output row whose C entries are fixed, per block
    nx: int
    nu: int
    ny: int
    feedthrough: bool
    with_k: bool
    with_x0: bool
    floor: tuple[float, float] = (0.0, 0.0)  # (c: pair decay per unit angle, d: real decay)
    c_free: np.ndarray = field(init=False)

    def __post_init__(self):
        mask = np.ones((self.ny, self.nx), dtype=bool)
        for (start, size), o in zip(self.blocks, self.gauge, strict=True):
            mask[o, start:start + size] = False
        self.c_free = mask

    @property
    def n_modal(self) -> int:
        return sum(size for _, size in self.blocks)

    def sizes(self) -> list[int]:
        out = [self.n_modal, self.nx * self.nu, int(self.c_free.sum())]
        out.append(self.ny * self.nu if self.feedthrough else 0)
        out.append(self.nx * self.ny if self.with_k else 0)
        out.append(self.nx if self.with_x0 else 0)
        return out

    def offsets(self) -> list[int]:
        return list(np.cumsum([0, *self.sizes()]))


def _modal_matrices(theta_modal: np.ndarray, st: _Structure):
    """A and its derivatives: list of (state slice, d A_block / d p) per modal parameter.

    A pair's decay per sample is ``c theta + exp(p)`` and a real pole's ``d + exp(p)`` (the
    floors ``st.floor``), so no parameter value reaches the minimum damping."""
    A = np.zeros((st.nx, st.nx))
    derivs = []
    pos = 0
    c_floor, d_floor = st.floor
    for (start, size), sign in zip(st.blocks, st.signs, strict=True):
        sl = slice(start, start + size)
        if size == 2:
            theta = np.exp(min(theta_modal[pos], _MAX_LOG))
            excess = np.exp(min(theta_modal[pos + 1], _MAX_LOG))
            mu = np.exp(-(c_floor * theta + excess) - 1j * theta)
            A[sl, sl] = _pair_block(mu)
            derivs.append((sl, _pair_block(mu * (-(1j + c_floor) * theta))
                           if theta_modal[pos] < _MAX_LOG else np.zeros((2, 2))))
            derivs.append((sl, _pair_block(mu * (-excess))
                           if theta_modal[pos + 1] < _MAX_LOG else np.zeros((2, 2))))
            pos += 2
        else:
            excess = np.exp(min(theta_modal[pos], _MAX_LOG))
            lam = sign * np.exp(-(d_floor + excess))
            A[sl, sl] = lam
            derivs.append((sl, np.array([[lam * (-excess) if theta_modal[pos] < _MAX_LOG
                                          else 0.0]])))
            pos += 1
    return A, derivs


def _damping_floor(min_damping: float, n_samples: int) -> tuple[float, float]:
    """``(c, d)``: a pair's decay per sample is at least ``c`` times its angle per sample (damping
    ratio ``min_damping``), a real pole's at least ``d = 2 pi min_damping / n_samples`` (the
    damping of a mode at the lowest frequency the record resolves, one cycle per record)."""
    return (min_damping / np.sqrt(1.0 - min_damping**2),
            2.0 * np.pi * min_damping / max(n_samples, 1))


def _to_excess(modal: np.ndarray, blocks, floor: tuple[float, float]) -> np.ndarray:
    """Natural modal parameters (``log`` of the decay per sample) to the parameters above the
    floor; a start below it (or at it) is lifted to 1.5 times the floor's decay."""
    out = modal.copy()
    c_floor, d_floor = floor
    pos = 0
    for _start, size in blocks:
        i = pos + size - 1  # the decay parameter
        base = c_floor * np.exp(modal[pos]) if size == 2 else d_floor
        if base > 0:
            out[i] = np.log(max(np.exp(modal[i]) - base, 0.5 * base))
        pos += size
    return out


def _to_natural(modal: np.ndarray, blocks, floor: tuple[float, float]) -> np.ndarray:
    """Inverse of :func:`_to_excess`: ``log`` of each block's decay per sample."""
    out = modal.copy()
    c_floor, d_floor = floor
    pos = 0
    for _start, size in blocks:
        i = pos + size - 1
        base = c_floor * np.exp(min(modal[pos], _MAX_LOG)) if size == 2 else d_floor
        out[i] = np.log(base + np.exp(min(modal[i], _MAX_LOG)))
        pos += size
    return out


def _at_floor(modal: np.ndarray, blocks, floor: tuple[float, float],
              rtol: float = 1e-3) -> list[int]:
    """Indices of the blocks whose decay exceeds the floor by less than ``rtol`` of it."""
    c_floor, d_floor = floor
    hits, pos = [], 0
    for b, (_start, size) in enumerate(blocks):
        base = c_floor * np.exp(min(modal[pos], _MAX_LOG)) if size == 2 else d_floor
        if base > 0 and np.exp(min(modal[pos + size - 1], _MAX_LOG)) < rtol * base:
            hits.append(b)
        pos += size
    return hits


def _pair_block(mu: complex) -> np.ndarray:
    return np.array([[mu.real, -mu.imag], [mu.imag, mu.real]])


def _unpack(theta: np.ndarray, st: _Structure):
    off = st.offsets()
    A, derivs = _modal_matrices(theta[off[0]:off[1]], st)
    B = theta[off[1]:off[2]].reshape(st.nu, st.nx).T
    C = np.zeros((st.ny, st.nx))
    for (start, _size), o in zip(st.blocks, st.gauge, strict=True):
        C[o, start] = 1.0
    C[st.c_free] = theta[off[2]:off[3]]
    D = theta[off[3]:off[4]].reshape(st.ny, st.nu) if st.feedthrough else np.zeros((st.ny, st.nu))
    K = theta[off[4]:off[5]].reshape(st.nx, st.ny) if st.with_k else np.zeros((st.nx, st.ny))
    x0 = theta[off[5]:off[6]] if st.with_x0 else np.zeros(st.nx)
    return A, derivs, B, C, D, K, x0


def _to_modal(A: np.ndarray):
    """Real modal transform T (A_modal = T^-1 A T) with poles moved inside the unit circle.

    Returns (T, blocks, signs, modal parameters).
    """
    lam, V = np.linalg.eig(A)
    order = np.argsort(np.abs(np.angle(lam)) + 1e-9 * np.abs(lam))
    cols, blocks, signs, params = [], [], [], []
    used = np.zeros(lam.size, dtype=bool)
    pos = 0
    for i in order:
        if used[i] or lam[i].imag < 0 and np.abs(lam[i].imag) > 1e-10 * max(1.0, abs(lam[i])):
            continue
        used[i] = True
        radius = float(np.clip(abs(lam[i]), 1e-8, None))
        if radius >= 1.0:
            radius = min(1.0 / radius, 1.0 - 1e-7)
        radius = min(radius, 1.0 - 1e-9)
        if abs(lam[i].imag) <= 1e-10 * max(1.0, abs(lam[i])):
            cols.append(np.real(V[:, i])[:, None])
            blocks.append((pos, 1))
            signs.append(1.0 if lam[i].real >= 0 else -1.0)
            params.append(np.log(-np.log(radius)))
            pos += 1
        else:
            partner = np.argmin(np.abs(lam - np.conj(lam[i])) + used * 1e300)
            used[partner] = True
            v = V[:, i]
            cols.append(np.stack([v.real, v.imag], axis=1))
            blocks.append((pos, 2))
            signs.append(1.0)
            params.extend([np.log(abs(np.angle(lam[i]))), np.log(-np.log(radius))])
            pos += 2
    T = np.concatenate(cols, axis=1)
    return T, blocks, signs, np.array(params)


def _gauge_fix(C, B, K, x0, blocks):
    """Rescale/rotate each block so that its strongest output row of C is [1, 0] (or 1)."""
    C, B, K, x0 = C.copy(), B.copy(), K.copy(), x0.copy()
    gauge = []
    for start, size in blocks:
        sl = slice(start, start + size)
        o = int(np.argmax(np.linalg.norm(C[:, sl], axis=1)))
        gauge.append(o)
        if size == 2:
            c1, c2 = C[o, start], C[o, start + 1]
            nrm = c1**2 + c2**2
            if nrm == 0:
                c1, c2, nrm = 1.0, 0.0, 1.0
            T = np.array([[c1, -c2], [c2, c1]]) / nrm
        else:
            c = C[o, start] if C[o, start] != 0 else 1.0
            T = np.array([[1.0 / c]])
        Ti = np.linalg.inv(T)
        C[:, sl] = C[:, sl] @ T
        B[sl] = Ti @ B[sl]
        K[sl] = Ti @ K[sl]
        x0[sl] = Ti @ x0[sl]
    return C, B, K, x0, gauge


class _Problem:
    """Residuals and Jacobian of the PEM criterion on scaled data."""

    def __init__(self, u, y, st: _Structure):
        self.u, self.y, self.st = u, y, st
        self.scale = 1.0 / np.sqrt(y.size)
        self._cache_key = None
        self._cache = None
        self.history: list[float] = []
        self.penalty = 1e3 * np.sqrt(np.mean(y**2)) + 1.0

    def _evaluate(self, theta):
        key = theta.tobytes()
        if key == self._cache_key:
            return self._cache
        A, derivs, B, C, D, K, x0 = _unpack(theta, self.st)
        F = A - K @ C
        try:
            mf = ModalFilter(F, C, None if self.st.with_k else self.st.blocks)
            stable = mf.spectral_radius < 1.0 - 1e-10
        except np.linalg.LinAlgError:
            mf, stable = None, False
        if not stable:
            result = None
        else:
            forcing = self.u @ (B - K @ D).T + self.y @ K.T
            x = mf.states(forcing, x0)
            e = self.y - x @ C.T - self.u @ D.T
            result = (mf, x, e, (A, derivs, B, C, D, K, x0))
        self._cache_key, self._cache = key, result
        return result

    def residuals(self, theta):
        res = self._evaluate(theta)
        if res is None:
            return np.full(self.y.size, self.penalty * self.scale)
        return res[2].reshape(-1) * self.scale

    def cost(self, theta) -> float:
        r = self.residuals(theta)
        return float(0.5 * r @ r)

    def jacobian(self, theta):
        res = self._evaluate(theta)
        if res is None:
            raise FloatingPointError("Jacobian requested at an unstable predictor")
        mf, x, e, (A, derivs, B, C, D, K, x0) = res
        self.history.append(float(0.5 * np.sum(e**2) * self.scale**2))
        st = self.st
        n, ny, nx, nu = self.u.shape[0], st.ny, st.nx, st.nu
        off = st.offsets()
        # filled as JT[parameter, sample, output] so that every column is written contiguously;
        # its transpose is the Fortran-ordered (n ny, n_params) Jacobian MINPACK works on
        JT = np.zeros((off[-1], n, ny))
        for j in range(nu):
            R = mf.responses(self.u[:, j])  # (ny, n, nx)
            JT[off[1] + j * nx: off[1] + (j + 1) * nx] = -R.transpose(2, 1, 0)
            if st.feedthrough:
                for o2 in range(ny):
                    col = off[3] + o2 * nu + j
                    JT[col] = (R @ K[:, o2]).T
                    JT[col, :, o2] -= self.u[:, j]
        if st.with_k:
            for o2 in range(ny):
                R = mf.responses(e[:, o2])
                JT[off[4] + o2: off[5]: ny] = -R.transpose(2, 1, 0)
        c_index = -np.ones((ny, nx), dtype=int)
        c_index[st.c_free] = off[2] + np.arange(int(st.c_free.sum()))
        block_of = np.empty(nx, dtype=int)
        for b, (start, size) in enumerate(st.blocks):
            block_of[start:start + size] = b
        first_param = np.cumsum([0] + [size for _, size in st.blocks])
        for m in range(nx):
            b = block_of[m]
            start, size = st.blocks[b]
            params = [first_param[b] + q for q in range(size)]
            if st.with_k:
                # forcings of x_m: d A[:, m] for the block's modal parameters, -K[:, o2] for C
                V = np.zeros((nx, size + ny))
                for q, p in enumerate(params):
                    V[start:start + size, q] = derivs[p][1][:, m - start]
                V[:, size:] = -K
                R = mf.forced_responses(mf.filtered(x[:, m]), V)  # (ny, n, size + ny)
                for q, p in enumerate(params):
                    JT[off[0] + p] -= R[:, :, q].T
            else:
                R_block = mf.responses(x[:, m], block=b)
                for p in params:
                    JT[off[0] + p] -= (R_block @ derivs[p][1][:, m - start]).T
            for o2 in range(ny):
                col = c_index[o2, m]
                if col < 0:
                    continue
                if st.with_k:
                    JT[col] = -R[:, :, size + o2].T
                JT[col, :, o2] -= x[:, m]
        if st.with_x0:
            R0 = mf.initial_responses(n)
            JT[off[5]:off[6]] = -R0.transpose(2, 1, 0)
        JT *= self.scale
        return JT.reshape(off[-1], n * ny).T


def initial_estimate(
    data: IdData,
    nx: int,
    *,
    horizon: int | tuple[int, int] | None = None,
    weighting: str = "moesp",
    feedthrough: bool = True,
    estimate_x0: bool = True,
    decimations: tuple[int, ...] = (1, 2, 4, 8),
    ranking_samples: int = 20_000,
    band_hz: tuple[float, float] | None = None,
) -> SubspaceResult:
    """The subspace estimate (:func:`n4sid`) with the smallest simulation error on ``data`` among
    the ``decimations`` tried (those leaving enough samples for the horizon).

    With ``band_hz`` (the band the inputs excite), only the dynamics the data resolve are kept
    from it: the lightly damped pairs (damping ratio below 0.2) inside the band and the real poles
    below it (slow dynamics such as a sensor's high-pass). The remaining states start as residual
    modes above the band: pairs with the median damping of the kept pairs, at frequencies on a
    grid from 1.05 to 6 times the band's upper edge (below 0.9 of the Nyquist frequency) chosen
    by coordinate search on the simulation error (first 10,000 samples, B, D and x0 by linear
    least squares for each candidate), and one real pole if the count is odd. A mode above the
    band still shapes the response in the band (the residual mode of Preumont 2011, "Vibration
    Control of Active Structures"), which a constant feedthrough captures only for modes far
    above it; whatever a subspace estimate put there (real poles, noise) is a worse start.

    Trying several decimations guards against the loss of slow modes at high sample rates (see
    :func:`n4sid`); the candidates are ranked at the full rate by their simulation error on the
    first ``ranking_samples`` samples (``B``, ``D``, ``x0`` refitted there), the criterion PEM
    then minimises; the winner's ``B``, ``D``, ``x0`` and ``K`` are then fitted on all the data.

    Example:
        >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
        >>> u = np.random.default_rng(0).normal(size=(2000, 1))
        >>> data = IdData(u, control.forced_response(sys, U=u.T).outputs, 1.0)
        >>> initial_estimate(data, 2, decimations=(1, 2)).nx
        2
    """
    rank_data = data[: min(data.n_samples, ranking_samples)]
    best_q, best_cost = None, np.inf
    errors = []
    for q in decimations:
        try:
            cand = n4sid(data, nx, horizon=horizon, weighting=weighting, feedthrough=feedthrough,
                         estimate_x0=estimate_x0, decimation=q, innovations=False,
                         fit_samples=rank_data.n_samples)
        except ValueError as exc:
            errors.append(f"decimation {q}: {exc}")
            continue
        A, B, C, D = (np.asarray(m) for m in (cand.sys.A, cand.sys.B, cand.sys.C, cand.sys.D))
        if not np.all(np.isfinite(A)) or np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
            continue
        try:
            y_hat = simulate(A, B, C, D, rank_data.u, cand.x0)
        except np.linalg.LinAlgError:
            continue
        cost = float(np.sum(((rank_data.y - y_hat) / _scales(rank_data.y)) ** 2))
        if np.isfinite(cost) and cost < best_cost:
            best_q, best_cost = q, cost
    if best_q is None and errors:
        raise ValueError("no subspace estimate could be made: " + "; ".join(errors))
    best = n4sid(data, nx, horizon=horizon, weighting=weighting, feedthrough=feedthrough,
                 estimate_x0=estimate_x0, decimation=best_q or 1, innovations=False)
    if band_hz is not None:
        best = _band_start(best, data, _check_band(band_hz, data), feedthrough, estimate_x0)
    return add_innovations_gain(best, data)


def _check_band(band_hz, data: IdData) -> tuple[float, float]:
    try:
        low, high = (float(b) for b in band_hz)
    except (TypeError, ValueError):
        raise ValueError(f"band_hz must be (low, high) in Hz, got {band_hz!r}") from None
    if not 0 <= low < high < data.sample_rate_hz / 2:
        raise ValueError(f"band_hz must satisfy 0 <= low < high < the Nyquist frequency "
                         f"{data.sample_rate_hz / 2:g} Hz, got {band_hz!r}")
    return low, high


def _continuous_pole(block: np.ndarray, dt: float) -> complex:
    lam = np.linalg.eigvals(block)
    return complex(np.log(complex(lam[np.argmax(lam.imag)])) / dt)


def _residual_pair(f_hz: float, zeta: float, dt: float) -> np.ndarray:
    """2 x 2 modal block of a discrete pair at ``f_hz`` with damping ratio ``zeta``."""
    w = 2 * np.pi * f_hz
    return _pair_block(np.exp(complex(-zeta * w, w * np.sqrt(1 - zeta**2)) * dt))


def _band_start(est: SubspaceResult, data: IdData, band_hz: tuple[float, float],
                feedthrough: bool, estimate_x0: bool) -> SubspaceResult:
    """``est`` with its dynamics outside ``band_hz`` replaced by residual modes above the band."""
    dt, nx, ny = data.dt, est.nx, data.n_outputs
    A = np.asarray(est.sys.A)
    T, blocks, _, _ = _to_modal(A)
    Am, Cm = np.linalg.solve(T, A @ T), np.asarray(est.sys.C) @ T
    kept, zetas = [], []
    for start, size in blocks:
        sl = slice(start, start + size)
        p = _continuous_pole(Am[sl, sl], dt)
        f_hz, zeta = abs(p) / (2 * np.pi), -p.real / max(abs(p), 1e-300)
        if size == 2 and band_hz[0] <= f_hz <= band_hz[1] and zeta < 0.2:
            kept.append((zeta, f_hz, sl))
            zetas.append(zeta)
        elif size == 1 and f_hz < band_hz[0]:
            kept.append((-1.0, f_hz, sl))
    kept.sort(key=lambda item: item[0])
    a_blocks, c_blocks, f_kept, used = [], [], [], 0
    for _, f_hz, sl in kept:
        size = sl.stop - sl.start
        if used + size <= nx:
            a_blocks.append(Am[sl, sl])
            c_blocks.append(Cm[:, sl])
            f_kept.append(f_hz if size == 2 else 0.0)
            used += size
    zeta = float(np.median(zetas)) if zetas else 0.01
    su, sy = _scales(data.u), _scales(data.y)
    part = data[: min(data.n_samples, _PLACEMENT_SAMPLES)]
    u, y = part.u / su, part.y / sy
    pair_c = np.column_stack([np.ones(ny), np.zeros(ny)]) / sy[:, None]
    grid = band_hz[1] * np.geomspace(1.05, 6.0, 16)
    grid = grid[grid < 0.9 * 0.5 / dt]
    real_pole = np.array([[np.exp(-2 * np.pi * 1.25 * band_hz[1] * dt)]])

    def place(keep: list[int]):
        """(cost, residual blocks, their C) with the kept blocks ``keep`` and residual modes on
        the remaining states, their frequencies by coordinate search on the grid (B, D, x0 by
        linear least squares for each candidate, two sweeps): a residual pair stands for the
        tails of several modes, and where it should sit is not where a guess puts it."""
        a_in = [a_blocks[k] for k in keep]
        c_in = [c_blocks[k] / sy[:, None] for k in keep]
        free = nx - sum(a.shape[0] for a in a_in)
        n_pairs, n_real = (free // 2, free % 2) if grid.size else (0, free)
        c_all = np.hstack(c_in + [pair_c] * n_pairs + [np.ones((ny, 1)) / sy[:, None]] * n_real)

        def cost(freqs):
            A_try = linalg.block_diag(*a_in, *[_residual_pair(f, zeta, dt) for f in freqs],
                                      *[real_pole] * n_real)
            B, D, x0 = regress_bdx0(A_try, c_all, u, y, feedthrough=feedthrough,
                                    estimate_x0=estimate_x0)
            return float(np.sum((y - simulate(A_try, B, c_all, D, u, x0)) ** 2))

        freqs = list(grid[np.linspace(0, grid.size - 1, n_pairs + 2)[1:-1].astype(int)]) \
            if n_pairs else []
        for _sweep in range(2):
            for k in range(n_pairs):
                freqs = min((freqs[:k] + [f] + freqs[k + 1:] for f in grid), key=cost)
        blocks_r = [_residual_pair(f, zeta, dt) for f in freqs] + [real_pole] * n_real
        c_r = [pair_c * sy[:, None]] * n_pairs + [np.ones((ny, 1))] * n_real
        return cost(freqs), blocks_r, c_r

    # a pair in the top tenth of the band may be a subspace artefact of the tail above it (a
    # lightly damped pair at the band's edge): it is kept only if the start explains the data
    # better with it than with one more residual mode in its place
    keep = list(range(len(a_blocks)))
    best = place(keep)
    for k in [k for k in keep if f_kept[k] > 0.9 * band_hz[1]]:
        trial = place([q for q in keep if q != k])
        if trial[0] < best[0]:
            best, keep = trial, [q for q in keep if q != k]
    a_blocks = [a_blocks[k] for k in keep] + best[1]
    c_blocks = [c_blocks[k] for k in keep] + best[2]
    A_new = linalg.block_diag(*a_blocks)
    C_scaled = np.hstack(c_blocks) / sy[:, None]
    B, D, x0 = regress_bdx0(A_new, C_scaled, data.u / su, data.y / sy,
                            feedthrough=feedthrough, estimate_x0=estimate_x0)
    sys = control.ss(A_new, B / su[None, :], C_scaled * sy[:, None], D * sy[:, None] / su[None, :],
                     dt, inputs=list(data.input_names), outputs=list(data.output_names))
    return dataclasses.replace(est, sys=sys, K=np.zeros((nx, ny)), x0=x0)


def pem(
    data: IdData,
    nx: int,
    *,
    focus: str = "prediction",
    feedthrough: bool = True,
    estimate_x0: bool = True,
    init: SubspaceResult | None = None,
    horizon: int | tuple[int, int] | None = None,
    weighting: str = "moesp",
    method: str = "auto",
    max_evaluations: int = 200,
    tolerance: float = 1e-6,
    band_hz: tuple[float, float] | None = None,
    min_damping: float = MIN_DAMPING,
) -> PemResult:
    """Prediction error estimate of ``x+ = A x + B u + K e, y = C x + D u + e`` of order ``nx``.

    Starts from the subspace estimate (:func:`initial_estimate`, or ``init``), brought to real
    modal form, and refines all parameters with ``scipy.optimize.least_squares`` (see the module
    docstring for the parameterisation, which keeps every pole inside the unit circle). With
    ``focus="prediction"`` the output-error model is refined first, then all parameters and K
    under the prediction-error criterion; K stays zero (the output-error model is the
    prediction-error optimum) when it does not lower Akaike's final prediction error.

    Args:
        data: estimation record (detrend it first if it has offsets).
        nx: model order.
        focus: ``"prediction"`` (one-step prediction errors, K estimated) or ``"simulation"``
            (output error, K = 0).
        feedthrough: estimate ``D`` (else ``D = 0``).
        estimate_x0: estimate the initial state (else ``x0 = 0``).
        init: subspace result to start from (default: :func:`initial_estimate`).
        horizon, weighting: passed to :func:`n4sid` when ``init`` is not given.
        method: ``"lm"`` (Levenberg-Marquardt, MINPACK), ``"trf"`` (trust-region reflective,
            exact subproblems), ``"trf-lsmr"`` (trust-region reflective with LSMR subproblems,
            which need no factorisation of the Jacobian), or ``"auto"``: ``"lm"`` while the
            Jacobian has fewer than 2 million entries, else ``"trf-lsmr"``.
        max_evaluations: bound on the residual evaluations of the solver.
        tolerance: relative tolerance on the cost, the step and the gradient (``ftol``,
            ``xtol``, ``gtol``); 1e-6 stops when an iteration improves the loss by less than
            a millionth.
        band_hz: (low, high) band the inputs excite. The start keeps the subspace estimate's
            dynamics in the band and places residual modes above it (:func:`initial_estimate`);
            the states whose start lies above the band are the result's ``residual_states``:
            their frequencies and residues are estimated (the band sees their tails), their
            damping ratio is held at its start, since data without excitation near a resonance
            carry no information about its damping. A pair that ends outside the band joins
            them. The modal table lists the other modes.
        min_damping: the smallest damping ratio a pole pair may take (default ``MIN_DAMPING``,
            1e-4, far below the 0.3-2 % of the lab's structures); real poles keep a decay of at
            least ``2 pi min_damping`` per record length. Without a floor the decay of a mode
            the data do not damp (a disturbance line, an unexcited mode) can run to zero, a pole
            on the unit circle that no simulator or design can use. Modes that end at the floor
            are listed by :meth:`PemResult.modes_at_bound` and a warning names them. ``0``
            keeps only ``|z| < 1``.

    Which focus: ``"prediction"`` (the default, MATLAB's ``ssest``/``pem`` default) when the
    model's one-step predictions matter or the output noise is coloured (residual tests need
    it). ``"simulation"`` when the model will be *simulated* without measured outputs, as a
    simulator plant or a design model is, and on records where the noise model can absorb
    unmodelled dynamics: on lightly damped measured data it often fits validation records
    better (figures for DaISy's CD-player arm and wing flutter records in
    ``tests/test_ident_daisy.py``).

    Returns:
        A :class:`PemResult`.

    Example:
        >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
        >>> u = np.random.default_rng(0).normal(size=(2000, 1))
        >>> data = IdData(u, control.forced_response(sys, U=u.T).outputs, 1.0)
        >>> m = pem(data, 2, focus="simulation").modal_table()[0]
        >>> round(m.frequency_hz, 4), round(m.damping_ratio, 3)
        (0.0519, 0.162)
    """
    if not isinstance(data, IdData):
        raise TypeError(f"data must be an IdData, got {type(data).__name__}")
    if isinstance(nx, bool) or not isinstance(nx, (int, np.integer)) or nx < 1:
        raise ValueError(f"nx must be a positive integer, got {nx!r}")
    if focus not in ("prediction", "simulation"):
        raise ValueError(f"focus must be 'prediction' or 'simulation', got {focus!r}")
    if method not in ("auto", "lm", "trf", "trf-lsmr"):
        raise ValueError(f"method must be 'auto', 'lm', 'trf' or 'trf-lsmr', got {method!r}")
    try:
        min_damping = float(min_damping)
    except (TypeError, ValueError):
        raise ValueError(f"min_damping must be a damping ratio in [0, 1), got "
                         f"{min_damping!r}") from None
    if not 0.0 <= min_damping < 1.0:
        raise ValueError(f"min_damping must be a damping ratio in [0, 1), got {min_damping!r}")
    band = None if band_hz is None else _check_band(band_hz, data)
    if init is None:
        init = initial_estimate(data, int(nx), horizon=horizon, weighting=weighting,
                                feedthrough=feedthrough, estimate_x0=estimate_x0, band_hz=band)
    elif not isinstance(init, SubspaceResult):
        raise TypeError(f"init must be a SubspaceResult, got {type(init).__name__}")
    if init.nx != nx:
        raise ValueError(f"init has order {init.nx}, but nx = {nx}")
    if init.sys.ninputs != data.n_inputs or init.sys.noutputs != data.n_outputs:
        raise ValueError(f"init has {init.sys.ninputs} inputs and {init.sys.noutputs} outputs, "
                         f"data has {data.n_inputs} and {data.n_outputs}")
    su, sy = _scales(data.u), _scales(data.y)
    u, y = data.u / su, data.y / sy
    ny, nu = data.n_outputs, data.n_inputs

    T, blocks, signs, natural0 = _to_modal(np.asarray(init.sys.A))
    residual, tied = _residual_blocks(natural0, blocks, signs, band, data.dt)
    floor = _damping_floor(min_damping, data.n_samples)
    modal0 = _to_excess(natural0, blocks, floor)
    C0 = (np.asarray(init.sys.C) / sy[:, None]) @ T
    st0 = _Structure(blocks, signs, [0] * len(blocks), nx, nu, ny, feedthrough, False,
                     estimate_x0, floor)
    Am = _modal_matrices(modal0, st0)[0]
    B0, D0, x00 = regress_bdx0(Am, C0, u, y, feedthrough=feedthrough, estimate_x0=estimate_x0)
    C0, B0, _, x00, gauge = _gauge_fix(C0, B0, np.zeros((nx, ny)), x00, blocks)
    st_oe = _Structure(blocks, signs, gauge, nx, nu, ny, feedthrough, False, estimate_x0, floor)
    options = dict(method=method, tolerance=tolerance, max_evaluations=int(max_evaluations),
                   tied=tied)
    theta0 = _pack(st_oe, modal0, B0, C0, D0, None, x00)
    theta, prob, sol = _minimise(u, y, st_oe, theta0, **options)
    if focus == "prediction":
        # the prediction criterion is refined from the output-error optimum: its deterministic
        # part is already consistent for open-loop data, and K then starts from the two-stage
        # estimate on its residuals, so the harder, noise-coupled problem starts close by
        A, _, B, C, D, _, x0 = _unpack(theta, st_oe)
        K0 = _stable_predictor_gain(
            A, C, _innovations_gain(A, B, C, D, x0, u, y, ar_order=2 * init.horizon[0]))
        st = _Structure(blocks, signs, gauge, nx, nu, ny, feedthrough, True, estimate_x0, floor)
        # the predictor must also pass the filter's own checks (radius below 1 - 1e-10, modes
        # not close to defective); K = 0 always does (A is the output-error optimum's)
        check = _Problem(u, y, st)
        for gain in (*(K0 * 0.5**k for k in range(4)), np.zeros_like(K0)):
            theta_pe = _pack(st, theta[:st.n_modal], B, C, D, gain, x0)
            if check._evaluate(theta_pe) is not None:
                break
        oe = (theta, prob, sol)
        theta, prob, sol = _minimise(u, y, st, theta_pe, **options)
        # K is kept only if it lowers Akaike's final prediction error (Ljung 1999, sec. 16.4):
        # with white output noise the output-error predictor is already the optimal one, and a K
        # fitted to the estimation record's noise would predict new data worse
        n_free = theta0.size - len(tied)
        if _fpe(oe[1].cost(oe[0]), n_free, y.size) <= _fpe(prob.cost(theta), n_free + nx * ny,
                                                           y.size):
            _, _, B, C, D, _, x0 = _unpack(oe[0], st_oe)
            theta = _pack(st, oe[0][:st.n_modal], B, C, D, np.zeros((nx, ny)), x0)
            prob, sol = _Problem(u, y, st), oe[2]
            prob.history = oe[1].history
    else:
        st = st_oe
    A, _, B, C, D, K, x0 = _unpack(theta, st)
    e = prob._evaluate(theta)[2]
    sys = control.ss(A, B / su[None, :], C * sy[:, None], D * sy[:, None] / su[None, :], data.dt,
                     inputs=list(data.input_names), outputs=list(data.output_names))
    e_units = e * sy[None, :]
    cov = e_units.T @ e_units / e_units.shape[0]
    if band is not None:  # a pair that left the band is not supported by the data either
        final, _ = _residual_blocks(_to_natural(theta[:st.n_modal], blocks, floor), blocks,
                                    signs, band, data.dt)
        residual = [a or b for a, b in zip(residual, final, strict=True)]
    states = [i for (start, size), r in zip(blocks, residual, strict=True) if r
              for i in range(start, start + size)]
    at_floor = [b for b in _at_floor(theta[:st.n_modal], blocks, floor) if not residual[b]]
    bound = [i for b in at_floor for i in range(blocks[b][0], blocks[b][0] + blocks[b][1])]
    result = PemResult(sys, K / sy[None, :], x0, prob.history, init, focus, str(sol.message),
                       int(sol.njev or 0), cov, band, np.array(states, dtype=int), min_damping,
                       np.array(bound, dtype=int))
    if bound:
        where = ", ".join(f"{m.frequency_hz:.4g} Hz" for m in result.modes_at_bound())
        warnings.warn(f"pem: {len(at_floor)} mode(s) ended at the minimum damping "
                      f"(min_damping = {min_damping:g}): {where}; the data do not determine "
                      "their damping (an unexcited mode, a disturbance line or too high an "
                      "order)", UserWarning, stacklevel=2)
    return result


def _residual_blocks(modal0: np.ndarray, blocks, signs, band, dt: float):
    """(per block: lies outside the band; {decay parameter: frequency parameter} of the residual
    pairs): a residual pair's decay follows its frequency, so that its damping ratio is held."""
    tied = {}
    residual = [False] * len(blocks)
    if band is None:
        return residual, tied
    pos = 0
    for b, ((_start, size), sign) in enumerate(zip(blocks, signs, strict=True)):
        if size == 2:
            omega = np.exp(modal0[pos]) / dt
            decay = np.exp(modal0[pos + 1]) / dt
            f_hz = np.hypot(omega, decay) / (2 * np.pi)
        else:  # a negative real pole sits at the Nyquist frequency
            f_hz = np.exp(modal0[pos]) / dt / (2 * np.pi) if sign > 0 else 0.5 / dt
        if f_hz > band[1] or (size == 2 and f_hz < band[0]):
            residual[b] = True
            if size == 2:
                tied[pos + 1] = pos
        pos += size
    return residual, tied


def _fpe(cost: float, n_parameters: int, n_residuals: int) -> float:
    """Akaike's final prediction error ``V (1 + d / N) / (1 - d / N)`` of a loss ``V``."""
    ratio = n_parameters / n_residuals
    return cost * (1 + ratio) / (1 - ratio) if ratio < 1 else np.inf


def _stable_predictor_gain(A: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``K`` halved until the one-step predictor ``A - K C`` is stable (``K = 0`` at worst: the
    output-error optimum's ``A`` is stable), so the prediction refinement starts from a predictor
    whose Jacobian exists."""
    for scale in 0.5 ** np.arange(8):
        if np.max(np.abs(np.linalg.eigvals(A - scale * K @ C))) < 1.0:
            return scale * K
    return np.zeros_like(K)


def _pack(st: _Structure, modal, B, C, D, K, x0) -> np.ndarray:
    return np.concatenate([
        modal, B.T.reshape(-1), C[st.c_free],
        D.reshape(-1) if st.feedthrough else [], K.reshape(-1) if st.with_k else [],
        x0 if st.with_x0 else [],
    ])


def _minimise(u, y, st: _Structure, theta0, *, method, tolerance, max_evaluations,
              tied):
    """Run least_squares; ``tied`` maps parameters to the one they follow (``theta[d] =
    theta[s] + const``, the constant taken from ``theta0``). Returns (best parameters, problem
    with its history, solver result)."""
    prob = _Problem(u, y, st)
    free = np.ones(theta0.size, dtype=bool)
    dep = np.array(list(tied), dtype=int)
    src = np.array([tied[d] for d in dep], dtype=int)
    offset = theta0[dep] - theta0[src]
    free[dep] = False

    def full(t):
        theta = theta0.copy()
        theta[free] = t
        theta[dep] = theta[src] + offset
        return theta

    if method == "auto":
        method = "lm" if y.size * int(free.sum()) < 2_000_000 else "trf-lsmr"
    extra = {"tr_solver": "lsmr"} if method == "trf-lsmr" else {}
    last = {}

    def transposed_jacobian(t):
        """(free parameters, residuals) C-ordered; the last one is kept for reuse."""
        key = t.tobytes()
        if key not in last:
            JT = prob.jacobian(full(t)).T
            if dep.size:
                JT[src] += JT[dep]
                JT = JT[free]
            last.clear()
            last[key] = JT
        return last[key]

    def jacobian(t):
        JT = transposed_jacobian(t)
        if method != "trf-lsmr":
            return JT.T
        # LSMR only needs products: as an operator the tall Jacobian is neither copied nor
        # converted by scipy, and both products run on its rows
        return sparse_linalg.LinearOperator(
            JT.T.shape, matvec=lambda v: JT.T @ v, rmatvec=lambda r: JT @ r,
            matmat=lambda V: JT.T @ V, rmatmat=lambda R: JT @ R, dtype=float)

    x_scale = "jac"
    if method != "lm":
        # trust-region steps scaled by the start's column norms (MINPACK's LM scales itself):
        # scipy's per-iteration "jac" scaling needs the dense Jacobian and sums its squares
        # along the columns of a Fortran-ordered copy, which costs as much as a Jacobian here
        JT0 = transposed_jacobian(theta0[free])
        norms = np.sqrt(np.einsum("ij,ij->i", JT0, JT0))
        x_scale = 1.0 / np.where(norms > 0, norms, 1.0)
    sol = optimize.least_squares(
        lambda t: prob.residuals(full(t)), theta0[free], jac=jacobian,
        method=method.split("-")[0], x_scale=x_scale,
        ftol=tolerance, xtol=tolerance, gtol=tolerance, max_nfev=max_evaluations, **extra,
    )
    theta = full(sol.x) if prob.cost(full(sol.x)) <= prob.cost(theta0) else theta0
    final_cost = prob.cost(theta)
    if not prob.history or prob.history[-1] != final_cost:
        prob.history.append(final_cost)
    return theta, prob, sol
