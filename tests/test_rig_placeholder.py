"""The documented placeholder plants: Euler-Bernoulli frequencies of the bare beam, the lab's plate
frequencies, collocated pairs with interlacing poles and zeros, and reciprocity."""

from __future__ import annotations

import control
import numpy as np
import pytest

from labrig.errors import ConfigError
from labrig.placeholder import DAMPING_RATIO, beam_placeholder, placeholder_plant, plate_placeholder


def _modes_hz(sys: control.StateSpace) -> np.ndarray:
    p = np.asarray(sys.poles())
    return np.sort(np.abs(p[p.imag > 0]) / (2 * np.pi))


def _zeros_hz(sys: control.StateSpace) -> np.ndarray:
    z = np.asarray(control.ss2tf(sys).zeros())
    return np.sort(np.abs(z[z.imag > 0]) / (2 * np.pi))


def test_beam_modes_are_the_euler_bernoulli_cantilever_frequencies() -> None:
    # docs/physics.md: 7.353, 46.08, 129.02, 252.83, 417.94 Hz for the bare beam.
    np.testing.assert_allclose(_modes_hz(beam_placeholder()),
                               [7.353, 46.08, 129.02, 252.83, 417.94], rtol=1e-3)
    p = np.asarray(beam_placeholder().poles())
    np.testing.assert_allclose(-p.real / np.abs(p), DAMPING_RATIO, rtol=1e-9)


def test_collocated_pairs_have_interlacing_poles_and_zeros() -> None:
    beam = beam_placeholder()
    poles, zeros = _modes_hz(beam), _zeros_hz(beam[0, 0])
    assert len(zeros) == len(poles) - 1
    assert np.all(poles[:-1] < zeros) and np.all(zeros < poles[1:])
    plate = plate_placeholder()
    pp = _modes_hz(plate)
    for i in (0, 6, 12, 24):
        # Weakly: a patch on a nodal line of a mode (the centre column for the torsion mode)
        # leaves a zero on that pole.
        z = _zeros_hz(plate[i, i])
        assert np.all(pp[:len(z)] <= z * (1 + 1e-6)) and np.all(z <= pp[1:len(z) + 1] * (1 + 1e-6))


def test_plate_has_the_lab_frequencies_and_reciprocal_transfers() -> None:
    plate = plate_placeholder()
    np.testing.assert_allclose(_modes_hz(plate), [3.589, 10.533, 22.293, 31.01], rtol=1e-9)
    for f_hz in (0.0, 5.0, 17.0):
        g = plate(2j * np.pi * f_hz) if f_hz else control.dcgain(plate)
        np.testing.assert_allclose(g, g.T, rtol=1e-10, atol=1e-14)
    dc = np.diag(control.dcgain(plate)).reshape(5, 5)
    np.testing.assert_allclose(dc, dc[:, ::-1], rtol=1e-9)  # symmetric across the plate's width


def test_only_beam_and_plate_have_a_placeholder() -> None:
    assert placeholder_plant("beam").input_labels == ["act1", "act2"]
    with pytest.raises(ConfigError, match="placeholder plant exists only for the rigs beam, plate"):
        placeholder_plant("tower", "calibrations/tower.toml")
