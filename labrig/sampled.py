"""The loop the rig runs, as a sampled model: zero-order hold, samples of latency, discrete laws.

:func:`labrig.loop.run_loop` reads every sensor at tick ``k``, computes the command and writes it
at tick ``k + 1``; the DAQ holds each command until the next tick. Seen from a discrete
controller the plant is therefore the zero-order-hold discretisation of the continuous model
followed (on every input) by one sample of delay, exactly, at every frequency up to Nyquist,
which a Pade approximation of the delay is not. This module is the one model of that loop that
the designs, the analyses and the benchmarks share:

- :func:`latency_plant`: the plant as the controller sees it (ZOH plus ``latency_samples``);
- :func:`closed_loop`: the loop closed by channel names;
- :func:`loop_sensitivity`: the sensitivity of a SISO loop over frequency;
- :func:`modulus_margin_plant`: the generalised plant of a modulus-margin requirement, for
  ``hinfstruct(..., constraint=...)``;
- :func:`loop_stability`: spectral radius and modulus margin of the sampled loop;
- :func:`simulate_loop`, :func:`loop_noise_rms`: time response and stationary noise RMS.

A law ``Kz`` closes the loop as ``u = Kz y`` (positive feedback, as ``hinfstruct`` returns laws
and :func:`labrig.analysis.closed_loop` closes them), channels matched by name.
"""

from __future__ import annotations

from collections.abc import Sequence

import control
import numpy as np
import scipy.linalg

__all__ = ["channel_index", "closed_loop", "latency_plant", "loop_noise_rms", "loop_sensitivity",
           "loop_stability", "modulus_margin_plant", "simulate_loop"]


def _matrices(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))


def latency_plant(G: control.StateSpace, dt: float, latency_samples: int = 1) -> control.StateSpace:
    """The plant as a discrete controller at period ``dt`` sees it: the zero-order-hold
    discretisation of ``G`` with ``latency_samples`` samples of delay on every input.

    Parameters
    ----------
    G : control.StateSpace
        Continuous plant (or one already sampled at ``dt``: then only the delay is added).
    dt : float
        Loop period in seconds.
    latency_samples : int
        Samples between reading a sample and the command reaching the patches (1 for
        :func:`labrig.loop.run_loop`).

    Returns
    -------
    control.StateSpace
        Discrete model with ``G``'s input and output names and ``latency_samples`` extra states
        per input (a shift register of the commands), strictly proper when the delay is at
        least one sample.

    Raises
    ------
    ValueError
        ``dt`` not positive, ``latency_samples`` not a non-negative integer, or ``G`` sampled at
        another period.

    Examples
    --------
    >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.5]], inputs=["act"], outputs=["sen"])
    >>> Gz = latency_plant(G, 0.01)
    >>> Gz.nstates, Gz.input_labels, float(Gz.D[0, 0])
    (2, ['act'], 0.0)
    >>> z = np.exp(1j * 2 * np.pi * 5.0 * 0.01)   # the delay is exact: G_zoh(z) / z
    >>> bool(np.isclose(Gz(z), control.c2d(G, 0.01, "zoh")(z) / z))
    True
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if isinstance(latency_samples, bool) or not isinstance(latency_samples, int | np.integer) \
            or latency_samples < 0:
        raise ValueError(f"latency_samples must be a non-negative integer, got "
                         f"{latency_samples!r}")
    if G.isctime(strict=True) or not G.dt:
        Gz = control.c2d(G, dt, "zoh")
    elif np.isclose(float(G.dt), dt, rtol=1e-9):
        Gz = G
    else:
        raise ValueError(f"G is sampled at dt = {G.dt}, the loop at dt = {dt}")
    A, B, C, D = _matrices(Gz)
    n, m = B.shape
    for _ in range(int(latency_samples)):
        # one more register: the plant's input is the command of one tick before
        A = np.block([[A, B], [np.zeros((m, n)), np.zeros((m, m))]])
        B = np.vstack([np.zeros((n, m)), np.eye(m)])
        C = np.hstack([C, D])
        D = np.zeros_like(D)
        n += m
    return control.ss(A, B, C, D, dt, inputs=list(G.input_labels), outputs=list(G.output_labels))


def channel_index(labels: Sequence[str], which: int | str, what: str) -> int:
    """Index of a model's input or output given by name or index (``what``: ``"input"`` or
    ``"output"``, for the error message).

    Examples
    --------
    >>> channel_index(["act1", "act2"], "act2", "input")
    1
    """
    if isinstance(which, str):
        if which not in labels:
            raise ValueError(f"{what} {which!r} is not one of the model's {what}s "
                             f"{list(labels)}")
        return labels.index(which)
    if not 0 <= which < len(labels):
        raise ValueError(f"{what} index {which} is out of range for {len(labels)} {what}s")
    return int(which)


def closed_loop(
    plant: control.StateSpace, controller: control.StateSpace
) -> control.StateSpace:
    """The loop ``u = K y`` closed by name: ``controller`` reads some outputs of ``plant`` (its
    input labels) and drives some of its inputs (its output labels), with positive feedback as
    ``hinfstruct`` returns laws (``K`` holds the minus sign of ``u = -k(s) y``).

    The result keeps every plant input as an exogenous input added to the controller's command
    (a disturbance or an open-loop excitation on a patch) and has the plant's outputs followed by
    the commands ``u_<actuator>`` (volts at the patches). Plant and controller must share ``dt``.

    Example:
        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["act1"],
        ...                outputs=["sensor"])
        >>> K = control.ss([], [], [], [[-2.0]], inputs=["sensor"], outputs=["act1"])
        >>> T = closed_loop(G, K)
        >>> T.output_labels, float(T.A[0, 0])
        (['sensor', 'u_act1'], -3.0)
    """
    if not isinstance(plant, control.StateSpace) or not isinstance(controller,
                                                                  control.StateSpace):
        raise TypeError("plant and controller must be control.StateSpace models")
    if (plant.dt or 0) != (controller.dt or 0):
        raise ValueError(f"plant (dt={plant.dt}) and controller (dt={controller.dt}) must have "
                         "the same sampling period")
    iy = [channel_index(plant.output_labels, n, "output") for n in controller.input_labels]
    iu = [channel_index(plant.input_labels, n, "input") for n in controller.output_labels]
    A, B, C, D = (np.asarray(M, dtype=float) for M in (plant.A, plant.B, plant.C, plant.D))
    m = B.shape[1]
    nk = controller.nstates
    Ak = np.asarray(controller.A, dtype=float).reshape(nk, nk)
    Bk = np.asarray(controller.B, dtype=float).reshape(nk, len(iy))
    Ck = np.asarray(controller.C, dtype=float).reshape(len(iu), nk)
    Dk = np.asarray(controller.D, dtype=float).reshape(len(iu), len(iy))
    Su = np.zeros((m, len(iu)))
    Su[iu, np.arange(len(iu))] = 1.0
    Cy, Dy = C[iy], D[iy]
    # u_K = Ck xk + Dk (Cy x + Dy (w + Su u_K))  =>  (I - Dk Dy Su) u_K = Ck xk + Dk Cy x + Dk Dy w
    L = np.eye(len(iu)) - Dk @ Dy @ Su
    if np.linalg.cond(L) > 1e12:
        raise ValueError("the loop is not well posed: I - Dk D22 is singular")
    Li = np.linalg.inv(L)
    Ux = Li @ Dk @ Cy
    Uk = Li @ Ck
    Uw = Li @ Dk @ Dy
    Acl = np.block([[A + B @ Su @ Ux, B @ Su @ Uk],
                    [Bk @ (Cy + Dy @ Su @ Ux), Ak + Bk @ Dy @ Su @ Uk]])
    Bcl = np.vstack([B + B @ Su @ Uw, Bk @ (Dy + Dy @ Su @ Uw)])
    Ccl = np.vstack([np.hstack([C + D @ Su @ Ux, D @ Su @ Uk]), np.hstack([Ux, Uk])])
    Dcl = np.vstack([D + D @ Su @ Uw, Uw])
    outputs = list(plant.output_labels) + [f"u_{plant.input_labels[i]}" for i in iu]
    return control.ss(Acl, Bcl, Ccl, Dcl, plant.dt, inputs=list(plant.input_labels),
                      outputs=outputs)


def loop_sensitivity(
    plant: control.StateSpace,
    controller: control.StateSpace,
    frequencies_hz: np.ndarray,
    latency_samples: int = 1,
    sign: float = 1.0,
) -> np.ndarray:
    """Sensitivity ``S = 1 / (1 - sign z^-latency G K)`` of a sampled SISO loop, shape (freqs,).

    ``controller`` K is discrete (``dt`` > 0), one input (the measurement) and one output (the
    command); ``plant`` G maps that command (the input named like K's output) to that measurement
    (the output named like K's input); other inputs and outputs are ignored. A continuous plant
    is sampled with a zero-order hold at K's ``dt`` (the DAC's hold), a discrete one must have
    K's ``dt``. ``u = sign K y`` with ``latency_samples`` samples between reading and writing
    (``sign = +1``: the commands are added, as :class:`labrig.controllers.StateSpaceController`
    does). ``|S|`` is the factor by which the closed loop scales a disturbance at the sensor.

    Example::

        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["u"], outputs=["y"])
        >>> K = control.ss([], [], [], [[-0.5]], 1e-3, inputs=["y"], outputs=["u"])
        >>> round(float(abs(loop_sensitivity(G, K, np.array([1e-3]))[0])), 4)  # 1 / (1 + 0.5)
        0.6667
    """
    if not (controller.isdtime(strict=True) and controller.ninputs == controller.noutputs == 1):
        raise ValueError("controller must be a discrete SISO control.StateSpace (dt > 0)")
    if not (isinstance(latency_samples, int | np.integer) and latency_samples >= 0):
        raise ValueError(f"latency_samples must be a non-negative integer, got {latency_samples!r}")
    dt = float(controller.dt)
    i = channel_index(plant.input_labels, controller.output_labels[0], "input")
    o = channel_index(plant.output_labels, controller.input_labels[0], "output")
    g = control.ss(plant.A, np.asarray(plant.B)[:, [i]], np.asarray(plant.C)[[o]],
                   np.asarray(plant.D)[[o]][:, [i]], plant.dt)
    if g.isdtime(strict=True) and not np.isclose(float(g.dt), dt):
        raise ValueError(f"plant dt {g.dt} differs from the controller's {dt}")
    g = latency_plant(g, dt, int(latency_samples))
    w = 2 * np.pi * np.asarray(frequencies_hz, dtype=float)
    if w.ndim != 1 or np.any(w < 0) or np.any(w * dt > np.pi):
        raise ValueError("frequencies_hz must be 1-D, from 0 to the Nyquist frequency")
    gf = control.frequency_response(g, w, squeeze=False).complex[0, 0]
    kf = control.frequency_response(controller, w, squeeze=False).complex[0, 0]
    return 1.0 / (1.0 - sign * gf * kf)


def modulus_margin_plant(Gz: control.StateSpace, margin: float) -> control.StateSpace:
    """Generalised plant of the requirement "modulus margin at least ``margin``".

    Inputs ``[d; u]`` (a disturbance on each reading, then the commands), outputs
    ``[margin (Gz u + d); Gz u + d]``: its closed loop with ``u = K y`` is
    ``margin (I - Gz K)^-1``, whose norm is at most 1 exactly when the modulus margin
    ``1 / ||(I - Gz K)^-1||_inf`` is at least ``margin``. Pass it as ``constraint`` to
    :func:`labrig.synthesis.hinfstruct` (measurements: the last ``Gz.noutputs`` outputs).

    Examples
    --------
    >>> Gz = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01, inputs=["u"], outputs=["y"])
    >>> M = modulus_margin_plant(Gz, 0.5)
    >>> M.input_labels, M.output_labels
    (['d_y', 'u'], ['z_y', 'y'])
    """
    if not margin > 0:
        raise ValueError(f"margin must be positive, got {margin!r}")
    A, B, C, D = _matrices(Gz)
    n_y = D.shape[0]
    eye = np.eye(n_y)
    names = list(Gz.output_labels)
    return control.ss(A, np.hstack([np.zeros((A.shape[0], n_y)), B]),
                      np.vstack([margin * C, C]),
                      np.block([[margin * eye, margin * D], [eye, D]]), Gz.dt,
                      inputs=[f"d_{y}" for y in names] + list(Gz.input_labels),
                      outputs=[f"z_{y}" for y in names] + names)


def loop_stability(Gz: control.StateSpace,
                   Kz: control.StateSpace | None) -> tuple[float, float]:
    """Spectral radius of the sampled loop of ``Gz`` with the law ``Kz`` (``u = Kz y``), and its
    modulus margin ``1 / ||(I - Gz Kz)^-1||_inf``: the smallest distance of the return
    difference to a singular matrix over the unit circle.

    Returns
    -------
    (float, float)
        ``(radius, margin)``; the margin is ``inf`` for the open loop (``Kz`` None) and 0 for an
        unstable loop (radius at least 1).

    Examples
    --------
    >>> Gz = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01, inputs=["u"], outputs=["y"])
    >>> Kz = control.ss([], [], [], [[-0.25]], 0.01, inputs=["y"], outputs=["u"])
    >>> radius, margin = loop_stability(Gz, Kz)
    >>> round(radius, 6), round(margin, 6)   # pole 0.25; min |1 + 0.25/(z - 0.5)| at z = -1
    (0.25, 0.833333)
    """
    # imported here: labrig.synthesis imports the optimizer stack, which this module's other
    # functions do not need
    from labrig.synthesis import hinfnorm

    if Kz is None:
        return float(np.max(np.abs(np.linalg.eigvals(_matrices(Gz)[0])))), float("inf")
    loop = closed_loop(Gz, Kz)
    radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(loop.A, dtype=float)))))
    if radius >= 1.0:
        return radius, 0.0
    eye = control.ss(np.zeros((0, 0)), np.zeros((0, Gz.noutputs)), np.zeros((Gz.noutputs, 0)),
                     np.eye(Gz.noutputs), Gz.dt)
    sensitivity = control.feedback(eye, control.series(Kz, Gz), sign=1)
    return radius, 1.0 / float(hinfnorm(sensitivity)[0])


def simulate_loop(Gz: control.StateSpace, Kz: control.StateSpace | None,
                  excitation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Readings and commands of the sampled loop, from rest, for an excitation added to the
    commands (as the rig adds an open-loop excitation).

    Parameters
    ----------
    excitation : ndarray, shape (n, Gz.ninputs)
        Volts added to each input at each tick.

    Returns
    -------
    (ndarray, ndarray)
        Readings ``(n, Gz.noutputs)`` and the law's commands ``(n, Gz.ninputs)`` (zeros for the
        open loop).

    Examples
    --------
    >>> Gz = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01, inputs=["u"], outputs=["y"])
    >>> y, u = simulate_loop(Gz, None, np.array([[1.0], [0.0], [0.0]]))
    >>> y[:, 0].tolist()
    [0.0, 1.0, 0.5]
    """
    loop = Gz if Kz is None else closed_loop(Gz, Kz)
    A, B, C, D = _matrices(loop)
    excitation = np.asarray(excitation, dtype=float)
    if excitation.ndim != 2 or excitation.shape[1] != B.shape[1]:
        raise ValueError(f"excitation must have shape (n, {B.shape[1]}), got {excitation.shape}")
    x = np.zeros(A.shape[0])
    out = np.empty((excitation.shape[0], C.shape[0]))
    for k, w in enumerate(excitation):
        out[k] = C @ x + D @ w
        x = A @ x + B @ w
    n_y = Gz.noutputs
    y = out[:, :n_y]
    u = out[:, n_y:] if Kz is not None else np.zeros((excitation.shape[0], Gz.ninputs))
    return y, u


def loop_noise_rms(Gz: control.StateSpace, Kz: control.StateSpace | None,
                   noise_rms: np.ndarray, output: int) -> float:
    """RMS at one reading of white sensor noise in the sampled loop.

    The noise (``noise_rms``, one RMS per reading, V) adds to the readings the law sees, so it
    also drives the structure through the commands. Stationary variance from the discrete
    Lyapunov equation ``X = A X A' + B S B'`` (scipy's ``solve_discrete_lyapunov``).

    Examples
    --------
    >>> Gz = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01, inputs=["u"], outputs=["y"])
    >>> round(loop_noise_rms(Gz, None, np.array([0.1]), 0), 6)  # open loop: the noise itself
    0.1
    """
    A, B, C, D = _matrices(Gz)
    n_y, n_u = D.shape
    noise_rms = np.asarray(noise_rms, dtype=float).reshape(-1)
    if noise_rms.shape != (n_y,):
        raise ValueError(f"noise_rms must have {n_y} values (one per reading), got "
                         f"{noise_rms.shape}")
    names = list(Gz.output_labels)
    plant = control.ss(A, np.hstack([B, np.zeros((A.shape[0], n_y))]), C,
                       np.hstack([D, np.eye(n_y)]), Gz.dt,
                       inputs=list(Gz.input_labels) + [f"n_{s}" for s in names], outputs=names)
    loop = plant if Kz is None else closed_loop(plant, Kz)
    Bn = np.asarray(loop.B, dtype=float)[:, n_u:]
    Cn = np.asarray(loop.C, dtype=float)[output]
    Dn = np.asarray(loop.D, dtype=float)[output, n_u:]
    S = np.diag(noise_rms**2)
    X = scipy.linalg.solve_discrete_lyapunov(np.asarray(loop.A, dtype=float), Bn @ S @ Bn.T)
    return float(np.sqrt(Cn @ X @ Cn + Dn @ S @ Dn))
