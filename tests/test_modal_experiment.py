"""``labrig run plate-modal`` end to end on the simulated plate: real rig simulator, real run file
read back, real Rerun recording read back.

The reference is the simulator's own plant as the readings see it (``rig.measured_plant``): the
modes the test must find whatever plant the simulator runs (nominal FEM or a perturbed truth).
"""

from __future__ import annotations

import control
import numpy as np
import pytest
from rerun.chunk import RrdReader

from labrig.commands.run import run_experiment
from labrig.modal import compare_modes, modal_from_statespace, read_frf, read_modal_result
from labrig.rig import Rig
from labrig.store import open_run

# a short test: 1 s periods (1 Hz lines), 6 periods per block, 4 dropped: 150 s of rig time
SHORT = ["--period", "1", "--periods", "6", "--transient", "4", "--orders", "12", "--seed", "3"]


@pytest.fixture(scope="module")
def truth():
    with Rig.open("plate", backend="sim") as rig:
        return modal_from_statespace(rig.measured_plant), rig.measured_plant


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    assert run_experiment("plate-modal", [*SHORT, "--out", str(out), "--live", "save"]) == 0
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return folder


@pytest.mark.slow
def test_plate_modal_finds_the_simulators_modes(short_run, truth):
    modes_true, _ = truth
    modes = read_modal_result(short_run / "run.h5")
    assert modes.sensors == tuple(f"sen{k:02d}" for k in range(1, 26))
    assert modes.actuators == tuple(f"act{k:02d}" for k in range(1, 26))
    c = compare_modes(modes, modes_true)
    # 4 s of settling leave the transients of the 3.6 and 10.4 Hz modes (time constants 4.4 and
    # 1.5 s) in the records of this short test (the default test settles 20 s); every mode from
    # 22 Hz to the 113 Hz pair is found
    wanted = np.flatnonzero((modes_true.frequencies_hz > 15) & (modes_true.frequencies_hz < 115))
    assert set(wanted) <= set(c.pairs[:, 1].tolist())
    sel = np.isin(c.pairs[:, 1], wanted)
    assert np.max(np.abs(c.frequency_error_percent[sel])) < 0.05
    assert np.max(np.abs(c.damping_error_percent[sel])) < 5.0
    assert np.min(c.paired_mac[sel]) > 0.99


@pytest.mark.slow
def test_plate_modal_run_file_holds_records_frf_and_figures(short_run, truth):
    _, plant = truth
    with open_run(short_run / "run.h5") as run:
        assert run.status == "completed"
        params = run.metadata["parameters"]
        assert params["blocks"] == 25 and params["sample_rate_hz"] == 500.0
        streams = run.streams
        n = 25 * 6 * 500
        assert streams["sensors"].n_samples == n and streams["actuators"].n_samples == n
        assert run.headline[0] == "modes_identified"
        arrays = run.results.arrays
        assert {"fem_modes_modes", "modal_vs_fem", "stabilisation"} <= set(arrays)
        assert arrays["stabilisation"].shape[1] == 4
    frf = read_frf(short_run / "run.h5")
    assert frf.values.shape == (25, 25, frf.n_frequencies) and frf.method == "periodic"
    # the FRF is the plant's (ZOH-sampled) response up to the noise, and the stored variance
    # is the error's: sum |G - G0|^2 / sum var = 1 (0.98 with this seed)
    exact = control.frequency_response(control.c2d(plant, 1 / 500.0),
                                       2 * np.pi * frf.frequencies_hz).complex
    band = frf.frequencies_hz > 15          # above the modes whose transients remain
    err = np.abs(frf.values - exact)[:, :, band]
    assert float(np.median(err)) < 1e-3 * float(np.max(np.abs(exact)))
    assert 0.7 < float(np.sum(err**2) / np.sum(frf.variance[:, :, band])) < 1.5
    for name in ("stabilisation.png", "mac.png", "frf.png"):
        assert (short_run / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


@pytest.mark.slow
def test_plate_modal_logs_mode_shapes_to_rerun(short_run):
    modes = read_modal_result(short_run / "run.h5")
    meshes = {}
    for chunk in RrdReader(str(short_run / "run.rrd")).stream():
        path = chunk.entity_path
        if path.startswith(("/plate/modal/mode_", "/plate/fem_modes/mode_")):
            batch = chunk.to_record_batch()
            col = [c for c in batch.schema.names if c.endswith("vertex_positions")][0]
            meshes[path] = np.array(batch.column(col)[0].as_py())
    identified = sorted(p for p in meshes if p.startswith("/plate/modal/"))
    assert len(identified) == modes.n_modes
    assert any(p.startswith("/plate/fem_modes/") for p in meshes)
    pos = meshes["/plate/modal/mode_1"]
    assert pos.shape == (25, 3)
    # the surface passes through the sensor grid, height = real part of the shape
    assert np.max(np.abs(pos[:, 2])) == pytest.approx(0.1 * np.ptp(pos[:, 1]), rel=1e-5)


def test_plate_modal_rejects_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run_experiment("plate-modal", ["--band", "1", "300", "--out", str(tmp_path)])
    assert "Nyquist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_experiment("plate-modal", ["--periods", "2", "--transient", "1",
                                       "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir()), "no run file for a refused test"
