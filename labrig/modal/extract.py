"""Modal parameters from an FRF matrix: pLSCF poles, stabilisation, automatic selection, LSFD.

:func:`identify_modes` chains :func:`labrig.modal.plscf` (poles and participation factors at
each order), :func:`labrig.modal.stabilisation` and :func:`labrig.modal.select_poles` (the
physical modes, picked automatically) and :func:`labrig.modal.lsfd` (residues, hence mode
shapes over the outputs and participation over the inputs), and returns everything a report
needs, with the :class:`labrig.modal.ModalResult` as ``.modes``.

Example:
    >>> import control
    >>> from labrig.ident import modal_statespace
    >>> from labrig.modal import FrequencyResponse
    >>> sys = modal_statespace([10.0, 25.0], [0.02, 0.01], [[1.0, 0.5], [0.3, -1.0]],
    ...                        [[1.0, 0.2], [0.4, 1.0]])
    >>> f = np.linspace(2.0, 40.0, 400)
    >>> h = FrequencyResponse(f, control.frequency_response(sys, 2 * np.pi * f).complex,
    ...                       ["a1", "a2"], ["s1", "s2"])
    >>> a = identify_modes(h, orders=range(2, 16))
    >>> a.modes.frequencies_hz.round(4).tolist(), a.modes.damping_ratios.round(4).tolist()
    ([10.0, 25.0], [0.02, 0.01])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labrig.modal.frf import FrequencyResponse
from labrig.modal.lscf import LscfPoles, plscf
from labrig.modal.lsfd import LsfdFit, lsfd
from labrig.modal.result import ModalResult
from labrig.modal.stabilisation import (
    SelectedPoles,
    StabilisationDiagram,
    select_poles,
    stabilisation,
)

__all__ = ["ModalAnalysis", "identify_modes", "mode_indicator_db"]


def mode_indicator_db(frf: FrequencyResponse) -> np.ndarray:
    """(n_f,) largest singular value of the FRF matrix at each line, in dB: the complex mode
    indicator function's first curve (Shih, Tsuei, Allemang and Brown 1988, "Complex mode
    indication function and its applications to spatial domain parameter estimation")."""
    sv = np.linalg.svd(np.transpose(frf.values, (2, 0, 1)), compute_uv=False)
    return 20 * np.log10(sv[:, 0] + 1e-300)


@dataclass(frozen=True)
class ModalAnalysis:
    """What :func:`identify_modes` found.

    Attributes
    ----------
    modes : ModalResult
        The selected modes (shapes over ``frf.outputs``, participation over ``frf.inputs``).
    frf : FrequencyResponse
        The FRF in the band fitted.
    poles : LscfPoles
        pLSCF poles at every order.
    diagram : StabilisationDiagram
        Physical poles with stability labels.
    selection : SelectedPoles
        The clusters picked (counts, spreads).
    fit : LsfdFit
        Residues and residuals; ``fit.relative_error`` is the FRF misfit. Its poles are the
        selected ones followed by the ``extra_poles``.
    extra_poles : numpy.ndarray
        Poles stable in frequency only, in clusters too small to be selected (often a mode at
        the band's edge), used as additional LSFD terms so that their response does not leak
        into the residues of the selected modes; not reported as modes.
    """

    modes: ModalResult
    frf: FrequencyResponse
    poles: LscfPoles
    diagram: StabilisationDiagram
    selection: SelectedPoles
    fit: LsfdFit
    extra_poles: np.ndarray

    def figure(self, path: str, title: str = "") -> str:
        """The stabilisation diagram over the mode indicator, selected modes marked."""
        return str(self.diagram.figure(path, frequencies_hz=self.frf.frequencies_hz,
                                       indicator=mode_indicator_db(self.frf),
                                       selected_hz=self.modes.frequencies_hz, title=title))


def identify_modes(
    frf: FrequencyResponse,
    *,
    band_hz: tuple[float, float] | None = None,
    orders: Sequence[int] = tuple(range(1, 17)),
    weighting: str = "unit",
    max_damping: float = 0.2,
    tol_frequency: float = 0.01,
    tol_damping: float = 0.05,
    min_mac: float = 0.98,
    max_distance: float = 0.02,
    min_count: int | None = None,
    residuals: bool = True,
    lsfd_method: str = "rank one",
) -> ModalAnalysis:
    """Modes of an FRF matrix by pLSCF + automatic pole selection + LSFD (module docstring).

    Parameters
    ----------
    frf : FrequencyResponse
        The measured FRF matrix (outputs = sensors, inputs = actuators).
    band_hz : (float, float), optional
        Band to fit (default the FRF's whole range).
    orders : sequence of int
        pLSCF orders of the stabilisation diagram (order n has ``n * n_inputs`` poles).
    weighting : str
        ``"unit"`` or ``"variance"`` (each output's lines weighted by one over the FRF's
        standard deviation averaged over the inputs; needs ``frf.variance``).
    max_damping, tol_frequency, tol_damping, min_mac :
        See :func:`labrig.modal.stabilisation`.
    max_distance, min_count :
        See :func:`labrig.modal.select_poles`.
    residuals : bool
        Fit upper and lower residual terms in LSFD.
    lsfd_method : str
        ``"rank one"`` (residues ``v_r l_r^T`` with pLSCF's participation factors) or
        ``"free"`` (every entry's residues free, shapes from each residue's dominant singular
        pair).

    Returns
    -------
    ModalAnalysis

    Raises
    ------
    ValueError
        For a bad weighting, or when no stable mode is found.

    Examples
    --------
    >>> analysis = identify_modes(frf, band_hz=(2.0, 130.0))  # doctest: +SKIP
    >>> analysis.modes.save(run, "modal")                      # doctest: +SKIP
    """
    h = frf.band(*band_hz) if band_hz is not None else frf
    if weighting == "unit":
        weights = None
    elif weighting == "variance":
        if h.variance is None:
            raise ValueError("weighting='variance' needs an FRF with a variance")
        sd = np.sqrt(np.mean(h.variance, axis=1))                 # (outputs, n_f)
        floor = 1e-6 * float(np.max(sd)) if np.max(sd) > 0 else 1.0
        weights = 1.0 / np.maximum(sd, floor)
    else:
        raise ValueError(f"weighting must be 'unit' or 'variance', got {weighting!r}")
    if lsfd_method not in ("rank one", "free"):
        raise ValueError(f"lsfd_method must be 'rank one' or 'free', got {lsfd_method!r}")
    poles = plscf(h.frequencies_hz, h.values, orders=orders, weights=weights)
    diagram = stabilisation(poles, max_damping=max_damping, tol_frequency=tol_frequency,
                            tol_damping=tol_damping, min_mac=min_mac)
    selection = select_poles(diagram, max_distance=max_distance, min_count=min_count)
    if selection.n_modes == 0:
        raise ValueError(f"no stable mode in {h.frequencies_hz[0]:g}-{h.frequencies_hz[-1]:g} Hz "
                         f"over orders {list(diagram.orders)}: more orders, a lower min_count, "
                         f"or a cleaner FRF")
    extra, extra_l = _extra_poles(diagram, selection, max_distance)
    fit = lsfd(h.frequencies_hz, h.values, np.concatenate([selection.poles, extra]),
               participation=(np.hstack([selection.participation, extra_l])
                              if lsfd_method == "rank one" else None),
               upper_residual=residuals, lower_residual=residuals)
    m = selection.n_modes
    kept = LsfdFit(fit.poles[:m], fit.residues[:m], fit.upper_residual, fit.lower_residual,
                   fit.frequencies_hz, fit.relative_error)
    modes = kept.modes(h.outputs, h.inputs, method="pLSCF + LSFD")
    return ModalAnalysis(modes, h, poles, diagram, selection, fit, extra)


def _extra_poles(diagram: StabilisationDiagram, selection: SelectedPoles,
                 max_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Representatives of the clusters of frequency-stable poles (status >= 1, in at least a
    quarter of the orders) that are not one of the selected modes."""
    weak = select_poles(diagram, max_distance=max_distance, status=1,
                        min_count=max(2, len(diagram.orders) // 4))
    out, parts = [], []
    for p, lv in zip(weak.poles, weak.participation.T, strict=True):
        if selection.n_modes:
            d = (np.abs(selection.poles - p) / np.maximum(np.abs(selection.poles), abs(p))
                 + 1 - np.abs(selection.participation.conj().T @ lv) ** 2
                 / (np.sum(np.abs(selection.participation) ** 2, axis=0)
                    * np.sum(np.abs(lv) ** 2)))
            if np.min(d) < 5 * max_distance or np.min(np.abs(selection.poles - p)
                                                        / abs(p)) < 0.002:
                continue
        out.append(p)
        parts.append(lv)
    n_in = selection.participation.shape[0]
    return (np.array(out, dtype=complex),
            np.array(parts, dtype=complex).T.reshape(n_in, len(out)))
