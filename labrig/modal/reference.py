"""The nominal FEM's modes for a calibration: the reference a modal test is compared with.

Reads the calibration's ``[plant.structure]``, ``[plant.patches]``, ``[plant.material]`` and
``[plant.reduction]`` tables (and nothing else: a simulator's perturbed truth is never read),
builds the FEM with :func:`labrig.models.model_from_calibration` and returns its reduced model's
exact modes over the rig's sensors and actuators (:func:`labrig.modal.modal_from_statespace`).

Example:
    >>> from labrig.calibration import find_calibration
    >>> model, modes = nominal_fem_modes(find_calibration("beam"))
    >>> modes.sensors, modes.actuators, round(float(modes.frequencies_hz[0]), 1)
    (('sensor',), ('act1', 'act2'), 10.0)
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from typing import Any

from labrig.errors import ConfigError
from labrig.modal.result import ModalResult, modal_from_statespace

__all__ = ["NOMINAL_TABLES", "nominal_fem_modes"]

#: The ``[plant]`` sub-tables that describe the nominal FEM.
NOMINAL_TABLES = ("structure", "patches", "material", "reduction")


def nominal_fem_modes(calibration_path: str | os.PathLike, *,
                      sensors: Sequence[str] | None = None,
                      actuators: Sequence[str] | None = None) -> tuple[Any, ModalResult]:
    """``(FEM model, its modes)`` of a calibration's nominal FEM (module docstring).

    Parameters
    ----------
    calibration_path : str or os.PathLike
        The calibration file (``labrig.calibration.find_calibration("plate")``).
    sensors, actuators : sequence of str, optional
        Channels (and their order) of the modes; default the model's.

    Returns
    -------
    (labrig.models.PiezoModel, ModalResult)
        The model (a ``PlateModel`` for a plate: its mesh and patches draw the shapes) and the
        modes of its ``[plant.reduction]`` state space (``n_modes``, ``damping_ratio``).

    Raises
    ------
    ConfigError
        When the calibration has no ``[plant.structure]`` FEM table, or names channels the FEM
        does not have.
    """
    from labrig.models import model_from_calibration

    with open(calibration_path, "rb") as f:
        table = tomllib.load(f).get("plant", {})
    if not isinstance(table.get("structure"), dict):
        raise ConfigError(calibration_path, "plant.structure", "a FEM table (kind = \"beam\" or "
                          "\"plate\") for the nominal model", table.get("structure", "missing"))
    nominal = {k: v for k, v in table.items() if k in NOMINAL_TABLES}
    model = model_from_calibration(nominal, calibration_path)
    reduction = nominal.get("reduction") or {}
    sys = model.state_space(int(reduction.get("n_modes", 20)),
                            damping_ratio=reduction.get("damping_ratio", 0.01),
                            static_correction=bool(reduction.get("static_correction", True)))
    modes = modal_from_statespace(sys)
    sen = list(sensors) if sensors is not None else list(modes.sensors)
    act = list(actuators) if actuators is not None else list(modes.actuators)
    missing = [s for s in sen if s not in modes.sensors] + [a for a in act
                                                            if a not in modes.actuators]
    if missing:
        raise ConfigError(calibration_path, "plant.patches", f"patches named like the rig's "
                          f"channels {sen + act}", f"a FEM without {missing}")
    rows = [modes.sensors.index(s) for s in sen]
    cols = [modes.actuators.index(a) for a in act]
    return model, ModalResult(modes.frequencies_hz, modes.damping_ratios, modes.shapes[rows],
                              sen, modes.participation[cols], act, "nominal FEM (state space)")
