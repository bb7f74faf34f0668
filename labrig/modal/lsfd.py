"""Least-squares frequency-domain (LSFD) residues and mode shapes for given poles.

With the poles fixed, the pole-residue model of every FRF entry is linear in its residues
(Peeters et al. 2004, "The PolyMAX frequency-domain method", eq. 8; Heylen, Lammens and Sas 1997,
"Modal Analysis Theory and Testing", sec. 3.4)::

    H_oi(jw) = sum_r [ R_r,oi / (jw - p_r) + conj(R_r,oi) / (jw - conj(p_r)) ]
               + UR_oi - LR_oi / w^2

with real upper (stiffness) and lower (mass) residuals for the modes above and below the band.
One real least-squares problem with the same basis for every entry solves all of them at once.
Each mode's residue matrix (outputs x inputs) is rank one for a physical mode; its dominant
singular pair gives the mode shape over the outputs and the participation over the inputs, and
the ratio of the second to the first singular value is reported (0 for a clean mode).

Example:
    >>> f = np.linspace(1.0, 30.0, 300)
    >>> s = 2j * np.pi * f
    >>> p = np.array([-0.6 + 2j * np.pi * 12.0])
    >>> R = np.array([[[1.0 + 0.5j], [-2.0 - 1.0j]]])          # (mode, output, input)
    >>> h = R[0][:, :, None] / (s - p[0]) + np.conj(R[0])[:, :, None] / (s - np.conj(p[0]))
    >>> fit = lsfd(f, h, p)
    >>> bool(np.allclose(fit.residues, R)), fit.relative_error < 1e-12
    (True, True)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from labrig.modal.result import ModalResult, modal_from_poles

__all__ = ["LsfdFit", "lsfd"]


@dataclass(frozen=True)
class LsfdFit:
    """Residues and residual terms of an LSFD fit.

    Attributes
    ----------
    poles : numpy.ndarray
        (n_modes,) the poles used (rad/s, upper half plane).
    residues : numpy.ndarray
        (n_modes, n_outputs, n_inputs) complex residues.
    upper_residual, lower_residual : numpy.ndarray
        (n_outputs, n_inputs) real residual terms (zeros when not fitted).
    frequencies_hz : numpy.ndarray
        The lines fitted.
    relative_error : float
        ``||H - H_fit|| / ||H||`` over all entries and lines.
    """

    poles: np.ndarray
    residues: np.ndarray
    upper_residual: np.ndarray
    lower_residual: np.ndarray
    frequencies_hz: np.ndarray
    relative_error: float

    def synthesise(self, frequencies_hz: ArrayLike) -> np.ndarray:
        """(n_outputs, n_inputs, n_f) response of the fitted model at ``frequencies_hz``."""
        f = np.atleast_1d(np.asarray(frequencies_hz, dtype=float))
        basis = _basis(f, self.poles, True, True)                 # (n_f, 2 m + 2) complex
        coef = _coefficients(self.residues, self.upper_residual, self.lower_residual)
        return np.transpose((basis @ coef).reshape(f.size, *self.residues.shape[1:]), (1, 2, 0))

    def rank_one_ratio(self) -> np.ndarray:
        """(n_modes,) second over first singular value of each residue matrix."""
        sv = np.linalg.svd(self.residues, compute_uv=False)
        if sv.shape[1] < 2:
            return np.zeros(self.residues.shape[0])
        return sv[:, 1] / sv[:, 0]

    def modes(self, sensors: Sequence[str], actuators: Sequence[str],
              method: str = "LSFD") -> ModalResult:
        """The modes: shapes over ``sensors`` (outputs) and participation over ``actuators``
        (inputs) from the dominant singular pair of each residue matrix."""
        u, sv, vh = np.linalg.svd(self.residues)
        shapes = (u[:, :, 0] * sv[:, :1]).T                         # (outputs, modes)
        part = vh[:, 0, :].T                                         # (inputs, modes)
        return modal_from_poles(self.poles, shapes, sensors, part, actuators, method)


def _basis(f: np.ndarray, poles: np.ndarray, upper: bool, lower: bool) -> np.ndarray:
    """Complex basis (n_f, 2 m [+1] [+1]) whose real coefficients are (Re R_r, Im R_r, UR, LR)."""
    s = 2j * np.pi * f[:, None]
    a = 1.0 / (s - poles[None, :])
    b = 1.0 / (s - np.conj(poles)[None, :])
    cols = [a + b, 1j * (a - b)]
    extra = []
    if upper:
        extra.append(np.ones((f.size, 1), dtype=complex))
    if lower:
        with np.errstate(divide="ignore"):
            extra.append((-1.0 / (2 * np.pi * f[:, None]) ** 2).astype(complex))
    m = poles.size
    basis = np.empty((f.size, 2 * m), dtype=complex)
    basis[:, 0::2], basis[:, 1::2] = cols
    return np.hstack([basis, *extra]) if extra else basis


def _coefficients(residues: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    m = residues.shape[0]
    flat = residues.reshape(m, -1)
    coef = np.empty((2 * m + 2, flat.shape[1]))
    coef[0:2 * m:2], coef[1:2 * m:2] = flat.real, flat.imag
    coef[2 * m], coef[2 * m + 1] = upper.ravel(), lower.ravel()
    return coef


def lsfd(frequencies_hz: ArrayLike, frf: ArrayLike, poles: ArrayLike, *,
         participation: ArrayLike | None = None, upper_residual: bool = True,
         lower_residual: bool = True) -> LsfdFit:
    """Residues of every FRF entry for the given poles, by linear least squares.

    Without ``participation`` every entry's residues are free (one shared basis, all entries
    at once). With the participation factors ``l_r`` of pLSCF the residues are constrained to
    rank one, ``R_r = v_r l_r^T``, and the mode shapes ``v_r`` are solved output by output
    (the PolyMAX LSFD of Peeters et al. 2004): two close modes then stay apart through their
    different participation.

    Parameters
    ----------
    frequencies_hz : array_like
        (n_f,) lines (Hz), all positive.
    frf : array_like
        (n_outputs, n_inputs, n_f) complex FRF matrix.
    poles : array_like
        (n_modes,) continuous poles (rad/s); the upper half-plane member of each pair.
    participation : array_like, optional
        (n_inputs, n_modes) participation factors of the poles (upper half plane).
    upper_residual, lower_residual : bool
        Fit the constant and the ``-1/w^2`` residual terms.

    Returns
    -------
    LsfdFit

    Raises
    ------
    ValueError
        For inconsistent shapes, a frequency at 0 with a lower residual, or too few lines.

    Examples
    --------
    >>> fit = lsfd(f, h, selected.poles)   # doctest: +SKIP
    >>> modes = fit.modes(frf.outputs, frf.inputs)  # doctest: +SKIP
    """
    f = np.asarray(frequencies_hz, dtype=float).ravel()
    h = np.asarray(frf, dtype=complex)
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    if h.ndim != 3 or h.shape[2] != f.size:
        raise ValueError(f"frf must be (n_outputs, n_inputs, n_f={f.size}), got {h.shape}")
    p = np.where(p.imag < 0, np.conj(p), p)
    if lower_residual and np.any(f <= 0):
        raise ValueError("a lower residual needs all frequencies > 0")
    n_o, n_i, n_f = h.shape
    if participation is not None:
        lv = np.array(participation, dtype=complex, ndmin=2)
        if lv.shape != (n_i, p.size):
            raise ValueError(f"participation must be (n_inputs={n_i}, n_modes={p.size}), got "
                             f"{lv.shape}")
        lv = np.where(np.asarray(poles).imag < 0, np.conj(lv), lv)
        return _lsfd_rank_one(f, h, p, lv, upper_residual, lower_residual)
    basis = _basis(f, p, upper_residual, lower_residual)
    if 2 * n_f < basis.shape[1]:
        raise ValueError(f"{n_f} lines are too few for {p.size} modes and the residual terms")
    A = np.vstack([basis.real, basis.imag])
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    rhs = np.transpose(h, (2, 0, 1)).reshape(n_f, n_o * n_i)
    B = np.vstack([rhs.real, rhs.imag])
    coef, *_ = np.linalg.lstsq(A / scale, B, rcond=None)
    coef = coef / scale[:, None]
    m = p.size
    residues = (coef[0:2 * m:2] + 1j * coef[1:2 * m:2]).reshape(m, n_o, n_i)
    k = 2 * m
    upper = coef[k].reshape(n_o, n_i) if upper_residual else np.zeros((n_o, n_i))
    k += int(upper_residual)
    lower = coef[k].reshape(n_o, n_i) if lower_residual else np.zeros((n_o, n_i))
    fitted = (basis @ coef).T.reshape(n_o, n_i, n_f)
    err = float(np.linalg.norm(fitted - h) / np.linalg.norm(h)) if np.any(h) else 0.0
    return LsfdFit(p, residues, upper, lower, f, err)


def _lsfd_rank_one(f: np.ndarray, h: np.ndarray, p: np.ndarray, lv: np.ndarray, upper: bool,
                   lower: bool) -> LsfdFit:
    """LSFD with residues ``v_r l_r^T``: real unknowns (Re v_or, Im v_or) per mode and the
    residuals per input, the same design matrix for every output."""
    n_o, n_i, n_f = h.shape
    m = p.size
    s = 2j * np.pi * f[:, None]
    a = 1.0 / (s - p[None, :])                                   # (n_f, m)
    b = 1.0 / (s - np.conj(p)[None, :])
    # rows (f, i); columns: per mode Re v, Im v; then UR_i, LR_i
    ta = a[:, None, :] * lv[None, :, :]                           # (n_f, n_i, m)
    tb = b[:, None, :] * np.conj(lv)[None, :, :]
    cols = [ta + tb, 1j * (ta - tb)]
    design = np.empty((n_f, n_i, 2 * m), dtype=complex)
    design[:, :, 0::2], design[:, :, 1::2] = cols
    extra = []
    eye = np.broadcast_to(np.eye(n_i, dtype=complex), (n_f, n_i, n_i))
    if upper:
        extra.append(eye)
    if lower:
        extra.append(eye * (-1.0 / (2 * np.pi * f) ** 2)[:, None, None])
    design = np.concatenate([design, *extra], axis=2).reshape(n_f * n_i, -1)
    if 2 * n_f * n_i < design.shape[1]:
        raise ValueError(f"{n_f} lines are too few for {m} modes and the residual terms")
    A = np.vstack([design.real, design.imag])
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    rhs = np.transpose(h, (2, 1, 0)).reshape(n_f * n_i, n_o)      # rows (f, i), one column per o
    coef, *_ = np.linalg.lstsq(A / scale, np.vstack([rhs.real, rhs.imag]), rcond=None)
    coef = coef / scale[:, None]                                  # (2 m + extras, n_o)
    v = (coef[0:2 * m:2] + 1j * coef[1:2 * m:2])                  # (m, n_o)
    residues = v[:, :, None] * lv.T[:, None, :]                   # (m, n_o, n_i)
    k = 2 * m
    ur = coef[k:k + n_i].T if upper else np.zeros((n_o, n_i))
    k += n_i * int(upper)
    lr = coef[k:k + n_i].T if lower else np.zeros((n_o, n_i))
    fitted = (design @ coef).reshape(n_f, n_i, n_o).transpose(2, 1, 0)
    err = float(np.linalg.norm(fitted - h) / np.linalg.norm(h)) if np.any(h) else 0.0
    return LsfdFit(p, residues, ur, lr, f, err)
