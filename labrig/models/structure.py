"""The electromechanical FEM of a structure with piezo patches, as plain sparse blocks.

A structure with patch potentials ``v = [v_a; v_s]`` (actuator and sensor electrodes) obeys

    [M 0; 0 0] [u''; v''] + [K K_uv; K_vu K_vv] [u; v] = [f; q]

with ``K_vv = -C`` (the sign convention of ANSYS: the dielectric block is negative definite), see
Allik and Hughes (1970), "Finite element method for piezoelectric vibration". This module holds the
blocks (:class:`PiezoStructure`) and the model object that the beam, the plate and the ANSYS import
return (:class:`PiezoModel`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import control
import numpy as np
import scipy.sparse as sp

STRUCTURAL_LABELS = ("UX", "UY", "UZ", "ROTX", "ROTY", "ROTZ", "WXY")
"""DOF labels treated as structural; ``VOLT`` is the electric one (ANSYS names, plus ``WXY``, the
twist d2w/dxdy of Bogner-Fox-Schmit plate elements, which ANSYS has no label for)."""


@dataclass
class PiezoStructure:
    """The blocks of a piezo-structure FEM, constrained DOFs already removed.

    Attributes:
        M: mass matrix (n, n), kg and kg m^2, sparse.
        K: short-circuit stiffness K_uu (n, n), N/m and N m/rad, sparse.
        K_ua: coupling to the actuator potentials (n, n_a), N/V (C/m), sparse.
        K_us: coupling to the sensor potentials (n, n_s), sparse.
        K_aa: dielectric block of the actuators (n_a, n_a), F, equal to minus the capacitance.
        K_ss: dielectric block of the sensors (n_s, n_s), F, minus the capacitance.
        K_as: dielectric coupling between actuator and sensor electrodes (n_a, n_s), F.
        actuators: names of the actuator electrodes (input names), length n_a.
        sensors: names of the sensor electrodes (output names), length n_s.
        dof_node: node number of each structural DOF (n,).
        dof_label: label of each structural DOF (n,), e.g. "UZ", "ROTY". Our beam and plate use
            UZ for w, ROTY for dw/dx, ROTX for dw/dy and WXY for d2w/dxdy: slopes, so ROTY has the
            opposite sign of ANSYS's right-hand rotation; the ANSYS import does not depend on it.

    Example:
        >>> from labrig.models import beam
        >>> s = beam(n_elements=20).structure
        >>> s.M.shape == s.K.shape, s.actuators, s.sensors
        (True, ('act1', 'act2'), ('sensor',))
    """

    M: sp.csr_matrix
    K: sp.csr_matrix
    K_ua: sp.csr_matrix
    K_us: sp.csr_matrix
    K_aa: np.ndarray
    K_ss: np.ndarray
    K_as: np.ndarray
    actuators: tuple[str, ...]
    sensors: tuple[str, ...]
    dof_node: np.ndarray
    dof_label: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.M.shape[0]
        shapes = {
            "M": (self.M.shape, (n, n)),
            "K": (self.K.shape, (n, n)),
            "K_ua": (self.K_ua.shape, (n, len(self.actuators))),
            "K_us": (self.K_us.shape, (n, len(self.sensors))),
            "K_aa": (self.K_aa.shape, (len(self.actuators),) * 2),
            "K_ss": (self.K_ss.shape, (len(self.sensors),) * 2),
            "K_as": (self.K_as.shape, (len(self.actuators), len(self.sensors))),
            "dof_node": (self.dof_node.shape, (n,)),
            "dof_label": (self.dof_label.shape, (n,)),
        }
        for name, (got, want) in shapes.items():
            if tuple(got) != want:
                raise ValueError(f"PiezoStructure.{name} has shape {got}, expected {want}")

    @property
    def n_dof(self) -> int:
        """Number of structural DOFs."""
        return int(self.M.shape[0])

    @property
    def capacitance_f(self) -> dict[str, float]:
        """Blocked capacitance of each electrode (F), from the diagonal of -K_vv."""
        caps = dict(zip(self.actuators, -np.diag(self.K_aa), strict=True))
        caps.update(zip(self.sensors, -np.diag(self.K_ss), strict=True))
        return {k: float(v) for k, v in caps.items()}

    def full_matrices(self) -> tuple[sp.csr_matrix, sp.csr_matrix, list[tuple[int, str]]]:
        """The coupled matrices over ``[u; v_a; v_s]`` as ANSYS would assemble them.

        Returns:
            ``(K_full, M_full, dofs)``: symmetric (N, N) sparse matrices with N = n + n_a + n_s, and
            the (node, label) of each equation; electrodes get node numbers after the last
            structural node and the label ``VOLT``.
        """
        na, ns = len(self.actuators), len(self.sensors)
        Kvv = sp.csr_matrix(np.block([[self.K_aa, self.K_as], [self.K_as.T, self.K_ss]]))
        Kuv = sp.hstack([self.K_ua, self.K_us])
        K_full = sp.bmat([[self.K, Kuv], [Kuv.T, Kvv]], format="csr")
        M_full = sp.block_diag([self.M, sp.csr_matrix((na + ns, na + ns))], format="csr")
        first = int(self.dof_node.max()) + 1 if self.n_dof else 1
        dofs = [(int(n), str(lab)) for n, lab in zip(self.dof_node, self.dof_label, strict=True)]
        dofs += [(first + k, "VOLT") for k in range(na + ns)]
        return K_full, M_full, dofs


def _joining(names: tuple[str, ...], groups: Mapping[str, Sequence[str]], kind: str
             ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Incidence (len(names), n_new) of electrodes to joined electrodes, and the new names."""
    used: dict[str, str] = {}
    for group, members in groups.items():
        if isinstance(members, str) or not members:
            raise ValueError(f"{kind} cluster {group!r} must be a non-empty list of names")
        for m in members:
            if m not in names:
                raise ValueError(f"{kind} cluster {group!r}: {m!r} is not one of {names}")
            if m in used:
                raise ValueError(f"{kind} {m!r} is in clusters {used[m]!r} and {group!r}")
            used[m] = group
    new = list(groups) + [n for n in names if n not in used]
    if len(set(new)) != len(new):
        raise ValueError(f"{kind} cluster names must differ from the remaining electrode names")
    T = np.zeros((len(names), len(new)))
    for i, n in enumerate(names):
        T[i, new.index(used.get(n, n))] = 1.0
    return T, tuple(new)


def join_electrodes(
    structure: PiezoStructure,
    actuators: Mapping[str, Sequence[str]] | None = None,
    sensors: Mapping[str, Sequence[str]] | None = None,
) -> PiezoStructure:
    """Wire electrodes in parallel: each cluster becomes one equipotential electrode.

    An actuator cluster is several patches on one amplifier (one control signal); a sensor
    cluster is several sensor patches wired in parallel and read as one open-circuit voltage
    (their charges add, their capacitances add). Electrodes in no cluster are kept; clusters come
    first, in the given order. The potentials are constrained by an incidence matrix T:
    ``K_uv' = K_uv T``, ``K_vv' = T' K_vv T``.

    Example:
        >>> from labrig.models import plate
        >>> s = join_electrodes(plate(n_x=6, n_y=6).structure,
        ...                     actuators={"row1": ["act01", "act02", "act03", "act04", "act05"]})
        >>> s.actuators[:2], len(s.actuators)
        (('row1', 'act06'), 21)
    """
    Ta, act = _joining(structure.actuators, actuators or {}, "actuator")
    Ts, sen = _joining(structure.sensors, sensors or {}, "sensor")
    return dataclasses.replace(
        structure,
        K_ua=sp.csr_matrix(structure.K_ua @ Ta), K_us=sp.csr_matrix(structure.K_us @ Ts),
        K_aa=Ta.T @ structure.K_aa @ Ta, K_ss=Ts.T @ structure.K_ss @ Ts,
        K_as=Ta.T @ structure.K_as @ Ts, actuators=act, sensors=sen,
    )


class PiezoModel:
    """A piezo structure ready for modal analysis and reduction to a named state-space model.

    Subclasses (the beam, the plate) add geometry and ``force_vector``; an ANSYS import is a plain
    ``PiezoModel``, whose forces are named (node, label) pairs.

    Args:
        structure: the FEM blocks.
        n_frequencies: how many natural frequencies ``frequencies_hz`` reports.
        damping_ratio: default modal damping of ``state_space`` (scalar, or one value per mode).
        forces: named load vectors (n,) available as force inputs by name.
    """

    def __init__(
        self,
        structure: PiezoStructure,
        *,
        n_frequencies: int = 10,
        damping_ratio: float | Sequence[float] = 0.01,
        forces: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        self.structure = structure
        self.n_frequencies = int(n_frequencies)
        self.damping_ratio = damping_ratio
        self.named_forces = dict(forces or {})

    @property
    def M(self) -> sp.csr_matrix:
        """Mass matrix (n, n), sparse."""
        return self.structure.M

    @property
    def K(self) -> sp.csr_matrix:
        """Short-circuit stiffness K_uu (n, n), sparse."""
        return self.structure.K

    @cached_property
    def _condensed(self) -> Any:
        from labrig.models.reduction import condense_sensors

        return condense_sensors(self.structure)

    @cached_property
    def _modes(self) -> tuple[np.ndarray, np.ndarray]:
        from labrig.models.reduction import lowest_modes

        n = min(self.n_frequencies, self.structure.n_dof)
        return lowest_modes(self._condensed.K, self.structure.M, n)

    @property
    def frequencies_hz(self) -> np.ndarray:
        """The lowest ``n_frequencies`` natural frequencies (Hz), ascending, of the coupled
        structure: actuators short-circuited and sensors open (condensed), as on the rig."""
        return self._modes[0] / (2 * np.pi)

    def mode_shapes(self, n_modes: int) -> tuple[np.ndarray, np.ndarray]:
        """The lowest modes: ``(frequencies_hz (r,), Phi (n, r))``, Phi mass-normalised."""
        from labrig.models.reduction import lowest_modes

        if n_modes <= self.n_frequencies:
            w, phi = self._modes
            return w[:n_modes] / (2 * np.pi), phi[:, :n_modes]
        w, phi = lowest_modes(self._condensed.K, self.structure.M, n_modes)
        return w / (2 * np.pi), phi

    def with_clusters(
        self,
        actuators: Mapping[str, Sequence[str]] | None = None,
        sensors: Mapping[str, Sequence[str]] | None = None,
    ) -> PiezoModel:
        """A copy of the model whose clustered electrodes are wired in parallel (see
        :func:`join_electrodes`); geometry, forces and damping are kept.

        Example:
            >>> from labrig.models import beam
            >>> beam(n_elements=10).with_clusters({"both": ["act1", "act2"]}).structure.actuators
            ('both',)
        """
        clone = copy.copy(self)
        clone.structure = join_electrodes(self.structure, actuators, sensors)
        for cached in ("_condensed", "_modes"):
            clone.__dict__.pop(cached, None)
        return clone

    def force_vector(self, where: Any) -> np.ndarray:
        """The load vector (n,) of a unit force (N) at ``where``: a name of ``named_forces``."""
        if isinstance(where, str) and where in self.named_forces:
            return np.asarray(self.named_forces[where], dtype=float)
        raise ValueError(f"force location {where!r} is not one of {sorted(self.named_forces)}")

    def state_space(
        self,
        n_modes: int | None = None,
        *,
        band_hz: tuple[float, float] | None = None,
        damping_ratio: float | Sequence[float] | None = None,
        forces: Mapping[str, Any] | Sequence[str] | None = None,
        static_correction: bool = False,
    ) -> control.StateSpace:
        """The reduced, named, continuous state-space model of the structure.

        Args:
            n_modes: number of lowest modes kept (default 10 unless ``band_hz`` is given).
            band_hz: keep the modes with ``band_hz[0] <= f <= band_hz[1]`` instead.
            damping_ratio: modal damping ratios b_r (scalar or one per kept mode); default the
                model's ``damping_ratio``.
            forces: force inputs appended after the actuator voltages: a mapping name -> location
                understood by ``force_vector`` (beam: x in m; plate: (x, y) in m; ANSYS: a named
                force, or a load vector (n,)), or a sequence of names of ``named_forces``.
            static_correction: add the static contribution of the truncated modes (residual
                flexibility) to D, so that the DC gain is that of the full FEM.

        Returns:
            ``control.StateSpace`` with inputs ``[actuators (V); forces (N)]`` and outputs the
            sensor voltages (V, open circuit); states ``(Omega_r q_r, dq_r/dt)`` per mode.

        Example:
            >>> from labrig.models import beam
            >>> sys = beam(n_elements=20).state_space(4, forces={"f_tip": 0.25})
            >>> sys.input_labels, sys.output_labels, sys.nstates
            (['act1', 'act2', 'f_tip'], ['sensor'], 8)
        """
        from labrig.models.reduction import modal_state_space

        if forces is None:
            loads: dict[str, np.ndarray] = {}
        elif isinstance(forces, Mapping):
            loads = {str(k): np.asarray(v, float) if isinstance(v, np.ndarray)
                     else self.force_vector(v) for k, v in forces.items()}
        else:
            loads = {str(k): self.force_vector(k) for k in forces}
        return modal_state_space(
            self.structure,
            n_modes=n_modes,
            band_hz=band_hz,
            damping_ratio=self.damping_ratio if damping_ratio is None else damping_ratio,
            forces=loads,
            static_correction=static_correction,
            condensed=self._condensed,
        )


def merge_breakpoints(points: np.ndarray, tol: float) -> np.ndarray:
    """Sorted breakpoints with those closer than ``tol`` to the previous one dropped (the last one
    is kept), so that no sliver element spoils the conditioning of a mesh.

    Example:
        >>> merge_breakpoints(np.array([0.0, 1e-6, 0.5, 1.0]), 1e-3).tolist()
        [0.0, 0.5, 1.0]
    """
    kept = [points[0]]
    for p in points[1:-1]:
        if p - kept[-1] >= tol and points[-1] - p >= tol:
            kept.append(p)
    kept.append(points[-1])
    return np.array(kept)
