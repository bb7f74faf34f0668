"""Invariants of piezo beams with random patch layouts (hypothesis): reciprocity and collocation."""

from __future__ import annotations

import control
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig.models import BeamPatch, beam


@st.composite
def layouts(draw):
    """Two collocated pairs (top actuator, bottom sensor) of one patch size at random places."""
    length = draw(st.floats(0.02, 0.06))
    first = draw(st.floats(0.0, 0.08))
    gap = draw(st.floats(0.005, 0.08))
    second = min(first + length + gap, 0.25 - length)
    patches = (
        BeamPatch("a1", "actuator", first, length),
        BeamPatch("a2", "actuator", second, length),
        BeamPatch("s1", "sensor", first, length, face="bottom"),
        BeamPatch("s2", "sensor", second, length, face="bottom"),
    )
    return patches, draw(st.floats(0.5, 50.0))


@settings(max_examples=15, deadline=None, database=None)
@given(layout=layouts())
def test_reciprocity_and_positive_collocated_residues(layout):
    patches, f_hz = layout
    m = beam(patches=patches, n_elements=24)
    sys = m.state_space(6, static_correction=True)
    G = sys(2j * np.pi * f_hz)
    np.testing.assert_allclose(G, G.T, rtol=1e-8, atol=1e-12 * np.abs(G).max())
    b, c = sys.B[1::2], sys.C[:, 0::2]
    for k in range(2):
        residues = b[:, k] * c[k]
        assert np.all(residues >= -1e-12 * np.abs(residues).max())
    D = sys.D
    assert np.all(np.diag(D) >= 0)  # truncated modes of a collocated pair add positive stiffness


@settings(max_examples=10, deadline=None, database=None)
@given(layout=layouts())
def test_collocated_poles_and_zeros_alternate(layout):
    patches, _ = layout
    sys = beam(patches=patches, n_elements=24).state_space(6, damping_ratio=0.001)
    g = sys[0, 0]
    p = np.sort(control.poles(g).imag[control.poles(g).imag > 0])
    z = np.sort(control.zeros(g).imag[control.zeros(g).imag > 0])
    merged = np.concatenate([p, z])
    is_pole = np.concatenate([np.ones(p.size, bool), np.zeros(z.size, bool)])[np.argsort(merged)]
    assert is_pole[0] and z.size <= p.size - 1
    assert not np.any(~is_pole[1:] & ~is_pole[:-1])  # never two zeros in a row
