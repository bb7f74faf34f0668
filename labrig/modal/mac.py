"""Modal assurance criterion, mode pairing and the MAC figure.

MAC (Allemang and Brown 1982, "A correlation coefficient for modal vector analysis", IMAC I):
``MAC(a, b) = |a^H b|^2 / ((a^H a)(b^H b))`` for complex vectors, 1 for collinear shapes, 0 for
orthogonal ones; it is blind to a complex scale, so shapes need no common normalisation. Modes of
two sets are paired by the assignment that maximises the summed MAC (the Hungarian algorithm,
``scipy.optimize.linear_sum_assignment``), or by MAC within a frequency window.

Example:
    >>> a = np.array([[1.0, 1.0], [1.0, -1.0]])
    >>> mac(a, a).round(6).tolist()
    [[1.0, 0.0], [0.0, 1.0]]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from labrig.modal.result import ModalResult

__all__ = ["ModeComparison", "compare_modes", "mac", "mac_figure"]


def mac(phi_a: ArrayLike, phi_b: ArrayLike) -> np.ndarray:
    """(n_a, n_b) MAC between the columns of ``phi_a`` (n, n_a) and ``phi_b`` (n, n_b).

    Parameters
    ----------
    phi_a, phi_b : array_like
        Mode shapes as columns, real or complex, over the same n points.

    Returns
    -------
    numpy.ndarray
        MAC values in [0, 1].

    Raises
    ------
    ValueError
        When the shapes do not have the same number of points, or a shape is zero.

    Examples
    --------
    >>> float(mac([[1.0], [2.0]], [[2j], [4j]])[0, 0])
    1.0
    """
    a = np.array(phi_a, dtype=complex, ndmin=2)
    b = np.array(phi_b, dtype=complex, ndmin=2)
    if a.ndim != 2 or b.ndim != 2 or a.shape[0] != b.shape[0]:
        raise ValueError(f"phi_a and phi_b must be (n_points, n_modes) over the same points, got "
                         f"{a.shape} and {b.shape}")
    na = np.sum(np.abs(a) ** 2, axis=0)
    nb = np.sum(np.abs(b) ** 2, axis=0)
    if np.any(na == 0) or np.any(nb == 0):
        raise ValueError("a mode shape is zero")
    return np.abs(a.conj().T @ b) ** 2 / np.outer(na, nb)


@dataclass(frozen=True)
class ModeComparison:
    """Identified modes paired with reference modes (e.g. the FEM's or the simulator's).

    Attributes
    ----------
    mac : numpy.ndarray
        (n_identified, n_reference) MAC matrix.
    pairs : numpy.ndarray
        (n_pairs, 2) indices (identified, reference) of the paired modes, by identified order.
    frequency_error_percent : numpy.ndarray
        (n_pairs,) ``100 (f_id - f_ref) / f_ref``.
    damping_error_percent : numpy.ndarray
        (n_pairs,) ``100 (zeta_id - zeta_ref) / zeta_ref``.
    paired_mac : numpy.ndarray
        (n_pairs,) MAC of each pair.
    unpaired_reference : numpy.ndarray
        Indices of reference modes no identified mode is paired with.
    """

    mac: np.ndarray
    pairs: np.ndarray
    frequency_error_percent: np.ndarray
    damping_error_percent: np.ndarray
    paired_mac: np.ndarray
    unpaired_reference: np.ndarray

    def table(self, identified: ModalResult, reference: ModalResult) -> np.ndarray:
        """(n_pairs, 7) rows ``(f_id, f_ref, error %, zeta_id, zeta_ref, error %, MAC)``."""
        i, r = self.pairs[:, 0], self.pairs[:, 1]
        return np.column_stack([
            identified.frequencies_hz[i], reference.frequencies_hz[r],
            self.frequency_error_percent, identified.damping_ratios[i],
            reference.damping_ratios[r], self.damping_error_percent, self.paired_mac])


def compare_modes(identified: ModalResult, reference: ModalResult, *, min_mac: float = 0.5,
                  max_frequency_error: float = 0.1) -> ModeComparison:
    """Pair identified modes with reference modes over the sensors both name.

    The pairing maximises the summed MAC (Hungarian algorithm) over the pairs whose frequencies
    are within ``max_frequency_error`` (relative) of each other; pairs with a MAC below
    ``min_mac`` are dropped.

    Parameters
    ----------
    identified, reference : ModalResult
        The two mode sets; shapes are compared on the sensors they share, in the reference's
        order.
    min_mac : float
        Least MAC of a pair.
    max_frequency_error : float
        Largest relative frequency difference of a pair.

    Returns
    -------
    ModeComparison

    Raises
    ------
    ValueError
        When the two sets share no sensor.

    Examples
    --------
    >>> ref = ModalResult([10.0, 20.0], [0.01, 0.01], [[1.0, 1.0], [1.0, -1.0]], ["a", "b"])
    >>> idf = ModalResult([20.2], [0.012], [[0.9], [-1.0]], ["a", "b"])
    >>> c = compare_modes(idf, ref)
    >>> c.pairs.tolist(), c.frequency_error_percent.round(2).tolist(), c.unpaired_reference
    ([[0, 1]], [1.0], array([0]))
    """
    common = [s for s in reference.sensors if s in identified.sensors]
    if not common:
        raise ValueError(f"the mode sets share no sensor: {list(identified.sensors)} and "
                         f"{list(reference.sensors)}")
    ia = [identified.sensors.index(s) for s in common]
    ib = [reference.sensors.index(s) for s in common]
    m = mac(identified.shapes[ia], reference.shapes[ib])
    fi, fr = identified.frequencies_hz, reference.frequencies_hz
    rel = np.abs(fi[:, None] - fr[None, :]) / fr[None, :]
    score = np.where(rel <= max_frequency_error, m, 0.0)
    rows, cols = scipy.optimize.linear_sum_assignment(-score)
    keep = score[rows, cols] >= min_mac
    rows, cols = rows[keep], cols[keep]
    order = np.argsort(rows)
    pairs = np.column_stack([rows[order], cols[order]]).astype(int).reshape(-1, 2)
    i, r = pairs[:, 0], pairs[:, 1]
    zr = reference.damping_ratios[r]
    with np.errstate(divide="ignore", invalid="ignore"):
        derr = np.where(zr != 0, 100 * (identified.damping_ratios[i] - zr) / zr, np.nan)
    return ModeComparison(m, pairs, 100 * (fi[i] - fr[r]) / fr[r], derr, m[i, r],
                          np.setdiff1d(np.arange(reference.n_modes), r))


def mac_figure(path: str | Path, identified: ModalResult, reference: ModalResult, *,
               labels: Sequence[str] = ("identified", "reference"),
               title: str = "") -> Path:
    """Write the MAC matrix of two mode sets as a PNG (numbers in the cells); returns the path.

    Examples
    --------
    >>> mac_figure("mac.png", modes, fem_modes, labels=("test", "FEM"))  # doctest: +SKIP
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    common = [s for s in reference.sensors if s in identified.sensors]
    m = mac(identified.shapes[[identified.sensors.index(s) for s in common]],
            reference.shapes[[reference.sensors.index(s) for s in common]])
    na, nb = m.shape
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * nb, 1.0 + 0.5 * na))
    im = ax.imshow(m, vmin=0, vmax=1, cmap="Blues", origin="upper", aspect="auto")
    for i in range(na):
        for j in range(nb):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if m[i, j] > 0.6 else "black")
    ax.set_xticks(range(nb), [f"{f:.1f}" for f in reference.frequencies_hz], rotation=90,
                  fontsize=7)
    ax.set_yticks(range(na), [f"{f:.1f}" for f in identified.frequencies_hz], fontsize=7)
    ax.set_xlabel(f"{labels[1]} modes (Hz)")
    ax.set_ylabel(f"{labels[0]} modes (Hz)")
    ax.set_title(title or f"MAC, {labels[0]} vs {labels[1]} ({len(common)} sensors)",
                 fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.05, label="MAC")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
