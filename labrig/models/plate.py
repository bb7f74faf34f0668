"""Kirchhoff plate elements (Bogner-Fox-Schmit) with bonded piezo patches on both faces.

The Bogner-Fox-Schmit rectangle (Bogner, Fox and Schmit 1965, "The generation of interelement-
compatible stiffness and mass matrices by the use of interpolation formulas") has the DOFs ``w, w_x,
w_y, w_xy`` at its four corners and bicubic Hermite shape functions; it is conforming, so its
frequencies converge from above. Element matrices are tensor products of 1-D Hermite integrals,
computed for all elements at once. Where patches cover an element, the section is a laminate
(classical lamination theory, free in-plane strain: ``D* = D - B A^-1 B``). Each patch couples to
its potential through the moment per volt ``m* = e31p (z_m I - B A^-1) [1, 1, 0]`` acting on the
curvatures ``(w_xx, w_yy, 2 w_xy)`` over its area, and has the blocked capacitance
``eps33p A_p / h_p`` (Preumont 2011, "Vibration Control of Active Structures", sec. 4.9).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.polynomial import polynomial as P

from labrig.models.piezo import PIC255, PiezoMaterial
from labrig.models.structure import PiezoModel, PiezoStructure, merge_breakpoints

EDGES = ("x0", "x1", "y0", "y1")
"""Edge names: x0 is the edge x = 0, x1 the edge x = size_x_m, y0 and y1 likewise."""

SUPPORTS = ("clamped", "simply_supported", "free")

# Hermite cubics on [0, 1] (value left, slope left, value right, slope right), ascending
# coefficients
_HERMITE = [np.array(c, float)
            for c in ([1, 0, -3, 2], [0, 1, -2, 1], [0, 0, 3, -2], [0, 0, -1, 1])]
_SLOPE_POWER = np.array([0, 1, 0, 1])


def _unit_integral(m: int, n: int) -> np.ndarray:
    out = np.empty((4, 4))
    for i, a in enumerate(_HERMITE):
        for j, b in enumerate(_HERMITE):
            prod = P.polymul(P.polyder(a, m) if m else a, P.polyder(b, n) if n else b)
            out[i, j] = P.polyval(1.0, P.polyint(prod))
    return out


_I = {(m, n): _unit_integral(m, n) for m, n in ((0, 0), (1, 1), (2, 2), (2, 0), (0, 2))}
_G = {m: np.array([P.polyval(1.0, P.polyint(P.polyder(h, m) if m else h)) for h in _HERMITE])
      for m in (0, 2)}


def _scaled(m: int, n: int, L: np.ndarray) -> np.ndarray:
    """int_0^L N_i^(m) N_j^(n) dx for each length in L: (ne, 4, 4)."""
    power = _SLOPE_POWER[:, None] + _SLOPE_POWER[None, :] + 1 - m - n
    return _I[(m, n)] * L[:, None, None] ** power


def _scaled_vec(m: int, L: np.ndarray) -> np.ndarray:
    return _G[m] * L[:, None] ** (_SLOPE_POWER + 1 - m)


def _kron(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-element tensor product: (ne,4,4) x (ne,4,4) -> (ne,16,16), index (ix*4+iy)."""
    ne = a.shape[0]
    return np.einsum("eij,ekl->eikjl", a, b).reshape(ne, 16, 16)


def _kron_vec(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ei,ek->eik", a, b).reshape(a.shape[0], 16)


def _q_isotropic(E: float, nu: float) -> np.ndarray:
    f = E / (1 - nu**2)
    return f * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]])


@dataclass(frozen=True)
class PlatePatch:
    """A rectangular piezo patch on one face of the plate.

    Attributes:
        name: electrode name; role: "actuator" or "sensor"; face: "top" or "bottom".
        x_center_m, y_center_m: centre (m); size_x_m, size_y_m, thickness_m: size (m).

    Example:
        >>> PlatePatch("act01", "actuator", 0.05, 0.05).size_y_m
        0.05
    """

    name: str
    role: str
    x_center_m: float
    y_center_m: float
    size_x_m: float = 0.025
    size_y_m: float = 0.050
    thickness_m: float = 0.5e-3
    face: str = "top"

    def __post_init__(self) -> None:
        if self.role not in ("actuator", "sensor"):
            raise ValueError(f"PlatePatch.role must be 'actuator' or 'sensor', got {self.role!r}")
        if self.face not in ("top", "bottom"):
            raise ValueError(f"PlatePatch.face must be 'top' or 'bottom', got {self.face!r}")
        for key in ("size_x_m", "size_y_m", "thickness_m"):
            if not getattr(self, key) > 0:
                raise ValueError(f"PlatePatch.{key} must be positive, got {getattr(self, key)!r}")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in m."""
        hx, hy = self.size_x_m / 2, self.size_y_m / 2
        return (self.x_center_m - hx, self.x_center_m + hx,
                self.y_center_m - hy, self.y_center_m + hy)


def grid_patches(
    size_x_m: float, size_y_m: float, *, n_x: int = 5, n_y: int = 5, patch_x_m: float = 0.025,
    patch_y_m: float = 0.050, thickness_m: float = 0.5e-3,
) -> tuple[PlatePatch, ...]:
    """A regular grid of collocated pairs: actuators ``act01``.. on top, sensors ``sen01``.. below.

    Patch centres are the centres of an n_x by n_y partition of the plate; numbering goes row by
    row, a row being a line of constant y, starting at y = 0 (the clamp in the default plate), x
    increasing within a row: number = row * n_x + column + 1.

    Example:
        >>> [p.name for p in grid_patches(0.33, 0.36, n_x=2, n_y=1)]
        ['act01', 'act02', 'sen01', 'sen02']
    """
    act, sen = [], []
    for row in range(n_y):
        for col in range(n_x):
            k = row * n_x + col + 1
            xc, yc = (col + 0.5) * size_x_m / n_x, (row + 0.5) * size_y_m / n_y
            act.append(PlatePatch(f"act{k:02d}", "actuator", xc, yc, patch_x_m, patch_y_m,
                                  thickness_m, "top"))
            sen.append(PlatePatch(f"sen{k:02d}", "sensor", xc, yc, patch_x_m, patch_y_m,
                                  thickness_m, "bottom"))
    return tuple(act + sen)


def _lines(size: float, n: int, cuts: Sequence[float]) -> np.ndarray:
    edges = merge_breakpoints(np.unique(np.concatenate([[0.0, size], np.asarray(cuts, float)])),
                         1e-3 * size)
    target = size / n
    pieces = [np.linspace(a, b, max(1, int(np.ceil((b - a) / target - 1e-9))) + 1)[:-1]
              for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return np.append(np.concatenate(pieces), size)


class PlateModel(PiezoModel):
    """A piezo plate; built by :func:`plate`.

    Attributes:
        x_lines_m (nx+1,), y_lines_m (ny+1,): the mesh lines; patches; edges (support per edge);
        free_dofs: indices of the unconstrained DOFs among the 4 per node (node = j*(nx+1) + i).
    """

    def __init__(self, structure: PiezoStructure, x_lines_m: np.ndarray, y_lines_m: np.ndarray,
                 patches: tuple[PlatePatch, ...], edges: dict[str, str], free_dofs: np.ndarray,
                 **kwargs: object) -> None:
        super().__init__(structure, **kwargs)  # type: ignore[arg-type]
        self.x_lines_m = x_lines_m
        self.y_lines_m = y_lines_m
        self.patches = patches
        self.edges = edges
        self.free_dofs = free_dofs

    @property
    def node_xy_m(self) -> np.ndarray:
        """Node coordinates (n_nodes, 2), node = j * (nx + 1) + i."""
        X, Y = np.meshgrid(self.x_lines_m, self.y_lines_m)
        return np.column_stack([X.ravel(), Y.ravel()])

    def deflection(self, u: np.ndarray) -> np.ndarray:
        """Nodal deflections w, (n_nodes,) or (n_nodes, r), of DOF vectors (n,) or (n, r)."""
        n_nodes = self.x_lines_m.size * self.y_lines_m.size
        full = np.zeros((4 * n_nodes,) + np.shape(u)[1:])
        full[self.free_dofs] = u
        return full[0::4]

    def force_vector(self, where: object) -> np.ndarray:
        """Load vector (n,) of a unit transverse force (N) at ``where`` = (x, y) in m, or a name of
        ``named_forces``; inside an element the force is shared by the Hermite shape functions."""
        if isinstance(where, str):
            return super().force_vector(where)
        x, y = (float(v) for v in where)  # type: ignore[union-attr]
        xs, ys = self.x_lines_m, self.y_lines_m
        if not (0 <= x <= xs[-1] and 0 <= y <= ys[-1]):
            raise ValueError(f"force position ({x}, {y}) m lies outside the plate")
        i = min(int(np.searchsorted(xs, x, side="right")) - 1, xs.size - 2)
        j = min(int(np.searchsorted(ys, y, side="right")) - 1, ys.size - 2)
        a, b = xs[i + 1] - xs[i], ys[j + 1] - ys[j]
        sx = np.array([P.polyval((x - xs[i]) / a, h) for h in _HERMITE]) * a ** _SLOPE_POWER
        sy = np.array([P.polyval((y - ys[j]) / b, h) for h in _HERMITE]) * b ** _SLOPE_POWER
        n_nodes = xs.size * ys.size
        full = np.zeros(4 * n_nodes)
        nx1 = xs.size
        for ix in range(4):
            for iy in range(4):
                node = (j + iy // 2) * nx1 + i + ix // 2
                full[4 * node + ix % 2 + 2 * (iy % 2)] += sx[ix] * sy[iy]
        pos = np.full(4 * n_nodes, -1)
        pos[self.free_dofs] = np.arange(self.free_dofs.size)
        vec = np.zeros(self.free_dofs.size)
        keep = pos >= 0
        vec[pos[keep]] = full[keep]
        return vec


def plate(
    *,
    size_x_m: float = 0.335,
    size_y_m: float = 0.365,
    thickness_m: float = 0.5e-3,
    youngs_modulus_pa: float = 210e9,
    poisson_ratio: float = 0.30,
    density_kg_m3: float = 7850.0,
    edges: Mapping[str, str] | None = None,
    patches: Sequence[PlatePatch] | None = None,
    material: PiezoMaterial = PIC255,
    n_x: int = 24,
    n_y: int = 24,
    n_frequencies: int = 10,
    damping_ratio: float | Sequence[float] = 0.01,
) -> PlateModel:
    """The FEM of a rectangular steel plate with piezo patches, supports chosen per edge.

    Defaults: the lab plate as modelled here, 0.335 m along the clamp (x) by 0.365 m from the clamp
    (edge y0) to the free edge, 0.5 mm steel (E = 210 GPa, nu = 0.3, rho = 7850 kg/m3), free on the
    other three edges, with ``grid_patches``: 25 PIC255 actuators of the beam's size, 25 x 50 x
    0.5 mm with the long side from the clamp to the free edge, on top, and 25 collocated sensors
    below. Its first four modes, 3.637, 10.44, 22.48, 31.40 Hz (mesh 24 x 24), are within 1.4 % of
    the lab's 3.589, 10.533, 22.293, 31.01 Hz; the fit is not unique (f scales as h / L^2).

    Args:
        edges: support of each edge, keys "x0", "x1", "y0", "y1", values "clamped",
            "simply_supported" or "free" (missing keys are free; default {"y0": "clamped"}).
        patches: the patches (``()`` for the bare plate).
        n_x, n_y: elements along x and y (at least; patch edges add mesh lines).
        damping_ratio: default modal damping of ``state_space`` (1 % per mode).

    Returns:
        PlateModel (inputs act01..act25 [, forces], outputs sen01..sen25 for the default patches).

    Example:
        >>> m = plate(patches=(), n_x=6, n_y=6)
        >>> m.structure.n_dof
        168
    """
    edges = {"y0": "clamped"} if edges is None else dict(edges)
    for key, val in edges.items():
        if key not in EDGES:
            raise ValueError(f"plate: edges keys must be among {EDGES}, got {key!r}")
        if val not in SUPPORTS:
            raise ValueError(f"plate: edges[{key!r}] must be one of {SUPPORTS}, got {val!r}")
    for key, val in (("size_x_m", size_x_m), ("size_y_m", size_y_m), ("thickness_m", thickness_m),
                     ("youngs_modulus_pa", youngs_modulus_pa), ("density_kg_m3", density_kg_m3)):
        if not val > 0:
            raise ValueError(f"plate: {key} must be positive, got {val!r}")
    if not -1 < poisson_ratio < 0.5:
        raise ValueError(f"plate: poisson_ratio must lie in (-1, 0.5), got {poisson_ratio!r}")
    if n_x < 1 or n_y < 1:
        raise ValueError(f"plate: n_x and n_y must be >= 1, got {n_x!r}, {n_y!r}")
    patches = grid_patches(size_x_m, size_y_m) if patches is None else tuple(patches)
    names = [p.name for p in patches]
    if len(set(names)) != len(names):
        raise ValueError(f"plate: patch names must be unique, got {names}")
    for k, p in enumerate(patches):
        x0, x1, y0, y1 = p.bounds
        for q in patches[:k]:
            a0, a1, b0, b1 = q.bounds
            if q.face == p.face and x0 < a1 - 1e-12 and a0 < x1 - 1e-12 and (
                    y0 < b1 - 1e-12 and b0 < y1 - 1e-12):
                raise ValueError(f"plate: patches {q.name!r} and {p.name!r} overlap on the "
                                 f"{p.face} face")
        if x0 < -1e-12 or y0 < -1e-12 or x1 > size_x_m + 1e-12 or y1 > size_y_m + 1e-12:
            raise ValueError(f"plate: patch {p.name!r} lies partly outside the plate")

    xs = _lines(size_x_m, n_x, [b for p in patches for b in p.bounds[:2]])
    ys = _lines(size_y_m, n_y, [b for p in patches for b in p.bounds[2:]])
    nex, ney = xs.size - 1, ys.size - 1
    ei, ej = np.meshgrid(np.arange(nex), np.arange(ney))
    ei, ej = ei.ravel(), ej.ravel()
    a, b = np.diff(xs)[ei], np.diff(ys)[ej]
    xc, yc = xs[ei] + a / 2, ys[ej] + b / 2
    ne = ei.size

    # laminate per element (classical lamination theory about the plate mid-plane)
    h = thickness_m
    Qs = _q_isotropic(youngs_modulus_pa, poisson_ratio)
    Qp = _q_isotropic(material.youngs_modulus_pa, material.poisson_ratio)
    A = np.broadcast_to(Qs * h, (ne, 3, 3)).copy()
    B = np.zeros((ne, 3, 3))
    D = np.broadcast_to(Qs * h**3 / 12, (ne, 3, 3)).copy()
    rho_h = np.full(ne, density_kg_m3 * h)
    cover = np.zeros((len(patches), ne), dtype=bool)
    zmid = np.zeros(len(patches))
    for k, p in enumerate(patches):
        x0, x1, y0, y1 = p.bounds
        cover[k] = (xc > x0) & (xc < x1) & (yc > y0) & (yc < y1)
        z1, z2 = (h / 2, h / 2 + p.thickness_m) if p.face == "top" else (
            -h / 2 - p.thickness_m, -h / 2)
        zmid[k] = (z1 + z2) / 2
        c = cover[k][:, None, None]
        A += c * Qp * (z2 - z1)
        B += c * Qp * (z2**2 - z1**2) / 2
        D += c * Qp * (z2**3 - z1**3) / 3
        rho_h += cover[k] * material.density_kg_m3 * p.thickness_m
    BAinv = B @ np.linalg.inv(A)
    Dstar = D - BAinv @ B

    Ex = {mn: _scaled(*mn, a) for mn in _I}
    Ey = {mn: _scaled(*mn, b) for mn in _I}
    d = Dstar[:, :, :, None, None]  # (ne, 3, 3, 1, 1) against (ne, 16, 16) element matrices
    Ke = (d[:, 0, 0] * _kron(Ex[2, 2], Ey[0, 0]) + d[:, 1, 1] * _kron(Ex[0, 0], Ey[2, 2])
          + d[:, 0, 1] * (_kron(Ex[2, 0], Ey[0, 2]) + _kron(Ex[0, 2], Ey[2, 0]))
          + 4 * d[:, 2, 2] * _kron(Ex[1, 1], Ey[1, 1]))
    Me = rho_h[:, None, None] * _kron(Ex[0, 0], Ey[0, 0])

    nx1 = xs.size
    ix = np.arange(4)
    node = ((ej[:, None, None] + (ix // 2)[None, None, :]) * nx1
            + ei[:, None, None] + (ix // 2)[None, :, None])
    kind = (ix % 2)[:, None] + 2 * (ix % 2)[None, :]
    dofs = (4 * node + kind[None]).reshape(ne, 16)
    n_all = 4 * nx1 * ys.size
    rows = np.repeat(dofs, 16, axis=1).ravel()
    cols = np.tile(dofs, (1, 16)).ravel()
    K = sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(n_all, n_all)).tocsr()
    M = sp.coo_matrix((Me.ravel(), (rows, cols)), shape=(n_all, n_all)).tocsr()

    # piezo coupling: moment per volt m* = e31p (z_m [1,1,0]) - B A^-1 e31p [1,1,0]
    e31 = material.e31_plate_c_per_m2
    gx = {m: _scaled_vec(m, a) for m in (0, 2)}
    gy = {m: _scaled_vec(m, b) for m in (0, 2)}
    wxx, wyy = _kron_vec(gx[2], gy[0]), _kron_vec(gx[0], gy[2])
    ones = np.array([1.0, 1.0, 0.0])
    Kuv = np.zeros((n_all, len(patches)))
    caps = np.zeros(len(patches))
    for k, p in enumerate(patches):
        el = np.flatnonzero(cover[k])
        mstar = e31 * (zmid[k] * ones[None, :] - BAinv[el] @ ones)
        vals = mstar[:, 0:1] * wxx[el] + mstar[:, 1:2] * wyy[el]
        np.add.at(Kuv[:, k], dofs[el].ravel(), vals.ravel())
        caps[k] = material.eps33_plate_f_per_m * p.size_x_m * p.size_y_m / p.thickness_m

    fixed = _constrained(xs, ys, edges)
    free = np.setdiff1d(np.arange(n_all), fixed)
    K, M, Kuv = K[free][:, free], M[free][:, free], Kuv[free]
    act = [k for k, p in enumerate(patches) if p.role == "actuator"]
    sen = [k for k, p in enumerate(patches) if p.role == "sensor"]
    labels = np.array(["UZ", "ROTY", "ROTX", "WXY"])
    structure = PiezoStructure(
        M=((M + M.T) * 0.5).tocsr(), K=((K + K.T) * 0.5).tocsr(),
        K_ua=sp.csr_matrix(Kuv[:, act]), K_us=sp.csr_matrix(Kuv[:, sen]),
        K_aa=-np.diag(caps[act]), K_ss=-np.diag(caps[sen]), K_as=np.zeros((len(act), len(sen))),
        actuators=tuple(patches[k].name for k in act), sensors=tuple(patches[k].name for k in sen),
        dof_node=(np.arange(n_all) // 4 + 1)[free], dof_label=np.tile(labels, n_all // 4)[free],
        info={"kind": "plate", "material": material.name},
    )
    return PlateModel(structure, xs, ys, patches, {k: edges.get(k, "free") for k in EDGES}, free,
                      n_frequencies=n_frequencies, damping_ratio=damping_ratio)


def _constrained(xs: np.ndarray, ys: np.ndarray, edges: Mapping[str, str]) -> np.ndarray:
    """DOFs fixed by the supports. Clamped: w, w_x, w_y, w_xy; simply supported along x = const:
    w and the tangential slope w_y (along y = const: w and w_x)."""
    nx1, ny1 = xs.size, ys.size
    jj, ii = np.meshgrid(np.arange(ny1), np.arange(nx1), indexing="ij")
    node = (jj * nx1 + ii).ravel()
    ii, jj = ii.ravel(), jj.ravel()
    on = {"x0": ii == 0, "x1": ii == nx1 - 1, "y0": jj == 0, "y1": jj == ny1 - 1}
    fixed = []
    for edge, support in edges.items():
        nodes = node[on[edge]]
        if support == "clamped":
            kinds = [0, 1, 2, 3]
        elif support == "simply_supported":
            kinds = [0, 2] if edge.startswith("x") else [0, 1]
        else:
            kinds = []
        fixed += [4 * nodes + k for k in kinds]
    return np.unique(np.concatenate(fixed)) if fixed else np.zeros(0, int)
