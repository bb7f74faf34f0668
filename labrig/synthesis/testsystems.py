"""Reproducible test systems for H-infinity norms and synthesis: what labrig is tested and
benchmarked with, and what users benchmark their own norm or design settings with.

- :func:`modal_system`: a lightly damped flexible structure in real modal form (the beam's and
  the plate's kind of plant: damping 0.1-2 %, many inputs and outputs, resonance peaks of
  comparable heights, so that the largest peak is not obviously the least damped mode);
- :func:`beam_closed_loop`: a closed loop like the beam design's (27 states, 2 x 2, a nearly
  defective ``A``), the case that needs the Schur route of
  :class:`labrig.synthesis.hinfnorm.FrequencyResponse`.

Each takes a ``numpy.random.Generator``; the same seed gives the same system.

Example::

    >>> import numpy as np
    >>> from labrig.synthesis.hinfnorm import hinfnorm
    >>> G = modal_system(40, 3, 3, np.random.default_rng(3))
    >>> G.nstates, G.ninputs, G.noutputs
    (40, 3, 3)
    >>> gamma, omega = hinfnorm(G)
    >>> 50.0 <= omega <= 5000.0
    True
"""

from __future__ import annotations

import math

import control
import numpy as np
import scipy.linalg

__all__ = ["beam_closed_loop", "modal_system"]


def modal_system(
    n_states: int, n_inputs: int, n_outputs: int, rng: np.random.Generator,
    damping_ratio: tuple[float, float] = (0.001, 0.02),
    frequency_rad_s: tuple[float, float] = (50.0, 5000.0),
    with_d: bool = False,
) -> control.StateSpace:
    """A lightly damped structure in real modal form, continuous time.

    ``n_states // 2`` modes with natural frequencies drawn uniformly in ``frequency_rad_s``
    (sorted) and damping ratios uniformly in ``damping_ratio``; block ``i`` of ``A`` is
    ``[[0, 1], [-w_i^2, -2 zeta_i w_i]]``. Piezo-like inputs act on the modal velocities (``B``
    (n, m) nonzero on the odd rows), strain-like outputs read the modal displacements weighted by
    ``w_i^2 / mean(w)`` (``C`` (p, n), nonzero on the even columns), so the resonance peaks
    ``|c_i b_i| / (2 zeta_i w_i)`` have comparable heights across the band. ``D`` (p, m) is
    zero, or ``0.1 * N(0, 1)`` entries with ``with_d``. Raises ``ValueError`` for fewer than two
    states, no inputs or outputs, or ranges that are not positive and increasing.

    Example::

        >>> import numpy as np
        >>> G = modal_system(6, 2, 1, np.random.default_rng(0), damping_ratio=(0.01, 0.01))
        >>> zeta = -G.poles().real / abs(G.poles())
        >>> bool(np.allclose(zeta, 0.01))
        True
    """
    if not (isinstance(n_states, int) and n_states >= 2):
        raise ValueError(f"n_states must be an integer >= 2, got {n_states!r}")
    for name, value in (("n_inputs", n_inputs), ("n_outputs", n_outputs)):
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    for name, (low, high) in (("damping_ratio", damping_ratio),
                              ("frequency_rad_s", frequency_rad_s)):
        if not 0.0 < low <= high:
            raise ValueError(f"{name} must be (low, high) with 0 < low <= high, got "
                             f"{(low, high)!r}")
    k = n_states // 2
    wn = np.sort(rng.uniform(*frequency_rad_s, k))
    zeta = rng.uniform(*damping_ratio, k)
    A = scipy.linalg.block_diag(*[np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
                                  for w, z in zip(wn, zeta, strict=True)])
    B = np.zeros((2 * k, n_inputs))
    B[1::2] = rng.standard_normal((k, n_inputs))
    C = np.zeros((n_outputs, 2 * k))
    C[:, 0::2] = rng.standard_normal((n_outputs, k)) * wn[None, :] ** 2 / wn.mean()
    D = (0.1 * rng.standard_normal((n_outputs, n_inputs)) if with_d
         else np.zeros((n_outputs, n_inputs)))
    return control.ss(A, B, C, D)


def beam_closed_loop(rng: np.random.Generator) -> control.StateSpace:
    """The beam design's kind of closed loop, 27 states, inputs ``(d, r)``, outputs
    ``(z1, z2)``, continuous time with the time axis scaled by ``w0 = 2 pi 80`` rad/s.

    A 7-mode beam plant (18-900 Hz, damping 0.5-2 %) in a random basis, a second-order Pade
    approximation of 1.5 samples of delay at 5 kHz on the control input, a band-pass disturbance
    weight at 80 Hz, a performance weight with a notch-like peak there, a control weight with a
    double pole at 1.5 kHz (a nearly defective ``A``), and a fixed 5th-order resonant
    controller closing the loop. The regression case of a Schur-route norm that took 0.2 s.

    Example::

        >>> import numpy as np
        >>> cl = beam_closed_loop(np.random.default_rng(80))
        >>> cl.nstates, cl.ninputs, cl.noutputs
        (27, 2, 2)
        >>> bool(np.all(cl.poles().real < 0))
        True
    """
    w0 = 2.0 * math.pi * 80.0
    wn = 2.0 * math.pi * np.array([18.0, 52.0, 126.0, 250.0, 420.0, 630.0, 900.0])
    zeta = rng.uniform(0.005, 0.02, wn.size)
    A = scipy.linalg.block_diag(*[np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
                                  for w, z in zip(wn, zeta, strict=True)])
    B = np.zeros((2 * wn.size, 2))
    B[1::2] = rng.standard_normal((wn.size, 2)) * wn[:, None]
    C = np.zeros((1, 2 * wn.size))
    C[0, 0::2] = rng.standard_normal(wn.size) * wn
    T = np.eye(A.shape[0]) + 0.3 * rng.standard_normal(A.shape) / math.sqrt(A.shape[0])
    Ti = np.linalg.inv(T)
    G = control.ss(Ti @ A @ T, Ti @ B, C @ T, np.zeros((1, 2)), inputs=["u1", "d2"],
                   outputs=["y"])
    s = control.tf("s")
    delay = control.ss(control.tf(*control.pade(1.5 / 5000.0, 2)), inputs=["u"], outputs=["u1"])
    Wd = control.ss(40.0 * 0.02 * w0 * s / (s**2 + 0.02 * w0 * s + w0**2), inputs=["d"],
                    outputs=["d2"])
    Wp = control.ss(0.5 * (s**2 + 0.2 * w0 * s + w0**2) / (s**2 + 0.005 * w0 * s + w0**2),
                    inputs=["e"], outputs=["z1"])
    wa, wb, wr = 2.0 * math.pi * 150.0, 2.0 * math.pi * 1500.0, 2.0 * math.pi * 400.0
    Wu = control.ss(((s / wa + 1) / (s / wb + 1)) ** 2 / 50.0, inputs=["u"], outputs=["z2"])
    K = control.ss(-0.002 * w0 * s / (s**2 + 0.04 * w0 * s + w0**2) / (s / wr + 1) ** 3,
                   inputs=["e"], outputs=["u"])
    err = control.summing_junction(inputs=["y", "-r"], output="e")
    cl = control.interconnect([G, delay, Wd, Wp, Wu, K, err], inplist=["d", "r"],
                              outlist=["z1", "z2"])
    return control.ss(np.asarray(cl.A) / w0, np.asarray(cl.B) / w0, cl.C, cl.D,
                      inputs=["d", "r"], outputs=["z1", "z2"])
