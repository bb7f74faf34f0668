"""Excitation signals for identification: PRBS, crest-factor-minimised multisine, periodic chirp.

Every generator returns an :class:`Excitation` holding whole periods, so that transients can be
dropped and spectra taken without leakage. Random choices come from
``numpy.random.default_rng(seed)``, so the same seed gives the same signal. When ``limits_v`` is
given, the signal is checked against it before it is returned, and a :class:`ValueError` naming
the offending argument is raised if it would leave the range.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize

__all__ = [
    "Excitation",
    "check_limits",
    "chirp",
    "crest_factor",
    "multisine",
    "prbs",
    "schroeder_phases",
]

# Feedback taps of primitive polynomials over GF(2): the sequence a_k = XOR_t a_{k-t} has the
# maximum period 2^n - 1 (tap sets as tabulated in Xilinx application note XAPP052, 1996).
_PRBS_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5),
    10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1), 14: (14, 5, 3, 1),
    15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11), 19: (19, 6, 2, 1),
    20: (20, 17), 21: (21, 19), 22: (22, 21), 23: (23, 18), 24: (24, 23, 22, 17), 25: (25, 22),
    26: (26, 6, 2, 1), 27: (27, 5, 2, 1), 28: (28, 25), 29: (29, 27), 30: (30, 6, 4, 1),
    31: (31, 28),
}


@dataclass(frozen=True)
class Excitation:
    """A periodic excitation, ready to be written to analog outputs.

    Attributes
    ----------
    values
        (n_samples, n_channels) array of volts, ``n_periods`` whole periods.
    sample_rate_hz
        sample rate the signal was designed for.
    period_samples
        samples in one period.
    n_periods
        number of periods in ``values``.
    kind
        ``"prbs"``, ``"multisine"`` or ``"chirp"``.
    excited_hz
        frequencies of the excited spectral lines (multisine), else an empty array.

    Examples
    --------
    >>> x = prbs(order=7, sample_rate_hz=1000.0, amplitude_v=1.0, seed=1)
    >>> x.values.shape, x.period_samples
    ((127, 1), 127)
    """

    values: np.ndarray
    sample_rate_hz: float
    period_samples: int
    n_periods: int
    kind: str
    excited_hz: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of samples in ``values``."""
        return int(self.values.shape[0])

    @property
    def time_s(self) -> np.ndarray:
        """(n_samples,) sample times in seconds, starting at 0."""
        return np.arange(self.n_samples) / self.sample_rate_hz

    def crest_factor(self) -> np.ndarray:
        """(n_channels,) peak over RMS of the zero-mean part of each channel."""
        return crest_factor(self.values)


def crest_factor(x: ArrayLike) -> np.ndarray:
    """Crest factor ``max|x - mean| / rms(x - mean)`` per column of an (n,) or (n, k) array.

    Examples
    --------
    >>> float(crest_factor(np.sin(2 * np.pi * np.arange(100) / 100))[0])  # doctest: +ELLIPSIS
    1.414...
    """
    a = np.asarray(x, dtype=float)
    a = a.reshape(a.shape[0], -1)
    a = a - a.mean(axis=0)
    return np.max(np.abs(a), axis=0) / np.sqrt(np.mean(a**2, axis=0))


def check_limits(values: ArrayLike, limits_v: float | Sequence | None, argument: str) -> None:
    """Raise ``ValueError`` naming ``argument`` when ``values`` leave ``limits_v``.

    ``limits_v`` is a symmetric bound ``L`` (meaning ``[-L, L]``), a pair ``(low, high)`` for every
    channel, or a sequence of pairs, one per channel (the columns of ``values``). ``None`` checks
    nothing.

    Examples
    --------
    >>> check_limits(np.array([[0.5], [-0.5]]), 1.0, "amplitude_v")
    >>> check_limits(np.array([[1.5]]), (-1.0, 1.0), "amplitude_v")
    Traceback (most recent call last):
    ...
    ValueError: amplitude_v: channel 0 reaches [1.5, 1.5] V, outside limits_v [-1, 1] V
    """
    if limits_v is None:
        return
    a = np.asarray(values, dtype=float)
    a = a.reshape(a.shape[0], -1)
    n_ch = a.shape[1]
    lim = np.asarray(limits_v, dtype=float)
    if lim.ndim == 0:
        if not lim > 0:
            raise ValueError(
                f"limits_v must be a positive bound or (low, high) pairs, got {limits_v!r}")
        pairs = np.tile([-float(lim), float(lim)], (n_ch, 1))
    elif lim.shape == (2,):
        pairs = np.tile(lim, (n_ch, 1))
    elif lim.shape == (n_ch, 2):
        pairs = lim
    else:
        raise ValueError(
            f"limits_v must be a bound, a (low, high) pair or {n_ch} such pairs, got {limits_v!r}"
        )
    if np.any(pairs[:, 0] >= pairs[:, 1]):
        raise ValueError(f"limits_v must have low < high, got {limits_v!r}")
    for c in range(n_ch):
        lo, hi = float(a[:, c].min()), float(a[:, c].max())
        if lo < pairs[c, 0] or hi > pairs[c, 1]:
            raise ValueError(
                f"{argument}: channel {c} reaches [{lo:.4g}, {hi:.4g}] V, outside limits_v "
                f"[{pairs[c, 0]:.4g}, {pairs[c, 1]:.4g}] V"
            )


def _positive_int(value: object, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _positive_float(value: object, name: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return v


def _mls(order: int, start_state: np.ndarray) -> np.ndarray:
    """One period (2^order - 1) of the maximum-length sequence of ``order`` as 0/1 integers."""
    taps = _PRBS_TAPS[order]
    length = 2**order - 1
    a = np.zeros(length + order, dtype=np.uint8)
    a[:order] = start_state
    step = min(taps)
    for k in range(order, length + order, step):
        stop = min(k + step, length + order)
        block = np.zeros(stop - k, dtype=np.uint8)
        for t in taps:
            block ^= a[k - t : stop - t]
        a[k:stop] = block
    return a[:length]


def prbs(
    order: int,
    sample_rate_hz: float,
    *,
    amplitude_v: float,
    clock_divider: int = 1,
    n_periods: int = 1,
    n_channels: int = 1,
    offset_v: float = 0.0,
    seed: int | None = None,
    limits_v: float | Sequence | None = None,
) -> Excitation:
    """Maximum-length pseudo-random binary sequence, ``offset_v +- amplitude_v``.

    The shift register of ``order`` bits has period ``2**order - 1``; each bit is held for
    ``clock_divider`` samples, so one period is ``(2**order - 1) * clock_divider`` samples and the
    power is concentrated below ``sample_rate_hz / clock_divider`` (first spectral zero there). The
    seed picks the register's initial state; further channels are the same sequence circularly
    shifted by ``period / n_channels`` bits, which makes them almost uncorrelated (Godfrey, 1993,
    "Perturbation Signals for System Identification").

    Parameters
    ----------
    order
        register length, 2..31.
    sample_rate_hz
        sample rate of the outputs.
    amplitude_v
        half the peak-to-peak swing in volts.
    clock_divider
        samples per bit (>= 1).
    n_periods
        whole periods to return.
    n_channels
        number of output channels (columns).
    offset_v
        constant added to every sample.
    seed
        seed of the initial register state.
    limits_v
        voltage limits to check against (see :func:`check_limits`).

    Returns
    -------
    Excitation
        An :class:`Excitation` with ``values`` of shape (n_periods * period, n_channels).

    Examples
    --------
    >>> x = prbs(order=10, sample_rate_hz=5000.0, amplitude_v=2.0, clock_divider=3, seed=7)
    >>> x.period_samples, np.unique(x.values).tolist()
    (3069, [-2.0, 2.0])
    """
    if (isinstance(order, bool) or not isinstance(order, (int, np.integer))
            or order not in _PRBS_TAPS):
        raise ValueError(f"order must be an integer from 2 to 31, got {order!r}")
    fs = _positive_float(sample_rate_hz, "sample_rate_hz")
    amp = _positive_float(amplitude_v, "amplitude_v")
    div = _positive_int(clock_divider, "clock_divider")
    periods = _positive_int(n_periods, "n_periods")
    n_ch = _positive_int(n_channels, "n_channels")
    rng = np.random.default_rng(seed)
    start = rng.integers(0, 2, size=order).astype(np.uint8)
    if not start.any():
        start[rng.integers(0, order)] = 1
    bits = _mls(int(order), start)
    length = bits.size
    shift = length // n_ch
    chans = [np.roll(bits, -c * shift) for c in range(n_ch)]
    levels = np.stack(chans, axis=1).astype(float) * 2.0 - 1.0
    one = np.repeat(levels, div, axis=0) * amp + float(offset_v)
    values = np.tile(one, (periods, 1))
    check_limits(values, limits_v, "amplitude_v" if offset_v == 0 else "amplitude_v/offset_v")
    return Excitation(values, fs, length * div, periods, "prbs", np.empty(0))


def schroeder_phases(n_lines: int) -> np.ndarray:
    """Schroeder's phases ``-pi k (k - 1) / n_lines``, k = 1..n_lines, for a flat multisine.

    Schroeder (1970), "Synthesis of low-peak-factor signals and binary sequences with low
    autocorrelation". Returns an (n_lines,) array in radians.

    Examples
    --------
    >>> schroeder_phases(3).round(3).tolist()
    [-0.0, -2.094, -6.283]
    """
    k = np.arange(1, _positive_int(n_lines, "n_lines") + 1)
    return -np.pi * k * (k - 1) / n_lines


def _synth(lines: np.ndarray, amps: np.ndarray, phases: np.ndarray, n: int) -> np.ndarray:
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[lines] = 0.5 * n * amps * np.exp(1j * phases)
    return np.fft.irfft(spec, n)


def _clip_phases(lines, amps, phases, n, iterations):
    """Time-frequency swapping with clipping (Van der Ouderaa, Schoukens, Renneboog, 1988)."""
    for _ in range(iterations):
        x = _synth(lines, amps, phases, n)
        peak = np.max(np.abs(x))
        clipped = np.clip(x, -0.9 * peak, 0.9 * peak)
        phases = np.angle(np.fft.rfft(clipped)[lines])
    return phases


def _lp_phases(lines, amps, phases, n, exponents):
    """Crest factor minimisation by L_p norms of growing p approaching L_inf (Guillaume, Schoukens,
    Pintelon, Kollar, 1991, "Crest-factor minimization using nonlinear Chebyshev approximation
    methods"), each stage solved by L-BFGS with the gradient computed by one FFT."""

    def objective(ph, p):
        x = _synth(lines, amps, ph, n)
        m = np.max(np.abs(x))
        r = x / m
        ap = np.abs(r) ** p
        s = ap.sum()
        value = np.log(m) + np.log(s) / p
        w = np.sign(r) * np.abs(r) ** (p - 1) / (s * m)
        big_w = np.fft.rfft(w)[lines]
        grad = -amps * np.imag(np.exp(1j * ph) * np.conj(big_w))
        return value, grad

    for p in exponents:
        res = optimize.minimize(
            objective, phases, args=(p,), jac=True, method="L-BFGS-B", options={"maxiter": 300}
        )
        phases = res.x
    return phases


def multisine(
    period_samples: int,
    sample_rate_hz: float,
    band_hz: tuple[float, float],
    *,
    amplitude_v: float,
    n_periods: int = 1,
    n_channels: int = 1,
    offset_v: float = 0.0,
    lines: str = "all",
    phases: str = "random",
    crest: str = "lp",
    seed: int | None = None,
    limits_v: float | Sequence | None = None,
) -> Excitation:
    """Periodic multisine with a flat amplitude spectrum over ``band_hz`` and a low crest factor.

    The lines are the multiples ``k * sample_rate_hz / period_samples`` inside ``band_hz`` (all,
    or only the odd ``k`` when ``lines="odd"``, leaving even lines to detect nonlinear distortion).
    Phases start random (``phases="random"``, from ``seed``) or at Schroeder's values, and are then
    optimised for a low peak (``crest="lp"``: clipping iterations after Van der Ouderaa et al.
    (1988), then Guillaume et al. (1991) L_p-norm minimisation approaching the Chebyshev norm;
    ``crest="clip"``: clipping only; ``crest="none"``). The result is scaled so that its peak is
    ``amplitude_v``. Each channel has its own random phases, so channels are independent
    realisations.

    Parameters
    ----------
    period_samples
        samples in one period (frequency resolution ``sample_rate_hz / period``).
    sample_rate_hz
        sample rate of the outputs.
    band_hz
        (low, high) frequencies of the excited band in Hz.
    amplitude_v
        peak value (about the offset) in volts.
    n_periods
        whole periods to return.
    n_channels
        number of channels (columns), each an independent phase realisation.
    offset_v
        constant added to every sample.
    lines
        ``"all"`` or ``"odd"``.
    phases
        ``"random"`` or ``"schroeder"``.
    crest
        ``"lp"``, ``"clip"`` or ``"none"``.
    seed
        seed of the random phases.
    limits_v
        voltage limits to check against (see :func:`check_limits`).

    Returns
    -------
    Excitation
        An :class:`Excitation` with ``values`` of shape (n_periods * period_samples, n_channels) and
        ``excited_hz`` the excited line frequencies.

    Examples
    --------
    >>> x = multisine(1000, 1000.0, (10.0, 100.0), amplitude_v=1.0, seed=3)
    >>> x.excited_hz.size, bool(x.crest_factor()[0] < 1.7)
    (91, True)
    """
    n = _positive_int(period_samples, "period_samples", minimum=4)
    fs = _positive_float(sample_rate_hz, "sample_rate_hz")
    amp = _positive_float(amplitude_v, "amplitude_v")
    periods = _positive_int(n_periods, "n_periods")
    n_ch = _positive_int(n_channels, "n_channels")
    try:
        f_lo, f_hi = (float(b) for b in band_hz)
    except (TypeError, ValueError):
        raise ValueError(f"band_hz must be a pair (low, high) in Hz, got {band_hz!r}") from None
    if not 0 <= f_lo < f_hi:
        raise ValueError(f"band_hz must satisfy 0 <= low < high, got {band_hz!r}")
    if lines not in ("all", "odd"):
        raise ValueError(f"lines must be 'all' or 'odd', got {lines!r}")
    if phases not in ("random", "schroeder"):
        raise ValueError(f"phases must be 'random' or 'schroeder', got {phases!r}")
    if crest not in ("lp", "clip", "none"):
        raise ValueError(f"crest must be 'lp', 'clip' or 'none', got {crest!r}")
    k = np.arange(1, (n - 1) // 2 + 1)
    f = k * fs / n
    sel = k[(f >= f_lo) & (f <= f_hi)]
    if lines == "odd":
        sel = sel[sel % 2 == 1]
    if sel.size == 0:
        raise ValueError(
            f"band_hz {band_hz!r} holds no spectral line of a {n}-sample period at {fs:g} Hz "
            f"(resolution {fs / n:g} Hz, Nyquist {fs / 2:g} Hz)"
        )
    amps = np.ones(sel.size)
    rng = np.random.default_rng(seed)
    one = np.empty((n, n_ch))
    for c in range(n_ch):
        if phases == "random":
            ph = rng.uniform(-np.pi, np.pi, sel.size)
        else:
            ph = schroeder_phases(sel.size)
        if crest in ("lp", "clip") and sel.size > 1:
            ph = _clip_phases(sel, amps, ph, n, 60)
        if crest == "lp" and sel.size > 1:
            ph = _lp_phases(sel, amps, ph, n, (4, 8, 16, 32, 64, 128))
        x = _synth(sel, amps, ph, n)
        one[:, c] = x * (amp / np.max(np.abs(x)))
    values = np.tile(one + float(offset_v), (periods, 1))
    check_limits(values, limits_v, "amplitude_v" if offset_v == 0 else "amplitude_v/offset_v")
    return Excitation(values, fs, n, periods, "multisine", sel * fs / n)


def chirp(
    period_samples: int,
    sample_rate_hz: float,
    f0_hz: float,
    f1_hz: float,
    *,
    amplitude_v: float,
    n_periods: int = 1,
    method: str = "linear",
    offset_v: float = 0.0,
    limits_v: float | Sequence | None = None,
) -> Excitation:
    """Periodic swept sine from ``f0_hz`` to ``f1_hz`` over one period, repeated ``n_periods``.

    The instantaneous phase is scaled by a factor close to 1 so that it reaches a whole number of
    cycles at the end of the period; the periodic extension is then continuous in value and
    leakage-free over whole periods. The signal is deterministic (no seed needed).

    Parameters
    ----------
    period_samples
        samples in one sweep.
    sample_rate_hz
        sample rate of the outputs.
    f0_hz, f1_hz
        start and end frequencies in Hz (below Nyquist).
    amplitude_v
        peak value in volts.
    n_periods
        whole sweeps to return.
    method
        ``"linear"`` or ``"logarithmic"`` sweep.
    offset_v
        constant added to every sample.
    limits_v
        voltage limits to check against (see :func:`check_limits`).

    Returns
    -------
    Excitation
        An :class:`Excitation` with ``values`` of shape (n_periods * period_samples, 1).

    Examples
    --------
    >>> x = chirp(2000, 1000.0, 5.0, 200.0, amplitude_v=0.5)
    >>> x.values.shape, float(abs(x.values).max()) <= 0.5
    ((2000, 1), True)
    """
    n = _positive_int(period_samples, "period_samples", minimum=4)
    fs = _positive_float(sample_rate_hz, "sample_rate_hz")
    amp = _positive_float(amplitude_v, "amplitude_v")
    periods = _positive_int(n_periods, "n_periods")
    f0 = _positive_float(f0_hz, "f0_hz")
    f1 = _positive_float(f1_hz, "f1_hz")
    if f0 >= fs / 2 or f1 >= fs / 2:
        raise ValueError(f"f0_hz and f1_hz must be below Nyquist {fs / 2:g} Hz, got {f0}, {f1}")
    period_s = n / fs
    t = np.arange(n) / fs
    if method == "linear":
        phase = 2 * np.pi * (f0 * t + (f1 - f0) * t**2 / (2 * period_s))
        total = np.pi * (f0 + f1) * period_s
    elif method == "logarithmic":
        if f0 == f1:
            raise ValueError("a logarithmic chirp needs f0_hz != f1_hz")
        rate = np.log(f1 / f0) / period_s
        phase = 2 * np.pi * f0 * np.expm1(rate * t) / rate
        total = 2 * np.pi * f0 * np.expm1(rate * period_s) / rate
    else:
        raise ValueError(f"method must be 'linear' or 'logarithmic', got {method!r}")
    cycles = max(1.0, np.round(total / (2 * np.pi)))
    phase = phase * (cycles * 2 * np.pi / total)
    one = amp * np.sin(phase)[:, None] + float(offset_v)
    values = np.tile(one, (periods, 1))
    check_limits(values, limits_v, "amplitude_v" if offset_v == 0 else "amplitude_v/offset_v")
    return Excitation(values, fs, n, periods, "chirp", np.empty(0))
