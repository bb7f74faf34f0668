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

from dataclasses import dataclass

import control
import numpy as np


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


def loop_sensitivity(
    plant: control.StateSpace,
    controller: control.StateSpace,
    frequencies_hz: np.ndarray,
    latency_samples: int = 1,
    sign: float = 1.0,
) -> np.ndarray:
    """Sensitivity ``S = 1 / (1 - sign z^-latency G K)`` of a sampled SISO loop, shape (freqs,).

    ``controller`` K is discrete (``dt`` > 0), one input (the measurement) and one output (the
    command); ``plant`` G maps that command (the input named like K's output) to that measurement
    (the output named like K's input); other inputs and outputs are ignored. A continuous plant
    is sampled with a zero-order hold at K's ``dt`` (the DAC's hold), a discrete one must have
    K's ``dt``. ``u = sign K y`` with ``latency_samples`` samples between reading and writing
    (``sign = +1``: the commands are added, as :class:`labrig.controllers.StateSpaceController`
    does). ``|S|`` is the factor by which the closed loop scales a disturbance at the sensor.

    Example::

        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["u"], outputs=["y"])
        >>> K = control.ss([], [], [], [[-0.5]], 1e-3, inputs=["y"], outputs=["u"])
        >>> round(float(abs(loop_sensitivity(G, K, np.array([1e-3]))[0])), 4)  # 1 / (1 + 0.5)
        0.6667
    """
    if not (controller.isdtime(strict=True) and controller.ninputs == controller.noutputs == 1):
        raise ValueError("controller must be a discrete SISO control.StateSpace (dt > 0)")
    if not (isinstance(latency_samples, int | np.integer) and latency_samples >= 0):
        raise ValueError(f"latency_samples must be a non-negative integer, got {latency_samples!r}")
    dt = float(controller.dt)
    i = _index(plant.input_labels, controller.output_labels[0], "input")
    o = _index(plant.output_labels, controller.input_labels[0], "output")
    g = control.ss(plant.A, np.asarray(plant.B)[:, [i]], np.asarray(plant.C)[[o]],
                   np.asarray(plant.D)[[o]][:, [i]], plant.dt)
    if g.isctime(strict=True):
        g = control.c2d(g, dt, "zoh")
    elif not np.isclose(float(g.dt), dt):
        raise ValueError(f"plant dt {g.dt} differs from the controller's {dt}")
    w = 2 * np.pi * np.asarray(frequencies_hz, dtype=float)
    if w.ndim != 1 or np.any(w < 0) or np.any(w * dt > np.pi):
        raise ValueError("frequencies_hz must be 1-D, from 0 to the Nyquist frequency")
    gf = control.frequency_response(g, w, squeeze=False).complex[0, 0]
    kf = control.frequency_response(controller, w, squeeze=False).complex[0, 0]
    delay = np.exp(-1j * w * dt * latency_samples)
    return 1.0 / (1.0 - sign * delay * gf * kf)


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


def _index(labels: list[str], which: int | str, what: str) -> int:
    if isinstance(which, str):
        if which not in labels:
            raise ValueError(f"{what} {which!r} is not one of the model's {what}s {labels}")
        return labels.index(which)
    if not 0 <= which < len(labels):
        raise ValueError(f"{what} index {which} is out of range for {len(labels)} {what}s")
    return int(which)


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
    """For each reference mode, the nearest mode of ``modified``: (f_ref Hz, f_new Hz, shift %)."""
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


def match_modes(reference: list[Mode], modified: list[Mode]) -> list[tuple[Mode, Mode]]:
    """Pair each reference mode with a distinct mode of ``modified`` (for instance open-loop and
    closed-loop modes), minimising the total ``|log(f_new / f_ref)|`` over all pairs: an
    assignment problem solved by the Hungarian method (Kuhn 1955, "The Hungarian method for the
    assignment problem"; ``scipy.optimize.linear_sum_assignment``). Unlike nearest-frequency
    matching, two reference modes never claim the same modified mode. ``modified`` needs at least
    as many modes as ``reference``.

    Example:
        >>> ref = [Mode(10.0, 0.01), Mode(11.0, 0.01)]
        >>> new = [Mode(10.8, 0.05), Mode(10.4, 0.04), Mode(50.0, 0.1)]
        >>> [(a.frequency_hz, b.frequency_hz) for a, b in match_modes(ref, new)]
        [(10.0, 10.4), (11.0, 10.8)]
    """
    from scipy.optimize import linear_sum_assignment

    if len(modified) < len(reference):
        raise ValueError(f"modified has {len(modified)} modes, fewer than the {len(reference)} "
                         "reference modes to match")
    if not reference:
        return []
    f_ref = np.array([m.frequency_hz for m in reference])
    f_new = np.array([m.frequency_hz for m in modified])
    if np.any(f_ref <= 0) or np.any(f_new <= 0):
        raise ValueError("mode frequencies must be positive")
    cost = np.abs(np.log(f_new[None, :] / f_ref[:, None]))
    rows, cols = linear_sum_assignment(cost)
    return [(reference[i], modified[j]) for i, j in zip(rows, cols, strict=True)]


def closed_loop(
    plant: control.StateSpace, controller: control.StateSpace
) -> control.StateSpace:
    """The loop ``u = K y`` closed by name: ``controller`` reads some outputs of ``plant`` (its
    input labels) and drives some of its inputs (its output labels), with positive feedback as
    ``hinfstruct`` returns laws (``K`` holds the minus sign of ``u = -k(s) y``).

    The result keeps every plant input as an exogenous input added to the controller's command
    (a disturbance or an open-loop excitation on a patch) and has the plant's outputs followed by
    the commands ``u_<actuator>`` (volts at the patches). Plant and controller must share ``dt``.

    Example:
        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["act1"],
        ...                outputs=["sensor"])
        >>> K = control.ss([], [], [], [[-2.0]], inputs=["sensor"], outputs=["act1"])
        >>> T = closed_loop(G, K)
        >>> T.output_labels, float(T.A[0, 0])
        (['sensor', 'u_act1'], -3.0)
    """
    if not isinstance(plant, control.StateSpace) or not isinstance(controller,
                                                                  control.StateSpace):
        raise TypeError("plant and controller must be control.StateSpace models")
    if (plant.dt or 0) != (controller.dt or 0):
        raise ValueError(f"plant (dt={plant.dt}) and controller (dt={controller.dt}) must have "
                         "the same sampling period")
    iy = [_index(plant.output_labels, n, "output") for n in controller.input_labels]
    iu = [_index(plant.input_labels, n, "input") for n in controller.output_labels]
    A, B, C, D = (np.asarray(M, dtype=float) for M in (plant.A, plant.B, plant.C, plant.D))
    m = B.shape[1]
    nk = controller.nstates
    Ak = np.asarray(controller.A, dtype=float).reshape(nk, nk)
    Bk = np.asarray(controller.B, dtype=float).reshape(nk, len(iy))
    Ck = np.asarray(controller.C, dtype=float).reshape(len(iu), nk)
    Dk = np.asarray(controller.D, dtype=float).reshape(len(iu), len(iy))
    Su = np.zeros((m, len(iu)))
    Su[iu, np.arange(len(iu))] = 1.0
    Cy, Dy = C[iy], D[iy]
    # u_K = Ck xk + Dk (Cy x + Dy (w + Su u_K))  =>  (I - Dk Dy Su) u_K = Ck xk + Dk Cy x + Dk Dy w
    L = np.eye(len(iu)) - Dk @ Dy @ Su
    if np.linalg.cond(L) > 1e12:
        raise ValueError("the loop is not well posed: I - Dk D22 is singular")
    Li = np.linalg.inv(L)
    Ux = Li @ Dk @ Cy
    Uk = Li @ Ck
    Uw = Li @ Dk @ Dy
    Acl = np.block([[A + B @ Su @ Ux, B @ Su @ Uk],
                    [Bk @ (Cy + Dy @ Su @ Ux), Ak + Bk @ Dy @ Su @ Uk]])
    Bcl = np.vstack([B + B @ Su @ Uw, Bk @ (Dy + Dy @ Su @ Uw)])
    Ccl = np.vstack([np.hstack([C + D @ Su @ Ux, D @ Su @ Uk]), np.hstack([Ux, Uk])])
    Dcl = np.vstack([D + D @ Su @ Uw, Uw])
    outputs = list(plant.output_labels) + [f"u_{plant.input_labels[i]}" for i in iu]
    return control.ss(Acl, Bcl, Ccl, Dcl, plant.dt, inputs=list(plant.input_labels),
                      outputs=outputs)
