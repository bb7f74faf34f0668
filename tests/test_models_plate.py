"""The Bogner-Fox-Schmit plate against Leissa's frequencies; the lab plate with its 50 patches."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la

from labrig.models import PlatePatch, grid_patches, plate

LAB_HZ = np.array([3.589, 10.533, 22.293, 31.01])  # the lab's plate (docs/physics.md)
SS = {e: "simply_supported" for e in ("x0", "x1", "y0", "y1")}
CC = {e: "clamped" for e in ("x0", "x1", "y0", "y1")}


def _lambda(edges: dict, n: int, k: int) -> np.ndarray:
    """Frequency parameters omega a^2 sqrt(rho h / D) of a bare square steel plate."""
    a, h, E, nu, rho = 1.0, 0.01, 210e9, 0.3, 7850.0
    D = E * h**3 / (12 * (1 - nu**2))
    m = plate(size_x_m=a, size_y_m=a, thickness_m=h, patches=(), edges=edges, n_x=n, n_y=n,
              n_frequencies=k)
    return 2 * np.pi * m.frequencies_hz * a**2 * np.sqrt(rho * h / D)


@pytest.mark.parametrize(
    ("edges", "leissa"),
    [
        # Leissa (1969), "Vibration of Plates", square plates, nu = 0.3
        ({"x0": "clamped"}, [3.471, 8.507, 21.29, 27.20, 30.96]),  # cantilever (C-F-F-F)
        (SS, [19.74, 49.35, 49.35, 78.96]),  # all edges simply supported: 2 pi^2, 5 pi^2, ...
        (CC, [35.99, 73.39, 73.39, 108.2]),  # all edges clamped
    ],
)
def test_element_converges_to_leissa_from_above(edges, leissa):
    coarse = _lambda(edges, 4, len(leissa))
    fine = _lambda(edges, 12, len(leissa))
    np.testing.assert_allclose(fine, leissa, rtol=2e-3)
    assert np.all(coarse >= fine - 1e-9)  # conforming element: monotone from above
    assert np.all(np.abs(fine - leissa) < np.abs(coarse - leissa) + 1e-3)


def test_simply_supported_plate_matches_navier_exactly():
    lam = _lambda(SS, 16, 3)
    np.testing.assert_allclose(lam, [2 * np.pi**2, 5 * np.pi**2, 5 * np.pi**2], rtol=2e-4)


def test_lab_plate_first_four_modes_within_3_percent():
    m = plate()
    f = m.frequencies_hz[:4]
    np.testing.assert_allclose(f, LAB_HZ, rtol=0.03)
    assert m.structure.actuators == tuple(f"act{k:02d}" for k in range(1, 26))
    assert m.structure.sensors == tuple(f"sen{k:02d}" for k in range(1, 26))


def test_patch_mass_and_stiffness_matter():
    with_patches = plate(n_x=10, n_y=10).frequencies_hz[:4]
    bare = plate(patches=(), n_x=10, n_y=10).frequencies_hz[:4]
    assert np.all(np.abs(with_patches / bare - 1) > 0.02)


def test_mesh_convergence_of_the_patched_plate():
    f = np.array([plate(n_x=n, n_y=n, n_frequencies=4).frequencies_hz for n in (8, 16, 32)])
    steps = np.diff(f, axis=0)
    assert np.all(steps <= 1e-9)  # from above
    assert np.all(np.abs(steps[1]) < np.abs(steps[0]))
    # patch edges and the clamped-free corners make the field singular: convergence is algebraic
    assert np.all(np.abs(steps[1]) / f[2] < 5e-3)


def test_mass_and_stiffness_symmetric_positive_definite():
    m = plate(n_x=6, n_y=6)
    for A in (m.M, m.K):
        dense = A.toarray()
        np.testing.assert_array_equal(dense, dense.T)
        la.cholesky(dense)  # raises LinAlgError unless positive definite
    free = plate(patches=(), edges={}, n_x=3, n_y=3)
    ev = la.eigvalsh(free.K.toarray())
    assert np.sum(np.abs(ev) < 1e-9 * ev.max()) == 3  # rigid modes: heave and two rotations
    assert ev.min() > -1e-9 * ev.max()


def test_total_mass_with_patches():
    m = plate(n_x=8, n_y=8)
    u = np.zeros(4 * m.node_xy_m.shape[0])
    u[0::4] = 1.0  # uniform heave, admissible only for the free plate: use the full DOF set
    free = plate(edges={}, n_x=8, n_y=8)
    mass = u @ (free.M @ u)
    expected = 7850 * 0.335 * 0.365 * 0.5e-3 + 50 * 7800 * 0.025 * 0.050 * 0.5e-3
    assert mass == pytest.approx(expected, rel=1e-12)
    assert m.M.shape[0] < free.M.shape[0]


def test_transfer_matrix_is_reciprocal():
    sys = plate(n_x=10, n_y=10).state_space(12)
    for f_hz in (1.0, 7.0, 25.0):
        G = sys(2j * np.pi * f_hz)
        np.testing.assert_allclose(G, G.T, rtol=1e-8, atol=1e-10 * np.abs(G).max())


def test_collocated_plate_pair_interlaces():
    import control

    sys = plate(n_x=10, n_y=10).state_space(10, damping_ratio=0.001)
    i = sys.input_labels.index("act07")
    o = sys.output_labels.index("sen07")
    b, c = sys.B[1::2, i], sys.C[o, 0::2]
    residue = b * c
    assert np.all(residue >= -1e-12 * np.abs(residue).max())  # collocated: residues >= 0
    seen = np.flatnonzero(residue > 1e-9 * residue.max())
    states = np.sort(np.concatenate([2 * seen, 2 * seen + 1]))
    g = control.ss(sys.A[np.ix_(states, states)], sys.B[states, i:i + 1],
                   sys.C[o:o + 1, states], sys.D[o:o + 1, i:i + 1])
    p = np.sort(control.poles(g).imag[control.poles(g).imag > 0])
    z = np.sort(control.zeros(g).imag[control.zeros(g).imag > 0])
    assert z.size == p.size - 1
    assert np.all(p[:-1] < z) and np.all(z < p[1:])


def test_force_vector_reproduces_the_shape_functions():
    m = plate(n_x=6, n_y=6)
    _, phi = m.mode_shapes(3)
    x, y = 0.2, 0.3
    w_modes = m.force_vector((x, y)) @ phi  # modal participation = phi(x, y)
    nodes = m.node_xy_m
    corner = np.argmin(np.hypot(nodes[:, 0] - m.x_lines_m[-1], nodes[:, 1] - m.y_lines_m[-1]))
    tip = m.force_vector((m.x_lines_m[-1], m.y_lines_m[-1])) @ phi
    np.testing.assert_allclose(tip, m.deflection(phi)[corner], rtol=1e-12)
    assert np.all(np.isfinite(w_modes))


def test_grid_numbering_row_by_row():
    pts = grid_patches(0.335, 0.365)
    act = {p.name: p for p in pts if p.role == "actuator"}
    assert act["act01"].y_center_m == act["act05"].y_center_m < act["act06"].y_center_m
    assert act["act01"].x_center_m < act["act02"].x_center_m
    sen = {p.name: p for p in pts if p.role == "sensor"}
    assert all(sen[f"sen{k:02d}"].face == "bottom" for k in range(1, 26))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="edges"):
        plate(edges={"north": "clamped"})
    with pytest.raises(ValueError, match="outside"):
        plate(patches=(PlatePatch("a", "actuator", 0.33, 0.1),))
    with pytest.raises(ValueError, match="poisson_ratio"):
        plate(poisson_ratio=0.7)


def test_overlapping_patches_on_one_face_are_refused():
    with pytest.raises(ValueError, match="overlap on the top face"):
        plate(patches=(PlatePatch("a", "actuator", 0.1, 0.1),
                       PlatePatch("b", "actuator", 0.11, 0.1)))


def test_free_plate_has_three_rigid_modes_in_the_sparse_solver():
    lam = _lambda({}, 12, 5)  # 676 DOF: the Lanczos path, not the dense one
    assert np.all(lam[:3] < 1e-3)
    # first elastic modes of the free square plate, Leissa (1969), nu = 0.3: 13.47, 19.60
    np.testing.assert_allclose(lam[3:5], [13.47, 19.60], rtol=5e-3)
