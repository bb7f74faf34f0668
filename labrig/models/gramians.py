"""Gramians, Hankel singular values, balanced realisations and the modal controllability of actuator
groups (clusters of patches driven by one control signal).

Gramians solve the Lyapunov equations ``A Wc + Wc A' + B B' = 0`` and ``A' Wo + Wo A + C' C = 0``
(Bartels and Stewart 1972, "Solution of the matrix equation AX + XB = C", through scipy); the
balanced realisation is the square-root method (Laub, Heath, Paige and Ward 1987, "Computation of
system balancing transformations and other applications of simultaneous diagonalization
algorithms"), its truncation is balanced truncation (Moore 1981). For lightly damped structures in
modal form the gramians are almost diagonal, with per-mode values ``||B_r||^2 / (4 b_r Omega_r)``
and ``||C_r||^2 / (4 b_r Omega_r)`` (Gawronski 2004, "Advanced Structural Dynamics and Active
Control of Structures", sec. 4.3), which rank modes and actuator clusters without solving a Lyapunov
equation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as la


def _abcd(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    return (np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float),
            np.asarray(sys.D, float))


def gramians(sys: control.StateSpace) -> tuple[np.ndarray, np.ndarray]:
    """Controllability and observability gramians ``(Wc, Wo)``, each (n, n), of a stable system.

    Continuous or discrete (``sys.dt``).

    Example:
        >>> import control
        >>> Wc, Wo = gramians(control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]]))
        >>> float(Wc[0, 0]), float(Wo[0, 0])
        (0.5, 2.0)
    """
    A, B, C, _ = _abcd(sys)
    if sys.isdtime():
        if np.max(np.abs(la.eigvals(A)), initial=0.0) >= 1:
            raise ValueError("gramians: the system must be stable (|eig(A)| < 1)")
        Wc = la.solve_discrete_lyapunov(A, B @ B.T)
        Wo = la.solve_discrete_lyapunov(A.T, C.T @ C)
    else:
        if np.max(la.eigvals(A).real, initial=-1.0) >= 0:
            raise ValueError("gramians: the system must be stable (Re eig(A) < 0)")
        Wc = la.solve_continuous_lyapunov(A, -B @ B.T)
        Wo = la.solve_continuous_lyapunov(A.T, -C.T @ C)
    return (Wc + Wc.T) / 2, (Wo + Wo.T) / 2


def _factor(W: np.ndarray) -> np.ndarray:
    """A square factor L with W = L L' of a symmetric positive semidefinite W."""
    s, U = la.eigh(W)
    return U * np.sqrt(np.clip(s, 0.0, None))


def hankel_singular_values(sys: control.StateSpace) -> np.ndarray:
    """Hankel singular values (n,), descending, by the square-root method.

    Example:
        >>> import control
        >>> hankel_singular_values(control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]])).round(6)
        array([1.])
    """
    Wc, Wo = gramians(sys)
    return la.svdvals(_factor(Wo).T @ _factor(Wc))


def balanced_realization(
    sys: control.StateSpace, order: int | None = None, *, rtol: float = 1e-12
) -> tuple[control.StateSpace, np.ndarray]:
    """The balanced realisation of a stable system, truncated to ``order`` states if given.

    Without ``order``, states whose Hankel singular value is below ``rtol`` times the largest are
    dropped (they are uncontrollable or unobservable). Names of inputs and outputs are kept.

    Returns:
        ``(balanced system, Hankel singular values of the full system (n,))``; in the result
        ``Wc = Wo = diag(hsv[:order])``.

    Example:
        >>> from labrig.models import beam
        >>> sysb, hsv = balanced_realization(beam(n_elements=20).state_space(6), order=4)
        >>> sysb.nstates
        4
    """
    A, B, C, D = _abcd(sys)
    Wc, Wo = gramians(sys)
    Lc, Lo = _factor(Wc), _factor(Wo)
    Z, hsv, Yt = la.svd(Lo.T @ Lc)
    if order is None:
        order = int(np.sum(hsv > rtol * hsv[0])) if hsv.size and hsv[0] > 0 else 0
    if not 0 <= order <= hsv.size or (order and hsv[order - 1] <= 0):
        raise ValueError(f"order must be between 0 and the number of nonzero Hankel singular "
                         f"values, got {order}")
    scale = 1 / np.sqrt(hsv[:order])
    T = Lc @ Yt[:order].T * scale
    Ti = (Z[:, :order] * scale).T @ Lo.T
    out = control.ss(Ti @ A @ T, Ti @ B, C @ T, D, sys.dt, inputs=sys.input_labels,
                     outputs=sys.output_labels)
    return out, hsv


def group_inputs(
    sys: control.StateSpace, groups: Mapping[str, Sequence[str]]
) -> control.StateSpace:
    """Drive several inputs with one signal each: input ``g`` of the result is the sum of the inputs
    named in ``groups[g]`` (the same voltage on every patch of a cluster). Inputs in no group are
    dropped.

    Example:
        >>> from labrig.models import beam
        >>> sys = beam(n_elements=20).state_space(3)
        >>> group_inputs(sys, {"both": ["act1", "act2"]}).input_labels
        ['both']
    """
    A, B, C, D = _abcd(sys)
    G = np.zeros((B.shape[1], len(groups)))
    for k, (name, members) in enumerate(groups.items()):
        if isinstance(members, str) or not members:
            raise ValueError(f"groups[{name!r}] must be a non-empty list of input names")
        for m in members:
            if m not in sys.input_labels:
                raise ValueError(f"groups[{name!r}]: {m!r} is not an input of the system "
                                 f"({sys.input_labels})")
            G[sys.input_labels.index(m), k] = 1.0
    return control.ss(A, B @ G, C, D @ G, sys.dt, inputs=list(groups),
                      outputs=sys.output_labels, states=sys.state_labels)


@dataclass
class ModalGramians:
    """Per-mode controllability and observability of a structure in modal form.

    Attributes:
        frequencies_hz (r,), damping_ratio (r,): of each mode.
        controllability (r, g): exact gramian per mode (mean of its 2 x 2 diagonal block of Wc)
            for each input or group taken alone.
        controllability_approx (r, g): ``||B_r||^2 / (4 b_r Omega_r)`` for each input or group.
        observability (r,), observability_approx (r,): the same for Wo with all outputs.
        hsv_approx (r,): approximate Hankel singular value of each mode with all inputs,
            ``||B_r|| ||C_r|| / (4 b_r Omega_r)``.
        inputs: the input (group) names, columns of the controllability arrays.
    """

    frequencies_hz: np.ndarray
    damping_ratio: np.ndarray
    controllability: np.ndarray
    controllability_approx: np.ndarray
    observability: np.ndarray
    observability_approx: np.ndarray
    hsv_approx: np.ndarray
    inputs: list[str]


def _modal_blocks(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = A.shape[0]
    if n % 2:
        raise ValueError("modal_gramians: A must be in 2 x 2 modal blocks (an even order)")
    blocks = np.zeros_like(A, dtype=bool)
    for i in range(0, n, 2):
        blocks[i:i + 2, i:i + 2] = True
    if np.abs(A[~blocks]).max(initial=0.0) > 1e-9 * np.abs(A).max(initial=1.0):
        raise ValueError("modal_gramians: A must be block diagonal in 2 x 2 modal blocks, as "
                         "returned by state_space()")
    omega = np.sqrt(np.abs(A[0::2, 1::2].diagonal() * A[1::2, 0::2].diagonal()))
    zeta = -A[1::2, 1::2].diagonal() / (2 * omega)
    return omega, zeta


def modal_gramians(
    sys: control.StateSpace, groups: Mapping[str, Sequence[str]] | None = None
) -> ModalGramians:
    """Per-mode controllability (per input, or per group of inputs) and observability.

    Args:
        sys: a modal-form model as returned by ``state_space()``: 2 x 2 blocks per mode.
        groups: optional clusters, group name -> input names driven together (see
            :func:`group_inputs`); default every input alone.

    Example:
        >>> from labrig.models import beam
        >>> g = modal_gramians(beam(n_elements=20).state_space(4), {"both": ["act1", "act2"]})
        >>> g.controllability.shape
        (4, 1)
    """
    if groups is not None:
        sys = group_inputs(sys, groups)
    A, B, C, _ = _abcd(sys)
    omega, zeta = _modal_blocks(A)
    r = omega.size
    denom = 4 * zeta * omega
    Bm = B.reshape(r, 2, -1)
    Cm = C.reshape(C.shape[0], r, 2)
    ctrb_approx = np.sum(Bm**2, axis=1) / denom[:, None]
    obsv_approx = np.sum(Cm**2, axis=(0, 2)) / denom
    hsv_approx = np.linalg.norm(Bm, axis=(1, 2)) * np.linalg.norm(Cm, axis=(0, 2)) / denom
    ctrb = np.zeros((r, B.shape[1]))
    for k in range(B.shape[1]):
        Wc = la.solve_continuous_lyapunov(A, -np.outer(B[:, k], B[:, k]))
        ctrb[:, k] = Wc.diagonal().reshape(r, 2).mean(axis=1)
    Wo = la.solve_continuous_lyapunov(A.T, -C.T @ C)
    obsv = Wo.diagonal().reshape(r, 2).mean(axis=1)
    return ModalGramians(omega / (2 * np.pi), zeta, ctrb, ctrb_approx, obsv, obsv_approx,
                         hsv_approx, list(sys.input_labels))
