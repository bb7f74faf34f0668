"""Placeholder plants for the simulator, until the physics models of ``labrig.models`` are used.

THESE ARE PLACEHOLDERS, not models of the lab's rigs: a few lightly damped modes with plausible
frequencies and a coupling of each patch to each mode from simple analytic mode shapes, so that the
simulated rigs behave like flexible structures with collocated actuator/sensor pairs (alternating
poles and zeros, all residues of one sign) while the FEM route is being built.

Modal model (Preumont 2011, "Vibration Control of Active Structures", ch. 2 and 4): per mode ``r``,
``q_r'' + 2 zeta w_r q_r' + w_r^2 q_r = sum_j k_a theta_jr v_j`` and ``y_i = k_s theta_ir q``,
where ``theta_jr`` is what patch ``j`` "sees" of mass-normalised mode ``r`` (the difference of
rotations at its ends on the beam, the Laplacian of the mode shape times its area on the plate),
``k_a`` the piezoelectric coupling of a patch (N m per V) and ``k_s = k_a / C_patch`` that of an
open-circuit sensor patch (V per unit modal strain). A collocated pair shares ``theta``.
"""

from __future__ import annotations

import control
import numpy as np
import scipy.optimize

from labrig.errors import ConfigError

DAMPING_RATIO = 0.01  # placeholder modal damping (1 %), typical of a lightly damped steel structure

# Steel and PIC255-like patch constants (docs/physics.md, to be checked against a
# data sheet): d31 = -180 pC/N, s11E = 16.1e-12 m2/N, s12E = -5.7e-12 m2/N.
RHO_STEEL_KG_M3 = 7850.0
E_STEEL_PA = 210e9
D31_M_PER_V = -180e-12
S11E_M2_PER_N = 16.1e-12
S12E_M2_PER_N = -5.7e-12

# Beam: 250 x 28 x 0.55 mm; 50 x 25 x 0.5 mm patches; Act1 (and the sensor below it) from 5 to 55
# mm from the clamp, Act2 from 120 to 170 mm.
BEAM_LENGTH_M, BEAM_WIDTH_M, BEAM_THICKNESS_M = 0.250, 0.028, 0.55e-3
BEAM_PATCH_M = {"act1": (0.005, 0.055), "act2": (0.120, 0.170), "sensor": (0.005, 0.055)}
BEAM_PATCH_WIDTH_M, PATCH_THICKNESS_M = 0.025, 0.5e-3
BEAM_PATCH_CAPACITANCE_F = 3.87e-8


def _root(equation, guess: float) -> float:
    return float(scipy.optimize.brentq(equation, guess - 0.05, guess + 0.05, xtol=1e-14))


# Clamped-free beam: roots of 1 + cos(bL) cosh(bL) = 0 (Euler-Bernoulli), to full precision.
CANTILEVER_BETA_L = tuple(_root(lambda b: 1.0 + np.cos(b) * np.cosh(b), g)
                          for g in (1.8751, 4.6941, 7.8548, 10.9955, 14.1372))

# Plate: 0.36 m from the clamped edge to the free edge, 0.33 m along it, 0.5 mm steel, 25 x 25 mm
# patches on a 5 x 5 grid. Modes: the lab's four reported frequencies, shapes assigned by analogy
# with a cantilever plate (bending, torsion, anticlastic, second bending).
PLATE_LENGTH_M, PLATE_WIDTH_M, PLATE_THICKNESS_M = 0.36, 0.33, 0.5e-3
PLATE_PATCH_SIDE_M = 0.025
PLATE_PATCH_CAPACITANCE_F = 1.94e-8
PLATE_MODES_HZ = (3.589, 10.533, 22.293, 31.01)
PLATE_MODE_SHAPES = ((1, 0), (1, 1), (1, 2), (2, 0))  # (cantilever index, free-free index)
# First elastic free-free beam mode: root of cos(bL) cosh(bL) = 1.
FREE_FREE_BETA_L = _root(lambda b: np.cos(b) * np.cosh(b) - 1.0, 4.7300)


def _cantilever(beta_l: float, length_m: float, x: np.ndarray) -> tuple[np.ndarray, ...]:
    """Clamped-free beam mode shape, slope and curvature, normalised so that mean(phi^2) = 1."""
    b = beta_l / length_m
    sigma = (np.cosh(beta_l) + np.cos(beta_l)) / (np.sinh(beta_l) + np.sin(beta_l))
    bx = b * x
    phi = np.cosh(bx) - np.cos(bx) - sigma * (np.sinh(bx) - np.sin(bx))
    slope = b * (np.sinh(bx) + np.sin(bx) - sigma * (np.cosh(bx) - np.cos(bx)))
    curvature = b**2 * (np.cosh(bx) + np.cos(bx) - sigma * (np.sinh(bx) + np.sin(bx)))
    return phi, slope, curvature


def _free_free(index: int, width_m: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free-free beam functions (rigid translation, rigid rotation, first elastic mode) and their
    second derivatives, normalised so that mean(psi^2) = 1 over the width."""
    if index == 0:
        return np.ones_like(y), np.zeros_like(y)
    if index == 1:
        return np.sqrt(3.0) * (2.0 * y / width_m - 1.0), np.zeros_like(y)
    bl = FREE_FREE_BETA_L
    b = bl / width_m
    sigma = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
    by = b * y
    psi = np.cosh(by) + np.cos(by) - sigma * (np.sinh(by) + np.sin(by))
    d2 = b**2 * (np.cosh(by) - np.cos(by) - sigma * (np.sinh(by) - np.sin(by)))
    return psi, d2


def _modal_statespace(freqs_hz: np.ndarray, act: np.ndarray, sen: np.ndarray, inputs: list[str],
                      outputs: list[str]) -> control.StateSpace:
    """States ``[q_1, q_1', q_2, q_2', ...]``; ``act`` is ``(modes, inputs)`` and ``sen``
    ``(outputs, modes)`` (modal force per volt, volts per unit modal coordinate)."""
    n = len(freqs_hz)
    w = 2.0 * np.pi * np.asarray(freqs_hz)
    a = np.zeros((2 * n, 2 * n))
    b = np.zeros((2 * n, act.shape[1]))
    c = np.zeros((sen.shape[0], 2 * n))
    for r in range(n):
        a[2 * r, 2 * r + 1] = 1.0
        a[2 * r + 1, 2 * r] = -w[r] ** 2
        a[2 * r + 1, 2 * r + 1] = -2.0 * DAMPING_RATIO * w[r]
        b[2 * r + 1] = act[r]
        c[:, 2 * r] = sen[:, r]
    return control.ss(a, b, c, np.zeros((c.shape[0], b.shape[1])), inputs=inputs, outputs=outputs)


def beam_placeholder() -> control.StateSpace:
    """The placeholder beam: inputs ``act1, act2`` (V at the patches), output ``sensor`` (V).

    Five bending modes of the bare Euler-Bernoulli cantilever (7.35, 46.1, 129, 253, 418 Hz),
    1 % damping, beam-form piezo coupling ``e31* = d31 / s11E`` acting on the patch's rotation
    difference at the lever arm of the patch mid-plane.

    Example:
        >>> plant = beam_placeholder()
        >>> plant.input_labels, plant.output_labels, plant.nstates
        (['act1', 'act2'], ['sensor'], 10)
    """
    ei = E_STEEL_PA * BEAM_WIDTH_M * BEAM_THICKNESS_M**3 / 12.0
    mass_per_length = RHO_STEEL_KG_M3 * BEAM_WIDTH_M * BEAM_THICKNESS_M
    beta_l = np.array(CANTILEVER_BETA_L)
    freqs = beta_l**2 / (2 * np.pi) * np.sqrt(ei / (mass_per_length * BEAM_LENGTH_M**4))
    modal_mass = np.sqrt(mass_per_length * BEAM_LENGTH_M)  # phi / sqrt(m L): unit modal mass
    e31 = D31_M_PER_V / S11E_M2_PER_N
    lever_m = (BEAM_THICKNESS_M + PATCH_THICKNESS_M) / 2.0
    k_a = abs(e31) * BEAM_PATCH_WIDTH_M * lever_m  # N m per V
    k_s = k_a / BEAM_PATCH_CAPACITANCE_F  # V per rad of rotation difference

    def theta(patch: str) -> np.ndarray:
        x1, x2 = BEAM_PATCH_M[patch]
        return np.array([_cantilever(bl, BEAM_LENGTH_M, np.array([x2]))[1][0]
                         - _cantilever(bl, BEAM_LENGTH_M, np.array([x1]))[1][0]
                         for bl in beta_l]) / modal_mass

    act = k_a * np.column_stack([theta("act1"), theta("act2")])
    sen = k_s * theta("sensor")[None, :]
    return _modal_statespace(freqs, act, sen, ["act1", "act2"], ["sensor"])


def plate_placeholder() -> control.StateSpace:
    """The placeholder plate: inputs ``act01..act25``, outputs ``sen01..sen25`` (collocated).

    The lab's four reported modes (3.589, 10.533, 22.293, 31.01 Hz), 1 % damping, shapes from
    products of clamped-free (along the 0.36 m length) and free-free (along the 0.33 m width) beam
    functions; plate-form coupling ``e31p = d31 / (s11E + s12E)`` times the Laplacian of the mode
    shape at the patch centre times the patch area. Patch ``NN`` is row ``(NN-1)//5`` (from the
    clamp) and column ``(NN-1)%5``.

    Example:
        >>> plant = plate_placeholder()
        >>> plant.ninputs, plant.noutputs, plant.output_labels[12]
        (25, 25, 'sen13')
    """
    rows, cols = np.divmod(np.arange(25), 5)
    x = PLATE_LENGTH_M * (rows + 0.5) / 5.0
    y = PLATE_WIDTH_M * (cols + 0.5) / 5.0
    mass = RHO_STEEL_KG_M3 * PLATE_THICKNESS_M * PLATE_LENGTH_M * PLATE_WIDTH_M
    lap = np.empty((25, len(PLATE_MODES_HZ)))
    for r, (i, j) in enumerate(PLATE_MODE_SHAPES):
        phi, _, phi2 = _cantilever(CANTILEVER_BETA_L[i - 1], PLATE_LENGTH_M, x)
        psi, psi2 = _free_free(j, PLATE_WIDTH_M, y)
        lap[:, r] = (phi2 * psi + phi * psi2) / np.sqrt(mass)
    e31p = D31_M_PER_V / (S11E_M2_PER_N + S12E_M2_PER_N)
    lever_m = (PLATE_THICKNESS_M + PATCH_THICKNESS_M) / 2.0
    k_a = abs(e31p) * lever_m * PLATE_PATCH_SIDE_M**2  # N m per V per unit curvature
    k_s = k_a / PLATE_PATCH_CAPACITANCE_F
    names = [f"{i:02d}" for i in range(1, 26)]
    return _modal_statespace(np.array(PLATE_MODES_HZ), k_a * lap.T, k_s * lap,
                             [f"act{n}" for n in names], [f"sen{n}" for n in names])


PLACEHOLDERS = {"beam": beam_placeholder, "plate": plate_placeholder}


def placeholder_plant(rig_name: str, path: object = None) -> control.StateSpace:
    """The placeholder plant of rig ``rig_name`` ("beam" or "plate"); a ConfigError otherwise."""
    if rig_name not in PLACEHOLDERS:
        raise ConfigError(path, "plant.source", f"\"fem\" or \"file\": a placeholder plant exists "
                          f"only for the rigs {', '.join(PLACEHOLDERS)}", "placeholder")
    return PLACEHOLDERS[rig_name]()
