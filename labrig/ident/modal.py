"""Modal view of linear models: modal tables, modal synthesis, and discrete-to-continuous maps."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg

__all__ = ["Mode", "d2c", "modal_statespace", "modal_table"]


@dataclass(frozen=True)
class Mode:
    """A pole seen as a mode: natural frequency (Hz), damping ratio, and the continuous pole.

    Real poles have damping ratio 1 (stable) or -1 (unstable).
    """

    frequency_hz: float
    damping_ratio: float
    pole: complex


def modal_table(sys: control.StateSpace) -> list[Mode]:
    """Modes of ``sys`` (continuous, or discrete mapped by ``s = log(z) / dt``), by frequency.

    One entry per complex-conjugate pair and per real pole; discrete poles at ``z = 0`` (pure
    delays) are left out, and a negative real discrete pole appears at the Nyquist frequency.

    Examples
    --------
    >>> sys = modal_statespace([10.0], [0.01], [[1.0]], [[1.0]])
    >>> m = modal_table(sys)[0]
    >>> round(m.frequency_hz, 6), round(m.damping_ratio, 6)
    (10.0, 0.01)
    """
    A = np.asarray(sys.A)
    poles = np.linalg.eigvals(A) if A.size else np.array([])
    if sys.isdtime(strict=True):
        poles = poles[np.abs(poles) > 0]  # z = 0 is a pure delay, without a continuous mode
        poles = np.log(poles.astype(complex)) / sys.dt
    modes = []
    for p in poles:
        if p.imag < 0:
            continue
        wn = abs(p)
        zeta = float(-p.real / wn) if wn > 0 else 1.0
        modes.append(Mode(float(wn / (2 * np.pi)), zeta, complex(p)))
    modes.sort(key=lambda m: m.frequency_hz)
    return modes


def modal_statespace(
    frequencies_hz: ArrayLike,
    damping_ratios: ArrayLike,
    input_gains: ArrayLike,
    output_gains: ArrayLike,
    *,
    feedthrough: ArrayLike | None = None,
    inputs: Sequence[str] | None = None,
    outputs: Sequence[str] | None = None,
) -> control.StateSpace:
    """Continuous modal model ``q'' + 2 zeta_r w_r q' + w_r^2 q = b_r^T u``, ``y = sum c_r q_r``.

    States are ``(q_r, q_r')`` per mode. ``input_gains`` is (n_modes, n_inputs) (modal
    participation of each input), ``output_gains`` (n_outputs, n_modes); each mode's static gain
    from input j to output i is ``c_ir b_rj / w_r^2``.

    Examples
    --------
    >>> sys = modal_statespace([8.0, 50.0], [0.01, 0.01], [[1.0], [1.0]], [[1.0, 1.0]])
    >>> sys.nstates, sys.ninputs, sys.noutputs
    (4, 1, 1)
    """
    f = np.atleast_1d(np.asarray(frequencies_hz, dtype=float))
    z = np.broadcast_to(np.asarray(damping_ratios, dtype=float), f.shape)
    b = np.atleast_2d(np.asarray(input_gains, dtype=float))
    c = np.atleast_2d(np.asarray(output_gains, dtype=float))
    n = f.size
    if np.any(f <= 0) or np.any(z < 0):
        raise ValueError("frequencies_hz must be positive and damping_ratios non-negative")
    if b.shape[0] != n:
        raise ValueError(f"input_gains must be (n_modes={n}, n_inputs), got {b.shape}")
    if c.shape[1] != n:
        raise ValueError(f"output_gains must be (n_outputs, n_modes={n}), got {c.shape}")
    w = 2 * np.pi * f
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, b.shape[1]))
    C = np.zeros((c.shape[0], 2 * n))
    for r in range(n):
        A[2 * r, 2 * r + 1] = 1.0
        A[2 * r + 1, 2 * r] = -w[r] ** 2
        A[2 * r + 1, 2 * r + 1] = -2 * z[r] * w[r]
        B[2 * r + 1] = b[r]
        C[:, 2 * r] = c[:, r]
    D = np.zeros((c.shape[0], b.shape[1])) if feedthrough is None else np.atleast_2d(feedthrough)
    kwargs = {}
    if inputs is not None:
        kwargs["inputs"] = list(inputs)
    if outputs is not None:
        kwargs["outputs"] = list(outputs)
    return control.ss(A, B, C, D, 0, **kwargs)


def d2c(sys: control.StateSpace) -> control.StateSpace:
    """Continuous model whose zero-order-hold discretisation is ``sys``.

    Inverts ``expm([[Ac, Bc], [0, 0]] dt) = [[A, B], [0, I]]`` with the principal matrix
    logarithm (Higham, 2008, "Functions of Matrices", ch. 11). Fails with ``ValueError`` for poles
    on the negative real axis, which have no real continuous counterpart.

    Examples
    --------
    >>> c = control.ss([[-1.0]], [[1.0]], [[1.0]], 0)
    >>> float(d2c(control.c2d(c, 0.1)).A[0, 0])  # doctest: +ELLIPSIS
    -1.0...
    """
    if not sys.isdtime(strict=True):
        raise ValueError("d2c needs a discrete model (dt > 0)")
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    nx, nu = B.shape
    poles = np.linalg.eigvals(A)
    if np.any((np.abs(poles.imag) < 1e-12) & (poles.real <= 0)):
        raise ValueError("the model has a pole on the negative real axis: no continuous equivalent")
    big = np.zeros((nx + nu, nx + nu))
    big[:nx, :nx], big[:nx, nx:], big[nx:, nx:] = A, B, np.eye(nu)
    log_big = np.real(linalg.logm(big)) / sys.dt
    return control.ss(log_big[:nx, :nx], log_big[:nx, nx:], sys.C, sys.D, 0,
                      inputs=list(sys.input_labels), outputs=list(sys.output_labels))
