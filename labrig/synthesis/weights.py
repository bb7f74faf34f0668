"""Weighting filters and the generalised plant ``P`` (inputs ``[w; u]``, outputs ``[z; y]``).

Example, the lab's plate design (weight ``Wp = 512 (s+1)^3/(s+8)^3`` on the centre sensor)::

    >>> import control, numpy as np
    >>> Wp = performance_weight()                      # 512 (s + 1)^3 / (s + 8)^3
    >>> round(float(abs(Wp(0.0))), 9), round(float(abs(Wp(1e6j))), 3)
    (1.0, 512.0)
    >>> G = control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)),
    ...                inputs=["act01", "act02"], outputs=["sen01", "sen02"])
    >>> aug = augmented_plant(G, controls=["act01", "act02"], measurements=["sen01", "sen02"],
    ...                       disturbances=["act02"], performance={"sen02": Wp})
    >>> aug.P.input_labels, aug.P.output_labels, aug.nmeas, aug.ncon
    (['d_act02', 'act01', 'act02'], ['z_sen02', 'sen01', 'sen02'], 2, 2)

The decentralized and distributed plate laws are then tuned with
``hinfstruct(aug.P, Decentralized(LocalBlock(), 25), aug.nmeas, aug.ncon)`` (see
:mod:`labrig.synthesis.structures`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import control
import numpy as np


def weight(
    gain: float, zeros_rad_s: Sequence[float] = (), poles_rad_s: Sequence[float] = ()
) -> control.StateSpace:
    """SISO filter ``W(s) = gain prod_i (s + z_i) / prod_j (s + p_j)`` as a ``control.StateSpace``.

    ``zeros_rad_s`` and ``poles_rad_s`` are the corner frequencies ``z_i``, ``p_j`` in rad/s (a
    repeated corner is listed repeatedly); the filter must be proper (no more zeros than poles).

    Example::

        >>> W = weight(10.0, [1.0], [100.0])      # 10 (s + 1) / (s + 100): 0.1 at DC, 10 at HF
        >>> round(float(abs(W(0.0))), 6)
        0.1
    """
    z = np.asarray(zeros_rad_s, dtype=float).ravel()
    p = np.asarray(poles_rad_s, dtype=float).ravel()
    if z.size > p.size:
        raise ValueError(
            f"the weight must be proper: {z.size} zeros_rad_s for {p.size} poles_rad_s"
        )
    if not np.all(np.isfinite(np.concatenate([z, p]))) or not np.isfinite(gain):
        raise ValueError("gain, zeros_rad_s and poles_rad_s must be finite")
    num = float(gain) * np.poly(-z) if z.size else np.array([float(gain)])
    den = np.poly(-p) if p.size else np.array([1.0])
    return control.ss(control.tf(num, den))


def performance_weight(
    gain: float = 512.0, zero_rad_s: float = 1.0, pole_rad_s: float = 8.0, order: int = 3
) -> control.StateSpace:
    """The lab's performance weight ``gain (s + zero)^order / (s + pole)^order``; the defaults give
    ``Wp = 512 (s+1)^3 / (s+8)^3`` used on the plate's centre sensor (patch 13).

    Example::

        >>> performance_weight().nstates
        3
    """
    return weight(gain, [zero_rad_s] * order, [pole_rad_s] * order)


def select_outputs(G: control.StateSpace, names: Sequence[str]) -> control.StateSpace:
    """The outputs ``names`` of G only (same states and inputs).

    Example::

        >>> import control
        >>> G = control.ss([[-1.0]], [[1.0]], [[1.0], [2.0]], [[0.0], [0.0]], outputs=["a", "b"])
        >>> select_outputs(G, ["b"]).C.tolist()
        [[2.0]]
    """
    rows = _indices(list(G.output_labels), names, "outputs")
    return control.ss(
        G.A, G.B, np.asarray(G.C)[rows, :], np.asarray(G.D)[rows, :], G.dt,
        inputs=list(G.input_labels), outputs=[G.output_labels[i] for i in rows],
    )


def _indices(labels: list[str], names: Sequence[str], what: str) -> list[int]:
    out = []
    for name in names:
        if name not in labels:
            raise ValueError(f"{what}: {name!r} is not a signal of the plant (it has {labels})")
        out.append(labels.index(name))
    return out


def _as_siso(W: control.StateSpace | control.TransferFunction | float, dt: float) -> tuple:
    if isinstance(W, int | float | np.floating):
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[float(W)]])
    sysw = control.ss(W)
    if sysw.ninputs != 1 or sysw.noutputs != 1:
        raise ValueError("each weight must be single-input single-output")
    if (sysw.dt or 0) != (dt or 0) and sysw.nstates:
        raise ValueError("the weights must have the plant's sampling period")
    return tuple(np.asarray(M, dtype=float) for M in (sysw.A, sysw.B, sysw.C, sysw.D))


class AugmentedPlant(NamedTuple):
    """The generalised plant ``P`` with ``nmeas`` measurements and ``ncon`` controls."""

    P: control.StateSpace
    nmeas: int
    ncon: int


def augmented_plant(
    G: control.StateSpace,
    controls: Sequence[str],
    measurements: Sequence[str],
    performance: Mapping[str, control.StateSpace | float],
    disturbances: Sequence[str] | None = None,
    control_penalty: Mapping[str, control.StateSpace | float] | None = None,
    noise: float = 0.0,
) -> AugmentedPlant:
    """Generalised plant for the design: ``w -> z`` with ``u = K(s) y`` closed by the controller.

    - ``controls``: inputs of G the controller drives (u); ``measurements``: outputs it reads (y).
    - ``disturbances``: inputs of G where the exogenous signals enter (w, labelled ``d_<name>``; a
      name may also be a control, for an input disturbance); by default every input of G that is
      not a control.
    - ``performance``: ``{output name: W(s) or a constant}``, the penalised outputs
      ``z_<name> = W(s) y_name`` (only these outputs are penalised).
    - ``control_penalty``: optional ``{control name: W(s) or constant}``, outputs ``z_<name>``.
    - ``noise``: if positive, measurement noise inputs ``n_<sensor>`` of that gain on every y.

    P's inputs are ``[d..., n...; controls]`` and its outputs ``[z...; measurements]``.
    """
    in_labels, out_labels = list(G.input_labels), list(G.output_labels)
    iu = _indices(in_labels, controls, "controls")
    iy = _indices(out_labels, measurements, "measurements")
    if disturbances is None:
        disturbances = [n for n in in_labels if n not in controls]
    if not disturbances and noise <= 0:
        raise ValueError(
            "disturbances: the plant has no input besides the controls; name the inputs where "
            "disturbances enter (they may be controls) or set noise > 0"
        )
    iw = _indices(in_labels, disturbances, "disturbances")
    if not performance:
        raise ValueError("performance must penalise at least one output, e.g. {'sen13': Wp}")
    iz = _indices(out_labels, list(performance), "performance")
    control_penalty = dict(control_penalty or {})
    iuz = _indices(list(controls), list(control_penalty), "control_penalty")
    dt = G.dt or 0
    A, B, C, D = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
    n = A.shape[0]
    ny, nu = len(iy), len(iu)
    nn = ny if noise > 0 else 0
    nw = len(iw) + nn
    # Plant rows needed, as functions of [w; u]:  x' = A x + Bw w + Bu u ; y_k = C_k x + D_kw w + ..
    Bw = np.hstack([B[:, iw], np.zeros((n, nn))])
    Bu = B[:, iu]

    def rows(idx: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Dw = np.hstack([D[np.ix_(idx, iw)], np.zeros((len(idx), nn))])
        return C[idx, :], Dw, D[np.ix_(idx, iu)]

    # States [x; weight states]: a weight (aw, bw, cw, dw) filters y_k = Ck x + Dkw w + Dku u.
    rows_B: list[tuple] = []
    z_C, z_Dw, z_Du = [], [], []
    offset = n
    extra_states: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for k, name in zip(iz, performance, strict=True):
        aw, bw, cw, dw = _as_siso(performance[name], dt)
        extra_states.append((aw, bw, cw, dw))
        Ck, Dkw, Dku = rows([k])
        rows_B.append((bw, Ck, Dkw, Dku, offset))
        z_C.append((cw, dw, Ck, offset))
        z_Dw.append(dw @ Dkw)
        z_Du.append(dw @ Dku)
        offset += aw.shape[0]
    for j in iuz:
        aw, bw, cw, dw = _as_siso(control_penalty[controls[j]], dt)
        e = np.zeros((1, nu))
        e[0, j] = 1.0
        extra_states.append((aw, bw, cw, dw))
        rows_B.append((bw, np.zeros((1, n)), np.zeros((1, nw)), e, offset))
        z_C.append((cw, dw, np.zeros((1, n)), offset))
        z_Dw.append(np.zeros((1, nw)))
        z_Du.append(dw @ e)
        offset += aw.shape[0]
    N = offset
    Abig = np.zeros((N, N))
    Abig[:n, :n] = A
    Bwbig = np.zeros((N, nw))
    Bubig = np.zeros((N, nu))
    Bwbig[:n] = Bw
    Bubig[:n] = Bu
    for (aw, _, _, _), (bw, Ck, Dkw, Dku, off) in zip(extra_states, rows_B, strict=True):
        sl = slice(off, off + aw.shape[0])
        Abig[sl, sl] = aw
        Abig[sl, :n] = bw @ Ck
        Bwbig[sl] = bw @ Dkw
        Bubig[sl] = bw @ Dku
    nz = len(z_C)
    Cz = np.zeros((nz, N))
    for i, (cw, dw, Ck, off) in enumerate(z_C):
        Cz[i, :n] = (dw @ Ck)[0]
        Cz[i, off : off + cw.shape[1]] = cw[0]
    Dzw = np.vstack(z_Dw) if z_Dw else np.zeros((0, nw))
    Dzu = np.vstack(z_Du) if z_Du else np.zeros((0, nu))
    Cy, Dyw, Dyu = rows(iy)
    Cy = np.hstack([Cy, np.zeros((ny, N - n))])
    if nn:
        Dyw = Dyw.copy()
        Dyw[:, len(iw) :] = noise * np.eye(ny)
    P = control.ss(
        Abig,
        np.hstack([Bwbig, Bubig]),
        np.vstack([Cz, Cy]),
        np.block([[Dzw, Dzu], [Dyw, Dyu]]),
        dt,
        inputs=[f"d_{in_labels[i]}" for i in iw]
        + [f"n_{out_labels[i]}" for i in iy][:nn]
        + [in_labels[i] for i in iu],
        outputs=[f"z_{name}" for name in performance]
        + [f"z_{controls[j]}" for j in iuz]
        + [out_labels[i] for i in iy],
        name="P",
    )
    return AugmentedPlant(P, ny, nu)
