"""Modal parameters: pLSCF poles, stabilisation and selection, LSFD, MAC, identify_modes.

Independent references: an analytic 2-DOF chain (closed-form frequencies, damping, shapes), the
plate FEM of ``labrig.models`` (nominal and perturbed through its public API: thickness and
per-mode damping), whose exact modes come from the eigen-decomposition of its state-space model,
and ``sdypy-ema`` (the Python reference for LSCF/LSFD) run on the same FRFs.
"""

from __future__ import annotations

import doctest
import importlib
import warnings

import control
import numpy as np
import pytest
from _modal import two_dof_chain

from labrig.modal import (
    FrequencyResponse,
    ModalResult,
    compare_modes,
    identify_modes,
    lsfd,
    mac,
    mac_figure,
    modal_from_statespace,
    plscf,
    select_poles,
    stabilisation,
)
from labrig.models import plate

extract_module = importlib.import_module("labrig.modal.extract")
lscf_module = importlib.import_module("labrig.modal.lscf")
lsfd_module = importlib.import_module("labrig.modal.lsfd")
mac_module = importlib.import_module("labrig.modal.mac")
stabilisation_module = importlib.import_module("labrig.modal.stabilisation")
sdypy_ema = importlib.import_module("sdypy.EMA")  # the dev extra's reference implementation

RATE_HZ = 500.0
LINES_HZ = np.arange(20, 1301) * 0.1       # 2-130 Hz at 0.1 Hz, the default test's lines


@pytest.fixture(scope="module")
def perturbed_plate():
    """The plate FEM 4 % thicker than nominal, damping from 0.5 % to 2 % over its 14 modes,
    ZOH-discretised at 500 Hz as the simulated rig runs it; its exact FRF at the test's lines."""
    model = plate(thickness_m=0.52e-3)
    zeta = np.linspace(0.005, 0.02, 14)
    sys = model.state_space(14, damping_ratio=zeta, static_correction=True)
    disc = control.c2d(sys, 1.0 / RATE_HZ)
    h = control.frequency_response(disc, 2 * np.pi * LINES_HZ).complex
    frf = FrequencyResponse(LINES_HZ, h, sys.input_labels, sys.output_labels)
    return sys, modal_from_statespace(sys), frf


def test_docstrings():
    for module in (lscf_module, lsfd_module, mac_module, stabilisation_module, extract_module):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, f"{module.__name__}: {result.failed} doctest(s) failed"


def test_two_dof_chain_modes_are_the_analytic_ones():
    sys, f_hz, zeta, shapes = two_dof_chain()
    f = np.linspace(5.0, 80.0, 600)
    h = FrequencyResponse(f, control.frequency_response(sys, 2 * np.pi * f).complex,
                          ["f1", "f2"], ["x1", "x2"])
    a = identify_modes(h, orders=range(2, 16))
    np.testing.assert_allclose(a.modes.frequencies_hz, f_hz, rtol=1e-6)
    np.testing.assert_allclose(a.modes.damping_ratios, zeta, rtol=1e-4)
    assert np.all(np.diag(mac(a.modes.shapes, shapes)) > 0.99999)
    # the collocated chain is reciprocal: participation over the forces = shape over the masses
    assert np.all(np.diag(mac(a.modes.participation, shapes)) > 0.99999)
    assert a.fit.relative_error < 1e-4


def test_plate_modes_with_close_pair_and_varying_damping(perturbed_plate):
    sys, truth, frf = perturbed_plate
    a = identify_modes(frf)
    c = compare_modes(a.modes, truth)
    first10 = truth.frequencies_hz[:10]
    assert set(range(10)) <= set(c.pairs[:, 1].tolist()), "every one of the first 10 modes"
    # every mode below 125 Hz (the close pair at 116.3 / 117.0 Hz included) and nothing
    # spurious; the 127.7 Hz mode at the band's edge (1.8 % damped) is not stable enough to be
    # selected, but it is an extra LSFD term, so it does not spoil the pair's shapes
    assert set(np.flatnonzero(truth.frequencies_hz < 125.0)) <= set(c.pairs[:, 1].tolist())
    assert c.pairs.shape[0] == a.modes.n_modes
    assert np.all(np.abs(np.abs(a.extra_poles) / (2 * np.pi) - 127.74) < 0.5)
    first = c.pairs[:, 1] < 10
    assert np.max(np.abs(c.frequency_error_percent[first])) < 1e-3
    assert np.max(np.abs(c.damping_error_percent[first])) < 1.0
    assert np.min(c.paired_mac[first]) > 0.999
    assert first10[-1] > 100.0  # the 10th mode is part of the close pair near 117 Hz


def test_stabilisation_labels_and_figure(perturbed_plate, tmp_path):
    _, truth, frf = perturbed_plate
    poles = plscf(frf.frequencies_hz, frf.values, orders=range(1, 9))
    d = stabilisation(poles)
    rows = d.rows()
    assert set(np.unique(rows[:, 3]).astype(int)) <= {0, 1, 2, 3, 4}
    assert np.all(d.status[0] == 0)                      # nothing to compare the first with
    assert np.all((rows[:, 2] > 0) & (rows[:, 2] < 0.2))
    # at order 8 every in-band mode has a fully stable pole within 1e-4 of the truth
    last = d.poles[-1][d.status[-1] == 4]
    for p in truth.poles[truth.frequencies_hz < 125.0]:
        assert np.min(np.abs(last - p)) / abs(p) < 1e-4
    sel = select_poles(d, min_count=4)
    path = d.figure(tmp_path / "stab.png", frequencies_hz=frf.frequencies_hz,
                    indicator=np.zeros(frf.n_frequencies), selected_hz=sel.frequencies_hz)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_lsfd_recovers_residues_and_residuals():
    rng = np.random.default_rng(1)
    f = np.linspace(2.0, 60.0, 500)
    s = 2j * np.pi * f
    p = np.array([-0.4 + 2j * np.pi * 10.0, -1.2 + 2j * np.pi * 35.0])
    R = rng.standard_normal((2, 3, 2)) + 1j * rng.standard_normal((2, 3, 2))
    ur, lr = rng.standard_normal((3, 2)), rng.standard_normal((3, 2))
    h = sum(R[r][:, :, None] / (s - p[r]) + np.conj(R[r])[:, :, None] / (s - np.conj(p[r]))
            for r in range(2))
    h = h + ur[:, :, None] - lr[:, :, None] / (2 * np.pi * f) ** 2
    fit = lsfd(f, h, np.conj(p))                          # either half plane is accepted
    np.testing.assert_allclose(fit.residues, R, rtol=1e-9)
    np.testing.assert_allclose(fit.upper_residual, ur, rtol=1e-9)
    np.testing.assert_allclose(fit.lower_residual, lr, rtol=1e-9)
    np.testing.assert_allclose(fit.synthesise(f), h, rtol=1e-9)
    assert fit.relative_error < 1e-12


@pytest.mark.filterwarnings("ignore:Casting complex values:numpy.exceptions.ComplexWarning")
def test_mac_matches_sdypy_and_pairs_modes(tmp_path):
    rng = np.random.default_rng(2)
    a = rng.standard_normal((25, 6)) + 1j * rng.standard_normal((25, 6))
    b = rng.standard_normal((25, 4))
    np.testing.assert_allclose(mac(a, b), np.real(sdypy_ema.tools.MAC(a, b)), rtol=1e-12)
    ref = ModalResult([5.0, 9.0, 20.0], [0.01] * 3, b[:, :3], [f"s{i}" for i in range(25)])
    idf = ModalResult([9.1, 19.5], [0.011, 0.01], 2j * b[:, 1:3] + 0.01, ref.sensors[::-1])
    with pytest.raises(ValueError, match="share no sensor"):
        compare_modes(idf, ModalResult([1.0], [0.01], [[1.0]], ["other"]))
    idf = ModalResult([9.1, 19.5], [0.011, 0.01], 2j * b[:, 1:3], ref.sensors)
    c = compare_modes(idf, ref)
    assert c.pairs.tolist() == [[0, 1], [1, 2]] and c.unpaired_reference.tolist() == [0]
    np.testing.assert_allclose(c.paired_mac, 1.0)
    np.testing.assert_allclose(c.frequency_error_percent, [100 * 0.1 / 9, -2.5])
    assert mac_figure(tmp_path / "mac.png", idf, ref).stat().st_size > 1000


def _sdypy_modes(frf: FrequencyResponse, approx_hz: np.ndarray, order: int = 40):
    """sdypy-ema's LSCF (common denominator over all entries) and LSFD on the same FRF; poles
    picked by its select_closest_poles at the approximate frequencies (a 1 Hz window: its
    default 50 Hz window merges the plate's low modes)."""
    n_o, n_i, n_f = frf.values.shape
    # sdypy-ema wants lines k * df from 0; it pads the missing low lines itself with
    # np.arange(0, f[0], df), which for f[0] = 1.6, df = 0.2 gives 9 points, 1.6 twice, and
    # shifts every line by one bin: pad here on the exact grid instead
    f = frf.frequencies_hz
    df = float(f[1] - f[0])
    k0 = int(round(f[0] / df))
    freq = np.concatenate([np.arange(k0) * df, f])
    values = np.concatenate([np.zeros((n_o * n_i, k0), complex),
                             frf.values.reshape(n_o * n_i, n_f)], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = sdypy_ema.Model(frf=values, freq=freq, lower=float(f[0]),
                                upper=float(f[-1]), pol_order_high=order,
                                frf_form="receptance")
        model.get_poles(show_progress=False)
        model.select_closest_poles(approx_hz, f_window=1)
        _, A = model.get_constants(whose_poles="own", FRF_ind="all")
    residues = A.reshape(n_o, n_i, -1)
    shapes = np.stack([np.linalg.svd(residues[:, :, r])[0][:, 0]
                       for r in range(residues.shape[2])], axis=1)
    return np.asarray(model.nat_freq), np.asarray(model.nat_xi), shapes


def test_against_sdypy_ema_on_the_same_frf(perturbed_plate):
    """Both estimators on the perturbed plate's exact FRF, sdypy-ema given the FEM's frequencies
    as its starting guesses. On the well-separated modes both agree with the truth (and so with
    each other); sdypy-ema's single-denominator LSCF cannot split the close pair."""
    _, truth, frf = perturbed_plate
    ours = identify_modes(frf).modes
    c = compare_modes(ours, truth)
    f_sd, z_sd, shapes_sd = _sdypy_modes(frf, truth.frequencies_hz[:10])
    err_sd = 100 * (f_sd - truth.frequencies_hz[:10]) / truth.frequencies_hz[:10]
    zerr_sd = 100 * (z_sd - truth.damping_ratios[:10]) / truth.damping_ratios[:10]
    separated = np.flatnonzero(np.abs(err_sd) < 0.01)
    assert separated.size >= 7, f"sdypy-ema frequency errors {err_sd.round(3)} %"
    np.testing.assert_array_less(np.abs(zerr_sd[separated]), 2.0)
    m = np.diag(mac(shapes_sd[:, separated], truth.shapes[:, separated]))
    assert np.all(m > 0.99)
    first = c.pairs[:, 1] < 10
    ours_err = np.abs(c.frequency_error_percent[first])
    # where sdypy-ema is right, ours is at least as close (both near rounding level)
    assert np.max(ours_err) <= max(1e-3, float(np.max(np.abs(err_sd[separated]))))
