"""The piezo beam FEM against Euler-Bernoulli theory, and properties of its state-space model."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse.linalg as spla

from labrig.models import PIC255, BeamPatch, beam, condense_sensors

EULER_BERNOULLI_HZ = [7.353, 46.08, 129.0, 252.8, 417.9]  # docs/physics.md, clamped-free


def test_bare_beam_matches_euler_bernoulli_within_half_a_percent():
    f = beam(patches=(), n_elements=40).frequencies_hz[:5]
    np.testing.assert_allclose(f, EULER_BERNOULLI_HZ, rtol=5e-3)


def test_bare_beam_matches_the_closed_form_from_beta_l():
    beta_l = np.array([1.87510407, 4.69409113, 7.85475744, 10.99554073, 14.13716839])
    E, rho, b, h, L = 210e9, 7850.0, 0.028, 0.55e-3, 0.25
    exact = beta_l**2 / (2 * np.pi * L**2) * np.sqrt(E * b * h**3 / 12 / (rho * b * h))
    f = beam(patches=(), n_elements=60).frequencies_hz[:5]
    np.testing.assert_allclose(f, exact, rtol=2e-5)


def test_mesh_convergence_from_above_with_patches():
    f = np.array([beam(n_elements=n).frequencies_hz[:5] for n in (5, 10, 20, 40)])
    steps = np.abs(np.diff(f, axis=0))
    assert np.all(np.diff(f, axis=0) <= 1e-9)  # conforming elements: upper bounds
    assert np.all(steps[1:] < 0.2 * steps[:-1] + 1e-9)  # fourth-order convergence


def test_three_patches_raise_the_first_mode_to_about_10_hz():
    f1 = beam().frequencies_hz[0]
    assert 9.0 < f1 < 11.0  # docs/physics.md: "raise f1 to about 10 Hz"


def test_mass_and_stiffness_are_symmetric_positive_definite():
    m = beam(n_elements=20)
    for A in (m.M, m.K, condense_sensors(m.structure).K):
        dense = A.toarray()
        assert np.array_equal(dense, dense.T)
        assert la.eigvalsh(dense)[0] > 0


def test_mass_matrix_integrates_beam_and_patch_mass_exactly():
    m = beam(n_elements=30)
    # w = x^2 (theta = 2x) is admissible at the clamp and exact in Hermite cubics, so
    # u' M u = int m(x) x^4 dx with the patches' mass included
    x = m.x_nodes_m[1:]
    u = np.zeros(m.structure.n_dof)
    u[0::2], u[1::2] = x**2, 2 * x
    steel = 7850 * 0.028 * 0.55e-3 * 0.25**5 / 5
    patch = 7800 * 0.025 * 0.5e-3
    patches = sum(patch * ((p.x_start_m + p.length_m) ** 5 - p.x_start_m**5) / 5
                  for p in m.patches)
    assert u @ (m.M @ u) == pytest.approx(steel + patches, rel=1e-12)


def test_actuator_bends_the_beam_as_the_laminate_beam_theory_says():
    """Static tip deflection of the uniform-curvature patch model (Crawley and de Luis 1987)."""
    m = beam(n_elements=40)
    s = m.structure
    v = 100.0
    u = spla.spsolve(s.K.tocsc(), -s.K_ua.toarray()[:, 0] * v)  # sensor short-circuited
    E, b, h, L = 210e9, 0.028, 0.55e-3, 0.25
    bp, hp, x1, x2 = 0.025, 0.5e-3, 0.010, 0.060
    Ep = PIC255.youngs_modulus_pa
    ei = E * b * h**3 / 12 + 2 * Ep * bp * ((h / 2 + hp) ** 3 - (h / 2) ** 3) / 3
    moment = PIC255.e31_beam_c_per_m2 * bp * (h / 2 + hp / 2) * v
    tip = moment / ei * ((L - x1) ** 2 - (L - x2) ** 2) / 2
    assert abs(u[-2]) == pytest.approx(abs(tip), rel=1e-9)


def test_capacitance_is_eps33_star_times_area_over_thickness():
    caps = beam(n_elements=10).structure.capacitance_f
    expected = PIC255.eps33_beam_f_per_m * 0.050 * 0.025 / 0.5e-3
    assert caps == pytest.approx({"act1": expected, "act2": expected, "sensor": expected})
    assert 25e-9 < expected < 45e-9


def test_open_sensor_stiffens_the_structure():
    m = beam(n_elements=20)
    from labrig.models import lowest_modes

    short, _ = lowest_modes(m.K, m.M, 5)
    assert np.all(m.frequencies_hz[:5] * 2 * np.pi > short)


def test_state_space_names_and_sizes():
    sys = beam(n_elements=20).state_space(6, forces={"f_tip": 0.25})
    assert sys.input_labels == ["act1", "act2", "f_tip"]
    assert sys.output_labels == ["sensor"]
    assert sys.nstates == 12 and sys.dt == 0
    poles = np.sort(np.abs(control.poles(sys)))[::2]
    np.testing.assert_allclose(poles / (2 * np.pi), beam(n_elements=20).frequencies_hz[:6],
                               rtol=1e-7)


def test_collocated_pair_has_interlacing_poles_and_zeros():
    sys = beam(n_elements=30).state_space(8, damping_ratio=0.002)
    g = sys[0, 0]  # act1 -> sensor, collocated
    poles = np.sort(control.poles(g).imag[control.poles(g).imag > 0])
    zeros = np.sort(control.zeros(g).imag[control.zeros(g).imag > 0])
    assert zeros.size == poles.size - 1
    assert np.all(poles[:-1] < zeros) and np.all(zeros < poles[1:])
    # the non-collocated path does not alternate everywhere
    g2 = sys[0, 1]
    z2 = np.sort(control.zeros(g2).imag[control.zeros(g2).imag > 0])
    assert z2.size != zeros.size or not (np.all(poles[:-1] < z2) and np.all(z2 < poles[1:]))


def test_static_correction_restores_the_low_frequency_gain():
    m = beam(n_elements=30)
    c = condense_sensors(m.structure)
    static = c.C @ spla.splu(c.K.tocsc()).solve(c.B_a) + c.D  # full-FEM DC gain (1, 2)
    plain = m.state_space(2)
    corrected = m.state_space(2, static_correction=True)
    np.testing.assert_allclose(corrected.dcgain(), static, rtol=1e-9,
                               atol=1e-9 * np.abs(static).max())
    err_plain = np.abs(plain.dcgain() - static)[0, 0] / np.abs(static[0, 0])
    assert err_plain > 0.005
    w = 2 * np.pi * 3.0  # below the first mode: the full FEM's (undamped) response
    ref = c.C @ spla.splu((c.K - w**2 * m.M).tocsc()).solve(c.B_a) + c.D
    err_corrected = np.abs((corrected(1j * w) - ref).real)
    assert np.all(err_corrected < 0.05 * np.abs((plain(1j * w) - ref).real))


def test_band_selection_and_damping_per_mode():
    m = beam(n_elements=20)
    sys = m.state_space(band_hz=(40.0, 300.0), damping_ratio=[0.01, 0.02, 0.03])
    wn, zeta, _ = sys.damp()
    np.testing.assert_allclose(np.unique(np.round(wn / (2 * np.pi), 6)), m.frequencies_hz[1:4],
                               rtol=1e-6)
    np.testing.assert_allclose(np.unique(np.round(zeta, 9)), [0.01, 0.02, 0.03])


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="length_m"):
        beam(length_m=-1)
    with pytest.raises(ValueError, match="runs past the free end"):
        beam(patches=(BeamPatch("a", "actuator", 0.22),))
    with pytest.raises(ValueError, match="damping_ratio"):
        beam(n_elements=10).state_space(3, damping_ratio=[0.01, 0.02])
    with pytest.raises(ValueError, match="force position"):
        beam(n_elements=10).state_space(3, forces={"f": 0.3})


def test_overlapping_patches_on_one_face_are_refused():
    with pytest.raises(ValueError, match="overlap on the top face"):
        beam(patches=(BeamPatch("a", "actuator", 0.01), BeamPatch("b", "actuator", 0.05)))
    beam(patches=(BeamPatch("a", "actuator", 0.01), BeamPatch("b", "sensor", 0.01, face="bottom")))


def test_patch_edges_near_a_node_merge_instead_of_making_sliver_elements():
    near = beam(patches=(BeamPatch("a", "actuator", 1e-9), BeamPatch("s", "sensor", 0.0,
                                                                      face="bottom")))
    at = beam(patches=(BeamPatch("a", "actuator", 0.0), BeamPatch("s", "sensor", 0.0,
                                                                   face="bottom")))
    assert np.min(np.diff(near.x_nodes_m)) > 1e-4
    np.testing.assert_allclose(near.frequencies_hz, at.frequencies_hz, rtol=1e-12)
    assert np.all(np.isfinite(near.state_space(4, static_correction=True).D))
