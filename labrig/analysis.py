"""Offline analysis used by the experiment scripts and by users on run files in a notebook.

Plain functions over numpy arrays and ``control.StateSpace`` models: the amplitude of a sinusoid at
a known frequency, the reduction between two amplitudes, Bode data, impulse-response metrics and
modal tables.

Example::

    >>> import numpy as np
    >>> fs = 5000.0
    >>> t = np.arange(0, 1, 1 / fs)
    >>> a, phase = amplitude_at(2.0 * np.sin(2 * np.pi * 80 * t), fs, 80.0)
    >>> round(a, 6)
    2.0
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import control
import numpy as np

from labrig.sampled import channel_index as _index
from labrig.sampled import closed_loop, loop_sensitivity

__all__ = [
    "ImpulseMetrics",
    "Mode",
    "ModeMatch",
    "Reduction",
    "amplitude_at",
    "bode_data",
    "closed_loop",
    "frequency_shifts",
    "impulse_metrics",
    "loop_sensitivity",
    "match_modes",
    "modal_table",
    "reduction",
    "rms",
    "spectrum_ratio",
    "whole_period_window",
]


def whole_period_window(n_samples: int, sample_rate_hz: float, frequency_hz: float) -> int:
    """Samples in the longest window of at most ``n_samples`` that holds whole periods of
    ``frequency_hz`` (rounded to the nearest sample); at least one period is required."""
    periods = int(np.floor(n_samples * frequency_hz / sample_rate_hz))
    if periods < 1:
        raise ValueError(
            f"the record of {n_samples} samples at {sample_rate_hz} Hz is shorter than one period "
            f"of {frequency_hz} Hz"
        )
    return min(n_samples, int(round(periods * sample_rate_hz / frequency_hz)))


def amplitude_at(
    signal: np.ndarray,
    sample_rate_hz: float,
    frequency_hz: float,
    t_start_s: float | None = None,
    t_stop_s: float | None = None,
) -> tuple[float, float]:
    """Peak amplitude and phase (rad, of a cosine) of the component of ``signal`` at
    ``frequency_hz``.

    Lock-in (single-bin discrete Fourier transform) over the longest window of whole periods inside
    ``[t_start_s, t_stop_s)`` (seconds from the first sample), after removing the window's mean, so
    there is no leakage from the sinusoid itself. ``signal`` is 1-D (samples,).
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"signal must be one-dimensional (samples,), got shape {x.shape}")
    if not (sample_rate_hz > 0 and frequency_hz > 0):
        raise ValueError("sample_rate_hz and frequency_hz must be positive")
    if frequency_hz >= sample_rate_hz / 2:
        raise ValueError(
            f"frequency_hz={frequency_hz} is at or above the Nyquist frequency {sample_rate_hz / 2}"
        )
    i0 = 0 if t_start_s is None else int(round(t_start_s * sample_rate_hz))
    i1 = x.size if t_stop_s is None else int(round(t_stop_s * sample_rate_hz))
    if not 0 <= i0 < i1 <= x.size:
        raise ValueError(
            f"the window [{t_start_s}, {t_stop_s}) s lies outside the record of "
            f"{x.size / sample_rate_hz:.6g} s"
        )
    n = whole_period_window(i1 - i0, sample_rate_hz, frequency_hz)
    seg = x[i0 : i0 + n] - x[i0 : i0 + n].mean()
    k = np.arange(n)
    phasor = np.exp(-2j * np.pi * frequency_hz * (i0 + k) / sample_rate_hz)
    z = 2.0 * np.dot(seg, phasor) / n
    return float(abs(z)), float(np.angle(z))


@dataclass(frozen=True)
class Reduction:
    """How much a controller reduced an amplitude: ``after / before`` as a percentage and in dB."""

    before: float
    after: float

    @property
    def percent(self) -> float:
        """``100 (1 - after / before)``: 80 means the amplitude fell to a fifth."""
        return 100.0 * (1.0 - self.after / self.before)

    @property
    def db(self) -> float:
        """``20 log10(after / before)``: negative when the amplitude fell."""
        return 20.0 * float(np.log10(self.after / self.before))


def reduction(before: float, after: float) -> Reduction:
    """The reduction from amplitude ``before`` to amplitude ``after`` (both positive)."""
    if not before > 0:
        raise ValueError(f"before must be a positive amplitude, got {before!r}")
    if not after >= 0:
        raise ValueError(f"after must be a non-negative amplitude, got {after!r}")
    return Reduction(float(before), float(after))


def spectrum_ratio(
    before: np.ndarray,
    after: np.ndarray,
    sample_rate_hz: float,
    segment_s: float = 1.0,
    bands_per_octave: int = 6,
    band_hz: tuple[float, float] | None = None,
    min_bins: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude ratio ``sqrt(P_after / P_before)`` of two records' power spectra, in bands.

    Welch's averaged periodogram (Welch 1967, "The use of fast Fourier transform for the
    estimation of power spectra"; Hann window, ``segment_s`` seconds, half overlap) of each
    1-D record (samples,), averaged over fractional-octave bands (``bands_per_octave``, widened
    to at least ``min_bins`` frequency bins so that each ratio averages enough of the spectrum to
    be steady) inside ``band_hz`` (default: one segment's resolution to 0.45 times the rate)
    before the ratio. Used
    on a sensor record with the controller off and on: where sensor noise is the only excitation,
    the ratio is the magnitude of the loop's sensitivity, ``y = S n``. Returns the bands' centre
    frequencies (Hz) and the ratios, both of shape (bands,).

    Example::

        >>> rng = np.random.default_rng(0)
        >>> f, r = spectrum_ratio(rng.standard_normal(50000), 0.5 * rng.standard_normal(50000),
        ...                       5000.0)
        >>> bool(np.all(np.abs(r - 0.5) < 0.1))
        True
    """
    from scipy.signal import welch

    x0 = np.asarray(before, dtype=float)
    x1 = np.asarray(after, dtype=float)
    if x0.ndim != 1 or x1.ndim != 1:
        raise ValueError(f"before and after must be 1-D (samples,), got {x0.shape}, {x1.shape}")
    if not sample_rate_hz > 0:
        raise ValueError(f"sample_rate_hz must be positive, got {sample_rate_hz!r}")
    n = int(round(segment_s * sample_rate_hz))
    if not (n >= 8 and 2 * n <= min(x0.size, x1.size)):
        raise ValueError(
            f"segment_s={segment_s} s must hold at least 8 samples and fit twice into the shorter "
            f"record ({min(x0.size, x1.size) / sample_rate_hz:.6g} s)"
        )
    if not (isinstance(bands_per_octave, int) and bands_per_octave >= 1):
        raise ValueError(f"bands_per_octave must be a positive integer, got {bands_per_octave!r}")
    lo, hi = band_hz if band_hz is not None else (sample_rate_hz / n, 0.45 * sample_rate_hz)
    if not 0 < lo < hi <= sample_rate_hz / 2:
        raise ValueError(f"band_hz must be 0 < low < high <= {sample_rate_hz / 2:g}, got {band_hz}")
    f, p0 = welch(x0, sample_rate_hz, window="hann", nperseg=n)
    _, p1 = welch(x1, sample_rate_hz, window="hann", nperseg=n)
    if not (isinstance(min_bins, int) and min_bins >= 1):
        raise ValueError(f"min_bins must be a positive integer, got {min_bins!r}")
    df = f[1] - f[0]
    centres, ratios = [], []
    a = lo
    while a < hi:
        b = min(hi, max(a * 2.0 ** (1.0 / bands_per_octave), a + min_bins * df))
        sel = (f >= a) & (f < b)
        if np.count_nonzero(sel) >= min(min_bins, 1 + int((b - a) / df)) and np.sum(p0[sel]) > 0:
            centres.append(float(np.mean(f[sel])))
            ratios.append(float(np.sqrt(np.sum(p1[sel]) / np.sum(p0[sel]))))
        a = b
    return np.array(centres), np.array(ratios)


def bode_data(
    sys: control.StateSpace | control.TransferFunction,
    frequencies_hz: np.ndarray,
    input: int | str = 0,
    output: int | str = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude (dB) and unwrapped phase (degrees) of one channel at ``frequencies_hz``.

    ``input`` and ``output`` are indices or the model's signal names.
    """
    f = np.asarray(frequencies_hz, dtype=float)
    i = _index(sys.input_labels, input, "input")
    o = _index(sys.output_labels, output, "output")
    resp = control.frequency_response(sys, 2 * np.pi * f, squeeze=False)
    g = np.asarray(resp.complex)[o, i, :]
    with np.errstate(divide="ignore"):
        mag_db = 20 * np.log10(np.abs(g))
    return mag_db, np.degrees(np.unwrap(np.angle(g)))


@dataclass(frozen=True)
class ImpulseMetrics:
    """Peak absolute value, its time, and the settling time to a fraction of the peak."""

    peak: float
    peak_time_s: float
    settling_time_s: float
    settle_fraction: float


def impulse_metrics(t: np.ndarray, y: np.ndarray, settle_fraction: float = 0.01) -> ImpulseMetrics:
    """Metrics of an impulse response ``y(t)`` (1-D arrays of equal length).

    The settling time is the last time ``|y|`` exceeds ``settle_fraction`` times its peak (1 % by
    default); ``inf`` when the response is still above that level at the end of the record.
    """
    t = np.asarray(t, dtype=float)
    y = np.abs(np.asarray(y, dtype=float))
    if t.shape != y.shape or t.ndim != 1 or t.size < 2:
        raise ValueError(f"t and y must be 1-D of equal length >= 2, got {t.shape} and {y.shape}")
    if not 0 < settle_fraction < 1:
        raise ValueError(f"settle_fraction must lie in (0, 1), got {settle_fraction}")
    k = int(np.argmax(y))
    peak = float(y[k])
    if peak == 0:
        return ImpulseMetrics(0.0, float(t[0]), float(t[0]), settle_fraction)
    last = int(np.flatnonzero(y > settle_fraction * peak)[-1])
    settling = float("inf") if last == y.size - 1 else float(t[last + 1])
    return ImpulseMetrics(peak, float(t[k]), settling, settle_fraction)


@dataclass(frozen=True)
class Mode:
    """One mode of a linear model: natural frequency (Hz) and damping ratio."""

    frequency_hz: float
    damping: float


def modal_table(sys: control.StateSpace, max_frequency_hz: float | None = None) -> list[Mode]:
    """The oscillatory modes of ``sys`` (one per complex-conjugate pair), by ascending frequency.

    Discrete poles ``z`` are mapped with ``s = log(z) / dt``. Real poles are not listed.
    """
    poles = np.linalg.eigvals(np.asarray(sys.A)) if np.size(sys.A) else np.array([])
    if sys.isdtime(strict=True):
        poles = np.log(poles.astype(complex)) / sys.dt
    modes = []
    for p in poles:
        if p.imag <= 0:
            continue
        wn = abs(p)
        modes.append(Mode(float(wn / (2 * np.pi)), float(-p.real / wn)))
    modes.sort(key=lambda m: m.frequency_hz)
    if max_frequency_hz is not None:
        modes = [m for m in modes if m.frequency_hz <= max_frequency_hz]
    return modes


def frequency_shifts(
    reference: list[Mode], modified: list[Mode]
) -> list[tuple[float, float, float]]:
    """For each reference mode, the nearest mode of ``modified``: (f_ref Hz, f_new Hz, shift %).

    Nearest in frequency alone, and two reference modes may take the same modified mode: to pair
    open-loop with closed-loop modes (where a controller adds heavily damped pairs of its own)
    use :func:`match_modes`.

    Example:
        >>> frequency_shifts([Mode(10.0, 0.01)], [Mode(10.5, 0.02), Mode(30.0, 0.01)])
        [(10.0, 10.5, 5.0)]
    """
    out = []
    new = np.array([m.frequency_hz for m in modified])
    for m in reference:
        if new.size == 0:
            raise ValueError("modified has no modes to compare with")
        f = float(new[np.argmin(np.abs(new - m.frequency_hz))])
        out.append((m.frequency_hz, f, 100.0 * (f - m.frequency_hz) / m.frequency_hz))
    return out


def rms(
    signal: np.ndarray,
    sample_rate_hz: float | None = None,
    t_start_s: float | None = None,
    t_stop_s: float | None = None,
) -> float:
    """Root mean square of a 1-D ``signal`` (samples,), over ``[t_start_s, t_stop_s)`` (seconds
    from the first sample, which needs ``sample_rate_hz``) or the whole record. The mean is not
    removed: after an impulse the vibration's own mean belongs to it.

    Example:
        >>> round(rms(np.array([3.0, -3.0, 3.0, -3.0])), 6)
        3.0
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"signal must be a non-empty 1-D array (samples,), got shape {x.shape}")
    if t_start_s is None and t_stop_s is None:
        return float(np.sqrt(np.mean(x**2)))
    if sample_rate_hz is None or not sample_rate_hz > 0:
        raise ValueError("sample_rate_hz (positive) is needed to select a time window")
    i0 = 0 if t_start_s is None else int(round(t_start_s * sample_rate_hz))
    i1 = x.size if t_stop_s is None else int(round(t_stop_s * sample_rate_hz))
    if not 0 <= i0 < i1 <= x.size:
        raise ValueError(f"the window [{t_start_s}, {t_stop_s}) s lies outside the record of "
                         f"{x.size / sample_rate_hz:.6g} s")
    return float(np.sqrt(np.mean(x[i0:i1] ** 2)))


#: Default ``max_distance`` of :func:`match_modes`: a closed-loop pole farther than half the
#: open-loop pole's ``|s|`` from it is not taken for that mode. 0.5 is a 50 % frequency change
#: at equal damping, or damping raised from 1 % to about 50 % at equal natural frequency.
MAX_MODE_DISTANCE = 0.5


class ModeMatch(NamedTuple):
    """A reference mode and the modified mode paired with it (``None``: no credible partner).

    Unpacks as ``reference, matched``; the properties give the matched mode's frequency (Hz),
    damping ratio, frequency shift (% of the reference frequency) and the relative s-plane
    distance of the two poles, each ``nan`` when ``matched`` is ``None``.

    Example:
        >>> m = ModeMatch(Mode(10.0, 0.01), Mode(10.5, 0.05))
        >>> round(m.shift_percent, 6), m.damping
        (5.0, 0.05)
    """

    reference: Mode
    matched: Mode | None

    @property
    def frequency_hz(self) -> float:
        """Natural frequency of the matched mode (Hz), ``nan`` without a partner."""
        return float("nan") if self.matched is None else float(self.matched.frequency_hz)

    @property
    def damping(self) -> float:
        """Damping ratio of the matched mode, ``nan`` without a partner."""
        return float("nan") if self.matched is None else _mode_damping(self.matched)

    @property
    def shift_percent(self) -> float:
        """``100 (f_matched - f_ref) / f_ref``, ``nan`` without a partner."""
        f_ref = float(self.reference.frequency_hz)
        return 100.0 * (self.frequency_hz - f_ref) / f_ref

    @property
    def distance(self) -> float:
        """``|s_matched - s_ref| / |s_ref|`` of the upper-half-plane poles, ``nan`` without a
        partner."""
        if self.matched is None:
            return float("nan")
        s_ref = _mode_pole(self.reference)
        return float(abs(_mode_pole(self.matched) - s_ref) / abs(s_ref))


def _mode_damping(mode: object) -> float:
    # labrig.analysis.Mode has ``damping``, labrig.ident.Mode ``damping_ratio``
    value = getattr(mode, "damping", None)
    if value is None:
        value = getattr(mode, "damping_ratio", None)
    if value is None or not hasattr(mode, "frequency_hz"):
        raise TypeError(f"a mode needs frequency_hz and damping (or damping_ratio), got {mode!r}")
    return float(value)


def _mode_pole(mode: object) -> complex:
    """Upper-half-plane pole ``-zeta w + j w sqrt(1 - zeta^2)``, ``w = 2 pi f``."""
    zeta = _mode_damping(mode)
    w = 2.0 * np.pi * float(mode.frequency_hz)  # type: ignore[attr-defined]
    return complex(-zeta * w, w * np.sqrt(max(1.0 - zeta * zeta, 0.0)))


def match_modes(
    reference: Sequence[Mode],
    modified: Sequence[Mode],
    max_distance: float | None = MAX_MODE_DISTANCE,
) -> list[ModeMatch]:
    """Pair each reference mode (for instance an open-loop mode) with a distinct mode of
    ``modified`` (the closed-loop modes) by the distance of their poles in the s-plane.

    The cost of a pair is ``|s_new - s_ref| / |s_ref|``, the distance of the upper-half-plane
    poles ``s = -zeta w + j w sqrt(1 - zeta^2)`` relative to the reference pole's natural
    frequency, so that damping counts as much as frequency: a heavily damped controller pair at
    a plate mode's frequency is far from that mode's lightly damped pole and does not take its
    place, as it does in a match on frequency alone. The one-to-one assignment minimising the
    total cost is the linear assignment problem, solved by ``scipy.optimize.linear_sum_assignment``
    (Crouse 2016, "On implementing 2D rectangular assignment algorithms", a shortest augmenting
    path variant of the Hungarian method of Kuhn 1955 / Jonker-Volgenant 1987). With
    ``max_distance``, a pair farther apart than ``max_distance`` is never made and a reference
    mode may stay unpaired at a cost of ``max_distance``: the assignment minimises the sum of
    the pairs' distances plus ``max_distance`` per unpaired reference mode (so one mode does not
    take a distant partner from a mode that is close to it). A reference mode whose closed-loop
    pole left the table (it became real, overdamped) thus gets ``None`` rather than an unrelated
    mode. ``max_distance=None`` pairs as many modes as possible; reference modes beyond
    ``len(modified)`` get ``None``.

    Modified modes with a non-finite frequency or damping (the poles at ``z = 0`` of a delay
    mapped by ``s = log(z) / dt``) are ignored. Returns one :class:`ModeMatch` per reference
    mode, in the reference order; it unpacks as ``(reference_mode, matched_mode_or_None)``.

    Example:
        >>> ref = [Mode(10.0, 0.01), Mode(30.0, 0.01)]
        >>> new = [Mode(10.4, 0.05), Mode(29.0, 0.9), Mode(31.0, 0.06)]  # 29 Hz: a damped pair
        >>> [(m.frequency_hz, m.damping) for m in match_modes(ref, new)]
        [(10.4, 0.05), (31.0, 0.06)]
        >>> match_modes([Mode(30.0, 0.01)], [Mode(29.0, 0.9)])[0].matched is None
        True
    """
    from scipy.optimize import linear_sum_assignment

    if max_distance is not None and not (np.isfinite(max_distance) and max_distance > 0):
        raise ValueError(f"max_distance must be a positive number or None, got {max_distance!r}")
    reference = list(reference)
    s_ref = np.array([_mode_pole(m) for m in reference], dtype=complex)
    if not np.all(np.isfinite(s_ref)) or np.any(s_ref == 0):
        raise ValueError("reference modes need finite, positive frequencies and finite damping")
    with np.errstate(invalid="ignore"):
        candidates = [m for m in modified
                      if np.isfinite(_mode_damping(m)) and np.isfinite(m.frequency_hz)]
        s_new = np.array([_mode_pole(m) for m in candidates], dtype=complex)
    matched: list[Mode | None] = [None] * len(reference)
    if reference and candidates:
        cost = np.abs(s_new[None, :] - s_ref[:, None]) / np.abs(s_ref)[:, None]
        if max_distance is not None:
            cost[cost > max_distance] = np.inf
            # one "no partner" column per reference mode, open to that mode only
            unpaired = np.full((len(reference), len(reference)), np.inf)
            np.fill_diagonal(unpaired, max_distance)
            cost = np.hstack([cost, unpaired])
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows, cols, strict=True):
            if j < len(candidates):
                matched[i] = candidates[j]
    return [ModeMatch(r, m) for r, m in zip(reference, matched, strict=True)]
