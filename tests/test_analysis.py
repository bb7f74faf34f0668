"""Analysis functions against analytic answers."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig import analysis


@given(
    amplitude=st.floats(0.01, 100.0),
    phase=st.floats(-3.0, 3.0),
    frequency_hz=st.floats(5.0, 400.0),
    offset=st.floats(-5.0, 5.0),
)
@settings(max_examples=50, deadline=None)
def test_lock_in_recovers_amplitude_and_phase_of_a_sinusoid(amplitude, phase, frequency_hz, offset):
    fs = 5000.0
    t = np.arange(int(2 * fs)) / fs
    x = offset + amplitude * np.cos(2 * np.pi * frequency_hz * t + phase)
    a, ph = analysis.amplitude_at(x, fs, frequency_hz)
    # Whole periods are rounded to the nearest sample: the leakage left is below 1e-3 relative.
    assert a == pytest.approx(amplitude, rel=2e-3)
    assert np.angle(np.exp(1j * (ph - phase))) == pytest.approx(0.0, abs=5e-3)


def test_lock_in_rejects_other_frequencies_and_noise():
    fs, f = 5000.0, 80.0
    rng = np.random.default_rng(1)
    t = np.arange(int(10 * fs)) / fs
    x = 0.3 * np.sin(2 * np.pi * f * t) + 2.0 * np.sin(2 * np.pi * 46.0 * t)
    x += rng.normal(0, 0.5, t.size)
    a, _ = analysis.amplitude_at(x, fs, f)
    # Noise power in one bin of a 10 s record: sigma * 2 / sqrt(N) ~ 0.0045.
    assert a == pytest.approx(0.3, abs=0.02)


def test_lock_in_window_selects_the_part_after_the_switch():
    fs, f = 2000.0, 80.0
    t = np.arange(int(4 * fs)) / fs
    x = np.where(t < 2.0, 1.0, 0.2) * np.sin(2 * np.pi * f * t)
    before, _ = analysis.amplitude_at(x, fs, f, t_stop_s=2.0)
    after, _ = analysis.amplitude_at(x, fs, f, t_start_s=2.0)
    assert before == pytest.approx(1.0, rel=1e-6)
    assert after == pytest.approx(0.2, rel=1e-6)
    r = analysis.reduction(before, after)
    assert r.percent == pytest.approx(80.0, abs=1e-4)
    assert r.db == pytest.approx(20 * np.log10(0.2), abs=1e-4)


def test_lock_in_errors_name_the_problem():
    with pytest.raises(ValueError, match="shorter than one period"):
        analysis.amplitude_at(np.zeros(10), 1000.0, 10.0)
    with pytest.raises(ValueError, match="Nyquist"):
        analysis.amplitude_at(np.zeros(1000), 1000.0, 600.0)
    with pytest.raises(ValueError, match="outside the record"):
        analysis.amplitude_at(np.zeros(1000), 1000.0, 10.0, t_start_s=2.0)
    with pytest.raises(ValueError, match="before must be"):
        analysis.reduction(0.0, 1.0)


def test_impulse_metrics_of_a_damped_oscillator_match_the_envelope():
    sigma, wd = 3.0, 2 * np.pi * 20
    t = np.linspace(0, 3, 300001)
    y = np.exp(-sigma * t) * np.sin(wd * t)
    m = analysis.impulse_metrics(t, y)
    # The envelope e^{-sigma t} falls to 1 % of the peak (~e^{-sigma t_p}) at t_p + ln(100)/sigma;
    # the last crossing of the oscillation lies within one half period before that.
    t_peak = np.arctan(wd / sigma) / wd
    bound = t_peak + np.log(100) / sigma
    assert m.peak_time_s == pytest.approx(t_peak, abs=1e-4)
    assert bound - np.pi / wd <= m.settling_time_s <= bound + 1e-4


def test_impulse_metrics_report_unsettled_and_zero_responses():
    t = np.linspace(0, 1, 101)
    assert analysis.impulse_metrics(t, np.cos(10 * t)).settling_time_s == float("inf")
    assert analysis.impulse_metrics(t, np.zeros_like(t)).peak == 0.0


def test_modal_table_continuous_and_discrete_agree_with_the_poles():
    modes = [(7.35, 0.01), (46.1, 0.005), (129.0, 0.02)]
    A = np.zeros((6, 6))
    for k, (f, z) in enumerate(modes):
        w = 2 * np.pi * f
        A[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = [[0, 1], [-(w**2), -2 * z * w]]
    sys = control.ss(A, np.ones((6, 1)), np.ones((1, 6)), 0)
    for model in (sys, control.c2d(sys, 1 / 5000.0)):
        table = analysis.modal_table(model)
        assert [round(m.frequency_hz, 6) for m in table] == [f for f, _ in modes]
        assert [m.damping for m in table] == pytest.approx([z for _, z in modes], rel=1e-9)
    assert len(analysis.modal_table(sys, max_frequency_hz=50)) == 2


def test_bode_data_matches_the_analytic_first_order_response():
    sys = control.ss(control.tf([10.0], [1.0, 10.0]), inputs=["act1"], outputs=["sensor"])
    f = np.array([0.1, 10 / (2 * np.pi), 100.0])
    mag, phase = analysis.bode_data(sys, f, "act1", "sensor")
    h = 10.0 / (1j * 2 * np.pi * f + 10.0)
    assert mag == pytest.approx(20 * np.log10(np.abs(h)), abs=1e-9)
    assert phase == pytest.approx(np.degrees(np.angle(h)), abs=1e-9)
    with pytest.raises(ValueError, match="'act9' is not one of"):
        analysis.bode_data(sys, f, "act9", "sensor")


def test_frequency_shifts_pair_each_mode_with_the_nearest():
    ref = [analysis.Mode(10.0, 0.01), analysis.Mode(30.0, 0.01)]
    new = [analysis.Mode(31.5, 0.05), analysis.Mode(10.2, 0.05)]
    shifts = analysis.frequency_shifts(ref, new)
    assert [s[1] for s in shifts] == [10.2, 31.5]
    assert shifts[0][2] == pytest.approx(2.0)


def test_docstring_examples_run_and_print_what_they_say():
    import doctest

    result = doctest.testmod(analysis, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 8 and result.failed == 0
