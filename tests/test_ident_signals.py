"""Excitation signals: PRBS period and spectrum, multisine crest factor, chirp, seeds, limits."""

import numpy as np
import pytest

from labrig.ident import (
    check_limits,
    chirp,
    crest_factor,
    multisine,
    prbs,
    schroeder_phases,
)


@pytest.mark.parametrize("order", range(2, 17))
def test_prbs_is_maximum_length(order):
    x = prbs(order, 1000.0, amplitude_v=1.0, seed=order)
    s = x.values[:, 0]
    length = 2**order - 1
    assert x.period_samples == length and s.size == length
    # an m-sequence has 2^(n-1) ones and a two-valued circular autocorrelation (L at 0, -1 else)
    assert np.sum(s > 0) == 2 ** (order - 1)
    r = np.real(np.fft.ifft(np.abs(np.fft.fft(s)) ** 2))
    assert r[0] == pytest.approx(length)
    np.testing.assert_allclose(r[1:], -1.0, atol=1e-8)


def test_prbs_clock_divider_periods_and_spectrum():
    fs, div, order = 5000.0, 4, 9
    x = prbs(order, fs, amplitude_v=2.0, clock_divider=div, n_periods=3, offset_v=0.5, seed=3)
    period = (2**order - 1) * div
    assert x.period_samples == period and x.n_samples == 3 * period
    np.testing.assert_array_equal(x.values[:period], x.values[period: 2 * period])
    assert set(np.unique(x.values)) == {-1.5, 2.5}
    # each bit held for div samples; the held-bit spectrum has its first zero at fs / div
    one = x.values[:period, 0] - 0.5
    spec = np.abs(np.fft.rfft(one)) ** 2
    freqs = np.fft.rfftfreq(period, 1 / fs)
    zero_line = np.argmin(np.abs(freqs - fs / div))
    assert spec[zero_line] < 1e-18 * spec.max() + 1e-9
    low = spec[(freqs > 0) & (freqs < 0.1 * fs / div)].mean()
    assert low > 100 * spec[zero_line - 2: zero_line + 3].mean()


def test_prbs_channels_are_nearly_uncorrelated_and_seeded():
    x = prbs(10, 1000.0, amplitude_v=1.0, n_channels=2, seed=11)
    a, b = x.values.T
    assert abs(np.dot(a, b)) / a.size < 0.01
    np.testing.assert_array_equal(x.values, prbs(10, 1000.0, amplitude_v=1.0, n_channels=2,
                                                 seed=11).values)
    assert not np.array_equal(x.values, prbs(10, 1000.0, amplitude_v=1.0, n_channels=2,
                                             seed=12).values)


def test_multisine_lines_flat_spectrum_and_crest_factor_below_schroeder():
    n, fs, band = 4000, 4000.0, (5.0, 400.0)
    x = multisine(n, fs, band, amplitude_v=1.0, seed=2)
    spec = np.abs(np.fft.rfft(x.values[:, 0]))
    lines = np.round(x.excited_hz * n / fs).astype(int)
    np.testing.assert_array_equal(lines, np.arange(5, 401))
    np.testing.assert_allclose(spec[lines], spec[lines].mean(), rtol=1e-9)
    others = np.setdiff1d(np.arange(spec.size), lines)
    assert spec[others].max() < 1e-9 * spec[lines].max()
    assert np.max(np.abs(x.values)) == pytest.approx(1.0)
    schroeder = multisine(n, fs, band, amplitude_v=1.0, phases="schroeder", crest="none")
    random_phase = multisine(n, fs, band, amplitude_v=1.0, crest="none", seed=2)
    cf, cf_s = x.crest_factor()[0], schroeder.crest_factor()[0]
    cf_r = random_phase.crest_factor()[0]
    assert cf < cf_s < cf_r
    assert cf < 1.5
    # Schroeder's own phases over the same lines, synthesised independently here
    ph = schroeder_phases(lines.size)
    t = np.arange(n) / fs
    direct = np.cos(2 * np.pi * x.excited_hz[:, None] * t[None, :] + ph[:, None]).sum(axis=0)
    assert crest_factor(direct)[0] == pytest.approx(cf_s, rel=1e-9)


def test_multisine_is_periodic_reproducible_and_channels_differ():
    kw = dict(amplitude_v=0.5, n_periods=2, n_channels=2, seed=5)
    x = multisine(1000, 1000.0, (10.0, 100.0), **kw)
    np.testing.assert_array_equal(x.values[:1000], x.values[1000:])
    np.testing.assert_array_equal(x.values, multisine(1000, 1000.0, (10.0, 100.0), **kw).values)
    assert abs(np.corrcoef(x.values[:1000].T)[0, 1]) < 0.2
    odd = multisine(1000, 1000.0, (10.0, 100.0), amplitude_v=1.0, lines="odd", seed=1)
    assert np.all(np.round(odd.excited_hz) % 2 == 1)


def test_chirp_periodic_sweep():
    n, fs = 5000, 5000.0
    x = chirp(n, fs, 5.0, 600.0, amplitude_v=0.8, n_periods=2)
    v = x.values[:, 0]
    np.testing.assert_array_equal(v[:n], v[n:])
    assert np.max(np.abs(v)) <= 0.8 + 1e-12
    # continuous across the period boundary: the step there is no larger than the largest step
    steps = np.abs(np.diff(v[:n]))
    assert abs(v[n] - v[n - 1]) <= steps.max() + 1e-12
    # instantaneous frequency at the middle of the first and last 500 samples (5 % of the sweep)
    spec_start = np.abs(np.fft.rfft(v[:500] * np.hanning(500), 50000))
    spec_end = np.abs(np.fft.rfft(v[n - 500: n] * np.hanning(500), 50000))
    f = np.fft.rfftfreq(50000, 1 / fs)
    assert f[np.argmax(spec_start)] == pytest.approx(5.0 + 595.0 * 0.05, rel=0.15)
    assert f[np.argmax(spec_end)] == pytest.approx(5.0 + 595.0 * 0.95, rel=0.02)
    log = chirp(n, fs, 5.0, 600.0, amplitude_v=1.0, method="logarithmic")
    assert log.values.shape == (n, 1)


def test_limits_are_checked_before_returning():
    with pytest.raises(ValueError, match="amplitude_v.*limits_v"):
        prbs(7, 1000.0, amplitude_v=12.0, limits_v=10.0)
    with pytest.raises(ValueError, match="amplitude_v/offset_v"):
        multisine(500, 1000.0, (1.0, 50.0), amplitude_v=1.0, offset_v=9.5, limits_v=(-10, 10))
    with pytest.raises(ValueError, match="channel 1"):
        check_limits(np.array([[0.0, 3.0]]), [(-1, 1), (-2, 2)], "amplitude_v")
    x = chirp(500, 1000.0, 1.0, 100.0, amplitude_v=9.99, limits_v=(-10.0, 10.0))
    assert np.max(np.abs(x.values)) <= 10.0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: prbs(1, 1000.0, amplitude_v=1.0), "order"),
        (lambda: prbs(7, 1000.0, amplitude_v=-1.0), "amplitude_v"),
        (lambda: prbs(7, 1000.0, amplitude_v=1.0, clock_divider=0), "clock_divider"),
        (lambda: multisine(100, 1000.0, (600.0, 700.0), amplitude_v=1.0), "band_hz"),
        (lambda: multisine(100, 1000.0, (10.0, 100.0), amplitude_v=1.0, crest="x"), "crest"),
        (lambda: chirp(100, 1000.0, 5.0, 600.0, amplitude_v=1.0), "Nyquist"),
        (lambda: check_limits(np.zeros((2, 1)), (1, -1), "x"), "low < high"),
    ],
)
def test_bad_arguments_are_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()
