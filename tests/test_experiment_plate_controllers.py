"""plate-controllers end to end (--quick): four structured laws, the full-order bound, the linear
table and the closed-loop runs on the simulated plate rig, read back from the run file."""

from __future__ import annotations

import control
import numpy as np

from labrig.commands.run import run_experiment
from labrig.store import iter_run_files, open_run

LAWS = ("decentralized_uniform", "decentralized_relaxed", "distributed_uniform",
        "distributed_relaxed")
# measured (simulated rig: 6 modes, noise, quantisation) against the prediction of the rig's own
# linear model through the sampled loop with its latency and the measured noise floor:
# percentage points of RMS reduction
RIG_TOLERANCE_POINTS = 6.0
# smallest distance of the sampled return difference I - G K to singularity (1 / ||S||_inf)
MIN_MODULUS_MARGIN = 0.3


def test_plate_controllers_quick_run(tmp_path, capsys):
    assert run_experiment("plate-controllers", ["--quick", "--out", str(tmp_path),
                                                "--live", "save"]) == 0
    out = capsys.readouterr().out
    assert "full-order bound" in out
    (path,) = list(iter_run_files(tmp_path))
    with open_run(path) as run:
        assert run.status == "completed"
        assert 'source = "fem"' in run.metadata["calibration"]       # FEM, not the placeholder
        res = run.results
        table, attrs = res.arrays["law_table"], res.array_attrs["law_table"]
        rows = list(attrs["rows"])
        cols = list(attrs["columns"])
        assert rows == ["open_loop", *LAWS]
        col = {c: table[:, cols.index(c)] for c in cols}
        m = res.metrics
        g_open, g_ref = m["gamma_open_loop"].value, m["gamma_full_order"].value
        tol = m["gamma_full_order_tolerance"].value
        assert np.isfinite(g_ref) and 0 < g_ref < g_open and 0 <= tol < 1e-3
        # the bound's own controller, verified on the sampled plant, is not below it
        assert m["gamma_full_order_controller"].value >= g_ref * (1 - tol)
        for i, law in enumerate(LAWS, 1):
            gamma = col["gamma"][i]
            assert gamma == m[f"gamma_{law}"].value
            assert g_ref * (1 - tol) <= gamma < g_open, law         # between bound and open loop
            assert law in res.controllers
            K = res.controllers[law]
            assert K.input_labels == [f"sen{k:02d}" for k in range(1, 26)]
            assert K.output_labels == [f"act{k:02d}" for k in range(1, 26)]
        # a relaxed law starts from its uniform optimum, so it is never worse
        assert col["gamma"][2] <= col["gamma"][1] * (1 + 1e-9)
        assert col["gamma"][4] <= col["gamma"][3] * (1 + 1e-9)
        np.testing.assert_array_equal(col["n_params"], [0, 2, 50, 3, 75])
        # designed on the sampled loop: stable there with the design model and with the rig's
        # own model (its spillover modes), with a margin; every law ran on the rig
        assert np.all(col["sampled_spectral_radius"] < 1.0)
        assert np.all(col["sampled_spectral_radius_rig_model"] < 1.0)
        assert np.all(col["modulus_margin"][1:] > MIN_MODULUS_MARGIN)
        assert np.all(col["modulus_margin_rig_model"][1:] > MIN_MODULUS_MARGIN)
        np.testing.assert_allclose(col["gamma_over_bound"], col["gamma"] / g_ref)
        # the controller the loop ran is the Tustin discretisation of the saved continuous law
        for law in LAWS:
            Kc, Kz = res.controllers[law], res.controllers[f"{law}_sampled"]
            ref = control.c2d(Kc, Kz.dt, "tustin")
            for w in (0.3, 30.0, 0.9 * np.pi / Kz.dt):
                z = np.exp(1j * w * Kz.dt)
                np.testing.assert_allclose(Kz(z), ref(z), rtol=1e-8, atol=1e-10)
        # damping of the first mode rises with every law; shifts are zero for the open loop
        damping = res.arrays["damping_ratio"]
        np.testing.assert_allclose(damping[0], 0.01, rtol=1e-6)
        assert np.all(damping[1:, 0] > damping[0, 0])
        assert np.all(res.arrays["frequency_shift"][0] == 0)
        # voltages within the rig's swing; nothing clamped on the rig
        assert np.all(col["peak_command_v"][1:] < 50.0)
        for law in LAWS:
            assert m[f"rig_clamped_samples_{law}"].value == 0
            measured = m[f"rig_rms_reduction_measured_{law}"].value
            predicted = m[f"rig_rms_reduction_rig_model_{law}"].value
            assert measured > 10.0, law                              # the loop really damps
            assert abs(measured - predicted) < RIG_TOLERANCE_POINTS, (law, measured, predicted)
        assert {e.kind for e in run.events} >= {"synthesis", "rig_run", "full_order_reference",
                                               "controller_on"}
        assert len([s for s in run.streams if s.startswith("sensors")]) == 6   # quiet + 5 runs
    folder = path.parent
    for name in ("bode_centre.png", "impulse.png", "damping.png", "rig.png"):
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
