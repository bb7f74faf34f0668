"""Import (and export) a piezo structure as ANSYS matrices: Harwell-Boeing K and M, a ``.mapping``
file and a small TOML file naming the electrodes by their nodes.

ANSYS route: in ``/AUX2`` after a modal analysis, ``HBMAT,name_K,matrix,,ASCII,STIFF,NO,YES`` and
``HBMAT,name_M,matrix,,ASCII,MASS,NO,YES`` write the assembled, constrained matrices and the mapping
(equation, node, DOF label). Structural and electric DOFs are split by label (``VOLT`` is electric).
The VOLT equations of the nodes of one electrode are made equal (the electrode is an equipotential,
as ``CP,,VOLT`` would do); the remaining, unnamed potentials (inside solid piezo elements) are
statically condensed (Guyan 1965). The electric block follows the ANSYS sign convention K_vv = -C.

Electrode file, for example::

    [electrodes.act1]
    role = "actuator"          # or "sensor", or "ground" (potential held at 0 V)
    nodes = [1201, 1202, 1203]
    [forces.f_tip]
    node = 51
    dof = "UZ"
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from labrig.errors import ConfigError
from labrig.models.harwell_boeing import read_hb, read_mapping, write_hb, write_mapping
from labrig.models.structure import PiezoModel, PiezoStructure

ROLES = ("actuator", "sensor", "ground")


def _electrode_table(path: Path) -> tuple[dict[str, tuple[str, list[int]]], dict[str, tuple]]:
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "toml", "valid TOML", str(exc)) from exc
    table = data.get("electrodes")
    if not isinstance(table, dict) or not table:
        raise ConfigError(path, "electrodes", "a table of electrodes [electrodes.<name>]", table)
    electrodes = {}
    for name, spec in table.items():
        key = f"electrodes.{name}"
        if not isinstance(spec, dict):
            raise ConfigError(path, key, "a table with role and nodes", spec)
        role = spec.get("role")
        if role not in ROLES:
            raise ConfigError(path, f"{key}.role", f"one of {ROLES}", role)
        nodes = spec.get("nodes")
        if (not isinstance(nodes, list) or not nodes
                or not all(isinstance(n, int) and not isinstance(n, bool) for n in nodes)):
            raise ConfigError(path, f"{key}.nodes", "a non-empty list of node numbers", nodes)
        electrodes[name] = (role, nodes)
    forces = {}
    for name, spec in (data.get("forces") or {}).items():
        key = f"forces.{name}"
        if not isinstance(spec, dict) or not isinstance(spec.get("node"), int):
            raise ConfigError(path, f"{key}.node", "a node number", spec)
        dof = spec.get("dof", "UZ")
        if not isinstance(dof, str):
            raise ConfigError(path, f"{key}.dof", "a DOF label such as UZ", dof)
        forces[name] = (spec["node"], dof.upper())
    return electrodes, forces


def import_ansys(
    stiffness_path: str | Path,
    mass_path: str | Path,
    mapping_path: str | Path,
    electrodes_path: str | Path,
    **model_options: object,
) -> PiezoModel:
    """Build a :class:`PiezoModel` from ANSYS ``HBMAT`` files.

    Args:
        stiffness_path, mass_path: Harwell-Boeing files of K and M over all equations.
        mapping_path: the ``.mapping`` file (equation, node, label) of those equations.
        electrodes_path: TOML with ``[electrodes.<name>]`` (role, nodes) and optional
            ``[forces.<name>]`` (node, dof) tables.
        model_options: passed to :class:`PiezoModel` (``n_frequencies``, ``damping_ratio``).

    Returns:
        PiezoModel whose actuators and sensors are named after the electrodes (in file order) and
        whose ``named_forces`` are the ``[forces]`` entries.

    Example:
        >>> import tempfile
        >>> from labrig.models import beam
        >>> d = tempfile.mkdtemp()
        >>> files = export_ansys(beam(n_elements=20).structure, d, "beam")
        >>> m = import_ansys(*files)
        >>> m.structure.actuators
        ('act1', 'act2')
    """
    paths = [Path(p) for p in (stiffness_path, mass_path, mapping_path, electrodes_path)]
    K = read_hb(paths[0]).matrix.tocsr()
    M = read_hb(paths[1]).matrix.tocsr()
    mapping = read_mapping(paths[2])
    electrodes, forces = _electrode_table(paths[3])
    n = len(mapping)
    for p, A in ((paths[0], K), (paths[1], M)):
        if A.shape != (n, n):
            raise ConfigError(p, "size", f"a square matrix of the {n} equations of {paths[2]}",
                              A.shape)
    labels = np.array([lab for _, _, lab in mapping])
    nodes = np.array([node for _, node, _ in mapping])
    structural = np.flatnonzero(labels != "VOLT")
    volt_eq = {int(node): k for k, (_, node, lab) in enumerate(mapping) if lab == "VOLT"}

    owner: dict[int, str] = {}
    groups: dict[str, list[int]] = {}
    for name, (_role, enodes) in electrodes.items():
        eqs = []
        for node in enodes:
            if node not in volt_eq:
                raise ConfigError(paths[3], f"electrodes.{name}.nodes",
                                  f"nodes with a VOLT equation in {paths[2].name}", node)
            if node in owner:
                raise ConfigError(paths[3], f"electrodes.{name}.nodes",
                                  f"nodes not already in electrode {owner[node]!r}", node)
            owner[node] = name
            eqs.append(volt_eq[node])
        groups[name] = sorted(set(eqs))
    act = [e for e, (r, _) in electrodes.items() if r == "actuator"]
    sen = [e for e, (r, _) in electrodes.items() if r == "sensor"]
    grounded = {q for e, (r, _) in electrodes.items() if r == "ground" for q in groups[e]}
    named = {q for e in act + sen for q in groups[e]}
    internal = [q for q in volt_eq.values() if q not in named and q not in grounded]

    # T maps [u; v_act; v_sen; v_internal] to all equations (electrodes are equipotential)
    ns, na, nse, ni = structural.size, len(act), len(sen), len(internal)
    rows = list(structural) + [q for e in act + sen for q in groups[e]] + internal
    cols = list(range(ns))
    for k, e in enumerate(act + sen):
        cols += [ns + k] * len(groups[e])
    cols += list(range(ns + na + nse, ns + na + nse + ni))
    T = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, ns + na + nse + ni))
    Kr = (T.T @ K @ T).tocsr()
    Mr = (T.T @ M @ T).tocsr()
    if abs(Mr[ns:, :]).sum() > 1e-12 * max(abs(Mr).sum(), 1e-300):
        raise ConfigError(paths[1], "VOLT", "no mass on electric (VOLT) equations", None)
    x = np.arange(ns + na + nse)
    if ni:
        ii = np.arange(ns + na + nse, ns + na + nse + ni)
        Kxi = Kr[x][:, ii].tocsc()
        lu = spla.splu(Kr[ii][:, ii].tocsc())
        Kr = (Kr[x][:, x] - sp.csr_matrix(Kxi @ lu.solve(Kxi.T.toarray()))).tocsr()
    else:
        Kr = Kr[x][:, x].tocsr()
    u, a, s = np.arange(ns), np.arange(ns, ns + na), np.arange(ns + na, ns + na + nse)
    Kvv = Kr[ns:, ns:].toarray()
    for k, e in enumerate(act + sen):
        if not Kvv[k, k] < 0:
            raise ConfigError(paths[0], f"VOLT.{e}",
                              "a negative dielectric diagonal (ANSYS convention K_vv = -C)",
                              float(Kvv[k, k]))
    structure = PiezoStructure(
        M=Mr[u][:, u].tocsr(), K=Kr[u][:, u].tocsr(), K_ua=Kr[u][:, a].tocsr(),
        K_us=Kr[u][:, s].tocsr(), K_aa=Kvv[:na, :na], K_ss=Kvv[na:, na:], K_as=Kvv[:na, na:],
        actuators=tuple(act), sensors=tuple(sen), dof_node=nodes[structural],
        dof_label=labels[structural], info={"kind": "ansys", "source": str(paths[0])},
    )
    where = {(int(nd), str(lab)): k for k, (nd, lab) in enumerate(zip(
        structure.dof_node, structure.dof_label, strict=True))}
    loads = {}
    for name, (node, dof) in forces.items():
        if (node, dof) not in where:
            raise ConfigError(paths[3], f"forces.{name}", "a (node, dof) with an equation",
                              (node, dof))
        vec = np.zeros(ns)
        vec[where[node, dof]] = 1.0
        loads[name] = vec
    return PiezoModel(structure, forces=loads, **model_options)  # type: ignore[arg-type]


def export_ansys(
    structure: PiezoStructure,
    directory: str | Path,
    name: str,
    *,
    forces: dict[str, tuple[int, str]] | None = None,
) -> tuple[Path, Path, Path, Path]:
    """Write a structure as ANSYS ``HBMAT`` would: ``<name>_K.matrix``, ``<name>_M.matrix`` (RSA,
    ``D`` exponents), ``<name>.mapping`` and ``<name>_electrodes.toml``.

    Returns:
        The four paths, in the argument order of :func:`import_ansys`.
    """
    directory = Path(directory)
    K, M, dofs = structure.full_matrices()
    paths = (directory / f"{name}_K.matrix", directory / f"{name}_M.matrix",
             directory / f"{name}.mapping", directory / f"{name}_electrodes.toml")
    write_hb(paths[0], K, symmetric=True, title=f"{name} stiffness", key="STIFF")
    write_hb(paths[1], M, symmetric=True, title=f"{name} mass", key="MASS")
    write_mapping(paths[2], dofs)
    volt_nodes = [node for node, lab in dofs if lab == "VOLT"]
    lines = []
    names = list(structure.actuators) + list(structure.sensors)
    for k, e in enumerate(names):
        role = "actuator" if k < len(structure.actuators) else "sensor"
        lines += [f"[electrodes.{e}]", f'role = "{role}"', f"nodes = [{volt_nodes[k]}]", ""]
    for f, (node, dof) in (forces or {}).items():
        lines += [f"[forces.{f}]", f"node = {node}", f'dof = "{dof}"', ""]
    paths[3].write_text("\n".join(lines))
    return paths
