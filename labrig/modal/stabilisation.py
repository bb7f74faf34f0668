"""Stabilisation diagram and automatic selection of the physical poles.

Every pole of order n is compared with the nearest pole (in frequency) of the order before: it is
stable in frequency when they differ by less than ``tol_frequency`` (relative, default 1 %), in
damping by less than ``tol_damping`` (relative, 5 %), in vector when the MAC of their
participation factors exceeds ``min_mac`` (0.98); the PolyMAX conventions of Peeters et al.
(2004). The poles stable in all three, over all orders, are then grouped by hierarchical
clustering with the distance of Reynders, Houbrechts and De Roeck (2012, "Fully automated
(operational) modal analysis", Mech. Syst. Signal Process. 29)::

    d(i, j) = |lambda_i - lambda_j| / max(|lambda_i|, |lambda_j|) + 1 - MAC(l_i, l_j)

(average linkage, cut at ``max_distance``): a physical mode returns at nearly every order, so its
cluster is large, while spurious poles scatter. Clusters with at least ``min_count`` members are
the selected modes; each is represented by its member nearest to the cluster's median pole, and
the spread of its members is reported. Two close modes (the plate's 112.4 / 113.3 Hz pair) stay
apart because their participation vectors differ.

Example:
    >>> from labrig.modal.lscf import plscf
    >>> f = np.linspace(1.0, 30.0, 300)
    >>> s = 2j * np.pi * f
    >>> p = -0.6 + 2j * np.pi * 12.0
    >>> h = (1 / (s - p) + 1 / (s - np.conj(p)))[None, None, :]
    >>> d = stabilisation(plscf(f, h, orders=range(2, 16)))
    >>> sel = select_poles(d)
    >>> sel.frequencies_hz.round(3).tolist(), sel.damping_ratios.round(4).tolist()
    ([12.0], [0.008])
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.cluster.hierarchy as hierarchy
from numpy.typing import ArrayLike

from labrig.modal.lscf import LscfPoles

__all__ = ["STATUS_LABELS", "SelectedPoles", "StabilisationDiagram", "select_poles",
           "stabilisation"]

#: Pole status codes: new, stable frequency, + damping, + vector, all three.
STATUS_LABELS = ("new", "frequency", "frequency + damping", "frequency + vector", "stable")


def _mac_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC between the columns of a (n, p) and b (n, q): (p, q)."""
    num = np.abs(a.conj().T @ b) ** 2
    den = np.outer(np.sum(np.abs(a) ** 2, axis=0), np.sum(np.abs(b) ** 2, axis=0))
    return num / np.where(den > 0, den, 1.0)


@dataclass(frozen=True)
class StabilisationDiagram:
    """The physical poles of each order with their stability status.

    Attributes
    ----------
    orders : tuple of int
        Model orders, ascending.
    poles : list of numpy.ndarray
        Per order, the poles kept (rad/s): upper half plane, natural frequency inside the band,
        damping ratio in (0, max_damping).
    participation : list of numpy.ndarray
        Per order, (n_inputs, n_kept) participation factors of those poles.
    status : list of numpy.ndarray
        Per order, one code per pole (index into :data:`STATUS_LABELS`; the first order is
        all "new").
    band_hz : (float, float)
        Frequency band of the poles kept.
    tolerances : dict
        ``tol_frequency``, ``tol_damping``, ``min_mac``, ``max_damping``.
    """

    orders: tuple[int, ...]
    poles: list[np.ndarray]
    participation: list[np.ndarray]
    status: list[np.ndarray]
    band_hz: tuple[float, float]
    tolerances: dict

    def rows(self) -> np.ndarray:
        """(n_poles_total, 4) rows ``(order, frequency_hz, damping_ratio, status)``."""
        out = []
        for n, p, st in zip(self.orders, self.poles, self.status, strict=True):
            wn = np.abs(p)
            out.append(np.column_stack([np.full(p.size, n), wn / (2 * np.pi), -p.real / wn,
                                        st]))
        return np.vstack(out) if out else np.empty((0, 4))

    def figure(self, path: str | Path, *, frequencies_hz: ArrayLike | None = None,
               indicator: ArrayLike | None = None, selected_hz: ArrayLike | None = None,
               title: str = "") -> Path:
        """Write the diagram as a PNG: poles by order and frequency, marked by status, over a
        mode indicator (e.g. the first singular value of the FRF matrix, in dB) when given, and
        the selected modes as vertical lines. Returns the path.

        Examples
        --------
        >>> diagram.figure("stab.png", frequencies_hz=f, indicator=cmif_db)  # doctest: +SKIP
        """
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = self.rows()
        fig, ax = plt.subplots(figsize=(10, 5.5))
        styles = [("o", "0.65", 3, "new"), ("x", "tab:orange", 4, "stable frequency"),
                  ("d", "tab:purple", 3, "stable frequency + damping"),
                  ("v", "tab:blue", 3, "stable frequency + vector"),
                  ("s", "tab:green", 3, "stable (frequency, damping, vector)")]
        for code, (marker, colour, size, label) in enumerate(styles):
            sel = rows[:, 3] == code
            if sel.any():
                ax.plot(rows[sel, 1], rows[sel, 0], marker, color=colour, ms=size, ls="none",
                        mfc="none" if marker in "od" else colour, label=label, mew=0.8)
        if selected_hz is not None:
            for f in np.atleast_1d(np.asarray(selected_hz, dtype=float)):
                ax.axvline(f, color="tab:red", lw=0.6, alpha=0.6)
        ax.set_xlim(*self.band_hz)
        ax.set_xlabel("frequency (Hz)" + ("; red: selected modes" if selected_hz is not None
                                          else ""))
        ax.set_ylabel("model order")
        ax.set_ylim(self.orders[0] - 0.5, self.orders[-1] + 0.5)
        if frequencies_hz is not None and indicator is not None:
            ax2 = ax.twinx()
            ax2.plot(np.asarray(frequencies_hz), np.asarray(indicator), color="k", lw=0.7,
                     alpha=0.6)
            ax2.set_ylabel("mode indicator (dB)")
            ax.set_zorder(ax2.get_zorder() + 1)
            ax.patch.set_visible(False)
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
        ax.set_title(title or "stabilisation diagram (pLSCF)", fontsize=10)
        fig.tight_layout()
        out = Path(path)
        fig.savefig(out, dpi=120)
        plt.close(fig)
        return out


def stabilisation(lscf: LscfPoles, *, band_hz: tuple[float, float] | None = None,
                  max_damping: float = 0.2, tol_frequency: float = 0.01,
                  tol_damping: float = 0.05, min_mac: float = 0.98) -> StabilisationDiagram:
    """Keep the physical poles of each order and label their stability (module docstring).

    Parameters
    ----------
    lscf : LscfPoles
        Poles of :func:`labrig.modal.plscf`.
    band_hz : (float, float), optional
        Band of the poles kept (default the band fitted).
    max_damping : float
        Poles with a damping ratio at or above this are dropped (and all with damping <= 0).
    tol_frequency, tol_damping : float
        Relative changes from the previous order below which a pole is stable in frequency,
        damping.
    min_mac : float
        MAC of the participation factors above which a pole is stable in vector.

    Returns
    -------
    StabilisationDiagram

    Examples
    --------
    >>> stabilisation(plscf(f, h), band_hz=(2.0, 130.0)).rows()[:2]  # doctest: +SKIP
    """
    lo, hi = band_hz if band_hz is not None else lscf.band_hz
    poles, parts, status = [], [], []
    prev_p: np.ndarray | None = None
    prev_l: np.ndarray | None = None
    for p_all, l_all in zip(lscf.poles, lscf.participation, strict=True):
        with np.errstate(invalid="ignore", divide="ignore"):
            wn = np.abs(p_all)
            zeta = -p_all.real / wn
        keep = (np.isfinite(p_all) & (p_all.imag > 0) & (zeta > 0) & (zeta < max_damping)
                & (wn >= 2 * np.pi * lo) & (wn <= 2 * np.pi * hi))
        p, lv = p_all[keep], l_all[:, keep]
        order = np.argsort(np.abs(p))
        p, lv = p[order], lv[:, order]
        st = np.zeros(p.size, dtype=int)
        if prev_p is not None and prev_p.size and p.size:
            f, fp = np.abs(p), np.abs(prev_p)
            j = np.argmin(np.abs(f[:, None] - fp[None, :]), axis=1)
            z, zp = -p.real / f, -prev_p.real / fp
            ok_f = np.abs(f - fp[j]) / fp[j] < tol_frequency
            ok_d = np.abs(z - zp[j]) / zp[j] < tol_damping
            macs = _mac_vectors(lv, prev_l)[np.arange(p.size), j]
            ok_v = macs > min_mac
            st = np.where(ok_f, 1, 0)
            st = np.where(ok_f & ok_d, 2, st)
            st = np.where(ok_f & ok_v & ~ok_d, 3, st)
            st = np.where(ok_f & ok_d & ok_v, 4, st)
        poles.append(p)
        parts.append(lv)
        status.append(st)
        prev_p, prev_l = p, lv
    return StabilisationDiagram(tuple(lscf.orders), poles, parts, status, (float(lo), float(hi)),
                                {"tol_frequency": tol_frequency, "tol_damping": tol_damping,
                                 "min_mac": min_mac, "max_damping": max_damping})


@dataclass(frozen=True)
class SelectedPoles:
    """The poles picked automatically from a stabilisation diagram, one per physical mode.

    Attributes
    ----------
    poles : numpy.ndarray
        (n_modes,) representative poles (rad/s, upper half plane), by frequency.
    participation : numpy.ndarray
        (n_inputs, n_modes) their participation factors.
    counts : numpy.ndarray
        (n_modes,) stable poles in each mode's cluster (at most one per order, ideally).
    frequency_spread_hz, damping_spread : numpy.ndarray
        (n_modes,) standard deviation of the cluster's frequencies and damping ratios.
    orders : numpy.ndarray
        (n_modes,) order the representative pole comes from.
    """

    poles: np.ndarray
    participation: np.ndarray
    counts: np.ndarray
    frequency_spread_hz: np.ndarray
    damping_spread: np.ndarray
    orders: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.abs(self.poles) / (2 * np.pi)

    @property
    def damping_ratios(self) -> np.ndarray:
        return -self.poles.real / np.abs(self.poles)

    @property
    def n_modes(self) -> int:
        return int(self.poles.size)


def select_poles(diagram: StabilisationDiagram, *, max_distance: float = 0.02,
                 min_count: int | None = None, status: int = 4) -> SelectedPoles:
    """Select the physical modes of a stabilisation diagram by clustering (module docstring).

    Parameters
    ----------
    diagram : StabilisationDiagram
        The diagram.
    max_distance : float
        Cut of the clustering tree (the distance of Reynders et al. 2012).
    min_count : int, optional
        Fewest stable poles a cluster needs to count as a mode (default: half the orders of
        the diagram, at least 2).
    status : int
        Least status code of the poles clustered (default 4: stable in frequency, damping and
        vector).

    Returns
    -------
    SelectedPoles
        Possibly with no mode, when nothing is stable.

    Examples
    --------
    >>> select_poles(diagram, min_count=8).frequencies_hz  # doctest: +SKIP
    """
    if min_count is None:
        min_count = max(2, len(diagram.orders) // 2)
    p_list, l_list, o_list = [], [], []
    for n, p, lv, st in zip(diagram.orders, diagram.poles, diagram.participation,
                            diagram.status, strict=True):
        keep = st >= status if status < 4 else st == 4
        p_list.append(p[keep])
        l_list.append(lv[:, keep])
        o_list.append(np.full(int(keep.sum()), n))
    p = np.concatenate(p_list) if p_list else np.empty(0, complex)
    n_in = diagram.participation[0].shape[0] if diagram.participation else 0
    lv = np.concatenate(l_list, axis=1) if l_list else np.empty((n_in, 0), complex)
    orders = np.concatenate(o_list) if o_list else np.empty(0, int)
    empty = SelectedPoles(np.empty(0, complex), np.empty((n_in, 0), complex), np.empty(0, int),
                          np.empty(0), np.empty(0), np.empty(0, int))
    if p.size < max(2, min_count):
        return empty
    mag = np.abs(p)
    dist = (np.abs(p[:, None] - p[None, :]) / np.maximum(mag[:, None], mag[None, :])
            + 1.0 - _mac_vectors(lv, lv))
    dist = np.clip((dist + dist.T) / 2, 0.0, None)
    np.fill_diagonal(dist, 0.0)
    tree = hierarchy.linkage(dist[np.triu_indices(p.size, 1)], method="average")
    labels = hierarchy.fcluster(tree, t=max_distance, criterion="distance")
    reps, counts, fsd, zsd, rep_orders = [], [], [], [], []
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        if members.size < min_count:
            continue
        f = mag[members] / (2 * np.pi)
        z = -p[members].real / mag[members]
        fm, zm = np.median(f), np.median(z)
        best = members[int(np.argmin(np.abs(f - fm) / fm + np.abs(z - zm) / zm))]
        reps.append(best)
        counts.append(members.size)
        fsd.append(np.std(f))
        zsd.append(np.std(z))
        rep_orders.append(orders[best])
    if not reps:
        return empty
    idx = np.array(reps)
    order = np.argsort(mag[idx])
    return SelectedPoles(p[idx][order], lv[:, idx][:, order], np.array(counts)[order],
                         np.array(fsd)[order], np.array(zsd)[order], np.array(rep_orders)[order])
