"""Physics-based plant models: piezo beam and plate FEM, ANSYS Harwell-Boeing import and export,
reduction to named state-space models, gramians and modal controllability.

Quick start::

    from labrig import models
    b = models.beam()                      # the lab beam, 2 actuators + 1 collocated sensor
    b.frequencies_hz[:3]                   # 9.96, 52.4, 126 Hz with the three patches
    sys = b.state_space(8, forces={"f_tip": 0.25}, static_correction=True)
    p = models.plate()                     # 5 x 5 actuators on top, 25 sensors below
    psys = p.state_space(20)               # inputs act01..act25, outputs sen01..sen25

Example:
    >>> from labrig.models import beam
    >>> beam(patches=()).frequencies_hz[:2].round(2).tolist()
    [7.35, 46.08]
"""

from __future__ import annotations

from labrig.models.ansys import export_ansys, import_ansys
from labrig.models.beam import DEFAULT_BEAM_PATCHES, BeamModel, BeamPatch, beam
from labrig.models.gramians import (
    ModalGramians,
    balanced_realization,
    gramians,
    group_inputs,
    hankel_singular_values,
    modal_gramians,
)
from labrig.models.harwell_boeing import (
    FortranFormat,
    HBMatrix,
    read_hb,
    read_mapping,
    write_hb,
    write_mapping,
)
from labrig.models.mesh_view import log_plate_modes
from labrig.models.piezo import MATERIALS, PIC255, PZT5A, PiezoMaterial
from labrig.models.plant_table import model_from_calibration, plant_from_calibration
from labrig.models.plate import PlateModel, PlatePatch, grid_patches, plate
from labrig.models.reduction import (
    Condensed,
    condense_sensors,
    lowest_modes,
    modal_state_space,
    modes_in_band,
)
from labrig.models.structure import (
    PiezoModel,
    PiezoStructure,
    join_electrodes,
    merge_breakpoints,
)

__all__ = [
    "DEFAULT_BEAM_PATCHES", "MATERIALS", "PIC255", "PZT5A", "BeamModel", "BeamPatch", "Condensed",
    "FortranFormat", "HBMatrix", "ModalGramians", "PiezoMaterial", "PiezoModel", "PiezoStructure",
    "PlateModel", "PlatePatch", "balanced_realization", "beam", "condense_sensors", "export_ansys",
    "gramians", "grid_patches", "group_inputs", "hankel_singular_values", "import_ansys",
    "join_electrodes", "log_plate_modes", "lowest_modes", "merge_breakpoints", "modal_gramians",
    "modal_state_space", "model_from_calibration", "modes_in_band", "plant_from_calibration",
    "plate", "read_hb", "read_mapping", "write_hb", "write_mapping",
]
