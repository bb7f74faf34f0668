"""User-facing errors name the file, the key and what was expected."""

from labrig.errors import ConfigError, LabrigError


def test_config_error_names_file_table_key_expectation_and_value():
    key = "amplifier.act1.gain_v_per_v"
    err = ConfigError("calibrations/beam.toml", key, "a positive number", -20)
    assert str(err) == (
        "calibrations/beam.toml: [amplifier.act1] gain_v_per_v must be a positive number, got -20"
    )
    assert isinstance(err, LabrigError) and isinstance(err, ValueError)
    assert (err.path, err.key, err.got) == ("calibrations/beam.toml", key, -20)


def test_config_error_top_level_key_without_value():
    assert str(ConfigError("rig.toml", "name", "a string")) == "rig.toml: name must be a string"
