"""newest_run finds the latest completed run of an experiment; CalibrationOnly records a study."""

from __future__ import annotations

from labrig.calibration import find_calibration, load_calibration
from labrig.experiment import CalibrationOnly, Experiment
from labrig.store import newest_run, open_run


def test_newest_completed_run_of_an_experiment(tmp_path):
    cal = load_calibration(find_calibration("beam"))
    paths = []
    for name in ("study", "study", "other"):
        with Experiment(name, rig=CalibrationOnly(cal.name, str(cal.path), cal.text, []),
                        out=tmp_path, live="off") as run:
            run.metric("x", 1.0, "V")
        paths.append(run.path)
    try:
        with Experiment("study", rig=CalibrationOnly(cal.name, str(cal.path), cal.text, []),
                        out=tmp_path, live="off"):
            raise RuntimeError("this run fails")
    except RuntimeError:
        pass
    (tmp_path / "not-a-run.h5").write_bytes(b"no HDF5 here")
    assert newest_run(tmp_path, "study") == paths[1]
    assert newest_run(tmp_path, "other") == paths[2]
    assert newest_run(tmp_path, "missing") is None
    assert newest_run(tmp_path / "no-such-folder", "study") is None
    with open_run(paths[1]) as back:
        assert back.metadata["calibration"] == cal.text
