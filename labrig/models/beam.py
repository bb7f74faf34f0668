"""Euler-Bernoulli beam elements with bonded piezo patch layers.

Each element is a two-node Hermite-cubic bending element (DOFs w and theta = dw/dx per node; e.g.
Przemieniecki 1968, "Theory of Matrix Structural Analysis", ch. 5, consistent mass). Where patches
cover an element the section is a laminate: the element bends about the section's neutral axis
(EI* = EI - ES^2/EA, free axial strain), the patch adds its mass, and each patch couples to its
potential through ``K_uv = e31* b_p (z_m - z_n) [theta(x2) - theta(x1)]`` with a blocked capacitance
``C = eps33* b_p L_p / h_p`` (Preumont 2011, "Vibration Control of Active Structures", sec. 4.6).
Patch edges always fall on element nodes (edges closer than 0.1 % of the length merge).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from labrig.models.piezo import PIC255, PiezoMaterial
from labrig.models.structure import PiezoModel, PiezoStructure, merge_breakpoints


@dataclass(frozen=True)
class BeamPatch:
    """A piezo patch bonded to one face of the beam.

    Attributes:
        name: electrode name (input name of an actuator, output name of a sensor).
        role: "actuator" or "sensor".
        x_start_m: distance of the patch's near edge from the clamp (m).
        length_m, width_m, thickness_m: patch size (m).
        face: "top" or "bottom".

    Example:
        >>> BeamPatch("act1", "actuator", 0.01).face
        'top'
    """

    name: str
    role: str
    x_start_m: float
    length_m: float = 0.050
    width_m: float = 0.025
    thickness_m: float = 0.5e-3
    face: str = "top"

    def __post_init__(self) -> None:
        if self.role not in ("actuator", "sensor"):
            raise ValueError(f"BeamPatch.role must be 'actuator' or 'sensor', got {self.role!r}")
        if self.face not in ("top", "bottom"):
            raise ValueError(f"BeamPatch.face must be 'top' or 'bottom', got {self.face!r}")
        for key in ("length_m", "width_m", "thickness_m"):
            if not getattr(self, key) > 0:
                raise ValueError(f"BeamPatch.{key} must be positive, got {getattr(self, key)!r}")
        if self.x_start_m < 0:
            raise ValueError(f"BeamPatch.x_start_m must be >= 0, got {self.x_start_m!r}")


DEFAULT_BEAM_PATCHES = (
    BeamPatch("act1", "actuator", 0.010),
    BeamPatch("act2", "actuator", 0.110),
    BeamPatch("sensor", "sensor", 0.010, face="bottom"),
)
"""The lab beam's patches: Act1 10-60 mm from the clamp (top), Act2 110-160 mm (top), the sensor
collocated with Act1 on the bottom; 50 x 25 x 0.5 mm each (the size in docs/physics.md)."""


class BeamModel(PiezoModel):
    """A clamped-free piezo beam; built by :func:`beam`.

    Attributes:
        x_nodes_m: node positions from the clamp (N+1,).
        patches: the patches.
        length_m: beam length.
    """

    def __init__(self, structure: PiezoStructure, x_nodes_m: np.ndarray,
                 patches: tuple[BeamPatch, ...], **kwargs: object) -> None:
        super().__init__(structure, **kwargs)  # type: ignore[arg-type]
        self.x_nodes_m = x_nodes_m
        self.patches = patches
        self.length_m = float(x_nodes_m[-1])

    def force_vector(self, where: object) -> np.ndarray:
        """Load vector (n,) of a unit transverse force (N) at ``where`` = x (m) from the clamp, or a
        name of ``named_forces``. Between nodes the Hermite shape functions share the force."""
        if isinstance(where, str):
            return super().force_vector(where)
        x = float(where)  # type: ignore[arg-type]
        if not 0 < x <= self.length_m:
            raise ValueError(f"force position must lie in (0, {self.length_m}] m, got {x!r}")
        xs = self.x_nodes_m
        e = min(int(np.searchsorted(xs, x, side="right")) - 1, xs.size - 2)
        L = xs[e + 1] - xs[e]
        s = (x - xs[e]) / L
        shape = np.array([1 - 3 * s**2 + 2 * s**3, L * (s - 2 * s**2 + s**3),
                          3 * s**2 - 2 * s**3, L * (-(s**2) + s**3)])
        full = np.zeros(2 * xs.size)
        full[2 * e: 2 * e + 4] = shape
        return full[2:]


def _nodes(length_m: float, n_elements: int, patches: Sequence[BeamPatch]) -> np.ndarray:
    edges = [0.0, length_m]
    for p in patches:
        edges += [p.x_start_m, p.x_start_m + p.length_m]
    edges = merge_breakpoints(np.unique(edges), 1e-3 * length_m)
    target = length_m / n_elements
    pieces = [np.linspace(a, b, max(1, int(np.ceil((b - a) / target - 1e-9))) + 1)[:-1]
              for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return np.append(np.concatenate(pieces), length_m)


def beam(
    *,
    length_m: float = 0.250,
    width_m: float = 0.028,
    thickness_m: float = 0.55e-3,
    youngs_modulus_pa: float = 210e9,
    density_kg_m3: float = 7850.0,
    patches: Sequence[BeamPatch] | None = None,
    material: PiezoMaterial = PIC255,
    n_elements: int = 50,
    n_frequencies: int = 10,
    damping_ratio: float | Sequence[float] = 0.01,
) -> BeamModel:
    """The FEM of a clamped-free steel beam with piezo patches.

    Defaults are the lab beam (docs/physics.md): 250 x 28 x 0.55 mm steel, E = 210 GPa,
    rho = 7850 kg/m3, patches ``DEFAULT_BEAM_PATCHES`` of PIC255
    (the patch material of calibrations/beam.toml). ``patches=()`` gives the bare beam.

    Args:
        n_elements: number of elements (at least; patch edges add nodes).
        damping_ratio: default modal damping of ``state_space``: 1 % per mode, a usual value for a
            steel beam with glued patches (0.5-2 %); a sequence gives one value per mode.

    Returns:
        BeamModel with ``frequencies_hz``, ``M``, ``K``, ``structure`` and ``state_space(...)``
        (inputs act1, act2 [, forces], output sensor).

    Example:
        >>> beam(patches=()).frequencies_hz[:3].round(1).tolist()
        [7.4, 46.1, 129.0]
    """
    patches = DEFAULT_BEAM_PATCHES if patches is None else tuple(patches)
    for key, val in (("length_m", length_m), ("width_m", width_m), ("thickness_m", thickness_m),
                     ("youngs_modulus_pa", youngs_modulus_pa), ("density_kg_m3", density_kg_m3)):
        if not val > 0:
            raise ValueError(f"beam: {key} must be positive, got {val!r}")
    if n_elements < 1:
        raise ValueError(f"beam: n_elements must be >= 1, got {n_elements!r}")
    names = [p.name for p in patches]
    if len(set(names)) != len(names):
        raise ValueError(f"beam: patch names must be unique, got {names}")
    for k, p in enumerate(patches):
        for q in patches[:k]:
            if q.face == p.face and (p.x_start_m < q.x_start_m + q.length_m - 1e-12
                                     and q.x_start_m < p.x_start_m + p.length_m - 1e-12):
                raise ValueError(f"beam: patches {q.name!r} and {p.name!r} overlap on the "
                                 f"{p.face} face")
        if p.x_start_m + p.length_m > length_m + 1e-12:
            raise ValueError(f"beam: patch {p.name!r} runs past the free end")
        if p.width_m > width_m + 1e-12:
            raise ValueError(f"beam: patch {p.name!r} is wider than the beam")

    x = _nodes(length_m, n_elements, patches)
    ne = x.size - 1
    Le = np.diff(x)
    xc = 0.5 * (x[:-1] + x[1:])
    h, hp_top, hp_bot = thickness_m, 0.5 * thickness_m, -0.5 * thickness_m
    Ep = material.youngs_modulus_pa

    # laminate section per element: EA, ES, EI about the beam mid-plane; mass per length
    EA = np.full(ne, youngs_modulus_pa * width_m * h)
    ES = np.zeros(ne)
    EI = np.full(ne, youngs_modulus_pa * width_m * h**3 / 12)
    mass = np.full(ne, density_kg_m3 * width_m * h)
    cover = np.zeros((len(patches), ne), dtype=bool)
    zmid = np.zeros(len(patches))
    for k, p in enumerate(patches):
        cover[k] = (xc > p.x_start_m) & (xc < p.x_start_m + p.length_m)
        z1, z2 = (hp_top, hp_top + p.thickness_m) if p.face == "top" else (
            hp_bot - p.thickness_m, hp_bot)
        zmid[k] = 0.5 * (z1 + z2)
        EA += cover[k] * Ep * p.width_m * p.thickness_m
        ES += cover[k] * Ep * p.width_m * p.thickness_m * zmid[k]
        EI += cover[k] * Ep * p.width_m * (z2**3 - z1**3) / 3
        mass += cover[k] * material.density_kg_m3 * p.width_m * p.thickness_m
    z_neutral = ES / EA
    EI_star = EI - ES**2 / EA

    L = Le[:, None, None]
    k_unit = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]], float)
    m_unit = np.array([[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22],
                       [-13, -3, -22, 4]], float)
    p_pow = np.array([0, 1, 0, 1])
    scale = L ** (p_pow[:, None] + p_pow[None, :])
    Ke = (EI_star[:, None, None] / L**3) * k_unit * scale
    Me = (mass[:, None, None] * L / 420) * m_unit * scale
    dofs = 2 * np.arange(ne)[:, None] + np.arange(4)[None, :]
    rows = np.repeat(dofs, 4, axis=1).ravel()
    cols = np.tile(dofs, (1, 4)).ravel()
    n_all = 2 * x.size
    K = sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(n_all, n_all)).tocsr()
    M = sp.coo_matrix((Me.ravel(), (rows, cols)), shape=(n_all, n_all)).tocsr()

    # coupling: per patch, e31* b_p (z_m - z_n) (theta_right - theta_left) over covered elements
    e31 = material.e31_beam_c_per_m2
    Kuv = np.zeros((n_all, len(patches)))
    caps = np.zeros(len(patches))
    for k, p in enumerate(patches):
        el = np.flatnonzero(cover[k])
        g = e31 * p.width_m * (zmid[k] - z_neutral[el])
        np.add.at(Kuv[:, k], 2 * el + 3, g)
        np.add.at(Kuv[:, k], 2 * el + 1, -g)
        caps[k] = material.eps33_beam_f_per_m * p.width_m * p.length_m / p.thickness_m

    free = np.arange(2, n_all)
    K, M, Kuv = K[free][:, free], M[free][:, free], Kuv[free]
    act = [k for k, p in enumerate(patches) if p.role == "actuator"]
    sen = [k for k, p in enumerate(patches) if p.role == "sensor"]
    structure = PiezoStructure(
        M=((M + M.T) * 0.5).tocsr(), K=((K + K.T) * 0.5).tocsr(),
        K_ua=sp.csr_matrix(Kuv[:, act]), K_us=sp.csr_matrix(Kuv[:, sen]),
        K_aa=-np.diag(caps[act]), K_ss=-np.diag(caps[sen]), K_as=np.zeros((len(act), len(sen))),
        actuators=tuple(patches[k].name for k in act), sensors=tuple(patches[k].name for k in sen),
        dof_node=np.repeat(np.arange(1, x.size + 1), 2)[2:],
        dof_label=np.tile(np.array(["UZ", "ROTY"]), x.size)[2:],
        info={"kind": "beam", "material": material.name},
    )
    return BeamModel(structure, x, patches, n_frequencies=n_frequencies,
                     damping_ratio=damping_ratio)
