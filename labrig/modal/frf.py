"""Frequency response functions from test records: periodic (multisine) and random excitation.

Three pieces:

- :func:`orthogonal_multisine`: the MIMO excitation of Pintelon and Schoukens (2012, "System
  Identification: A Frequency Domain Approach", 2nd ed., sec. 3.7; Dobrowiecki, Schoukens and
  Guillaume 2006, "Optimized excitation signals for MIMO frequency response function
  measurements", IEEE Trans. Instrum. Meas. 55(6)): ONE crest-factor-minimised multisine
  (:func:`labrig.ident.multisine`) is applied to every input at once, in ``n_experiments``
  blocks; in block e, input i gets it with every line multiplied by ``T[i, e]``, an orthogonal
  matrix (the DFT matrix ``exp(2 pi j i e / n)``, any n, or a Hadamard matrix, +-1). Per line the
  input matrix (inputs x experiments) is then ``U(k) T``, perfectly conditioned, and the whole
  n_out x n_in FRF matrix comes out of n_in blocks instead of n_in single-input runs with each
  input at its full amplitude all the time.
- :func:`frf_periodic`: the FRF of periodic records, blocks of whole periods: the first
  ``n_transient`` periods of each block dropped, the spectra averaged over the remaining periods
  (no leakage: the excitation is periodic in the window), ``G(k) = Y(k) U(k)^+`` per excited
  line, and the variance of each FRF entry from the spread of the periods (Pintelon and Schoukens
  2012, sec. 2.5 and 7.2: sample variance of the per-period errors, divided by the number of
  periods).
- :func:`frf_random`: H1 and H2 estimates from random excitation by Welch's averaged,
  windowed, overlapped segments (Welch 1967; Bendat and Piersol 2010, "Random Data", 4th ed.,
  sec. 7.2 and 9.1-9.3), the (multiple) coherence per output and the variance of H1 from the
  residual spectrum.

The FRF type, :class:`FrequencyResponse`, holds ``values[output, input, frequency]`` (python-
control's layout) with the channel names, the variance and the coherence; it saves itself in a run
file and :func:`read_frf` reads it back.

Example:
    >>> from labrig.ident import modal_statespace
    >>> import control
    >>> g = control.c2d(modal_statespace([20.0], [0.02], [[1.0]], [[1.0]]), 1 / 200.0)
    >>> x = orthogonal_multisine(["a"], 400, 200.0, (5.0, 60.0), amplitude_v=1.0, n_periods=4,
    ...                          n_transient=2, seed=1)
    >>> u = x.values()
    >>> y = control.forced_response(g, U=u[:, 0]).outputs[:, None]
    >>> h = frf_periodic(u, y, x)
    >>> g_true = control.frequency_response(g, 2 * np.pi * h.frequencies_hz).complex
    >>> bool(np.max(np.abs(h.values[0, 0] - g_true)) < 1e-3 * np.max(np.abs(g_true)))
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import ArrayLike

from labrig.errors import LabrigError
from labrig.ident.data import channel_names
from labrig.ident.signals import Excitation, check_limits, multisine

__all__ = ["FRF_KIND", "FrequencyResponse", "OrthogonalMultisine", "frf_periodic", "frf_random",
           "orthogonal_multisine", "read_frf"]

#: Value of the ``kind`` attribute of a stored FRF: the layout's name and version.
FRF_KIND = "labrig.modal.FrequencyResponse/1"


def _as_2d(a: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be an (n_samples,) or (n_samples, n_channels) array, got "
                         f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


@dataclass(frozen=True)
class FrequencyResponse:
    """A measured (or computed) frequency response matrix over named channels.

    Attributes
    ----------
    frequencies_hz : numpy.ndarray
        (n_frequencies,) frequencies in Hz, ascending.
    values : numpy.ndarray
        (n_outputs, n_inputs, n_frequencies) complex FRF, output unit per input unit (V/V).
    inputs, outputs : tuple of str
        Channel names of the columns and rows.
    variance : numpy.ndarray or None
        (n_outputs, n_inputs, n_frequencies) variance ``E|G_hat - G|^2`` of each entry, in
        (V/V)^2, from the noise seen in the records; None when the records do not tell.
    coherence : numpy.ndarray or None
        (n_outputs, n_frequencies) (multiple) coherence of each output with all inputs
        (random excitation), or None.
    method : str
        ``"periodic"``, ``"H1"``, ``"H2"`` or ``"model"``.
    n_averages : int
        Periods (periodic) or segments (random) averaged.
    sample_rate_hz : float
        Sample rate of the records (0 when not from records).

    Examples
    --------
    >>> h = FrequencyResponse([1.0, 2.0], np.ones((1, 1, 2)), ["a"], ["s"])
    >>> h.n_outputs, h.n_inputs, h.n_frequencies, h.entry("s", "a").shape
    (1, 1, 2, (2,))
    """

    frequencies_hz: np.ndarray
    values: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    variance: np.ndarray | None = None
    coherence: np.ndarray | None = None
    method: str = ""
    n_averages: int = 1
    sample_rate_hz: float = 0.0

    def __init__(self, frequencies_hz: ArrayLike, values: ArrayLike, inputs: Sequence[str],
                 outputs: Sequence[str], variance: ArrayLike | None = None,
                 coherence: ArrayLike | None = None, method: str = "", n_averages: int = 1,
                 sample_rate_hz: float = 0.0) -> None:
        f = np.atleast_1d(np.asarray(frequencies_hz, dtype=float))
        h = np.asarray(values, dtype=complex)
        if h.ndim == 1:
            h = h[None, None, :]
        if f.ndim != 1 or h.ndim != 3 or h.shape[2] != f.size:
            raise ValueError(f"values must be (n_outputs, n_inputs, n_frequencies={f.size}), "
                             f"got {h.shape}")
        if f.size > 1 and np.any(np.diff(f) <= 0):
            raise ValueError("frequencies_hz must be strictly ascending")
        var = None if variance is None else np.asarray(variance, dtype=float)
        if var is not None and var.shape != h.shape:
            raise ValueError(f"variance must have the shape of values {h.shape}, got {var.shape}")
        coh = None if coherence is None else np.asarray(coherence, dtype=float)
        if coh is not None and coh.shape != (h.shape[0], f.size):
            raise ValueError(f"coherence must be (n_outputs, n_frequencies) = "
                             f"{(h.shape[0], f.size)}, got {coh.shape}")
        for name, value in (("frequencies_hz", f), ("values", h), ("variance", var),
                            ("coherence", coh)):
            if value is not None:
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "inputs", channel_names(inputs, h.shape[1], "u", "inputs"))
        object.__setattr__(self, "outputs", channel_names(outputs, h.shape[0], "y", "outputs"))
        object.__setattr__(self, "method", str(method))
        object.__setattr__(self, "n_averages", int(n_averages))
        object.__setattr__(self, "sample_rate_hz", float(sample_rate_hz))

    @property
    def n_outputs(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.values.shape[1])

    @property
    def n_frequencies(self) -> int:
        return int(self.frequencies_hz.size)

    def entry(self, output: str, input: str) -> np.ndarray:
        """(n_frequencies,) FRF from ``input`` to ``output`` (by name)."""
        try:
            return self.values[self.outputs.index(output), self.inputs.index(input)]
        except ValueError:
            raise ValueError(f"no FRF {output!r}/{input!r}: outputs {list(self.outputs)}, inputs "
                             f"{list(self.inputs)}") from None

    def band(self, low_hz: float, high_hz: float) -> FrequencyResponse:
        """The frequencies with ``low_hz <= f <= high_hz``, as a new FRF."""
        keep = (self.frequencies_hz >= low_hz) & (self.frequencies_hz <= high_hz)
        if not keep.any():
            raise ValueError(f"band {low_hz:g}-{high_hz:g} Hz holds no frequency of the FRF "
                             f"({self.frequencies_hz[0]:g}-{self.frequencies_hz[-1]:g} Hz)")
        return FrequencyResponse(
            self.frequencies_hz[keep], self.values[:, :, keep], self.inputs, self.outputs,
            None if self.variance is None else self.variance[:, :, keep],
            None if self.coherence is None else self.coherence[:, keep], self.method,
            self.n_averages, self.sample_rate_hz)

    def select(self, inputs: Sequence[str] | None = None,
               outputs: Sequence[str] | None = None) -> FrequencyResponse:
        """The channels named (default all), in the order given."""
        def idx(names: tuple[str, ...], wanted: Sequence[str] | None, what: str) -> list[int]:
            if wanted is None:
                return list(range(len(names)))
            wanted = [wanted] if isinstance(wanted, str) else list(wanted)
            missing = [w for w in wanted if w not in names]
            if missing:
                raise ValueError(f"{what} names unknown channels {missing}; available: "
                                 f"{list(names)}")
            return [names.index(w) for w in wanted]

        ii, oi = idx(self.inputs, inputs, "inputs"), idx(self.outputs, outputs, "outputs")
        sub = np.ix_(oi, ii)
        return FrequencyResponse(
            self.frequencies_hz, self.values[sub], [self.inputs[i] for i in ii],
            [self.outputs[o] for o in oi],
            None if self.variance is None else self.variance[sub],
            None if self.coherence is None else self.coherence[oi], self.method,
            self.n_averages, self.sample_rate_hz)

    def save(self, run: Any, name: str = "frf", **attrs: Any) -> None:
        """Store in a run (an ``Experiment`` or a ``labrig.store.RunWriter``) under
        ``/results/arrays``: ``NAME`` (complex values, output x input x frequency),
        ``NAME_frequencies_hz`` (with the channel names, method and ``kind`` as attributes),
        ``NAME_variance`` and ``NAME_coherence`` when present.

        Every attribute (names, units, method) sits on the small frequency array: the large
        arrays are stored without attributes, because HDF5 2.0 in SWMR mode fails to add an
        attribute to a large (chunked) dataset once the file's streams have grown ("Parent entry
        isn't pinned or protected").
        """
        run.save_array(name, self.values)
        run.save_array(f"{name}_frequencies_hz", self.frequencies_hz, unit="Hz", kind=FRF_KIND,
                       method=self.method, inputs=list(self.inputs), outputs=list(self.outputs),
                       axes=["output", "input", "frequency"], values_unit="V/V",
                       variance_unit="(V/V)^2", n_averages=self.n_averages,
                       sample_rate_hz=self.sample_rate_hz, **attrs)
        if self.variance is not None:
            run.save_array(f"{name}_variance", self.variance)
        if self.coherence is not None:
            run.save_array(f"{name}_coherence", self.coherence)


def read_frf(run: Any, name: str = "frf") -> FrequencyResponse:
    """Read a :class:`FrequencyResponse` stored by :meth:`FrequencyResponse.save`.

    Parameters
    ----------
    run : str, pathlib.Path or labrig.store.RunFile
        The run file (path, or opened by ``labrig.open_run``).
    name : str
        The FRF's name (default ``"frf"``).

    Returns
    -------
    FrequencyResponse

    Raises
    ------
    LabrigError
        When the run has no such FRF.

    Examples
    --------
    >>> h = read_frf("runs/20261221T180000Z-ab12/run.h5")  # doctest: +SKIP
    """
    from labrig.store import open_run

    if isinstance(run, (str, Path)):
        with open_run(run) as opened:
            return read_frf(opened, name)
    res = run.results
    where = getattr(run, "path", "the run")
    attrs = res.array_attrs.get(f"{name}_frequencies_hz", {})
    if name not in res.arrays or attrs.get("kind") != FRF_KIND:
        have = sorted(k[:-len("_frequencies_hz")] for k, v in res.array_attrs.items()
                      if v.get("kind") == FRF_KIND)
        raise LabrigError(f"{where}: no FRF {name!r} (/results/arrays/{name}); FRFs in this run: "
                          f"{have or 'none'}")
    return FrequencyResponse(
        res.arrays[f"{name}_frequencies_hz"], res.arrays[name], list(attrs["inputs"]),
        list(attrs["outputs"]), res.arrays.get(f"{name}_variance"),
        res.arrays.get(f"{name}_coherence"), str(attrs.get("method", "")),
        int(attrs.get("n_averages", 1)), float(attrs.get("sample_rate_hz", 0.0)))


# --- orthogonal multisine --------------------------------------------------------------------


@dataclass(frozen=True)
class OrthogonalMultisine:
    """An orthogonal multisine design: one base multisine, rotated per input and block.

    Attributes
    ----------
    base : labrig.ident.Excitation
        One period of the base multisine, one channel, unit peak before rotation.
    matrix : numpy.ndarray
        (n_inputs, n_experiments) orthogonal matrix ``T``: ``T T^H = n_experiments I``.
    inputs : tuple of str
        Input names (the columns of :meth:`values`).
    amplitude_v : float
        Peak of every input over every block (V).
    n_periods : int
        Periods per block, the first ``n_transient`` of which are dropped by the estimator.
    n_transient : int
        Periods per block left for the transients to decay.
    scale : float
        The factor applied to the rotated base so that the peak is ``amplitude_v``.

    Examples
    --------
    >>> x = orthogonal_multisine(["a", "b", "c"], 100, 100.0, (2.0, 20.0), amplitude_v=2.0,
    ...                          n_periods=2, seed=0)
    >>> x.n_experiments, x.values().shape, bool(np.abs(x.values()).max() <= 2.0 + 1e-12)
    (3, (600, 3), True)
    """

    base: Excitation
    matrix: np.ndarray
    inputs: tuple[str, ...]
    amplitude_v: float
    n_periods: int
    n_transient: int
    scale: float

    @property
    def period_samples(self) -> int:
        return int(self.base.period_samples)

    @property
    def sample_rate_hz(self) -> float:
        return float(self.base.sample_rate_hz)

    @property
    def n_inputs(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def n_experiments(self) -> int:
        return int(self.matrix.shape[1])

    @property
    def block_samples(self) -> int:
        """Samples of one block (``n_periods`` periods)."""
        return self.n_periods * self.period_samples

    @property
    def n_samples(self) -> int:
        """Samples of the whole test (all blocks back to back)."""
        return self.n_experiments * self.block_samples

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    @property
    def lines(self) -> np.ndarray:
        """DFT bins (of one period) of the excited lines."""
        return np.rint(self.base.excited_hz * self.period_samples
                       / self.sample_rate_hz).astype(int)

    @property
    def excited_hz(self) -> np.ndarray:
        return np.asarray(self.base.excited_hz)

    def period(self, experiment: int) -> np.ndarray:
        """(period_samples, n_inputs) one period of block ``experiment`` (V)."""
        n = self.period_samples
        spec = np.fft.rfft(self.base.values[:n, 0])
        k = self.lines
        full = np.zeros((n // 2 + 1, self.n_inputs), dtype=complex)
        full[k] = spec[k, None] * self.matrix[None, :, experiment]
        return np.fft.irfft(full, n, axis=0) * self.scale

    def values(self, experiment: int | None = None) -> np.ndarray:
        """The block ``experiment`` (``n_periods`` periods) or, by default, every block back to
        back: (samples, n_inputs) patch voltages."""
        blocks = range(self.n_experiments) if experiment is None else [experiment]
        return np.vstack([np.tile(self.period(e), (self.n_periods, 1)) for e in blocks])

    def crest_factors(self) -> np.ndarray:
        """(n_inputs, n_experiments) crest factors of the rotated signals."""
        out = np.empty((self.n_inputs, self.n_experiments))
        for e in range(self.n_experiments):
            x = self.period(e)
            out[:, e] = np.max(np.abs(x), axis=0) / np.sqrt(np.mean(x**2, axis=0))
        return out


def _orthogonal_matrix(kind: str, n_inputs: int) -> np.ndarray:
    if kind == "dft":
        i = np.arange(n_inputs)
        return np.exp(2j * np.pi * np.outer(i, i) / n_inputs)
    if kind == "hadamard":
        n = 1 << max(0, int(np.ceil(np.log2(n_inputs))))
        return scipy.linalg.hadamard(n).astype(complex)[:n_inputs]
    raise ValueError(f"matrix must be 'dft' or 'hadamard', got {kind!r}")


def orthogonal_multisine(
    inputs: Sequence[str] | int,
    period_samples: int,
    sample_rate_hz: float,
    band_hz: tuple[float, float],
    *,
    amplitude_v: float,
    n_periods: int = 3,
    n_transient: int = 1,
    matrix: str = "dft",
    lines: str = "all",
    crest: str = "lp",
    seed: int | None = None,
    limits_v: float | Sequence | None = None,
) -> OrthogonalMultisine:
    """An orthogonal multisine design for a MIMO FRF measurement (module docstring).

    Parameters
    ----------
    inputs : sequence of str or int
        Input names, or their number (names ``u1..``).
    period_samples : int
        Samples per period; the frequency resolution is ``sample_rate_hz / period_samples``.
    sample_rate_hz : float
        Sample rate of the outputs (Hz).
    band_hz : (float, float)
        Excited band (Hz).
    amplitude_v : float
        Peak voltage of every input over every block.
    n_periods : int
        Periods per block (``n_transient`` dropped, the rest averaged; at least
        ``n_transient + 1``, and ``n_transient + 2`` to estimate the noise variance).
    n_transient : int
        Periods per block dropped (transients; >= 0).
    matrix : str
        ``"dft"`` (n_inputs blocks) or ``"hadamard"`` (the next power of two blocks).
    lines, crest, seed :
        Passed to :func:`labrig.ident.multisine` for the base signal.
    limits_v : float, pair or sequence of pairs, optional
        Voltage limits checked on every block (see :func:`labrig.ident.check_limits`).

    Returns
    -------
    OrthogonalMultisine

    Raises
    ------
    ValueError
        For a bad argument, or a signal outside ``limits_v``.

    Examples
    --------
    >>> x = orthogonal_multisine(25, 2000, 500.0, (2.0, 130.0), amplitude_v=20.0, n_periods=3,
    ...                          seed=1)
    >>> x.n_experiments, x.lines.size, x.duration_s
    (25, 513, 300.0)
    """
    if isinstance(inputs, (int, np.integer)) and not isinstance(inputs, bool):
        if inputs < 1:
            raise ValueError(f"inputs must be >= 1 or a list of names, got {inputs}")
        names = channel_names(None, int(inputs), "u", "inputs")
    else:
        names = channel_names(list(inputs), len(list(inputs)), "u", "inputs")  # type: ignore[arg-type]
        if not names:
            raise ValueError("inputs must name at least one input")
    if isinstance(n_transient, bool) or not isinstance(n_transient, (int, np.integer)) \
            or n_transient < 0:
        raise ValueError(f"n_transient must be an integer >= 0, got {n_transient!r}")
    if isinstance(n_periods, bool) or not isinstance(n_periods, (int, np.integer)) \
            or n_periods < n_transient + 1:
        raise ValueError(f"n_periods must be an integer >= n_transient + 1 = {n_transient + 1}, "
                         f"got {n_periods!r}")
    if not (isinstance(amplitude_v, (int, float, np.floating)) and amplitude_v > 0):
        raise ValueError(f"amplitude_v must be a positive number, got {amplitude_v!r}")
    base = multisine(period_samples, sample_rate_hz, band_hz, amplitude_v=1.0, n_periods=1,
                     n_channels=1, lines=lines, crest=crest, seed=seed)
    T = _orthogonal_matrix(matrix, len(names))
    design = OrthogonalMultisine(base, T, names, float(amplitude_v), int(n_periods),
                                 int(n_transient), 1.0)
    peak = max(float(np.max(np.abs(design.period(e)))) for e in range(design.n_experiments))
    design = OrthogonalMultisine(base, T, names, float(amplitude_v), int(n_periods),
                                 int(n_transient), float(amplitude_v) / peak)
    if limits_v is not None:
        for e in range(design.n_experiments):
            check_limits(design.period(e), limits_v, "amplitude_v")
    return design


# --- periodic FRF ----------------------------------------------------------------------------


def frf_periodic(
    u: ArrayLike,
    y: ArrayLike,
    design: OrthogonalMultisine | None = None,
    *,
    period_samples: int | None = None,
    sample_rate_hz: float | None = None,
    n_experiments: int = 1,
    n_transient: int = 1,
    lines: ArrayLike | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
) -> FrequencyResponse:
    """FRF matrix of periodic records: blocks of whole periods, averaged, at the excited lines.

    The record is ``n_experiments`` blocks back to back, each of whole periods; per block the
    first ``n_transient`` periods are dropped and the DFTs of the remaining P periods averaged.
    At each excited line k, with the averaged input and output matrices ``U(k)`` (inputs x
    experiments) and ``Y(k)`` (outputs x experiments), ``G(k) = Y U^H (U U^H)^-1``. The variance
    of ``G_oi`` is ``sum_e |V_ei|^2 s2_oe / P`` with ``V = U^H (U U^H)^-1`` and ``s2_oe`` the
    sample variance over the periods of the error ``Y_p - G U_p`` of output o in block e (it holds
    the output noise and, through G, the input noise; Pintelon and Schoukens 2012, sec. 2.5).

    Parameters
    ----------
    u, y : array_like
        (n_samples, n_inputs) and (n_samples, n_outputs) records (inputs as applied, e.g. the
        ``actuators`` stream; outputs, e.g. ``sensors``), same length.
    design : OrthogonalMultisine, optional
        The design that made ``u``: gives the period, rate, blocks, transient periods, lines and
        input names (the arguments below are then not needed).
    period_samples, sample_rate_hz, n_experiments, n_transient :
        The record's layout when no design is given.
    lines : array_like of int, optional
        DFT bins (of one period) to estimate at; default the design's lines, else every bin
        where the averaged input spectrum exceeds 1e-6 of its largest value.
    input_names, output_names : sequence of str, optional
        Channel names (default the design's inputs, ``u1..``, ``y1..``).

    Returns
    -------
    FrequencyResponse
        ``method = "periodic"``, with ``variance`` when at least two periods are averaged.

    Raises
    ------
    ValueError
        For records that are not whole blocks of whole periods, or too few blocks for the inputs.

    Examples
    --------
    >>> u = np.tile(np.sin(2 * np.pi * np.arange(8) / 8), 3)
    >>> h = frf_periodic(u, 2 * u, period_samples=8, sample_rate_hz=8.0)
    >>> h.frequencies_hz.tolist(), h.values[0, 0].round(12).tolist()
    ([1.0], [(2+0j)])
    """
    uu, yy = _as_2d(u, "u"), _as_2d(y, "y")
    if uu.shape[0] != yy.shape[0]:
        raise ValueError(f"u and y must have the same number of samples, got {uu.shape[0]} and "
                         f"{yy.shape[0]}")
    if design is not None:
        period, rate = design.period_samples, design.sample_rate_hz
        n_exp, n_tr = design.n_experiments, design.n_transient
        if lines is None:
            lines = design.lines
        if input_names is None:
            input_names = design.inputs
        if uu.shape[0] != design.n_samples:
            raise ValueError(f"u has {uu.shape[0]} samples, the design {design.n_samples} "
                             f"({design.n_experiments} blocks of {design.n_periods} periods of "
                             f"{design.period_samples})")
    else:
        if period_samples is None or sample_rate_hz is None:
            raise ValueError("give a design, or period_samples and sample_rate_hz")
        period, rate = int(period_samples), float(sample_rate_hz)
        n_exp, n_tr = int(n_experiments), int(n_transient)
    if period < 2 or rate <= 0 or n_exp < 1 or n_tr < 0:
        raise ValueError(f"need period_samples >= 2, sample_rate_hz > 0, n_experiments >= 1, "
                         f"n_transient >= 0; got {period}, {rate}, {n_exp}, {n_tr}")
    n_in, n_out = uu.shape[1], yy.shape[1]
    if n_exp < n_in:
        raise ValueError(f"{n_in} inputs need at least {n_in} blocks (experiments), got {n_exp}")
    n = uu.shape[0]
    block = n // n_exp
    if block * n_exp != n or block % period:
        raise ValueError(f"the record of {n} samples is not {n_exp} blocks of whole periods of "
                         f"{period} samples")
    n_per = block // period
    P = n_per - n_tr
    if P < 1:
        raise ValueError(f"blocks of {n_per} periods leave none after dropping {n_tr} "
                         f"transient periods")
    # (experiment, period, sample, channel) -> spectra over the sample axis
    U = np.fft.rfft(uu.reshape(n_exp, n_per, period, n_in)[:, n_tr:], axis=2)
    Y = np.fft.rfft(yy.reshape(n_exp, n_per, period, n_out)[:, n_tr:], axis=2)
    U_mean = U.mean(axis=1)  # (exp, bins, in)
    if lines is None:
        power = np.sum(np.abs(U_mean) ** 2, axis=(0, 2))
        power[0] = 0.0
        k = np.flatnonzero(power > 1e-12 * power.max()) if power.max() > 0 else np.array([], int)
    else:
        k = np.asarray(lines, dtype=int).ravel()
        if k.size and (k.min() < 1 or k.max() > period // 2):
            raise ValueError(f"lines must be DFT bins 1..{period // 2}, got {k.min()}..{k.max()}")
    if k.size == 0:
        raise ValueError("the inputs excite no spectral line")
    Uk = np.transpose(U[:, :, k], (2, 1, 3, 0))  # (line, period, in, exp)
    Yk = np.transpose(Y[:, :, k], (2, 1, 3, 0))  # (line, period, out, exp)
    Um, Ym = Uk.mean(axis=1), Yk.mean(axis=1)    # (line, in, exp), (line, out, exp)
    UUh = Um @ np.conj(np.swapaxes(Um, 1, 2))    # (line, in, in)
    cond = np.linalg.cond(UUh)
    if np.any(~np.isfinite(cond)) or np.max(cond) > 1e12:
        bad = float(rate * k[int(np.argmax(np.where(np.isfinite(cond), cond, np.inf)))] / period)
        raise ValueError(f"the input matrix is singular at {bad:g} Hz: the blocks do not excite "
                         f"the inputs independently (use an orthogonal design)")
    V = np.conj(np.swapaxes(Um, 1, 2)) @ np.linalg.inv(UUh)   # (line, exp, in)
    G = Ym @ V                                                 # (line, out, in)
    variance = None
    if P >= 2:
        E = Yk - G[:, None] @ Uk                               # (line, period, out, exp)
        s2 = np.var(E, axis=1, ddof=1)                         # (line, out, exp), |.|^2 sense
        variance = np.einsum("koe,kei->koi", s2, np.abs(V) ** 2) / P
        variance = np.transpose(variance, (1, 2, 0))
    names_in = channel_names(input_names, n_in, "u", "input_names")
    names_out = channel_names(output_names, n_out, "y", "output_names")
    return FrequencyResponse(k * rate / period, np.transpose(G, (1, 2, 0)), names_in, names_out,
                             variance, None, "periodic", P, rate)


# --- random excitation -----------------------------------------------------------------------


def frf_random(
    u: ArrayLike,
    y: ArrayLike,
    sample_rate_hz: float,
    *,
    nperseg: int,
    noverlap: int | None = None,
    window: str | tuple | ArrayLike = "hann",
    estimator: str = "H1",
    detrend: str | bool = "constant",
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
) -> FrequencyResponse:
    """H1 or H2 FRF matrix, multiple coherence and H1 variance from random-excitation records.

    Welch's method: segments of ``nperseg`` samples, ``noverlap`` overlapping (default half),
    each detrended and windowed, their DFTs ``U_s``, ``Y_s`` summed into the cross-spectral
    matrices ``Suu = sum U U^H``, ``Syu = sum Y U^H``, ``Syy = sum Y Y^H``. Then (Bendat and
    Piersol 2010, sec. 7.2, 9.1-9.3):

    - ``H1 = Syu Suu^-1`` (unbiased by output noise; any number of inputs);
    - ``H2 = Syy Suy^-1`` (unbiased by input noise; as many outputs as inputs);
    - multiple coherence of output o: ``(Syu Suu^-1 Suy)_oo / Syy_oo``;
    - ``var(H1_oi) = r_o [Suu^-1]_ii`` with the residual power ``r_o = (Syy - Syu Suu^-1
      Suy)_oo / (n_segments - n_inputs)``.

    Random excitation leaks: the window trades the leakage bias against the resolution; with
    periodic excitation use :func:`frf_periodic` instead.

    Parameters
    ----------
    u, y : array_like
        (n_samples, n_inputs) and (n_samples, n_outputs) records.
    sample_rate_hz : float
        Sample rate (Hz).
    nperseg : int
        Segment length (the resolution is ``sample_rate_hz / nperseg``).
    noverlap : int, optional
        Overlap of segments (default ``nperseg // 2``).
    window : str, tuple or array_like
        ``scipy.signal.get_window`` name or the window's samples (default Hann).
    estimator : str
        ``"H1"`` or ``"H2"``.
    detrend : str or False
        ``"constant"``, ``"linear"`` or False, per segment.
    input_names, output_names : sequence of str, optional
        Channel names.

    Returns
    -------
    FrequencyResponse
        Over the bins 1 .. nperseg // 2 (DC left out), ``method`` the estimator, with
        ``coherence`` and (H1) ``variance``.

    Raises
    ------
    ValueError
        For bad arguments, or fewer segments than inputs + 1.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=4096)
    >>> y = np.convolve(u, [0.5, 0.25], mode="full")[:4096]
    >>> h = frf_random(u, y, 1.0, nperseg=256)
    >>> bool(np.allclose(h.values[0, 0], 0.5 + 0.25 * np.exp(-2j * np.pi * h.frequencies_hz),
    ...                  atol=1e-2))
    True
    """
    uu, yy = _as_2d(u, "u"), _as_2d(y, "y")
    if uu.shape[0] != yy.shape[0]:
        raise ValueError(f"u and y must have the same number of samples, got {uu.shape[0]} and "
                         f"{yy.shape[0]}")
    rate = float(sample_rate_hz)
    if not rate > 0:
        raise ValueError(f"sample_rate_hz must be positive, got {sample_rate_hz!r}")
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) or nperseg < 4:
        raise ValueError(f"nperseg must be an integer >= 4, got {nperseg!r}")
    if nperseg > uu.shape[0]:
        raise ValueError(f"nperseg {nperseg} exceeds the record of {uu.shape[0]} samples")
    nover = nperseg // 2 if noverlap is None else int(noverlap)
    if not 0 <= nover < nperseg:
        raise ValueError(f"noverlap must be in [0, nperseg), got {noverlap!r}")
    if estimator not in ("H1", "H2"):
        raise ValueError(f"estimator must be 'H1' or 'H2', got {estimator!r}")
    n_in, n_out = uu.shape[1], yy.shape[1]
    if estimator == "H2" and n_in != n_out:
        raise ValueError(f"H2 needs as many outputs as inputs, got {n_out} and {n_in}")
    if isinstance(window, (str, tuple)):
        win = scipy.signal.get_window(window, nperseg)
    else:
        win = np.asarray(window, dtype=float)
        if win.shape != (nperseg,):
            raise ValueError(f"window must have nperseg = {nperseg} samples, got {win.shape}")
    step = nperseg - nover
    n_seg = 1 + (uu.shape[0] - nperseg) // step
    if n_seg < n_in + 1:
        raise ValueError(f"{n_seg} segments for {n_in} inputs: need at least {n_in + 1} "
                         f"(a longer record or a shorter nperseg)")
    starts = np.arange(n_seg) * step
    idx = starts[:, None] + np.arange(nperseg)[None, :]

    def spectra(x: np.ndarray) -> np.ndarray:
        seg = x[idx]                                   # (seg, nperseg, ch)
        if detrend:
            seg = scipy.signal.detrend(seg, axis=1, type=detrend)
        return np.fft.rfft(seg * win[None, :, None], axis=1)[:, 1:nperseg // 2 + 1]

    Us, Ys = spectra(uu), spectra(yy)                  # (seg, bins, ch)
    Suu = np.einsum("skj,ski->kji", Us, np.conj(Us))   # (bins, in, in):  sum U U^H
    Syu = np.einsum("sko,ski->koi", Ys, np.conj(Us))   # (bins, out, in): sum Y U^H
    syy = np.einsum("sko,sko->ko", Ys, np.conj(Ys)).real  # (bins, out)
    Suu_inv = np.linalg.inv(Suu)
    H1 = Syu @ Suu_inv
    explained = np.einsum("koi,koi->ko", H1, np.conj(Syu)).real  # (Syu Suu^-1 Suy)_oo
    with np.errstate(invalid="ignore", divide="ignore"):
        coherence = np.clip(np.where(syy > 0, explained / syy, 0.0), 0.0, 1.0)
    residual = np.clip(syy - explained, 0.0, None) / (n_seg - n_in)
    variance = residual[:, :, None] * np.real(np.diagonal(Suu_inv, axis1=1, axis2=2))[:, None, :]
    if estimator == "H1":
        H = H1
    else:
        Syy = np.einsum("sko,skp->kop", Ys, np.conj(Ys))
        Suy = np.conj(np.swapaxes(Syu, 1, 2))
        H = Syy @ np.linalg.inv(Suy)
        variance = None
    freqs = np.arange(1, nperseg // 2 + 1) * rate / nperseg
    return FrequencyResponse(
        freqs, np.transpose(H, (1, 2, 0)), channel_names(input_names, n_in, "u", "input_names"),
        channel_names(output_names, n_out, "y", "output_names"),
        None if variance is None else np.transpose(variance, (1, 2, 0)), coherence.T,
        estimator, n_seg, rate)
