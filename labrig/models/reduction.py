"""From the electromechanical FEM to a reduced state-space model.

Steps: static condensation of the open-circuit sensor potentials (Guyan 1965, "Reduction of
stiffness and mass matrices", applied to the massless electric DOFs), modal reduction to the lowest
modes or a frequency band, modal damping ``diag(2 b_r Omega_r)``, and optionally the static
correction of the truncated modes (residual flexibility; Craig and Kurdila 2006, "Fundamentals of
Structural Dynamics", ch. 14). The state-space form per mode is Gawronski's modal form 2 with state
``(Omega_r q_r, dq_r/dt)`` (Gawronski 2004, "Advanced Structural Dynamics and Active Control of
Structures", sec. 2.2).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from labrig.models.structure import PiezoStructure

DENSE_LIMIT = 400
"""Below this many DOFs the eigenproblem is solved densely (LAPACK), above by Lanczos."""


@dataclass
class Condensed:
    """The structure with the sensor potentials condensed out.

    ``M u'' + K u = B_a v_a + f`` and ``v_s = C u + D v_a``.

    Attributes:
        K: stiffness with the sensors open (n, n), sparse: ``K_uu - K_us K_ss^-1 K_su``.
        B_a: load per actuator volt (n, n_a), dense: ``-(K_ua - K_us K_ss^-1 K_sa)``.
        C: sensor volts per displacement (n_s, n), dense: ``-K_ss^-1 K_su``.
        D: sensor volts per actuator volt through the dielectric coupling (n_s, n_a).
    """

    K: sp.csr_matrix
    B_a: np.ndarray
    C: np.ndarray
    D: np.ndarray


def condense_sensors(structure: PiezoStructure) -> Condensed:
    """Statically condense the open-circuit (q = 0) sensor potentials.

    Example:
        >>> from labrig.models import beam
        >>> c = condense_sensors(beam(n_elements=20).structure)
        >>> c.C.shape, c.B_a.shape
        ((1, 42), (42, 2))
    """
    s = structure
    if s.sensors:
        Kss_inv = la.inv(s.K_ss)
        Kus = s.K_us.tocsr()
        K = (s.K - Kus @ sp.csr_matrix(Kss_inv) @ Kus.T).tocsr()
        C = -(Kss_inv @ Kus.T.toarray())
        D = -(Kss_inv @ s.K_as.T)
        B_a = -(s.K_ua.toarray() - Kus @ (Kss_inv @ s.K_as.T))
    else:
        K = s.K.tocsr()
        C = np.zeros((0, s.n_dof))
        D = np.zeros((0, len(s.actuators)))
        B_a = -s.K_ua.toarray()
    K = ((K + K.T) * 0.5).tocsr()
    return Condensed(K=K, B_a=np.asarray(B_a), C=np.asarray(C), D=np.asarray(D))


def _normalise(phi: np.ndarray, M: sp.spmatrix) -> np.ndarray:
    mass = np.einsum("ir,ir->r", phi, M @ phi)
    phi = phi / np.sqrt(mass)
    big = np.argmax(np.abs(phi), axis=0)
    sign = np.sign(phi[big, np.arange(phi.shape[1])])
    sign[sign == 0] = 1.0
    return phi * sign


def lowest_modes(
    K: sp.spmatrix, M: sp.spmatrix, n_modes: int, *, shift_rad_s: float = 2 * np.pi * 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """The ``n_modes`` lowest modes of ``K phi = omega^2 M phi``.

    Dense LAPACK below ``DENSE_LIMIT`` DOFs, otherwise implicitly restarted Lanczos in
    shift-invert mode (Ericsson and Ruhe 1980, "The spectral transformation Lanczos method for the
    numerical solution of large sparse generalized symmetric eigenvalue problems"; ARPACK through
    ``scipy.sparse.linalg.eigsh``) about ``-shift_rad_s^2``, with a sparse LU of
    ``K + shift^2 M`` and a fixed start vector. The default shift (0.1 Hz) lies well below the
    rigs' first modes and keeps ``K + shift^2 M`` well conditioned when the structure has
    rigid-body modes (a much smaller shift loses modes of a free plate).

    Returns:
        ``(omega_rad_s (r,), Phi (n, r))``, ascending, Phi mass-normalised with its largest
        entry positive.

    Example:
        >>> from labrig.models import beam
        >>> m = beam(n_elements=20)
        >>> w, phi = lowest_modes(m.K, m.M, 3)
        >>> phi.shape
        (42, 3)
    """
    n = K.shape[0]
    if not 1 <= n_modes <= n:
        raise ValueError(f"n_modes must be between 1 and {n}, got {n_modes}")
    if n <= DENSE_LIMIT or n_modes >= n - 1:
        lam, phi = la.eigh(_dense(K), _dense(M), subset_by_index=(0, n_modes - 1))
    else:
        v0 = np.random.default_rng(0).standard_normal(n)  # reproducible runs
        lam, phi = spla.eigsh(K.tocsr(), n_modes, M.tocsr(), sigma=-(shift_rad_s**2),
                              which="LM", v0=v0)
        order = np.argsort(lam)
        lam, phi = lam[order], phi[:, order]
    omega = np.sqrt(np.clip(lam, 0.0, None))
    return omega, _normalise(phi, M)


def _dense(A: sp.spmatrix | np.ndarray) -> np.ndarray:
    return A.toarray() if sp.issparse(A) else np.asarray(A)


def modes_in_band(
    K: sp.spmatrix, M: sp.spmatrix, band_hz: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """All modes with ``band_hz[0] <= f <= band_hz[1]``: ``(omega_rad_s (r,), Phi (n, r))``."""
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not 0 <= lo < hi:
        raise ValueError(f"band_hz must be (low, high) with 0 <= low < high, got {band_hz!r}")
    n = K.shape[0]
    k = min(n, 10)
    while True:
        omega, phi = lowest_modes(K, M, k)
        if omega[-1] / (2 * np.pi) > hi or k == n:
            break
        k = min(n, 2 * k)
    f = omega / (2 * np.pi)
    keep = (f >= lo) & (f <= hi)
    if not keep.any():
        raise ValueError(f"no mode lies in band_hz={band_hz!r}")
    return omega[keep], phi[:, keep]


def _damping(damping_ratio: float | Sequence[float], r: int) -> np.ndarray:
    zeta = np.broadcast_to(np.asarray(damping_ratio, dtype=float), (r,)) if np.ndim(
        damping_ratio
    ) == 0 else np.asarray(damping_ratio, dtype=float)
    if zeta.shape != (r,):
        raise ValueError(f"damping_ratio must be a scalar or {r} values, got {len(zeta)}")
    if np.any(zeta < 0) or np.any(zeta >= 1):
        raise ValueError(f"damping_ratio must lie in [0, 1), got {damping_ratio!r}")
    return np.array(zeta)


def modal_state_space(
    structure: PiezoStructure,
    *,
    n_modes: int | None = None,
    band_hz: tuple[float, float] | None = None,
    damping_ratio: float | Sequence[float] = 0.01,
    forces: Mapping[str, np.ndarray] | None = None,
    static_correction: bool = False,
    condensed: Condensed | None = None,
) -> control.StateSpace:
    """Reduce a piezo structure to a named modal state-space model.

    Inputs are the actuator voltages (V) followed by the force inputs (N, load vectors (n,) given in
    ``forces``), outputs the open-circuit sensor voltages (V). With ``static_correction`` the
    truncated modes' static response ``C (K^-1 - Phi_r Omega_r^-2 Phi_r^T) B`` is added to D.

    Example:
        >>> from labrig.models import beam
        >>> sys = modal_state_space(beam(n_elements=20).structure, n_modes=3)
        >>> sys.nstates, sys.input_labels
        (6, ['act1', 'act2'])
    """
    c = condensed if condensed is not None else condense_sensors(structure)
    M = structure.M
    if band_hz is not None:
        if n_modes is not None:
            raise ValueError("give n_modes or band_hz, not both")
        omega, phi = modes_in_band(c.K, M, band_hz)
    else:
        omega, phi = lowest_modes(c.K, M, 10 if n_modes is None else int(n_modes))
    r = omega.size
    zeta = _damping(damping_ratio, r)
    loads = dict(forces or {})
    for name, vec in loads.items():
        if np.shape(vec) != (structure.n_dof,):
            raise ValueError(f"force {name!r} must be a load vector of shape ({structure.n_dof},)")
    B_u = np.column_stack([c.B_a] + [np.asarray(v, float)[:, None] for v in loads.values()])
    na = len(structure.actuators)
    D = np.zeros((len(structure.sensors), B_u.shape[1]))
    D[:, :na] = c.D

    b_modal = phi.T @ B_u
    c_modal = c.C @ phi
    A = np.zeros((2 * r, 2 * r))
    B = np.zeros((2 * r, B_u.shape[1]))
    C = np.zeros((len(structure.sensors), 2 * r))
    for k in range(r):
        i = 2 * k
        A[i, i + 1] = omega[k]
        A[i + 1, i] = -omega[k]
        A[i + 1, i + 1] = -2 * zeta[k] * omega[k]
        B[i + 1] = b_modal[k]
        C[:, i] = c_modal[:, k] / omega[k]
    if static_correction:
        static = spla.splu(c.K.tocsc()).solve(B_u)
        D += c.C @ static - c_modal @ (b_modal / omega[:, None] ** 2)
    names_in = list(structure.actuators) + list(loads)
    return control.ss(
        A, B, C, D, 0, inputs=names_in, outputs=list(structure.sensors),
        states=[f"{p}{k + 1}" for k in range(r) for p in ("wq", "dq")],
    )
