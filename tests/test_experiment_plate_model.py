"""plate-model end to end (--quick): FEM, ANSYS Harwell-Boeing round trip, reduction, modes vs lab,
mode shapes in the Rerun recording; everything read back from the run's files."""

from __future__ import annotations

import numpy as np
from rerun.chunk import RrdReader

from labrig.commands.run import run_experiment
from labrig.store import iter_run_files, open_run

LAB_HZ = (3.589, 10.533, 22.293, 31.01)


def test_plate_model_quick_run(tmp_path, capsys):
    assert run_experiment("plate-model", ["--quick", "--out", str(tmp_path),
                                          "--live", "save"]) == 0
    out = capsys.readouterr().out
    assert "largest error of the first four modes" in out
    (path,) = list(iter_run_files(tmp_path))
    folder = path.parent
    with open_run(path) as run:
        assert run.status == "completed"
        assert run.experiment == "plate-model"
        assert run.metadata["rig"] == "plate"
        assert "[plant.structure]" in run.metadata["calibration"]
        res = run.results
        table = res.arrays["mode_table"]
        assert res.array_attrs["mode_table"]["columns"] == [
            "mode", "fem_hz", "lab_hz", "error_percent", "damping_ratio"]
        fem, lab, err = table[:, 1], table[:, 2], table[:, 3]
        np.testing.assert_allclose(lab[:4], LAB_HZ)
        assert np.all(np.isnan(lab[4:]))
        np.testing.assert_allclose(err[:4], 100 * (fem[:4] - lab[:4]) / lab[:4])
        assert np.all(np.abs(err[:4]) < 3.0)
        assert np.all(np.diff(fem) > 0)
        np.testing.assert_allclose(table[:, 4], 0.01, rtol=1e-6)   # calibration: 1 % damping
        m = res.metrics
        assert m["max_error_first4"].value == np.max(np.abs(err[:4]))
        assert m["roundtrip_frequency_rel_diff"].value < 1e-9
        assert m["roundtrip_frf_rel_diff"].value < 1e-9
        # balanced truncation: the computed error never exceeds the Glover bound
        assert 0 < m["balanced_error_hinf"].value <= m["balanced_error_bound"].value
        modal = res.models["plate_modal"]
        balanced = res.models["plate_balanced"]
        assert modal.input_labels == [f"act{k:02d}" for k in range(1, 26)]
        assert modal.output_labels == [f"sen{k:02d}" for k in range(1, 26)]
        assert balanced.nstates == int(m["balanced_order"].value) < modal.nstates
        # the modal model's poles are the table's frequencies
        poles = np.linalg.eigvals(modal.A)
        f_model = np.sort(np.abs(poles[poles.imag > 0]) / (2 * np.pi))
        np.testing.assert_allclose(f_model[:len(fem)], fem, rtol=1e-9)
        assert {e.kind for e in run.events} >= {"fem_built", "ansys_roundtrip", "mode_shapes"}
    for name in ("plate_K.matrix", "plate_M.matrix", "plate.mapping", "plate_electrodes.toml"):
        assert (folder / "ansys" / name).stat().st_size > 0
    for name in ("frequencies.png", "mode_shapes.png", "reduction.png"):
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meshes = set()
    for chunk in RrdReader(str(folder / "run.rrd")).stream():
        if chunk.entity_path.startswith("/plate/modes/mode_"):
            names = chunk.to_record_batch().schema.names
            if any(c.endswith("vertex_positions") for c in names):
                meshes.add(chunk.entity_path)
    assert meshes == {f"/plate/modes/mode_{k}" for k in range(1, 7)}
