"""Model files (labrig.modelfile): round trips of named state-space models through real HDF5 files,
references into run-file groups, and clear errors for broken files."""

from __future__ import annotations

from pathlib import Path

import control
import h5py
import numpy as np
import pytest

from labrig.errors import ConfigError
from labrig.modelfile import load_statespace, save_statespace, split_reference


def _model(dt: float = 0.0) -> control.StateSpace:
    sys = control.rss(4, 2, 3) if not dt else control.drss(4, 2, 3)
    return control.ss(sys.A, sys.B, sys.C, sys.D, dt, inputs=["act1", "act2", "force"],
                      outputs=["sensor", "tip"])


@pytest.mark.parametrize("dt", [0.0, 2e-4])
def test_round_trip_keeps_matrices_sample_time_and_names(tmp_path: Path, dt: float) -> None:
    sys = _model(dt)
    path = tmp_path / "m.h5"
    save_statespace(path, sys, "/results/models/beam4", source="test", order=4,
                    states=["q1", "q2", "q3", "q4"])
    back = load_statespace(f"{path}:/results/models/beam4")
    for name in "ABCD":
        np.testing.assert_array_equal(getattr(back, name), getattr(sys, name))
    assert back.dt == dt and back.input_labels == sys.input_labels
    assert back.output_labels == ["sensor", "tip"]
    with h5py.File(path, "r") as f:
        g = f["/results/models/beam4"]
        assert g.attrs["source"] == "test" and g.attrs["order"] == 4
        assert [s.decode() if isinstance(s, bytes) else s for s in g.attrs["states"]] == \
            ["q1", "q2", "q3", "q4"]


def test_saving_again_replaces_the_model_and_keeps_other_groups(tmp_path: Path) -> None:
    path = tmp_path / "m.h5"
    save_statespace(path, _model(), "/a")
    save_statespace(path, _model(), "/b")
    small = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["u"], outputs=["y"])
    save_statespace(path, small, "/a")
    assert load_statespace(f"{path}:/a").nstates == 1
    assert load_statespace(f"{path}:/b").nstates == 4
    save_statespace(path, small)
    assert load_statespace(path).input_labels == ["u"]


def test_references_split_at_the_last_colon_before_a_group() -> None:
    assert split_reference("runs/x.h5:/results/models/m") == (Path("runs/x.h5"),
                                                               "/results/models/m")
    assert split_reference("model.h5") == (Path("model.h5"), "/")
    assert split_reference("C:/data/model.h5") == (Path("C:/data/model.h5"), "/")


def test_broken_files_give_config_errors_naming_file_and_place(tmp_path: Path) -> None:
    path = tmp_path / "bad.h5"
    with pytest.raises(ConfigError, match="existing HDF5 model file"):
        load_statespace(path)
    path.write_text("not hdf5")
    with pytest.raises(ConfigError, match="an HDF5 file"):
        load_statespace(path)
    path.unlink()
    save_statespace(path, _model(), "/m")
    with pytest.raises(ConfigError, match="'/nope'"):
        load_statespace(f"{path}:/nope")
    with h5py.File(path, "a") as f:
        del f["/m/C"]
    with pytest.raises(ConfigError, match=r"/m/C must be a dataset") as err:
        load_statespace(f"{path}:/m")
    assert str(path) in str(err.value)
    save_statespace(path, _model(), "/s")
    with h5py.File(path, "a") as f:
        del f["/s/B"]
        f["/s"].create_dataset("B", data=np.ones((3, 3)))
    with pytest.raises(ConfigError, match="consistent shapes"):
        load_statespace(f"{path}:/s")
    save_statespace(path, _model(), "/n")
    with h5py.File(path, "a") as f:
        f["/n"].attrs["output_names"] = np.array(["only_one"], dtype=h5py.string_dtype())
    with pytest.raises(ConfigError, match="2 names"):
        load_statespace(f"{path}:/n")


def test_an_unspecified_sample_time_is_refused(tmp_path: Path) -> None:
    sys = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    with pytest.raises(ValueError, match="unspecified sample time"):
        save_statespace(tmp_path / "m.h5", sys)
    with pytest.raises(TypeError, match="control.StateSpace"):
        save_statespace(tmp_path / "m.h5", control.tf([1], [1, 1]))
