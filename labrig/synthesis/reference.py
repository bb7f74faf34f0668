"""The optimal full-order H-infinity level of a plant (a bound) and a controller verified on it.

``hinfsyn_reference`` gives what a structured design is compared with: ``bound``, the level no
controller of any order or structure beats (up to ``bound_tol``), and a full-order controller whose
closed-loop norm on the plant itself, recomputed by :func:`hinfnorm`, is ``gamma >= bound``. Routes
(``method`` of the result):

- ``"riccati"`` on a regular plant (D12 of full column rank, D21 of full row rank): a bisection
  on gamma with the exact two-Riccati test in the general form with D11 (Doyle, Glover,
  Khargonekar & Francis 1989, "State-space solutions to standard H2 and H-infinity control
  problems"; Glover & Doyle 1988, "State-space formulae for all stabilizing controllers that
  satisfy an H-infinity-norm bound and relations to risk sensitivity") on the plant itself
  (``regularization = 0``), its controls, measurements and state scaled first (the unscaled test
  accepted levels 7 % below the optimum on a plate FEM plant whose B2 is 1e-3 and C2 300). The
  test is necessary and sufficient there, so the highest level it rejects is a lower bound:
  ``bound`` is that level, ``bound_tol`` the bisection's ``rtol``. The controller is SLICOT
  SB10FD's central controller slightly above the level;
- ``"sb10ad"``: python-control's :func:`control.hinfsyn` (SLICOT SB10AD), on request, or on a
  regular plant of at most ``SB10AD_MAX_STATES`` states when the bisection fails numerically, and
  then only if its controller achieves the level it reports (to 1e-4); ``bound`` is that level.
  It is not the first choice: it reported 0.863 on COMPleib EB2 (optimum 1.7676, its controller
  reaches neither), took 171 s on the plate's 48-state design plant and did not finish in 10
  minutes on an 11-state plate plant with 25 controls, where the bisection takes about a second;
- ``"lmi"`` on a singular plant (rank conditions fail) of at most ``LMI_MAX_STATES`` states: the
  Gahinet-Apkarian projected LMIs (:mod:`labrig.synthesis.lmi`) give ``bound``; the controller
  comes from the regularised Riccati route below. A singular problem's optimum is an infimum that
  no controller attains, and an interior-point solver approaches it from above: ``bound`` is the
  lower of the LMI level and the verified ``gamma``, ``bound_tol`` the LMI's accuracy estimate
  widened by any excess of its level over ``gamma``;
- ``"riccati"`` on a larger singular plant: the plant is regularised by ``eps`` (extra performance
  outputs ``eps [x; u]`` and exogenous inputs ``eps [w_x; w_y]``, which can only raise the
  optimal level), bisection and SB10FD as above, over decreasing eps. The regularised level is an
  achievable level, not a lower bound: ``bound`` is the lower of it and ``gamma``, ``bound_tol``
  the relative change between the last two eps (an estimate only; ``regularization`` > 0 says so).

A plant with D22 != 0 is solved without D22 and the controller transformed back
(``K = K0 (I + D22 K0)^-1``), which leaves the optimal level unchanged.

Example::

    >>> import control, numpy as np
    >>> P = control.ss([[1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [2, 0]])
    >>> ref = hinfsyn_reference(P, nmeas=1, ncon=1)
    >>> ref.method, ref.gamma >= ref.bound * (1 - ref.bound_tol)
    ('riccati', True)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import slycot

from labrig.synthesis.hinfnorm import hinfnorm
from labrig.synthesis.lft import PlantParts, lft, split_plant
from labrig.synthesis.lmi import LMI_MAX_STATES, lmi_bound

SB10AD_MAX_STATES = 20
"""Largest plant order for which ``method="auto"`` falls back to SB10AD on a regular plant."""

METHODS = ("auto", "sb10ad", "riccati", "lmi")


@dataclass(frozen=True)
class ReferenceResult:
    """Result of :func:`hinfsyn_reference`.

    ``bound``: the optimal full-order level (no controller reaches a lower closed-loop norm, up to
    the relative tolerance ``bound_tol``); ``gamma``: the verified closed-loop norm of
    ``controller`` on the plant (``>= bound``); ``gamma_reported``: the level the solver reported
    for its controller (SB10AD's gamma, or the bisection level); ``method``: ``"sb10ad"``,
    ``"riccati"`` or ``"lmi"``; ``regularization``: the eps of the plant the controller was
    designed on (0: the plant itself).

    Example::

        >>> import control
        >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
        >>> ref = hinfsyn_reference(P, 1, 1)
        >>> round(ref.bound, 4), ref.bound <= ref.gamma
        (0.7071, True)
    """

    gamma: float
    gamma_reported: float
    controller: control.StateSpace
    method: str
    regularization: float
    bound: float
    bound_tol: float


def _full_rank(M: np.ndarray, rows: bool) -> bool:
    if M.size == 0:
        return False
    k = M.shape[0] if rows else M.shape[1]
    s = np.linalg.svd(M, compute_uv=False)
    return s.size >= k and s[k - 1] > 1e-10 * max(1.0, s[0])


def _quasi_triangular_eigvals(T: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real Schur form (1 x 1 and 2 x 2 diagonal blocks), without a new solve."""
    m = T.shape[0]
    lam = np.empty(m, dtype=complex)
    i = 0
    while i < m:
        if i + 1 < m and T[i + 1, i] != 0.0:
            a, b, c, d = T[i, i], T[i, i + 1], T[i + 1, i], T[i + 1, i + 1]
            root = np.sqrt(complex(0.25 * (a - d) ** 2 + b * c))
            lam[i], lam[i + 1] = 0.5 * (a + d) + root, 0.5 * (a + d) - root
            i += 2
        else:
            lam[i] = T[i, i]
            i += 1
    return lam


def _stable_subspace_ric(H: np.ndarray, tol: float) -> np.ndarray | None:
    """Stabilising solution X of the Riccati equation of Hamiltonian H, or None when H is not in
    dom(Ric) (eigenvalues on the imaginary axis, or a singular X1)."""
    n = H.shape[0] // 2
    try:
        T, Z, sdim = scipy.linalg.schur(H, sort="lhp")
    except np.linalg.LinAlgError:  # eigenvalues too close to the axis to be separated
        return None
    lam = _quasi_triangular_eigvals(T)
    if np.min(np.abs(lam.real)) <= tol * max(1.0, float(np.max(np.abs(lam)))):
        return None
    if sdim != n:
        return None
    X1, X2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(X1) > 1e12:
        return None
    X = np.linalg.solve(X1.T, X2.T).T
    return 0.5 * (X + X.T)


def riccati_feasible(parts: PlantParts, gamma: float, tol: float = 1e-9) -> bool:
    """DGKF / Glover-Doyle test: does a controller reach ``||T_zw|| < gamma``?

    ``parts`` is a :class:`~labrig.synthesis.lft.PlantParts` with D12 of full column rank, D21 of
    full row rank and no imaginary-axis zeros of P12, P21 (a regularised plant satisfies this).
    Conditions: gamma above the D11 bound, stabilising Riccati solutions X, Y >= 0 of the two
    Hamiltonians (with ``R = D1.^T D1. - diag(gamma^2 I, 0)``), and ``rho(X Y) < gamma^2``.

    Example::

        >>> import control
        >>> from labrig.synthesis.lft import split_plant
        >>> D = [[0, 0, 0], [0, 0, 1], [0, 1, 0]]
        >>> parts = split_plant(control.ss([[-1.0]], [[1, 0, 1]], [[1], [0], [1]], D), 1, 1)
        >>> riccati_feasible(parts, 10.0), riccati_feasible(parts, 0.1)
        (True, False)
    """
    A, B1, B2, C1, C2, D11, D12, D21 = (
        parts.A, parts.B1, parts.B2, parts.C1, parts.C2, parts.D11, parts.D12, parts.D21,
    )
    n, nw, nu, nz, ny = parts.sizes
    g2 = gamma * gamma
    # D11 condition: the parts of D11 no controller can act on.
    U, s, _ = np.linalg.svd(D12)
    Uperp = U[:, nu:]
    _, s, Vh = np.linalg.svd(D21)
    Vperp = Vh[ny:, :].T
    d11_bound = max(
        np.linalg.norm(Uperp.T @ D11, 2) if Uperp.size else 0.0,
        np.linalg.norm(D11 @ Vperp, 2) if Vperp.size else 0.0,
    )
    if gamma <= d11_bound * (1 + tol):
        return False
    B = np.hstack([B1, B2])
    D1 = np.hstack([D11, D12])
    R = D1.T @ D1 - scipy.linalg.block_diag(g2 * np.eye(nw), np.zeros((nu, nu)))
    Ri = np.linalg.solve(R, np.eye(R.shape[0]))
    H = np.block([[A, np.zeros((n, n))], [-C1.T @ C1, -A.T]]) - np.vstack(
        [B, -C1.T @ D1]
    ) @ Ri @ np.hstack([D1.T @ C1, B.T])
    C = np.vstack([C1, C2])
    Dc = np.vstack([D11, D21])
    Rt = Dc @ Dc.T - scipy.linalg.block_diag(g2 * np.eye(nz), np.zeros((ny, ny)))
    Rti = np.linalg.solve(Rt, np.eye(Rt.shape[0]))
    J = np.block([[A.T, np.zeros((n, n))], [-B1 @ B1.T, -A]]) - np.vstack(
        [C.T, -B1 @ Dc.T]
    ) @ Rti @ np.hstack([Dc @ B1.T, C])
    X = _stable_subspace_ric(H, tol)
    if X is None:
        return False
    Y = _stable_subspace_ric(J, tol)
    if Y is None:
        return False
    scale = max(1.0, float(np.max(np.abs(X))), float(np.max(np.abs(Y))))
    if min(np.min(np.linalg.eigvalsh(X)), np.min(np.linalg.eigvalsh(Y))) < -1e-8 * scale:
        return False
    return float(np.max(np.abs(np.linalg.eigvals(X @ Y)))) < g2 * (1 - tol)


def _regularise(P: control.StateSpace, nmeas: int, ncon: int, eps: float) -> control.StateSpace:
    """P with extra outputs ``eps [x; u]`` (before y) and inputs ``eps [w_x; w_y]`` (before u)."""
    p = split_plant(P, nmeas, ncon)
    n, nw, nu, nz, ny = p.sizes
    Z = np.zeros
    B1 = np.hstack([p.B1, eps * np.eye(n), Z((n, ny))])
    C1 = np.vstack([p.C1, eps * np.eye(n), Z((nu, n))])
    D11 = np.zeros((nz + n + nu, nw + n + ny))
    D11[:nz, :nw] = p.D11
    D12 = np.vstack([p.D12, Z((n, nu)), eps * np.eye(nu)])
    D21 = np.hstack([p.D21, Z((ny, n)), eps * np.eye(ny)])
    return control.ss(
        p.A,
        np.hstack([B1, p.B2]),
        np.vstack([C1, p.C2]),
        np.block([[D11, D12], [D21, np.zeros((ny, nu))]]),
    )


def _verified(P: control.StateSpace, K: control.StateSpace, nmeas: int, ncon: int) -> float:
    return float(hinfnorm(lft(P, K, nmeas, ncon))[0])


Undo = Callable[[control.StateSpace], control.StateSpace]


def hinfsyn_reference(
    P: control.StateSpace,
    nmeas: int,
    ncon: int,
    regularization: float = 1e-6,
    rtol: float = 1e-6,
    method: str = "auto",
) -> ReferenceResult:
    """Optimal full-order H-infinity level of P and a controller verified on P (module docstring).

    P (continuous ``control.StateSpace``) has inputs ``[w; u]`` and outputs ``[z; y]``;
    ``method`` is ``"auto"`` (the routes of the module docstring), ``"sb10ad"`` (regular plants
    only), ``"riccati"`` (exact on a regular plant, regularised otherwise) or ``"lmi"`` (the LMI
    bound for any plant; its cost grows like ``n^6``, see :mod:`labrig.synthesis.lmi`). The
    regularised route tries eps = ``regularization`` times 10, 1, 0.1 and 0.01 (relative to the
    largest entry of P's matrices) until two levels agree to 1e-5; ``rtol`` is the relative
    accuracy of the bisections on gamma.

    Example::

        >>> import control
        >>> P = control.ss([[1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
        >>> ref = hinfsyn_reference(P, 1, 1)          # D21 = 0: singular, the LMI route
        >>> ref.method, round(ref.bound, 3), round(ref.gamma, 3)
        ('lmi', 1.0, 1.0)
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    parts = split_plant(P, nmeas, ncon)
    if parts.dt != 0:
        raise ValueError("hinfsyn_reference needs a continuous-time plant (P.dt == 0)")
    D22 = parts.D22
    P0 = P
    if np.any(D22):
        D = np.array(P.D, dtype=float)
        D[-nmeas:, -ncon:] = 0.0
        P0 = control.ss(P.A, P.B, P.C, D)

    def undo_d22(K0: control.StateSpace) -> control.StateSpace:
        if not np.any(D22):
            return K0
        return control.feedback(K0, control.ss([], [], [], D22), sign=-1)

    n = parts.A.shape[0]
    regular = _full_rank(parts.D12, rows=False) and _full_rank(parts.D21, rows=True)
    if method == "sb10ad" and not regular:
        raise ValueError(
            "method='sb10ad' needs D12 of full column rank and D21 of full row rank"
        )
    if method == "sb10ad":
        found = _sb10ad_reference(P, P0, nmeas, ncon, undo_d22)
        if found is None:
            raise ValueError("P: SB10AD found no stabilising controller")
        return found
    if method == "lmi":
        return _lmi_reference(P, P0, nmeas, ncon, regularization, rtol, undo_d22, regular)
    if regular:
        exact = _riccati_route(P, P0, nmeas, ncon, 0.0, rtol, undo_d22)
        if exact is not None:
            return exact
        if method == "auto" and n <= SB10AD_MAX_STATES:
            found = _sb10ad_reference(P, P0, nmeas, ncon, undo_d22)
            if found is not None and found.gamma <= found.gamma_reported * (1 + 1e-4):
                return found
    if method == "auto" and n <= LMI_MAX_STATES:
        return _lmi_reference(P, P0, nmeas, ncon, regularization, rtol, undo_d22, regular)
    return _no_controller_check(_regularised_reference(P, P0, nmeas, ncon, regularization, rtol,
                                                       undo_d22))


def _no_controller_check(found: ReferenceResult | None) -> ReferenceResult:
    if found is None:
        raise ValueError(
            "P: no stabilising full-order controller was found (is (A, B2) stabilisable and "
            "(C2, A) detectable?)"
        )
    return found


def _sb10ad_reference(
    P: control.StateSpace, P0: control.StateSpace, nmeas: int, ncon: int, undo_d22: Undo
) -> ReferenceResult | None:
    """SB10AD's controller verified on P; ``bound`` is SB10AD's optimal level, its tolerance the
    default GTOL (sqrt of the machine epsilon). None when SB10AD raises."""
    try:
        K0, _, gam, _ = control.hinfsyn(P0, nmeas, ncon)
    except Exception:  # noqa: BLE001 - SB10AD signals failures of its assumptions by raising
        return None
    K = undo_d22(K0)
    gamma = _verified(P, K, nmeas, ncon)
    level = float(gam)
    return ReferenceResult(gamma, level, K, "sb10ad", 0.0, min(level, gamma),
                           float(np.sqrt(np.finfo(float).eps)))


def _lmi_reference(
    P: control.StateSpace,
    P0: control.StateSpace,
    nmeas: int,
    ncon: int,
    regularization: float,
    rtol: float,
    undo_d22: Undo,
    regular: bool,
) -> ReferenceResult:
    """The LMI bound with the controller of the exact (regular plant) or regularised Riccati
    route; ``bound`` never above the verified ``gamma`` (module docstring)."""
    lmi = lmi_bound(split_plant(P0, nmeas, ncon))
    ctrl = _riccati_route(P, P0, nmeas, ncon, 0.0, rtol, undo_d22) if regular else None
    if ctrl is None:
        ctrl = _regularised_reference(P, P0, nmeas, ncon, regularization, rtol, undo_d22)
    ctrl = _no_controller_check(ctrl)
    excess = max(0.0, (lmi.gamma - ctrl.gamma) / ctrl.gamma)
    return ReferenceResult(
        ctrl.gamma, ctrl.gamma_reported, ctrl.controller, "lmi", ctrl.regularization,
        min(lmi.gamma, ctrl.gamma), max(lmi.tol, excess),
    )


def _regularised_reference(
    P: control.StateSpace,
    P0: control.StateSpace,
    nmeas: int,
    ncon: int,
    regularization: float,
    rtol: float,
    undo_d22: Undo,
) -> ReferenceResult | None:
    """The regularised Riccati route over several eps: the lowest verified level, with ``bound``
    the lowest regularised level (or gamma if lower) and ``bound_tol`` the relative change of the
    level between the last two eps; None if every eps fails."""
    scale = max(1.0, float(np.max(np.abs(np.block([[P.A, P.B], [P.C, P.D]])))))
    best: ReferenceResult | None = None
    levels: list[float] = []
    for factor in (10.0, 1.0, 0.1, 0.01):
        eps = regularization * factor * scale
        found = _riccati_route(P, P0, nmeas, ncon, eps, rtol, undo_d22)
        if found is None:
            continue
        levels.append(found.gamma_reported)
        if best is None or found.gamma < best.gamma:
            best = found
        if len(levels) > 1 and abs(levels[-1] - levels[-2]) <= 1e-5 * levels[-1]:
            break
    if best is None:
        return None
    change = abs(levels[-1] - levels[-2]) / levels[-1] if len(levels) > 1 else 1.0
    return ReferenceResult(best.gamma, best.gamma_reported, best.controller, "riccati",
                           best.regularization, min(min(levels), best.gamma), max(change, rtol))


def _balanced(
    P: control.StateSpace, nmeas: int, ncon: int
) -> tuple[control.StateSpace, np.ndarray, np.ndarray]:
    """P with its controls and measurements scaled to unit column norms of ``[B2; D12]`` and row
    norms of ``[C2, D21]`` (``u = diag(su) u~``, ``y~ = diag(sy) y``) and its state diagonally
    balanced (LAPACK ``gebal`` on ``[[A, B], [C, 0]]``): the same closed-loop norms, a controller
    ``K~`` of the scaled plant being ``diag(su) K~ diag(sy)`` for P; returns ``(P~, su, sy)``."""
    p = split_plant(P, nmeas, ncon)
    n, nw, nu, nz, ny = p.sizes
    col = np.linalg.norm(np.vstack([p.B2, p.D12]), axis=0)
    row = np.linalg.norm(np.hstack([p.C2, p.D21]), axis=1)
    su = 1.0 / np.where(col > 0, col, 1.0)
    sy = 1.0 / np.where(row > 0, row, 1.0)
    B = np.hstack([p.B1, p.B2 * su[None, :]])
    C = np.vstack([p.C1, sy[:, None] * p.C2])
    D = np.block([[p.D11, p.D12 * su[None, :]], [sy[:, None] * p.D21, sy[:, None] * p.D22 * su]])
    m = max(B.shape[1], C.shape[0])
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n : n + B.shape[1]], M[n : n + C.shape[0], :n] = p.A, B, C
    _, (scaling, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    t = scaling[:n]
    scaled = control.ss(p.A * t[None, :] / t[:, None], B / t[:, None], C * t[None, :], D)
    return scaled, su, sy


def _riccati_route(
    P: control.StateSpace,
    P0: control.StateSpace,
    nmeas: int,
    ncon: int,
    eps: float,
    rtol: float,
    undo_d22: Undo,
) -> ReferenceResult | None:
    """Bisection with :func:`riccati_feasible` on P0 (``eps == 0``, a regular plant) or on P0
    regularised by ``eps``, and a controller from SB10FD slightly above the level, verified on P.
    ``bound`` is the highest level the test rejected. None when a step fails numerically."""
    plant = P0 if eps == 0 else _regularise(P0, nmeas, ncon, eps)
    plant, su, sy = _balanced(plant, nmeas, ncon)
    pr = split_plant(plant, nmeas, ncon)
    lo, hi = 0.0, 1.0
    while not riccati_feasible(pr, hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e12:
            return None
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if riccati_feasible(pr, mid):
            hi = mid
        else:
            lo = mid
    n, nw, nu, nz, ny = pr.sizes
    A = pr.A
    B = np.hstack([pr.B1, pr.B2])
    C = np.vstack([pr.C1, pr.C2])
    D = np.block([[pr.D11, pr.D12], [pr.D21, pr.D22]])
    best: tuple[float, control.StateSpace] | None = None

    def attempt(margin: float) -> bool:
        """SB10FD's central controller at ``hi (1 + margin)``, verified on P; True when it
        achieves that level (best is updated with any finite verified level)."""
        nonlocal best
        level = hi * (1 + margin)
        try:
            Ak, Bk, Ck, Dk, _ = slycot.sb10fd(n, nw + nu, nz + ny, ncon, nmeas, level, A, B, C, D)
        except Exception:  # noqa: BLE001 - SB10FD reports an unreachable level by raising
            return False
        K = undo_d22(control.ss(Ak, Bk * sy[None, :], su[:, None] * Ck,
                                su[:, None] * Dk * sy[None, :]))
        g = _verified(P, K, nmeas, ncon)
        if np.isfinite(g) and (best is None or g < best[0]):
            best = (g, K)
        return bool(np.isfinite(g) and g <= level * (1 + 1e-6))

    # Close to the optimum the central controller's entries grow and rounding spoils it: start at
    # a margin of 1e-3, go down while the controller still achieves its level, up until it does.
    if attempt(1e-3):
        for margin in (1e-4, 1e-5):
            if not attempt(margin):
                break
    else:
        for margin in (1e-2, 3e-2, 1e-1):
            if attempt(margin):
                break
    if best is None:
        return None
    return ReferenceResult(best[0], float(hi), best[1], "riccati", eps, lo, rtol)
