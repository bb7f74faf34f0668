"""Prediction error method for MIMO state-space models in innovations form.

Ljung (1999), "System Identification: Theory for the User", 2nd ed., chapters 7 and 10: minimise
the sum of squared one-step prediction errors of ``x+ = A x + B u + K e, y = C x + D u + e``
(``focus="prediction"``) or of the simulation errors with ``K = 0`` (``focus="simulation"``, the
output-error model), by Levenberg-Marquardt or trust-region reflective least squares
(``scipy.optimize.least_squares``) with an analytic Jacobian from the sensitivity equations.

Parameterisation. ``A`` is kept in real block-diagonal modal form: each complex pair
``exp((sigma +- i omega_d) dt)`` is a 2 x 2 block parameterised by ``log(omega_d dt)`` and
``log(-sigma dt)``, each real pole ``+-exp(-exp(q))`` by ``q``. This is (i) well conditioned for
lightly damped modes: each parameter moves one mode, by a relative amount, whereas the
coefficients of an observable-canonical form determine closely spaced poles near ``z = 1`` with a
sensitivity that grows like the inverse of the pole spacing to the power of the order (Wilkinson);
(ii) stable by construction, since every pole has ``|z| < 1`` for any parameter value; (iii)
physically readable (frequency and damping of each mode). The redundancy ``B -> T^-1 B, C -> C T``
with ``T`` commuting with a block is removed by fixing the entries of ``C`` of each mode in its
best-observed output (``[1, 0]`` for a pair, ``1`` for a real pole). ``B``, the other entries of
``C``, ``D``, ``K`` and ``x0`` are free. Data are scaled to unit variance per channel, so the
criterion for several outputs is the sum of their normalised squared errors. Steps that would make
the predictor ``A - K C`` unstable are rejected.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
from scipy import optimize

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

__all__ = ["PemResult", "initial_estimate", "pem"]


# Modal parameters are logarithms; above this (|z| < exp(-40), angle 40 rad) a pole is pinned:
# it is a pure delay for any practical purpose, and exp() must not overflow.
_MAX_LOG = np.log(40.0)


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

    def continuous(self) -> control.StateSpace:
        """Continuous-time equivalent of ``sys`` (zero-order hold), see :func:`d2c`."""
        return d2c(self.sys)

    def modal_table(self) -> list[Mode]:
        """Modes of ``sys``: frequency in Hz and damping ratio, by ascending frequency."""
        return modal_table(self.sys)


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
    """A and its derivatives: list of (state slice, d A_block / d p) per modal parameter."""
    A = np.zeros((st.nx, st.nx))
    derivs = []
    pos = 0
    for (start, size), sign in zip(st.blocks, st.signs, strict=True):
        sl = slice(start, start + size)
        if size == 2:
            theta = np.exp(min(theta_modal[pos], _MAX_LOG))
            decay = np.exp(min(theta_modal[pos + 1], _MAX_LOG))
            mu = np.exp(-decay - 1j * theta)
            A[sl, sl] = _pair_block(mu)
            derivs.append((sl, _pair_block(mu * (-1j * theta))
                           if theta_modal[pos] < _MAX_LOG else np.zeros((2, 2))))
            derivs.append((sl, _pair_block(mu * (-decay))
                           if theta_modal[pos + 1] < _MAX_LOG else np.zeros((2, 2))))
            pos += 2
        else:
            decay = np.exp(min(theta_modal[pos], _MAX_LOG))
            lam = sign * np.exp(-decay)
            A[sl, sl] = lam
            derivs.append((sl, np.array([[lam * (-decay) if theta_modal[pos] < _MAX_LOG
                                          else 0.0]])))
            pos += 1
    return A, derivs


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
) -> SubspaceResult:
    """The subspace estimate (:func:`n4sid`) with the smallest simulation error on ``data`` among
    the ``decimations`` tried (those leaving enough samples for the horizon).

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
    return add_innovations_gain(best, data)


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
) -> PemResult:
    """Prediction error estimate of ``x+ = A x + B u + K e, y = C x + D u + e`` of order ``nx``.

    Starts from the subspace estimate (:func:`initial_estimate`, or ``init``), brought to real
    modal form, and refines all parameters with ``scipy.optimize.least_squares`` (see the module
    docstring for the parameterisation, which keeps every pole inside the unit circle). With
    ``focus="prediction"`` the output-error model is refined first, then all parameters and K
    under the prediction-error criterion.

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
    if init is None:
        init = initial_estimate(data, int(nx), horizon=horizon, weighting=weighting,
                                feedthrough=feedthrough, estimate_x0=estimate_x0)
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

    T, blocks, signs, modal0 = _to_modal(np.asarray(init.sys.A))
    C0 = (np.asarray(init.sys.C) / sy[:, None]) @ T
    st0 = _Structure(blocks, signs, [0] * len(blocks), nx, nu, ny, feedthrough, False,
                     estimate_x0)
    Am = _modal_matrices(modal0, st0)[0]
    B0, D0, x00 = regress_bdx0(Am, C0, u, y, feedthrough=feedthrough, estimate_x0=estimate_x0)
    C0, B0, _, x00, gauge = _gauge_fix(C0, B0, np.zeros((nx, ny)), x00, blocks)
    st_oe = _Structure(blocks, signs, gauge, nx, nu, ny, feedthrough, False, estimate_x0)
    options = dict(method=method, tolerance=tolerance, max_evaluations=int(max_evaluations))
    theta0 = _pack(st_oe, modal0, B0, C0, D0, None, x00)
    theta, prob, sol = _minimise(u, y, st_oe, theta0, **options)
    if focus == "prediction":
        # the prediction criterion is refined from the output-error optimum: its deterministic
        # part is already consistent for open-loop data, and K then starts from the two-stage
        # estimate on its residuals, so the harder, noise-coupled problem starts close by
        A, _, B, C, D, _, x0 = _unpack(theta, st_oe)
        K0 = _stable_predictor_gain(
            A, C, _innovations_gain(A, B, C, D, x0, u, y, ar_order=2 * init.horizon[0]))
        st = _Structure(blocks, signs, gauge, nx, nu, ny, feedthrough, True, estimate_x0)
        theta_pe = _pack(st, theta[:st.n_modal], B, C, D, K0, x0)
        theta, prob, sol = _minimise(u, y, st, theta_pe, **options)
    else:
        st = st_oe
    A, _, B, C, D, K, x0 = _unpack(theta, st)
    e = prob._evaluate(theta)[2]
    sys = control.ss(A, B / su[None, :], C * sy[:, None], D * sy[:, None] / su[None, :], data.dt,
                     inputs=list(data.input_names), outputs=list(data.output_names))
    e_units = e * sy[None, :]
    cov = e_units.T @ e_units / e_units.shape[0]
    return PemResult(sys, K / sy[None, :], x0, prob.history, init, focus, str(sol.message),
                     int(sol.njev or 0), cov)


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


def _minimise(u, y, st: _Structure, theta0, *, method, tolerance, max_evaluations):
    """Run least_squares; returns (best parameters, problem with its history, solver result)."""
    prob = _Problem(u, y, st)
    if method == "auto":
        method = "lm" if y.size * theta0.size < 2_000_000 else "trf-lsmr"
    extra = {"tr_solver": "lsmr"} if method == "trf-lsmr" else {}
    sol = optimize.least_squares(
        prob.residuals, theta0, jac=prob.jacobian, method=method.split("-")[0], x_scale="jac",
        ftol=tolerance, xtol=tolerance, gtol=tolerance, max_nfev=max_evaluations, **extra,
    )
    theta = sol.x if prob.cost(sol.x) <= prob.cost(theta0) else theta0
    final_cost = prob.cost(theta)
    if not prob.history or prob.history[-1] != final_cost:
        prob.history.append(final_cost)
    return theta, prob, sol
