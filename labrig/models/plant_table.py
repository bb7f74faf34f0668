"""Build the plant of a rig from the ``[plant]`` table of its calibration file (``source = "fem"``).

Sub-tables owned by the models part (every key optional unless stated; defaults are the lab rigs of
docs/physics.md and the PIC255 data sheet):

- ``[plant.structure]``: ``kind`` (required: "beam", "plate" or "ansys"). Beam: ``length_m``,
  ``width_m``, ``thickness_m``, ``youngs_modulus_pa``, ``density_kg_m3``, ``n_elements``. Plate:
  ``size_x_m`` (along the clamp), ``size_y_m``, ``thickness_m``, ``youngs_modulus_pa``,
  ``poisson_ratio``, ``density_kg_m3``, ``n_x``, ``n_y``, ``edges`` (table x0/x1/y0/y1 -> "clamped",
  "simply_supported", "free"). ANSYS: ``stiffness``, ``mass``, ``mapping``, ``electrodes`` (paths
  relative to the calibration file, all required).
- ``[plant.patches]``: beam ``length_m``, ``width_m``, ``thickness_m``, ``act1_x_m``, ``act2_x_m``,
  ``sensor_x_m`` (near edge of each patch from the clamp); plate ``size_x_m``, ``size_y_m``,
  ``thickness_m``, ``columns``, ``rows``.
- ``[plant.material]``: ``preset`` ("PIC255", the default, or "PZT-5A"), and any of ``d31_m_per_v``,
  ``s11e_m2_per_n``, ``s12e_m2_per_n``, ``eps33t_rel``, ``density_kg_m3`` overriding it.
- ``[plant.reduction]``: ``n_modes`` or ``band_hz = [low, high]``, ``damping_ratio`` (a number or
  one per mode), ``static_correction`` (bool).
- ``[plant.forces]``: force inputs appended after the actuators, name = position (beam: x in m from
  the clamp; plate: [x, y] in m; ANSYS: a name from the electrode file's ``[forces]``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import control

from labrig.errors import ConfigError
from labrig.models.ansys import import_ansys
from labrig.models.beam import BeamPatch, beam
from labrig.models.piezo import MATERIALS, PIC255, PiezoMaterial
from labrig.models.plate import EDGES, SUPPORTS, grid_patches, plate
from labrig.models.structure import PiezoModel

_OWN = {"structure", "patches", "material", "reduction", "forces"}
_RIG = {"source", "model", "description"}  # keys of [plant] that labrig/calibration.py owns


class _Table:
    def __init__(self, data: Any, name: str, path: Path | None, allowed: set[str]) -> None:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(path, name, "a table", data)
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(path, f"{name}.{unknown[0]}", f"one of {sorted(allowed)}", unknown[0])
        self.data, self.name, self.path = dict(data), name, path

    def number(self, key: str, default: float, *, positive: bool = True) -> float:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or (positive and not v > 0):
            raise ConfigError(self.path, f"{self.name}.{key}",
                              "a positive number" if positive else "a number", v)
        return float(v)

    def integer(self, key: str, default: int) -> int:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(self.path, f"{self.name}.{key}", "a positive integer", v)
        return v

    def file(self, key: str) -> Path:
        v = self.data.get(key)
        if not isinstance(v, str) or not v:
            raise ConfigError(self.path, f"{self.name}.{key}", "a file path", v)
        p = Path(v)
        if not p.is_absolute() and self.path is not None:
            p = self.path.parent / p
        if not p.is_file():
            raise ConfigError(self.path, f"{self.name}.{key}", "an existing file", str(p))
        return p


def _material(table: _Table) -> PiezoMaterial:
    preset = table.data.get("preset", PIC255.name)
    if preset not in MATERIALS:
        raise ConfigError(table.path, f"{table.name}.preset", f"one of {sorted(MATERIALS)}", preset)
    base = MATERIALS[preset]
    values = {
        "d31_m_per_v": table.number("d31_m_per_v", base.d31_m_per_v, positive=False),
        "s11e_m2_per_n": table.number("s11e_m2_per_n", base.s11e_m2_per_n),
        "s12e_m2_per_n": table.number("s12e_m2_per_n", base.s12e_m2_per_n, positive=False),
        "eps33t_rel": table.number("eps33t_rel", base.eps33t_rel),
        "density_kg_m3": table.number("density_kg_m3", base.density_kg_m3),
    }
    try:
        return dataclasses.replace(base, **values)
    except ValueError as exc:
        raise ConfigError(table.path, table.name, "a consistent piezo material", str(exc)) from exc


def _beam(structure: _Table, patches: _Table, material: PiezoMaterial,
          damping: Any) -> PiezoModel:
    size = {k: patches.number(k, d) for k, d in
            (("length_m", 0.050), ("width_m", 0.025), ("thickness_m", 0.5e-3))}
    pos = {k: patches.number(k, d, positive=False) for k, d in
           (("act1_x_m", 0.010), ("act2_x_m", 0.110), ("sensor_x_m", 0.010))}
    plist = (BeamPatch("act1", "actuator", pos["act1_x_m"], **size),
             BeamPatch("act2", "actuator", pos["act2_x_m"], **size),
             BeamPatch("sensor", "sensor", pos["sensor_x_m"], face="bottom", **size))
    try:
        return beam(
            length_m=structure.number("length_m", 0.250),
            width_m=structure.number("width_m", 0.028),
            thickness_m=structure.number("thickness_m", 0.55e-3),
            youngs_modulus_pa=structure.number("youngs_modulus_pa", 210e9),
            density_kg_m3=structure.number("density_kg_m3", 7850.0),
            n_elements=structure.integer("n_elements", 50),
            patches=plist, material=material, damping_ratio=damping,
        )
    except ValueError as exc:
        raise ConfigError(patches.path, patches.name, "patches that fit on the beam",
                          str(exc)) from exc


def _plate(structure: _Table, patches: _Table, material: PiezoMaterial,
           damping: Any) -> PiezoModel:
    edges = structure.data.get("edges", {"y0": "clamped"})
    if not isinstance(edges, Mapping):
        raise ConfigError(structure.path, f"{structure.name}.edges",
                          "a table such as { y0 = \"clamped\" }", edges)
    for k, v in edges.items():
        if k not in EDGES or v not in SUPPORTS:
            raise ConfigError(structure.path, f"{structure.name}.edges.{k}",
                              f"an edge among {EDGES} set to one of {SUPPORTS}", v)
    sx = structure.number("size_x_m", 0.335)
    sy = structure.number("size_y_m", 0.365)
    grid = grid_patches(sx, sy, n_x=patches.integer("columns", 5), n_y=patches.integer("rows", 5),
                        patch_x_m=patches.number("size_x_m", 0.025),
                        patch_y_m=patches.number("size_y_m", 0.050),
                        thickness_m=patches.number("thickness_m", 0.5e-3))
    try:
        return plate(
            size_x_m=sx, size_y_m=sy, thickness_m=structure.number("thickness_m", 0.5e-3),
            youngs_modulus_pa=structure.number("youngs_modulus_pa", 210e9),
            poisson_ratio=structure.number("poisson_ratio", 0.3),
            density_kg_m3=structure.number("density_kg_m3", 7850.0),
            n_x=structure.integer("n_x", 24), n_y=structure.integer("n_y", 24),
            edges=dict(edges), patches=grid, material=material, damping_ratio=damping,
        )
    except ValueError as exc:
        raise ConfigError(patches.path, patches.name, "patches that fit on the plate",
                          str(exc)) from exc


def model_from_calibration(plant_table: Mapping[str, Any],
                           calibration_path: str | Path | None = None) -> PiezoModel:
    """The FEM model described by a ``[plant]`` table (see the module docstring for the keys).

    Example:
        >>> m = model_from_calibration({"structure": {"kind": "beam", "n_elements": 20}})
        >>> m.structure.actuators
        ('act1', 'act2')
    """
    path = Path(calibration_path) if calibration_path is not None else None
    if not isinstance(plant_table, Mapping):
        raise ConfigError(path, "plant", "a table", plant_table)
    for key in plant_table:
        if key not in _OWN | _RIG:
            known = ", ".join(sorted(_OWN | _RIG))
            raise ConfigError(path, f"plant.{key}", f"one of the known keys and tables ({known})",
                              "an unknown key")
    raw = plant_table.get("structure")
    kind = raw.get("kind") if isinstance(raw, Mapping) else None
    if kind not in ("beam", "plate", "ansys"):
        raise ConfigError(path, "plant.structure.kind", "one of 'beam', 'plate', 'ansys'", kind)
    keys = {
        "beam": {"kind", "length_m", "width_m", "thickness_m", "youngs_modulus_pa",
                 "density_kg_m3", "n_elements"},
        "plate": {"kind", "size_x_m", "size_y_m", "thickness_m", "youngs_modulus_pa",
                  "poisson_ratio", "density_kg_m3", "n_x", "n_y", "edges"},
        "ansys": {"kind", "stiffness", "mass", "mapping", "electrodes"},
    }[kind]
    patch_keys = {
        "beam": {"length_m", "width_m", "thickness_m", "act1_x_m", "act2_x_m", "sensor_x_m"},
        "plate": {"size_x_m", "size_y_m", "thickness_m", "columns", "rows"},
        "ansys": set(),
    }[kind]
    structure = _Table(plant_table.get("structure"), "plant.structure", path, keys)
    patches = _Table(plant_table.get("patches"), "plant.patches", path, patch_keys)
    material = _Table(plant_table.get("material"), "plant.material", path,
                      {"preset", "d31_m_per_v", "s11e_m2_per_n", "s12e_m2_per_n", "eps33t_rel",
                       "density_kg_m3"})
    reduction = _Table(plant_table.get("reduction"), "plant.reduction", path,
                       {"n_modes", "band_hz", "damping_ratio", "static_correction"})
    damping = _damping(reduction)
    if kind == "beam":
        return _beam(structure, patches, _material(material), damping)
    if kind == "plate":
        return _plate(structure, patches, _material(material), damping)
    files = [structure.file(k) for k in ("stiffness", "mass", "mapping", "electrodes")]
    return import_ansys(*files, damping_ratio=damping)


def _damping(reduction: _Table) -> Any:
    z = reduction.data.get("damping_ratio", 0.01)
    vals = z if isinstance(z, list) else [z]
    if not vals or not all(isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < 1
                           for v in vals):
        raise ConfigError(reduction.path, "plant.reduction.damping_ratio",
                          "a number in [0, 1) or a list of them (one per mode)", z)
    return [float(v) for v in z] if isinstance(z, list) else float(z)


def plant_from_calibration(plant_table: Mapping[str, Any],
                           calibration_path: str | Path | None = None) -> control.StateSpace:
    """The simulator's plant: the reduced, named ``control.StateSpace`` of a ``[plant]`` table.

    Inputs are the actuator voltages (V) then the ``[plant.forces]`` (N); outputs the sensor
    voltages (V). ``source``, ``model`` and ``description`` belong to the rig
    (labrig/calibration.py); any other key of ``[plant]`` is an error (a misspelt table).

    Example:
        >>> sys = plant_from_calibration({"structure": {"kind": "beam", "n_elements": 20},
        ...                               "reduction": {"n_modes": 4}})
        >>> sys.input_labels, sys.output_labels, sys.nstates
        (['act1', 'act2'], ['sensor'], 8)
    """
    path = Path(calibration_path) if calibration_path is not None else None
    model = model_from_calibration(plant_table, calibration_path)
    reduction = _Table(plant_table.get("reduction"), "plant.reduction", path,
                       {"n_modes", "band_hz", "damping_ratio", "static_correction"})
    n_modes = reduction.integer("n_modes", 8 if model.structure.info.get("kind") == "beam"
                                else 20) if "band_hz" not in reduction.data else None
    band = reduction.data.get("band_hz")
    if band is not None and "n_modes" in reduction.data:
        raise ConfigError(path, "plant.reduction.band_hz", "absent when n_modes is given", band)
    if band is not None and not (isinstance(band, list) and len(band) == 2 and all(
            isinstance(b, int | float) and not isinstance(b, bool) for b in band)
            and 0 <= band[0] < band[1]):
        raise ConfigError(path, "plant.reduction.band_hz", "[low, high] in Hz, 0 <= low < high",
                          band)
    static = reduction.data.get("static_correction", True)
    if not isinstance(static, bool):
        raise ConfigError(path, "plant.reduction.static_correction", "true or false", static)
    forces = plant_table.get("forces") or {}
    if not isinstance(forces, Mapping):
        raise ConfigError(path, "plant.forces", "a table name = position", forces)
    loads = {}
    for name, where in forces.items():
        try:
            loads[name] = model.force_vector(tuple(where) if isinstance(where, list) else where)
        except (ValueError, TypeError) as exc:
            raise ConfigError(path, f"plant.forces.{name}",
                              "a position on the structure (beam: x in m; plate: [x, y] in m)",
                              where) from exc
    try:
        return model.state_space(n_modes, band_hz=tuple(band) if band else None, forces=loads,
                                 static_correction=static)
    except ValueError as exc:
        raise ConfigError(path, "plant.reduction", "settings the model can meet", str(exc)) from exc
