"""plant_from_calibration: the [plant] table of a calibration file to a named plant."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from labrig.errors import ConfigError
from labrig.models import beam, export_ansys, model_from_calibration, plant_from_calibration

BEAM_TOML = """
[plant]
source = "fem"
[plant.structure]
kind = "beam"
n_elements = 30
[plant.patches]
act2_x_m = 0.120
[plant.material]
preset = "PIC255"
[plant.reduction]
n_modes = 5
damping_ratio = [0.01, 0.008, 0.006, 0.005, 0.005]
[plant.forces]
f_tip = 0.25
"""


def test_beam_table_gives_the_named_plant(tmp_path):
    path = tmp_path / "beam.toml"
    path.write_text(BEAM_TOML)
    table = tomllib.loads(BEAM_TOML)["plant"]
    sys = plant_from_calibration(table, path)
    assert sys.input_labels == ["act1", "act2", "f_tip"]
    assert sys.output_labels == ["sensor"]
    assert sys.nstates == 10
    _, zeta, _ = sys.damp()
    assert sorted(set(np.round(zeta, 9))) == [0.005, 0.006, 0.008, 0.01]
    m = model_from_calibration(table, path)
    assert m.patches[1].x_start_m == 0.120
    assert m.structure.info["material"] == "PIC255"
    # static correction is on by default: DC gain equals the full FEM's
    full = beam(n_elements=30, patches=m.patches, material=m_material(m)).state_space(
        40, static_correction=True)
    np.testing.assert_allclose(sys.dcgain()[0, :2], full.dcgain()[0, :2], rtol=1e-8,
                               atol=1e-9 * abs(full.dcgain()[0, 0]))


def m_material(model):
    from labrig.models import PIC255

    assert model.structure.info["material"] == PIC255.name
    return PIC255


def test_plate_table_with_band_and_edges(tmp_path):
    table = {"structure": {"kind": "plate", "n_x": 8, "n_y": 8, "edges": {"y0": "clamped"}},
             "reduction": {"band_hz": [0, 40]}, "forces": {"f_corner": [0.335, 0.365]}}
    sys = plant_from_calibration(table, tmp_path / "plate.toml")
    assert sys.input_labels[:2] == ["act01", "act02"] and sys.input_labels[-1] == "f_corner"
    assert sys.output_labels[-1] == "sen25"
    wn = np.abs(sys.poles()) / (2 * np.pi)
    assert wn.max() <= 40 and sys.nstates == 10  # five modes below 40 Hz


def test_ansys_table_reads_files_relative_to_the_calibration(tmp_path):
    files = export_ansys(beam(n_elements=10).structure, tmp_path, "beam")
    table = {"structure": {"kind": "ansys", "stiffness": files[0].name, "mass": files[1].name,
                           "mapping": files[2].name, "electrodes": files[3].name},
             "reduction": {"n_modes": 3}}
    sys = plant_from_calibration(table, tmp_path / "rig.toml")
    assert sys.input_labels == ["act1", "act2"] and sys.nstates == 6


@pytest.mark.parametrize(
    ("table", "key", "expected"),
    [
        ({"structure": {}}, "[plant.structure] kind", "one of 'beam'"),
        ({"structure": {"kind": "beam"}, "patches": {"length_m": -0.05}},
         "[plant.patches] length_m", "a positive number, got -0.05"),
        ({"structure": {"kind": "beam", "lenght_m": 0.3}}, "[plant.structure] lenght_m", "one of"),
        ({"structure": {"kind": "beam"}, "material": {"preset": "PZT-9"}},
         "[plant.material] preset", "one of"),
        ({"structure": {"kind": "beam"}, "reduction": {"damping_ratio": 1.5}},
         "[plant.reduction] damping_ratio", "[0, 1)"),
        ({"structure": {"kind": "beam"}, "reduction": {"band_hz": [50, 10]}},
         "[plant.reduction] band_hz", "low < high"),
        ({"structure": {"kind": "plate", "edges": {"y0": "glued"}}},
         "[plant.structure.edges] y0", "clamped"),
        ({"structure": {"kind": "beam"}, "forces": {"f": 0.9}}, "[plant.forces] f", "position"),
        ({"structure": {"kind": "ansys", "stiffness": "missing.matrix"}},
         "[plant.structure] stiffness", "an existing file"),
        ({"structure": {"kind": "beam"}, "patches": {"act2_x_m": 0.24}}, "[plant] patches", "fit"),
        ({"structure": {"kind": "beam"}, "reductions": {"n_modes": 4}}, "[plant] reductions",
         "known keys"),
    ],
)
def test_bad_tables_name_file_and_key(tmp_path, table, key, expected):
    path = tmp_path / "rig.toml"
    with pytest.raises(ConfigError) as info:
        plant_from_calibration(table, path)
    text = str(info.value)
    assert text.startswith(str(path)) and key in text and expected in text


@pytest.mark.parametrize(("rig", "first_hz"), [("beam", [9.960, 52.43]), ("plate", [3.637, 10.44])])
def test_shipped_calibrations_build_plants_the_rig_can_use(rig, first_hz):
    from pathlib import Path

    from labrig.calibration import load_calibration

    path = Path(__file__).resolve().parents[1] / "calibrations" / f"{rig}.toml"
    cal = load_calibration(path)
    sys = plant_from_calibration(cal.plant.table, cal.path)
    assert sys.input_labels == list(cal.actuators)
    assert sys.output_labels == list(cal.sensors)
    wn = np.sort(np.abs(sys.poles()))[::2] / (2 * np.pi)
    np.testing.assert_allclose(wn[:2], first_hz, rtol=1e-3)
