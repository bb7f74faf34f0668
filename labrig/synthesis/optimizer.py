"""Structured H-infinity synthesis: ``hinfstruct`` (the HIFOO / HANSO method in Python).

Method (Burke, Henrion, Lewis & Overton 2006, "HIFOO - a MATLAB package for fixed-order controller
design and H-infinity optimization"; Lewis & Overton 2013, "Nonsmooth optimization via quasi-Newton
methods"; Burke, Lewis & Overton 2005, "A robust gradient sampling algorithm for nonsmooth,
nonconvex optimization"), for every start:

1. stabilisation: BFGS on the spectral abscissa of the closed loop (spectral radius in discrete
   time) until it is below ``-stab_margin`` (or as low as it gets, if still negative);
2. BFGS with a weak Wolfe line search on the closed-loop H-infinity norm, whose gradient at the peak
   frequency comes from the top singular vectors (:meth:`ClosedLoop.hinf_gradient`); it stops when
   the smallest convex combination of the gradients at recent nearby iterates is small, when the
   line search fails, or when progress stalls;
3. gradient sampling when BFGS stalls: the least-norm element of the convex hull of gradients
   sampled in a small ball (plus the subgradients of every near-active peak frequency and of a
   repeated top singular value) gives a descent direction, with a decreasing sampling radius.

Several starts (the given initial controllers, a deterministic default and random ones drawn from a
seeded generator) are independent; they run in parallel through a ``concurrent.futures`` executor
(a ``ProcessPoolExecutor`` by default; a Dask ``client.get_executor()`` works too) and the best
result is kept. The returned ``gamma`` is recomputed with :func:`hinfnorm` on the closed loop.

On a cluster (or a local one), pass any ``concurrent.futures`` executor; with Dask (tested in
``tests/test_synthesis_optimizer.py``)::

    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, processes=True) as cluster, Client(cluster) as client:
        res = hinfstruct(P, law, nmeas, ncon, seed=0, executor=client.get_executor())

gives the same result as the default process pool for the same seed.

Example::

    >>> import control, numpy as np
    >>> from labrig.synthesis import StaticGain, hinfstruct
    >>> # plant dx = -x + w + u, z = [x; u], y = x: the optimum is k = -1
    >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
    >>> res = hinfstruct(P, StaticGain(1, 1), nmeas=1, ncon=1, starts=2, seed=0, workers=1)
    >>> round(res.gamma, 4)               # min over k of ||[1; k] / (s + 1 - k)||_inf
    0.7071
"""

from __future__ import annotations

import concurrent.futures
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.optimize

from labrig.errors import LabrigError
from labrig.synthesis.blocks import Tunable
from labrig.synthesis.hinfnorm import FrequencyResponse, hinfnorm
from labrig.synthesis.lft import (
    ClosedLoop,
    Interconnection,
    PlantParts,
    controller_gain,
    controller_gain_derivatives,
    split_plant,
)

DEFAULT_STARTS = 8


class NoStabilizingControllerError(LabrigError):
    """No start reached a stabilising controller; ``best_abscissa`` is the lowest closed-loop
    spectral abscissa (1/s; spectral radius in discrete time) reached, ``params`` where."""

    def __init__(self, best_abscissa: float, params: np.ndarray, discrete: bool = False):
        self.best_abscissa = float(best_abscissa)
        self.params = params
        what = "spectral radius" if discrete else "spectral abscissa"
        limit = "1" if discrete else "0"
        super().__init__(
            f"no stabilising controller of the given structure was found: the best closed-loop "
            f"{what} reached is {self.best_abscissa:.6g} (it must be below {limit}); try more "
            f"starts, another structure or an initial controller"
        )


@dataclass(frozen=True)
class Options:
    """Tuning of the optimizer (the defaults suit most problems).

    ``max_iterations`` bounds each BFGS run, ``tol`` is the relative stopping tolerance on the
    least-norm convex combination of recent gradients, ``stab_margin`` the spectral abscissa (1/s)
    at which the stabilisation phase stops (a target: a start that only reaches a smaller negative
    abscissa still goes on; starting the H-infinity phase away from the stability boundary finds
    better local minima), ``sample_radii`` the gradient-sampling radii (relative to
    ``max(1, |theta|)``), ``peak_rtol`` how close to gamma a second peak or singular value must be
    to contribute a subgradient, ``norm_tol`` the tolerance passed to :func:`hinfnorm`,
    ``constraint_penalty`` the weight ``mu`` of a violated constraint (see :func:`hinfstruct`).
    """

    max_iterations: int = 1000
    tol: float = 1e-6
    stab_margin: float = 0.1
    gradient_sampling: bool = True
    sample_radii: tuple[float, ...] = (1e-4, 1e-5, 1e-6)
    sampling_iterations: int = 10
    peak_rtol: float = 1e-4
    norm_tol: float = 1e-10
    constraint_penalty: float = 100.0


@dataclass
class StartInfo:
    """What one start did: its origin (``"initial"``, ``"default"``, ``"random"``), iterations of
    each phase, wall time (s), the gamma after each H-infinity iteration, the final gamma and
    spectral abscissa, the reason it stopped, and its parameters."""

    index: int
    origin: str
    iterations: dict[str, int]
    time_s: float
    gamma_history: list[float]
    gamma: float
    abscissa: float
    status: str
    params: np.ndarray


@dataclass
class HinfstructResult:
    """Result of :func:`hinfstruct`: the tuned ``controller`` (``control.StateSpace``, inputs the
    measurements, outputs the controls), its ``params``, the closed-loop H-infinity norm ``gamma``
    recomputed with :func:`hinfnorm` at ``omega_peak`` (rad/s), the ``structure`` tuned, one
    :class:`StartInfo` per start in ``info`` (their ``gamma`` includes a constraint's penalty)
    and, with a constraint, its closed-loop norm ``constraint_norm`` (at most 1 when met)."""

    controller: control.StateSpace
    params: np.ndarray
    gamma: float
    omega_peak: float
    structure: Tunable
    info: list[StartInfo] = field(default_factory=list)
    constraint_norm: float = float("nan")

    @property
    def best_start(self) -> StartInfo:
        """The start whose result was kept."""
        return min(self.info, key=lambda s: (s.gamma, s.abscissa))

    def values(self) -> dict[str, Any]:
        """Physical values of the tuned parameters (``structure.unpack(params)``)."""
        return self.structure.unpack(self.params)


# ----------------------------------------------------------------------------------------------
# Least-norm element of a convex hull


def min_norm_element(G: np.ndarray, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Least-norm point of the convex hull of the rows of ``G`` (m, n) and its weights (m,).

    Wolfe's algorithm (P. Wolfe 1976, "Finding the nearest point in a polytope").

    Example::

        >>> x, w = min_norm_element(np.array([[1.0, 1.0], [-1.0, 1.0]]))
        >>> np.round(x, 12).tolist(), np.round(w, 12).tolist()
        ([-0.0, 1.0], [0.5, 0.5])
    """
    G_in = np.atleast_2d(np.asarray(G, dtype=float))
    finite = np.all(np.isfinite(G_in), axis=1)
    full = np.zeros(G_in.shape[0])
    if not np.any(finite):
        return np.zeros(G_in.shape[1]), full
    # Work on rows scaled to a unit largest entry (no overflow in the Gram matrix).
    magnitude = max(float(np.max(np.abs(G_in[finite]))), 1e-300)
    G = G_in[finite] / magnitude
    m = G.shape[0]
    scale = max(float(np.max(np.sum(G * G, axis=1))), 1e-300)
    active = [int(np.argmin(np.sum(G * G, axis=1)))]
    weights = np.array([1.0])
    x = G[active[0]].copy()
    for _ in range(50 * m + 50):
        j = int(np.argmin(G @ x))
        if x @ x - G[j] @ x <= tol * scale or j in active:
            break
        active.append(j)
        weights = np.append(weights, 0.0)
        for _ in range(len(active) + 1):  # each pass drops at least one point
            S = G[active]
            k = len(active)
            M = np.zeros((k + 1, k + 1))
            M[:k, :k] = S @ S.T
            M[:k, k] = M[k, :k] = 1.0
            rhs = np.zeros(k + 1)
            rhs[k] = 1.0
            alpha = np.linalg.lstsq(M, rhs, rcond=None)[0][:k]
            if np.all(alpha > tol):
                weights = alpha
                break
            neg = alpha <= tol
            ratios = weights[neg] / np.maximum(weights[neg] - alpha[neg], 1e-300)
            theta = float(min(1.0, np.min(ratios)))
            weights = theta * alpha + (1.0 - theta) * weights
            keep = weights > tol
            if not np.any(keep):
                keep[np.argmax(weights)] = True
            active = [a for a, kp in zip(active, keep, strict=True) if kp]
            weights = weights[keep] / np.sum(weights[keep])
        x = weights @ G[active]
    full[np.flatnonzero(finite)[active]] = weights
    return magnitude * x, full


# ----------------------------------------------------------------------------------------------
# Objectives


class Objective:
    """The closed-loop functions of the controller parameters that the optimizer minimises.

    ``abscissa(theta)`` is the spectral abscissa (continuous) or spectral radius (discrete) of
    ``Acl`` with its gradient; ``hinf(theta)`` the H-infinity norm of ``T_zw`` (inf when unstable)
    with its gradient at the peak; ``subgradients(theta)`` the gradients of every near-active peak.

    Example::

        >>> import control, numpy as np
        >>> from labrig.synthesis.blocks import StaticGain
        >>> from labrig.synthesis.lft import split_plant
        >>> P = control.ss([[1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
        >>> obj = Objective(split_plant(P, 1, 1), StaticGain(1, 1))
        >>> float(obj.abscissa(np.array([-3.0]))[0])
        -2.0
    """

    def __init__(
        self,
        parts: PlantParts,
        controller: Tunable,
        options: Options | None = None,
        constraint: PlantParts | None = None,
    ):
        self.parts = parts
        self.controller = controller
        self.options = options or Options()
        self.net = Interconnection(parts, controller.n_states)
        self.discrete = parts.dt != 0
        self.omega_hint: float | None = None
        self.peaks: list[float] = []
        self.active_omegas: list[float] = []
        self.evaluations = 0
        # the hard constraint ||F_l(P_c, K)|| <= 1, as the exact penalty mu max(0, norm - 1)
        self.constraint_net = (
            None if constraint is None else Interconnection(constraint, controller.n_states)
        )
        self.constraint_hint: float | None = None
        self.constraint_omega: float | None = None

    def close(self, theta: np.ndarray) -> ClosedLoop | None:
        """The closed loop at ``theta``; None when it is not well posed or not finite (a line
        search can try huge steps, e.g. ``exp`` of a log-frequency parameter overflowing)."""
        with np.errstate(over="ignore", invalid="ignore"):
            Kt = controller_gain(*self.controller.matrices(theta))
            if not np.all(np.isfinite(Kt)):
                return None
            try:
                cl = self.net.close(Kt)
            except ValueError:
                return None
        return cl if np.all(np.isfinite(cl.Acl)) else None

    def _theta_gradient(self, theta: np.ndarray, GK: np.ndarray) -> np.ndarray:
        """``GK`` (a gradient with respect to ``Kt``) pulled back to the parameters: by the
        controller's own ``parameter_gradient`` where it has one (a sampled law's adjoint Tustin
        map), else by contracting with ``dKt/dtheta``."""
        pullback = getattr(self.controller, "parameter_gradient", None)
        if pullback is not None:
            return pullback(theta, GK)
        dK = controller_gain_derivatives(self.controller, theta)
        return np.tensordot(dK, GK, axes=([1, 2], [0, 1]))

    def abscissa(self, theta: np.ndarray, bound: float = np.inf) -> tuple[float, np.ndarray]:
        """Spectral abscissa (1/s) or radius of ``Acl`` and its gradient (a.e.)."""
        self.evaluations += 1
        cl = self.close(theta)
        if cl is None or not np.all(np.isfinite(cl.Acl)):
            return np.inf, np.zeros(theta.size)
        lam, vl, vr = scipy.linalg.eig(cl.Acl, left=True, right=True, check_finite=False)
        measure = np.abs(lam) if self.discrete else lam.real
        i = int(np.argmax(measure))
        g = self._theta_gradient(theta, cl.eigen_gradient(vl[:, i], vr[:, i], lam[i]))
        return float(measure[i]), g

    def _response(self, cl: ClosedLoop) -> FrequencyResponse:
        """The closed loop's frequency response, factorised once for the norm and the cheap
        lower bounds at remembered peaks."""
        return FrequencyResponse.from_arrays(cl.Acl, cl.Bcl, cl.Ccl, cl.Dcl, self.parts.dt)

    def _unstable(self, fr: FrequencyResponse) -> bool:
        lam = fr.poles
        return bool(np.any(np.abs(lam) >= 1.0 if self.discrete else lam.real >= 0.0))

    def _norm(self, fr: FrequencyResponse) -> tuple[float, float]:
        gamma, omega = hinfnorm(fr, tol=self.options.norm_tol, omega0=self.omega_hint)
        return float(gamma), float(omega)

    def _peak_gradients(
        self, cl: ClosedLoop, theta: np.ndarray, omega: float, level: float
    ) -> list[np.ndarray]:
        T, factor = cl.response(omega)
        U, S, Vh = np.linalg.svd(T)
        grads = []
        for k in range(S.size):
            if k > 0 and S[k] < level * (1.0 - self.options.peak_rtol):
                break
            GK = cl.hinf_gradient(factor, U[:, k], Vh[k].conj())
            grads.append(self._theta_gradient(theta, GK))
        return grads

    def hinf(self, theta: np.ndarray, bound: float = np.inf) -> tuple[float, np.ndarray | None]:
        """H-infinity norm of the closed loop (inf when unstable) and its gradient (a.e.).

        With a finite ``bound`` (the line search's sufficient-decrease level), a point whose
        ``sigma_max`` at one of the remembered peak frequencies already reaches ``bound`` is
        rejected without the full norm computation: the returned value is that lower bound and the
        gradient is None.
        """
        self.evaluations += 1
        cl = self.close(theta)
        if cl is None or not np.all(np.isfinite(cl.Acl)):
            return np.inf, np.zeros(theta.size)
        fr = self._response(cl)
        if np.isfinite(bound) and self.peaks:
            if self._unstable(fr):
                return np.inf, np.zeros(theta.size)
            lower = float(np.max(fr.sigma_max(np.array(self.peaks[-4:]))))
            if lower >= bound:
                return lower, None
        gamma, omega = self._norm(fr)
        if not np.isfinite(gamma):
            return np.inf, np.zeros(theta.size)
        if np.isfinite(omega) and omega > 0:
            self.omega_hint = omega
        self._remember_peak(omega)
        T, factor = cl.response(omega)
        U, S, Vh = np.linalg.svd(T)
        g = self._theta_gradient(theta, cl.hinf_gradient(factor, U[:, 0], Vh[0].conj()))
        if self.constraint_net is not None:
            excess, gc = self.constraint_excess(theta, cl.Kt)
            if not np.isfinite(excess):
                return np.inf, np.zeros(theta.size)
            if excess > 0.0:
                gamma += self.options.constraint_penalty * excess
                g = g + self.options.constraint_penalty * gc
        if not np.all(np.isfinite(g)):
            return np.inf, np.zeros(theta.size)
        return gamma, g

    def constraint_excess(
        self, theta: np.ndarray, Kt: np.ndarray | None = None
    ) -> tuple[float, np.ndarray]:
        """``||F_l(P_c, K)||_inf - 1`` of the constraint plant and its gradient (a.e.); inf when
        that loop is unstable or not well posed. Its peak frequency is kept in
        ``constraint_omega`` (and warm-starts the next evaluation)."""
        if self.constraint_net is None:
            raise ValueError("this objective has no constraint")
        if Kt is None:
            Kt = controller_gain(*self.controller.matrices(theta))
        try:
            cl = self.constraint_net.close(Kt)
        except ValueError:
            return np.inf, np.zeros(theta.size)
        if not np.all(np.isfinite(cl.Acl)):
            return np.inf, np.zeros(theta.size)
        fr = FrequencyResponse.from_arrays(cl.Acl, cl.Bcl, cl.Ccl, cl.Dcl, self.parts.dt)
        if self._unstable(fr):
            return np.inf, np.zeros(theta.size)
        level, omega = hinfnorm(fr, tol=self.options.norm_tol, omega0=self.constraint_hint)
        if np.isfinite(omega) and omega > 0:
            self.constraint_hint = omega
        self.constraint_omega = omega
        T, factor = cl.response(omega)
        U, _, Vh = np.linalg.svd(T)
        g = self._theta_gradient(theta, cl.hinf_gradient(factor, U[:, 0], Vh[0].conj()))
        return level - 1.0, g

    def _with_constraint(self, theta: np.ndarray, grads: list[np.ndarray]) -> list[np.ndarray]:
        """Subgradients of the penalised objective from those of the norm: shifted by the
        constraint's penalised gradient where it is violated, both sets where it is active."""
        if self.constraint_net is None or not grads:
            return grads
        excess, gc = self.constraint_excess(theta)
        if not np.isfinite(excess):
            return []
        shifted = [g + self.options.constraint_penalty * gc for g in grads]
        if excess > self.options.peak_rtol:
            return shifted
        if excess >= -self.options.peak_rtol:
            return grads + shifted
        return grads

    def _remember_peak(self, omega: float) -> None:
        for w in self.peaks:
            if w == omega or (np.isfinite(w) and abs(w - omega) <= 1e-3 * max(abs(w), 1e-12)):
                return
        self.peaks.append(omega)
        del self.peaks[:-8]

    @staticmethod
    def _sigma(fr: FrequencyResponse, omega: float) -> float:
        return float(fr.sigma_max(omega)[0])

    def frozen_gradient(self, theta: np.ndarray, omegas: Sequence[float]) -> np.ndarray | None:
        """Gradient of ``max_k sigma_max(T(j omega_k))`` over the given frequencies (the active
        peaks of a nearby point), None when the loop is unstable: the cheap gradient of the
        sampled points of gradient sampling, whose peaks are those of the centre to first order."""
        cl = self.close(theta)
        if cl is None:
            return None
        lam = np.linalg.eigvals(cl.Acl)
        if np.any(np.abs(lam) >= 1.0 if self.discrete else lam.real >= 0.0):
            return None
        best = None
        for w in omegas:
            T, factor = cl.response(w)
            U, S, Vh = np.linalg.svd(T)
            if best is None or S[0] > best[0]:
                best = (S[0], factor, U[:, 0], Vh[0].conj())
        if best is None:
            return None
        g = self._theta_gradient(theta, cl.hinf_gradient(best[1], best[2], best[3]))
        if self.constraint_net is not None and self.constraint_omega is not None:
            cc = self.constraint_net.close(cl.Kt)
            T, factor = cc.response(self.constraint_omega)
            U, S, Vh = np.linalg.svd(T)
            if S[0] > 1.0:
                gc = self._theta_gradient(theta, cc.hinf_gradient(factor, U[:, 0], Vh[0].conj()))
                g = g + self.options.constraint_penalty * gc
        return g

    def subgradients(self, theta: np.ndarray) -> list[np.ndarray]:
        """Gradients of every peak within ``peak_rtol`` of gamma (each remembered peak frequency is
        refined locally) and of every top singular value within ``peak_rtol`` of the largest.
        The active peak frequencies are left in ``active_omegas``."""
        self.active_omegas = []
        cl = self.close(theta)
        if cl is None:
            return []
        fr = self._response(cl)
        gamma, omega = self._norm(fr)
        if not np.isfinite(gamma):
            return []
        grads = self._peak_gradients(cl, theta, omega, gamma)
        self.active_omegas.append(omega)
        for w in self.peaks:
            if not (np.isfinite(w) and w > 0) or abs(w - omega) <= 1e-3 * max(omega, 1e-12):
                continue
            res = scipy.optimize.minimize_scalar(
                lambda lw: -self._sigma(fr, float(np.exp(lw))),
                bounds=(np.log(w) - 0.05, np.log(w) + 0.05),
                method="bounded",
                options={"xatol": 1e-7},
            )
            level = -float(res.fun)
            if level >= gamma * (1.0 - self.options.peak_rtol):
                grads += self._peak_gradients(cl, theta, float(np.exp(res.x)), gamma)
                self.active_omegas.append(float(np.exp(res.x)))
        return self._with_constraint(theta, grads)


# ----------------------------------------------------------------------------------------------
# BFGS with a weak Wolfe line search, and gradient sampling

FG = Callable[[np.ndarray, float], tuple[float, np.ndarray | None]]


def weak_wolfe(
    fg: FG, x: np.ndarray, f: float, g: np.ndarray, d: np.ndarray, c1: float = 1e-4,
    c2: float = 0.9, max_steps: int = 40,
) -> tuple[float, np.ndarray, float, np.ndarray, bool]:
    """Bracketing weak Wolfe line search of Lewis & Overton (2013); inf/nan count as too long.

    Returns ``(t, x_t, f_t, g_t, ok)``; when it fails, the last step that decreased f enough (or
    ``t = 0``) is returned with ``ok = False``.
    """
    gtd = float(g @ d)
    lo, hi, t = 0.0, np.inf, 1.0
    best = (0.0, x, f, g)
    for _ in range(max_steps):
        xt = x + t * d
        ft, gt = fg(xt, f + c1 * t * gtd)
        if gt is None or not np.isfinite(ft) or ft >= f + c1 * t * gtd:
            hi = t
        else:
            best = (t, xt, ft, gt)
            if gt @ d < c2 * gtd:
                lo = t
            else:
                return t, xt, ft, gt, True
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
        if hi - lo < 1e-14 * max(1.0, lo):
            break
    return (*best, False)


@dataclass
class _RunLog:
    iterations: int = 0
    history: list[float] = field(default_factory=list)
    status: str = ""


def bfgs(
    fg: FG,
    x0: np.ndarray,
    max_iterations: int,
    tol: float,
    stop_below: float = -np.inf,
    log: _RunLog | None = None,
) -> tuple[np.ndarray, float, np.ndarray, list[np.ndarray]]:
    """BFGS for nonsmooth functions (Lewis & Overton 2013): weak Wolfe steps, a stopping test on
    the least-norm convex combination of the gradients at the last few nearby iterates.

    Returns ``(x, f, g, recent_gradients)``; ``log`` receives iterations, f history and status.
    """
    log = log if log is not None else _RunLog()
    x = np.asarray(x0, dtype=float).copy()
    n = x.size
    f, g = fg(x, np.inf)
    log.history.append(f)
    if not np.isfinite(f) or g is None:
        log.status = "infinite at start"
        return x, f, g, [g]
    H = np.eye(n)
    recent: list[tuple[np.ndarray, np.ndarray]] = [(x, g)]
    scaled = False
    stall = failures = 0
    for _ in range(max_iterations):
        if f < stop_below:
            log.status = "target reached"
            break
        d = -H @ g
        if not g @ d < 0:
            H = np.eye(n)
            d = -g
        if not np.any(d):
            log.status = "zero gradient"
            break
        t, xn, fn, gn, ok = weak_wolfe(fg, x, f, g, d)
        log.iterations += 1
        if t == 0.0:
            log.status = "line search failed"
            break
        s, y = xn - x, gn - g
        sty = float(s @ y)
        f_old = f
        x, f, g = xn, fn, gn
        log.history.append(f)
        failures = 0 if ok else failures + 1
        if failures >= 3:
            log.status = "line search failed"
            break
        if sty > 0:
            if not scaled:
                H = (sty / float(y @ y)) * np.eye(n)
                scaled = True
            rho = 1.0 / sty
            Hy = H @ y
            H = (
                H
                - rho * (np.outer(s, Hy) + np.outer(Hy, s))
                + (rho * rho * (y @ Hy) + rho) * np.outer(s, s)
            )
        radius = 1e-4 * max(1.0, float(np.linalg.norm(x)))
        recent = [(xr, gr) for xr, gr in recent if np.linalg.norm(xr - x) <= radius][-n:]
        recent.append((x, g))
        dmin, _ = min_norm_element(np.array([gr for _, gr in recent]))
        if np.linalg.norm(dmin) <= tol * max(1.0, abs(f)):
            log.status = "converged"
            break
        stall = stall + 1 if f_old - f <= 1e-12 * max(1.0, abs(f)) else 0
        if stall >= 10:
            log.status = "stalled"
            break
    else:
        log.status = "max iterations"
    return x, f, g, [gr for _, gr in recent]


def gradient_sampling(
    obj: Objective,
    x: np.ndarray,
    f: float,
    options: Options,
    rng: np.random.Generator,
    log: _RunLog,
) -> tuple[np.ndarray, float]:
    """Gradient sampling (Burke, Lewis & Overton 2005) with the near-active peak subgradients."""
    n = x.size
    m = min(2 * n, n + 10)
    for rel in options.sample_radii:
        eps = rel * max(1.0, float(np.linalg.norm(x)))
        for _ in range(options.sampling_iterations):
            grads = obj.subgradients(x)
            if not grads:
                return x, f
            pts = rng.standard_normal((m, n))
            pts *= (eps * rng.uniform(size=(m, 1)) ** (1.0 / n)) / np.linalg.norm(
                pts, axis=1, keepdims=True
            )
            for p in pts:
                gp = obj.frozen_gradient(x + p, obj.active_omegas)
                if gp is not None:
                    grads.append(gp)
            dmin, _ = min_norm_element(np.array(grads))
            nd = float(np.linalg.norm(dmin))
            if nd <= options.tol * max(1.0, abs(f)):
                break
            d = -dmin
            t = 1.0
            moved = False
            for _ in range(30):
                level = f - 1e-8 * t * nd * nd
                ft, gt = obj.hinf(x + t * d, level)
                log.iterations += 1
                if gt is not None and np.isfinite(ft) and ft < level:
                    x, f = x + t * d, ft
                    log.history.append(f)
                    moved = True
                    break
                t *= 0.5
            if not moved:
                break
    return x, f


# ----------------------------------------------------------------------------------------------
# One start (a picklable work item) and the driver


@dataclass(frozen=True)
class _Problem:
    parts: PlantParts
    controller: Tunable
    options: Options
    constraint: PlantParts | None = None


def _run_start(
    problem: _Problem, index: int, origin: str, theta0: np.ndarray, seed: int
) -> StartInfo:
    """One start: stabilise, then BFGS on the H-infinity norm, then gradient sampling."""
    t0 = time.perf_counter()
    opts = problem.options
    obj = Objective(problem.parts, problem.controller, opts, problem.constraint)
    rng = np.random.default_rng(seed)
    stab_log, hinf_log, gs_log = _RunLog(), _RunLog(), _RunLog()
    # Re s < -margin maps to |z| < exp(-margin dt) in discrete time.
    target = np.exp(-opts.stab_margin * obj.parts.dt) if obj.discrete else -opts.stab_margin
    theta, alpha, _, _ = bfgs(
        obj.abscissa, theta0, opts.max_iterations, opts.tol, stop_below=target, log=stab_log
    )
    limit = 1.0 if obj.discrete else 0.0
    gamma = np.inf
    status = stab_log.status
    if alpha < limit:
        gamma = np.inf
        # BFGS stopped on a kink (a failed line search) is followed by gradient sampling, and
        # restarted from where that left it (a fresh curvature model) while this still pays and
        # the iteration budget lasts.
        for _ in range(4):
            before = gamma
            budget = opts.max_iterations - hinf_log.iterations
            theta, gamma, _, _ = bfgs(obj.hinf, theta, budget, opts.tol, log=hinf_log)
            if not (opts.gradient_sampling and np.isfinite(gamma)):
                break
            if hinf_log.status == "converged" and np.isfinite(before):
                break
            theta, gamma = gradient_sampling(obj, theta, gamma, opts, rng, gs_log)
            if hinf_log.iterations >= opts.max_iterations or not gamma < before * (1.0 - 1e-4):
                break
        status = hinf_log.status
        alpha = obj.abscissa(theta)[0]
    else:
        status = f"not stabilised ({stab_log.status})"
    return StartInfo(
        index=index,
        origin=origin,
        iterations={
            "stabilisation": stab_log.iterations,
            "bfgs": hinf_log.iterations,
            "sampling": gs_log.iterations,
        },
        time_s=time.perf_counter() - t0,
        gamma_history=[float(v) for v in hinf_log.history + gs_log.history],
        gamma=float(gamma),
        abscissa=float(alpha),
        status=status,
        params=np.asarray(theta, dtype=float),
    )


def _starting_points(
    controller: Tunable, starts: int, seed: int | None, initial: Sequence[np.ndarray]
) -> list[tuple[str, np.ndarray, int]]:
    seeds = np.random.SeedSequence(seed).spawn(starts + len(initial) + 1)
    points: list[tuple[str, np.ndarray, int]] = []
    for theta in initial:
        points.append(("initial", theta, int(seeds[len(points)].generate_state(1)[0])))
    default_seed = int(seeds[len(points)].generate_state(1)[0])
    points.append(("default", controller.default_params(), default_seed))
    for _ in range(starts):
        ss = seeds[len(points)]
        rng = np.random.default_rng(ss)
        points.append(("random", controller.initial_params(rng), int(ss.generate_state(1)[0])))
    return points


def _as_initial(controller: Tunable, initial: Any) -> list[np.ndarray]:
    if initial is None:
        return []
    items = initial if isinstance(initial, list | tuple) else [initial]
    out = []
    for i, item in enumerate(items):
        theta = np.asarray(item, dtype=float).ravel()
        if theta.shape != (controller.n_params,):
            raise ValueError(
                f"initial[{i}] must be a parameter vector of length {controller.n_params}, "
                f"got shape {np.shape(item)}"
            )
        out.append(theta)
    return out


def hinfstruct(
    P: control.StateSpace,
    controller: Tunable,
    nmeas: int,
    ncon: int,
    starts: int = DEFAULT_STARTS,
    seed: int | None = 0,
    executor: concurrent.futures.Executor | None = None,
    initial: np.ndarray | Sequence[np.ndarray] | None = None,
    workers: int | None = None,
    options: Options | None = None,
    constraint: control.StateSpace | None = None,
    default_start: bool = True,
) -> HinfstructResult:
    """Tune ``controller`` to minimise the H-infinity norm of the lower LFT of P with it.

    P (``control.StateSpace``) has inputs ``[w; u]`` and outputs ``[z; y]``: the last ``nmeas``
    outputs are measured and the last ``ncon`` inputs are controls, with ``u = K(s) y``.
    ``controller`` is any :class:`~labrig.synthesis.blocks.Tunable` (a block or a structure).
    Starts: each ``initial`` parameter vector, the structure's ``default_params()`` and ``starts``
    random ones from a generator seeded by ``seed`` (the same seed gives the same result whatever
    the executor). Starts run on ``executor`` (any ``concurrent.futures.Executor``, e.g. Dask's
    ``client.get_executor()``); by default a ``ProcessPoolExecutor`` with ``workers`` processes
    (all cores), or in this process when ``workers=1``. ``default_start=False`` leaves the
    default start out when ``initial`` (or ``starts``) gives better ones.

    ``constraint``: a second generalised plant (the same ``nmeas`` and ``ncon``, sampling period
    and unstable dynamics), closed by the same controller, whose closed-loop norm must stay at most
    1: a hard requirement next to the minimised norm, such as a weighted sensitivity for a
    stability margin (the "hard goals" of MATLAB's ``systune``). It is imposed by the exact
    penalty ``gamma + mu max(0, ||F_l(P_c, K)|| - 1)`` with ``mu = options.constraint_penalty``
    (exact when ``mu`` exceeds the constraint's Lagrange multiplier; Burke 1991, "An exact
    penalization viewpoint of constrained optimization"); the penalised function is as nonsmooth
    as the norm and is minimised the same way. ``constraint_norm`` of the result says whether it
    is met.

    Raises :class:`NoStabilizingControllerError` when no start stabilises the loop.

    Example (decentralized plate law, see :mod:`labrig.synthesis.structures`)::

        result = hinfstruct(P, Decentralized(LocalBlock(), 25), nmeas=25, ncon=25, seed=1)
        result.gamma, result.values()["p"], result.values()["fc"]
    """
    if not isinstance(controller, Tunable):
        raise TypeError(f"controller must be a Tunable block or structure, got {type(controller)}")
    parts = split_plant(P, nmeas, ncon)
    if controller.n_in != nmeas or controller.n_out != ncon:
        raise ValueError(
            f"controller has {controller.n_in} inputs and {controller.n_out} outputs, but the "
            f"plant has nmeas={nmeas} measurements and ncon={ncon} controls"
        )
    if int(starts) < 0:
        raise ValueError(f"starts must be >= 0, got {starts!r}")
    cparts = None
    if constraint is not None:
        cparts = split_plant(constraint, nmeas, ncon)
        if cparts.dt != parts.dt:
            raise ValueError(
                f"constraint has sampling period {cparts.dt}, the plant {parts.dt}: they must agree"
            )
    problem = _Problem(parts, controller, options or Options(), cparts)
    points = _starting_points(controller, int(starts), seed, _as_initial(controller, initial))
    if not default_start:
        points = [pt for pt in points if pt[0] != "default"]
        if not points:
            raise ValueError("default_start=False needs initial controllers or random starts")
    jobs = [(problem, i, origin, theta, s) for i, (origin, theta, s) in enumerate(points)]
    infos = _run_all(jobs, executor, workers)
    good = [s for s in infos if np.isfinite(s.gamma)]
    if not good:
        best = min(infos, key=lambda s: s.abscissa)
        raise NoStabilizingControllerError(best.abscissa, best.params, parts.dt != 0)
    best = min(good, key=lambda s: s.gamma)
    y_labels = list(P.output_labels[P.noutputs - nmeas :])
    u_labels = list(P.input_labels[P.ninputs - ncon :])
    A, B, C, D = controller.matrices(best.params)
    K = control.ss(A, B, C, D, parts.dt, inputs=y_labels, outputs=u_labels, name="K")
    cl = Interconnection(parts, controller.n_states).close(controller_gain(A, B, C, D))
    gamma, omega = hinfnorm(cl.statespace())
    constraint_norm = float("nan")
    if cparts is not None:
        closed = Interconnection(cparts, controller.n_states).close(controller_gain(A, B, C, D))
        constraint_norm = hinfnorm(closed.statespace())[0]
    return HinfstructResult(
        controller=K,
        params=best.params,
        gamma=float(gamma),
        omega_peak=float(omega),
        structure=controller,
        info=sorted(infos, key=lambda s: s.index),
        constraint_norm=constraint_norm,
    )


def _run_all(
    jobs: list[tuple[Any, ...]],
    executor: concurrent.futures.Executor | None,
    workers: int | None,
) -> list[StartInfo]:
    if executor is not None:
        futures = [executor.submit(_run_start, *job) for job in jobs]
        return [f.result() for f in futures]
    n_workers = min(len(jobs), workers or os.cpu_count() or 1)
    if n_workers <= 1:
        return [_run_start(*job) for job in jobs]
    with concurrent.futures.ProcessPoolExecutor(max_workers=n_workers) as pool:
        futures = [pool.submit(_run_start, *job) for job in jobs]
        return [f.result() for f in futures]
