"""The modal-result type of experimental modal analysis, its run-file layout and its reader.

A :class:`ModalResult` is what a modal test hands on (to FEM updating, to a report, to a MAC
against a model): per mode the natural frequency (Hz), the damping ratio, the complex mode shape
over the named sensors and the complex participation over the named actuators, scaled so that
the mode's residue matrix is their outer product (the pole-residue model of Heylen, Lammens and
Sas 1997, "Modal Analysis Theory and Testing", sec. 2.3)::

    H(jw) = sum_r [ R_r / (jw - p_r) + conj(R_r) / (jw - conj(p_r)) ] + residual terms,
    R_r   = shapes[:, r] participation[:, r]^T          (n_sensors x n_actuators)

with the pole ``p_r = -zeta_r w_r + j w_r sqrt(1 - zeta_r^2)``, ``w_r = 2 pi f_r``. Each shape is
normalised so that its entry of largest magnitude is real, positive and 1; the scale is in the
participation.

Run-file layout (``save`` / :func:`read_modal_result`), for a result named ``NAME`` (default
``"modal"``), under ``/results/arrays``:

- ``NAME_modes``: (n_modes, 2) float, columns ``frequency_hz``, ``damping_ratio``; attributes
  ``sensors`` and ``actuators`` (names, in the row order of the next two arrays), ``method``,
  ``columns``, ``units``, and ``kind = "labrig.modal.ModalResult/1"``;
- ``NAME_shapes``: (n_sensors, n_modes) complex;
- ``NAME_participation``: (n_actuators, n_modes) complex (absent when the result has none).

Example:
    >>> import control
    >>> from labrig.ident import modal_statespace
    >>> sys = modal_statespace([10.0, 30.0], [0.01, 0.02], [[1.0], [0.5]], [[1.0, -2.0]])
    >>> m = modal_from_statespace(sys, sensors=["s1"], actuators=["a1"])
    >>> m.frequencies_hz.round(6).tolist(), m.damping_ratios.round(6).tolist()
    ([10.0, 30.0], [0.01, 0.02])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from labrig.errors import LabrigError
from labrig.ident.data import channel_names

__all__ = ["KIND", "ModalResult", "modal_from_poles", "modal_from_statespace",
           "read_modal_result"]

#: Value of the ``kind`` attribute of ``NAME_modes``: the layout's name and version.
KIND = "labrig.modal.ModalResult/1"


def normalise_shapes(shapes: ArrayLike, participation: ArrayLike | None = None
                     ) -> tuple[np.ndarray, np.ndarray | None]:
    """Shapes scaled so that each column's largest-magnitude entry is 1 (real, positive), and the
    participation scaled inversely (the outer products, the residues, are unchanged).

    Example:
        >>> s, p = normalise_shapes([[2j], [1.0]], [[3.0]])
        >>> s.ravel().round(3).tolist(), p.ravel().round(3).tolist()
        ([(1+0j), -0.5j], [6j])
    """
    phi = np.array(shapes, dtype=complex, ndmin=2)
    k = np.argmax(np.abs(phi), axis=0)
    scale = phi[k, np.arange(phi.shape[1])]
    scale = np.where(scale == 0, 1.0, scale)
    phi = phi / scale
    phi[k, np.arange(phi.shape[1])] = 1.0  # exactly, so that normalising again changes nothing
    if participation is None:
        return phi, None
    return phi, np.array(participation, dtype=complex, ndmin=2) * scale


@dataclass(frozen=True)
class ModalResult:
    """Modes identified by a modal test (or computed from a model), over named channels.

    Attributes
    ----------
    frequencies_hz : numpy.ndarray
        (n_modes,) undamped natural frequencies ``|p_r| / (2 pi)`` in Hz, ascending.
    damping_ratios : numpy.ndarray
        (n_modes,) viscous damping ratios ``-Re(p_r) / |p_r|`` (1 = critical).
    shapes : numpy.ndarray
        (n_sensors, n_modes) complex mode shapes over ``sensors``; each column's largest entry is
        1 (real, positive).
    sensors : tuple of str
        Sensor (output) names, the rows of ``shapes``.
    participation : numpy.ndarray or None
        (n_actuators, n_modes) complex participation over ``actuators`` (input unit per V of
        the FRF), scaled so that ``shapes[:, r] participation[:, r]^T`` is mode r's residue.
    actuators : tuple of str
        Actuator (input) names, the rows of ``participation`` (empty when it is None).
    method : str
        How the modes were obtained (e.g. ``"pLSCF + LSFD"``, ``"state space"``).

    Examples
    --------
    >>> m = ModalResult([10.0], [0.01], [[1.0], [0.5]], ["s1", "s2"])
    >>> m.n_modes, m.sensors, round(float(m.poles[0].imag) / (2 * np.pi), 4)
    (1, ('s1', 's2'), 9.9995)
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    shapes: np.ndarray
    sensors: tuple[str, ...]
    participation: np.ndarray | None = None
    actuators: tuple[str, ...] = ()
    method: str = ""

    def __init__(self, frequencies_hz: ArrayLike, damping_ratios: ArrayLike, shapes: ArrayLike,
                 sensors: Sequence[str], participation: ArrayLike | None = None,
                 actuators: Sequence[str] = (), method: str = "") -> None:
        f = np.atleast_1d(np.asarray(frequencies_hz, dtype=float))
        z = np.atleast_1d(np.asarray(damping_ratios, dtype=float))
        if f.ndim != 1 or z.shape != f.shape:
            raise ValueError(f"frequencies_hz and damping_ratios must be 1-D of one length, got "
                             f"shapes {f.shape} and {z.shape}")
        if not (np.all(np.isfinite(f)) and np.all(f > 0)):
            raise ValueError(f"frequencies_hz must be positive and finite, got {f.tolist()}")
        if not np.all(np.isfinite(z)):
            raise ValueError(f"damping_ratios must be finite, got {z.tolist()}")
        phi = np.array(shapes, dtype=complex, ndmin=2)
        if phi.ndim != 2 or phi.shape[1] != f.size:
            raise ValueError(f"shapes must be (n_sensors, n_modes={f.size}), got {phi.shape}")
        sen = channel_names(sensors, phi.shape[0], "s", "sensors")
        part = None
        act: tuple[str, ...] = ()
        if participation is not None:
            part = np.array(participation, dtype=complex, ndmin=2)
            if part.ndim != 2 or part.shape[1] != f.size:
                raise ValueError(f"participation must be (n_actuators, n_modes={f.size}), got "
                                 f"{part.shape}")
            act = channel_names(actuators, part.shape[0], "a", "actuators")
        elif len(actuators):
            raise ValueError("actuators are named but participation is None")
        order = np.argsort(f, kind="stable")
        phi, part = normalise_shapes(phi[:, order], None if part is None else part[:, order])
        for name, value in (("frequencies_hz", f[order]), ("damping_ratios", z[order]),
                            ("shapes", phi), ("participation", part)):
            if value is not None:
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "sensors", sen)
        object.__setattr__(self, "actuators", act)
        object.__setattr__(self, "method", str(method))

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return int(self.frequencies_hz.size)

    @property
    def poles(self) -> np.ndarray:
        """(n_modes,) continuous poles ``-zeta w + j w sqrt(1 - zeta^2)`` in rad/s (upper half)."""
        w = 2 * np.pi * self.frequencies_hz
        z = self.damping_ratios
        return -z * w + 1j * w * np.sqrt(np.clip(1 - z**2, 0.0, None))

    def residues(self) -> np.ndarray:
        """(n_modes, n_sensors, n_actuators) residues ``shapes[:, r] participation[:, r]^T``.

        Raises
        ------
        ValueError
            When the result has no participation.
        """
        if self.participation is None:
            raise ValueError("this ModalResult has no participation, hence no residues")
        return np.einsum("ir,jr->rij", self.shapes, self.participation)

    def frequency_response(self, frequencies_hz: ArrayLike) -> np.ndarray:
        """(n_sensors, n_actuators, n_frequencies) response of the modes alone (no residual
        terms) at ``frequencies_hz``.

        Examples
        --------
        >>> m = ModalResult([10.0], [0.05], [[1.0]], ["s"], [[1.0]], ["a"])
        >>> m.frequency_response([0.0]).shape
        (1, 1, 1)
        """
        s = 2j * np.pi * np.atleast_1d(np.asarray(frequencies_hz, dtype=float))
        res = self.residues()
        p = self.poles
        g = (res[:, :, :, None] / (s[None, None, None, :] - p[:, None, None, None])
             + np.conj(res)[:, :, :, None] / (s[None, None, None, :]
                                             - np.conj(p)[:, None, None, None]))
        return g.sum(axis=0)

    def select(self, indices: Sequence[int] | np.ndarray) -> ModalResult:
        """The modes at ``indices`` (into the frequency order), as a new result."""
        idx = np.asarray(indices, dtype=int)
        return ModalResult(self.frequencies_hz[idx], self.damping_ratios[idx],
                           self.shapes[:, idx], self.sensors,
                           None if self.participation is None else self.participation[:, idx],
                           self.actuators, self.method)

    def table(self) -> np.ndarray:
        """(n_modes, 2) rows ``(frequency_hz, damping_ratio)``."""
        return np.column_stack([self.frequencies_hz, self.damping_ratios])

    def save(self, run: Any, name: str = "modal", **attrs: Any) -> None:
        """Store the result in a run (an ``Experiment`` or a ``labrig.store.RunWriter``) under
        ``/results/arrays/NAME_modes``, ``NAME_shapes``, ``NAME_participation`` (module doc).

        Examples
        --------
        >>> m.save(run, "modal", band_hz=[2.0, 130.0])  # doctest: +SKIP
        """
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"name must be a non-empty result name without '/', got {name!r}")
        names = {"sensors": list(self.sensors)}
        if self.actuators:  # an empty list would be stored as the JSON text "[]"
            names["actuators"] = list(self.actuators)
        run.save_array(f"{name}_modes", self.table(), kind=KIND, method=self.method,
                       columns=["frequency_hz", "damping_ratio"], units=["Hz", "1"],
                       **names, **attrs)
        run.save_array(f"{name}_shapes", self.shapes, rows=list(self.sensors),
                       description="complex mode shapes over the sensors, one column per mode, "
                                   "largest entry 1")
        if self.participation is not None:
            run.save_array(f"{name}_participation", self.participation,
                           rows=list(self.actuators),
                           description="complex participation over the actuators; residue of "
                                       "mode r = shapes[:, r] participation[:, r]^T")

    def __repr__(self) -> str:
        rows = ", ".join(f"{f:.3f} Hz/{100 * z:.2f} %"
                         for f, z in zip(self.frequencies_hz, self.damping_ratios, strict=True))
        return (f"ModalResult({self.n_modes} modes [{rows}], {len(self.sensors)} sensors, "
                f"{len(self.actuators)} actuators, method={self.method!r})")


def modal_from_poles(poles: ArrayLike, shapes: ArrayLike, sensors: Sequence[str],
                     participation: ArrayLike | None = None, actuators: Sequence[str] = (),
                     method: str = "") -> ModalResult:
    """A :class:`ModalResult` from continuous poles (rad/s, one per mode, any half plane sign of
    the imaginary part: the upper one is taken) and the residue factors.

    Examples
    --------
    >>> p = -0.01 * 20 * np.pi + 20j * np.pi * np.sqrt(1 - 0.01**2)
    >>> r = modal_from_poles([p], [[1.0]], ["s"])
    >>> round(float(r.frequencies_hz[0]), 6), round(float(r.damping_ratios[0]), 6)
    (10.0, 0.01)
    """
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    flip = p.imag < 0
    shapes_arr = np.array(shapes, dtype=complex, ndmin=2)
    shapes_arr[:, flip] = np.conj(shapes_arr[:, flip])
    part = None
    if participation is not None:
        part = np.array(participation, dtype=complex, ndmin=2)
        part[:, flip] = np.conj(part[:, flip])
    p = np.where(flip, np.conj(p), p)
    wn = np.abs(p)
    return ModalResult(wn / (2 * np.pi), -p.real / wn, shapes_arr, sensors, part, actuators,
                       method)


def modal_from_statespace(sys: Any, *, sensors: Sequence[str] | None = None,
                          actuators: Sequence[str] | None = None,
                          band_hz: tuple[float, float] | None = None) -> ModalResult:
    """The exact modes of a linear model (``control.StateSpace``, continuous or discrete).

    The eigen-decomposition ``A = V diag(p) V^-1`` gives each oscillatory pole's residue
    ``(C v_r)(w_r^T B)`` (``w_r^T`` the row of ``V^-1``); discrete poles are mapped by
    ``log(z) / dt``. Real poles are left out. This is the reference the identified modes are
    checked against (the simulator's plant, a FEM's reduced model).

    Parameters
    ----------
    sys : control.StateSpace
        The model; its input and output labels name the channels unless given.
    sensors, actuators : sequence of str, optional
        Output and input names (default: the model's labels).
    band_hz : (float, float), optional
        Keep only the modes with natural frequency inside this band.

    Returns
    -------
    ModalResult
        With ``method = "state space"``.

    Examples
    --------
    >>> from labrig.ident import modal_statespace
    >>> sys = modal_statespace([5.0], [0.02], [[2.0]], [[3.0]], inputs=["a"], outputs=["s"])
    >>> m = modal_from_statespace(sys)
    >>> m.sensors, m.actuators, round(float(m.damping_ratios[0]), 6)
    (('s',), ('a',), 0.02)
    """
    A = np.asarray(sys.A, dtype=float)
    B = np.asarray(sys.B, dtype=float)
    C = np.asarray(sys.C, dtype=float)
    p, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    dt = getattr(sys, "dt", 0) or 0
    if dt not in (0, None, True) and dt > 0:
        keep_z = np.abs(p) > 0
        p, V, W = p[keep_z], V[:, keep_z], W[keep_z]
        p = np.log(p.astype(complex)) / float(dt)
    keep = p.imag > 0
    wn = np.abs(p)
    if band_hz is not None:
        lo, hi = (float(b) for b in band_hz)
        keep &= (wn >= 2 * np.pi * lo) & (wn <= 2 * np.pi * hi)
    p, V, W = p[keep], V[:, keep], W[keep]
    sen = list(sensors) if sensors is not None else list(sys.output_labels)
    act = list(actuators) if actuators is not None else list(sys.input_labels)
    return modal_from_poles(p, C @ V, sen, (W @ B).T, act, "state space")


def read_modal_result(run: Any, name: str = "modal") -> ModalResult:
    """Read a :class:`ModalResult` stored by :meth:`ModalResult.save`.

    Parameters
    ----------
    run : str, pathlib.Path or labrig.store.RunFile
        The run file (path, or one opened by ``labrig.open_run``).
    name : str
        The result's name (default ``"modal"``).

    Returns
    -------
    ModalResult

    Raises
    ------
    LabrigError
        When the run file has no such result or it is not in the layout of this module.

    Examples
    --------
    >>> modes = read_modal_result("runs/20261221T180000Z-ab12/run.h5")  # doctest: +SKIP
    >>> modes.frequencies_hz, modes.shapes[:, 0], modes.sensors        # doctest: +SKIP
    """
    from labrig.store import open_run

    if isinstance(run, (str, Path)):
        with open_run(run) as opened:
            return read_modal_result(opened, name)
    results = run.results
    where = getattr(run, "path", "the run")
    key = f"{name}_modes"
    if key not in results.arrays:
        have = sorted(k[:-6] for k, v in results.array_attrs.items()
                      if k.endswith("_modes") and v.get("kind") == KIND)
        raise LabrigError(f"{where}: no modal result {name!r} (/results/arrays/{key}); modal "
                          f"results in this run: {have or 'none'}")
    attrs = results.array_attrs[key]
    if attrs.get("kind") != KIND:
        raise LabrigError(f"{where}: /results/arrays/{key} has kind {attrs.get('kind')!r}, "
                          f"expected {KIND!r}")
    table = np.asarray(results.arrays[key], dtype=float).reshape(-1, 2)
    shapes_key = f"{name}_shapes"
    if shapes_key not in results.arrays:
        raise LabrigError(f"{where}: /results/arrays/{shapes_key} is missing")

    def names(value: Any) -> list[str]:
        if value in ("", None):
            return []
        return [value] if isinstance(value, str) else [str(v) for v in value]

    part = results.arrays.get(f"{name}_participation")
    return ModalResult(table[:, 0], table[:, 1], results.arrays[shapes_key],
                       names(attrs.get("sensors")), part,
                       names(attrs.get("actuators")) if part is not None else (),
                       str(attrs.get("method", "")))
