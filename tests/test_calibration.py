"""Calibration files: the shipped ones load, and every bad file gives a ConfigError naming the file,
the key and what was expected (hypothesis generates the bad files)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
from _rigfiles import dump_toml, shipped, write_calibration
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labrig.calibration import find_calibration, list_calibrations, load_calibration
from labrig.errors import ConfigError


def test_the_shipped_calibrations_load_with_their_channel_maps() -> None:
    beam = load_calibration(find_calibration("beam"))
    assert tuple(beam.actuators) == ("act1", "act2") and tuple(beam.sensors) == ("sensor",)
    assert beam.actuators["act1"].gain_v_per_v == 20.0
    assert beam.actuators["act1"].limits_v == (-50.0, 150.0)
    assert beam.sensors["sensor"].front_end.corner_hz == pytest.approx(
        1 / (2 * math.pi * 1e7 * 3.87e-8))
    assert beam.plant.source in ("placeholder", "fem", "file") and beam.daq.backend == "sim"
    plate = load_calibration(find_calibration("plate"))
    assert list(plate.actuators) == [f"act{i:02d}" for i in range(1, 26)]
    assert list(plate.sensors) == [f"sen{i:02d}" for i in range(1, 26)]
    channels = [plate.sensors[f"sen{i:02d}"].daq_channel for i in (1, 13, 25)]
    assert channels == ["ai0", "ai12", "ai24"]
    assert plate.sensors["sen13"].volts_per_unit == pytest.approx(-3.87e-8 / 1.5e-7)
    for cal in (beam, plate):  # a placeholder plant says so in the file
        assert cal.plant.source != "placeholder" or "THIS IS A PLACEHOLDER" in cal.text
    assert {"beam", "plate"} <= set(list_calibrations())


def test_an_error_reads_file_table_key_expectation_and_value(tmp_path: Path) -> None:
    data = shipped("beam")
    data["actuators"]["act1"]["gain_v_per_v"] = -20
    path = write_calibration(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_calibration(path)
    assert str(err.value) == (f"{path}: [actuators.act1] gain_v_per_v must be a positive number, "
                              "got -20")


def test_plant_sub_tables_pass_through_untouched_and_fem_keys_are_free(tmp_path: Path) -> None:
    data = shipped("beam")
    data["plant"]["source"] = "placeholder"
    data["plant"]["structure"] = {"kind": "beam", "anything": [1, 2], "nested": {"x": 1}}
    cal = load_calibration(write_calibration(tmp_path, data))
    assert cal.plant.table["structure"] == {"kind": "beam", "anything": [1, 2], "nested": {"x": 1}}
    data["plant"]["n_modes"] = 6
    with pytest.raises(ConfigError, match=r"\[plant\] n_modes"):
        load_calibration(write_calibration(tmp_path, data))
    data["plant"]["source"] = "fem"
    assert load_calibration(write_calibration(tmp_path, data)).plant.table["n_modes"] == 6


def test_file_references_resolve_next_to_the_calibration(tmp_path: Path) -> None:
    cal = load_calibration(write_calibration(tmp_path, shipped("beam")))
    assert cal.resolve("m.h5") == str(tmp_path / "m.h5")
    assert cal.resolve("sub/r.h5:/results/models/beam14") == \
        f"{tmp_path / 'sub' / 'r.h5'}:/results/models/beam14"


def test_rig_names_are_found_in_labrig_calibrations_first(tmp_path: Path, monkeypatch) -> None:
    data = shipped("beam")
    data["rig"]["description"] = "the lab's own copy"
    write_calibration(tmp_path, data, "beam")
    monkeypatch.setenv("LABRIG_CALIBRATIONS", str(tmp_path))
    assert load_calibration(find_calibration("beam")).description == "the lab's own copy"
    with pytest.raises(ConfigError, match="known: beam, plate"):
        find_calibration("bream")
    with pytest.raises(ConfigError, match="existing calibration file"):
        find_calibration(tmp_path / "missing.toml")


# -- hypothesis: bad files ----------------------------------------------------------------------
# The loader's own tables, with the plant table strict too: under source = "fem" the [plant] keys
# belong to labrig.models, which validates them when the plant is built
# (tests/test_models_calibration.py).
BASE = shipped("beam")
BASE["plant"]["source"] = "placeholder"

REQUIRED = [
    ("rig",), ("rig", "name"), ("rig", "sample_rate_hz"), ("rig", "max_patch_voltage_v"),
    ("daq",), ("daq", "backend"), ("amplifier", "backend"), ("actuators",),
    ("actuators", "act1", "daq_channel"), ("actuators", "act1", "daq_range_v"),
    ("actuators", "act2", "gain_v_per_v"), ("actuators", "act2", "limits_v"), ("sensors",),
    ("sensors", "sensor", "daq_channel"), ("sensors", "sensor", "front_end"),
    ("sensors", "sensor", "patch_capacitance_f"), ("sensors", "sensor", "input_impedance_ohm"),
    ("plant",), ("plant", "source"),
]
POSITIVE = [
    ("rig", "sample_rate_hz"), ("rig", "max_patch_voltage_v"),
    ("actuators", "act1", "gain_v_per_v"),
    ("sensors", "sensor", "patch_capacitance_f"), ("sensors", "sensor", "input_impedance_ohm"),
    ("sensors", "sensor", "gain_v_per_v"), ("sensors", "sensor", "sensitivity_v_per_unit"),
    ("amplifier", "sim", "bandwidth_hz"), ("amplifier", "sim", "slew_rate_v_per_s"),
]
STRINGS = [("rig", "name"), ("daq", "backend"), ("amplifier", "backend"),
           ("actuators", "act1", "daq_channel"), ("sensors", "sensor", "unit"),
           ("sensors", "sensor", "front_end"), ("plant", "source")]
PAIRS = [("actuators", "act1", "daq_range_v"), ("actuators", "act2", "limits_v"),
         ("sensors", "sensor", "daq_range_v")]
STRICT_TABLES = [(), ("rig",), ("daq",), ("amplifier",), ("daq", "sim"), ("amplifier", "sim"),
                 ("actuators", "act1"), ("sensors", "sensor"), ("plant",)]

not_a_number = st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=3),
                         st.dictionaries(st.sampled_from(["a", "b"]), st.integers(), max_size=1))
bad_positive = st.one_of(st.sampled_from([0, 0.0, -1, -2.5e3, math.nan, math.inf, -math.inf]),
                         st.floats(max_value=0.0, allow_nan=False))
not_a_string = st.one_of(st.integers(), st.floats(allow_nan=False), st.booleans(),
                         st.lists(st.text(max_size=2), max_size=2), st.just(""), st.just("   "))


def _set(data: dict, path: tuple[str, ...], value: object) -> None:
    for part in path[:-1]:
        data = data.setdefault(part, {})
    data[path[-1]] = value


def _delete(data: dict, path: tuple[str, ...]) -> None:
    for part in path[:-1]:
        data = data[part]
    del data[path[-1]]


@st.composite
def bad_calibrations(draw) -> tuple[dict | str, str]:
    """A broken beam calibration (parsed data, or raw text) and the key the error must name."""
    data = copy.deepcopy(BASE)
    family = draw(st.sampled_from(["missing", "type", "positive", "string", "pair", "unknown",
                                   "choice", "duplicate", "syntax", "integer", "limits"]))
    if family == "missing":
        path = draw(st.sampled_from(REQUIRED))
        _delete(data, path)
    elif family == "type":
        path = draw(st.sampled_from(POSITIVE))
        _set(data, path, draw(not_a_number))
    elif family == "positive":
        path = draw(st.sampled_from(POSITIVE))
        _set(data, path, draw(bad_positive))
    elif family == "string":
        path = draw(st.sampled_from(STRINGS))
        _set(data, path, draw(not_a_string))
    elif family == "pair":
        path = draw(st.sampled_from(PAIRS))
        lo = draw(st.floats(-100, 100))
        _set(data, path, draw(st.sampled_from([[lo, lo - 1.0], [lo], [lo, lo, lo], "[-1, 1]",
                                               [lo, math.nan], [True, 2.0]])))
    elif family == "unknown":
        table = draw(st.sampled_from(STRICT_TABLES))
        key = draw(st.sampled_from(["gain", "sample_rate", "limit_v", "typo_key", "offset_v"]))
        path = (*table, key)
        _set(data, path, draw(st.one_of(st.integers(), st.text(max_size=3))))
    elif family == "choice":
        path = draw(st.sampled_from([("sensors", "sensor", "front_end"), ("plant", "source")]))
        _set(data, path, draw(st.sampled_from(["current", "magic", "Voltage", "fem2", "file "])))
    elif family == "duplicate":
        path = ("actuators", "act2", "daq_channel")
        _set(data, path, "ao0")
    elif family == "integer":
        path = draw(st.sampled_from([("daq", "sim", "seed"), ("daq", "sim", "resolution_bits")]))
        bad = [-1, True, 1.5, "16"] + ([7, 99] if path[-1] == "resolution_bits" else [])
        _set(data, path, draw(st.sampled_from(bad)))
    elif family == "limits":
        path = ("actuators", "act1", "limits_v")
        _set(data, path, draw(st.sampled_from([[10.0, 150.0], [-50.0, -1.0], [-50.0, 151.0],
                                               [-400.0, 100.0]])))
    else:
        text = dump_toml(data) + draw(st.sampled_from(["= 1\n", "[rig\n", "x = \n", 'a = "\n',
                                                       "[rig]\nname = 'again'\n"]))
        return text, "toml"
    return data, ".".join(path)


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=bad_calibrations())
def test_every_bad_file_gives_a_config_error_naming_file_and_key(case, tmp_path: Path) -> None:
    data, key = case
    path = tmp_path / "bad.toml"
    path.write_text(data if isinstance(data, str) else dump_toml(data))
    with pytest.raises(ConfigError) as err:
        load_calibration(path)
    assert err.value.path == str(path)
    assert err.value.key == key or (key == "sensors.sensor.front_end"
                                    and err.value.key.startswith("sensors.sensor."))
    assert str(path) in str(err.value)
    assert key.rpartition(".")[2] in str(err.value)


def _leaves(data: dict, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in data.items():
        out.extend(_leaves(v, (*prefix, k)) if isinstance(v, dict) else [(*prefix, k)])
    return out


any_value = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(),
                      st.text(max_size=6), st.lists(st.floats(allow_nan=False), max_size=3),
                      st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=st.sampled_from(_leaves(BASE)), value=any_value)
def test_any_value_anywhere_loads_or_gives_a_config_error(path, value, tmp_path: Path) -> None:
    data = copy.deepcopy(BASE)
    if value is None:
        _delete(data, path)
    else:
        _set(data, path, value)
    file = tmp_path / "any.toml"
    file.write_text(dump_toml(data))
    try:
        cal = load_calibration(file)
    except ConfigError as exc:
        assert exc.path == str(file) and str(file) in str(exc)
    else:
        assert cal.name and cal.actuators and cal.sensors
