"""IdData: construction checks, detrend, decimation, prefilters, split, and reading run files."""

import control
import h5py
import numpy as np
import pytest
from scipy import signal

from labrig.ident import IdData
from labrig.ident.validation import compare
from labrig.store import RunWriter, open_run


def test_shapes_names_units_and_errors():
    d = IdData(np.zeros((50, 2)), np.zeros(50), 1e-3, ["act1", "act2"], ["sensor"],
               units={"sensor": "mV"})
    assert (d.n_samples, d.n_inputs, d.n_outputs) == (50, 2, 1)
    assert d.units == {"act1": "V", "act2": "V", "sensor": "mV"}
    assert d.time_s[-1] == pytest.approx(0.049)
    with pytest.raises(ValueError, match="same number of samples"):
        IdData(np.zeros(5), np.zeros(6), 1.0)
    with pytest.raises(ValueError, match="input_names must name 2"):
        IdData(np.zeros((5, 2)), np.zeros(5), 1.0, ["a"])
    with pytest.raises(ValueError, match="dt"):
        IdData(np.zeros(5), np.zeros(5), 0.0)
    with pytest.raises(ValueError, match="NaN"):
        IdData(np.array([0.0, np.nan]), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="units names an unknown channel"):
        IdData(np.zeros(5), np.zeros(5), 1.0, units={"x": "V"})


def test_detrend_split_segment_select():
    t = np.arange(1000) * 1e-3
    u = np.stack([3.0 + 2.0 * t, np.sin(40 * t)], axis=1)
    d = IdData(u, 1.0 + 0.5 * t, 1e-3, ["a", "b"], ["y"])
    lin = d.detrend("linear")
    np.testing.assert_allclose(lin.u[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(lin.y, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.detrend().u.mean(axis=0), 0.0, atol=1e-12)
    est, val = d.split(0.7)
    assert est.n_samples == 700 and val.n_samples == 300
    np.testing.assert_array_equal(val.u, d.u[700:])
    assert d.segment(0.25, 0.5).n_samples == 250
    sel = d.select(inputs=["b"])
    assert sel.input_names == ("b",) and sel.units == {"b": "V", "y": "V"}
    with pytest.raises(ValueError, match="unknown channels"):
        d.select(inputs=["c"])
    with pytest.raises(ValueError, match="fraction"):
        d.split(1.0)


def test_decimate_removes_aliases_and_keeps_the_band():
    fs = 1000.0
    t = np.arange(8000) / fs
    low, high = np.sin(2 * np.pi * 20 * t), np.sin(2 * np.pi * 180 * t)
    d = IdData(low + high, 2.0 * low, 1 / fs)
    dec = d.decimate(4)  # new Nyquist 125 Hz: 180 Hz would alias to 70 Hz
    assert dec.dt == pytest.approx(4e-3) and dec.n_samples == 2000
    f, p = signal.periodogram(dec.u[200:-200, 0], fs=250.0)
    assert p[np.argmin(np.abs(f - 70))] < 1e-4 * p[np.argmin(np.abs(f - 20))]
    np.testing.assert_allclose(dec.u[200:-200, 0], low[::4][200:-200], atol=0.02)
    np.testing.assert_allclose(dec.y[200:-200, 0], 2 * low[::4][200:-200], atol=0.02)


def _write_run(path, u, y, fs):
    with RunWriter(path, {"experiment": "ident-test", "run_id": "r1"}) as w:
        w.open_stream("actuators", ["act1", "act2"], ["V", "V"], fs)
        w.open_stream("sensors", ["sensor"], ["V"], fs)
        for k in range(0, u.shape[0], 700):
            w.write_block("actuators", u[k: k + 700])
            w.write_block("sensors", y[k: k + 700])


def test_from_run_reads_a_real_run_file(tmp_path):
    rng = np.random.default_rng(0)
    u, y = rng.normal(size=(5000, 2)), rng.normal(size=(5000, 1))
    path = tmp_path / "run.h5"
    _write_run(path, u, y, 5000.0)
    with open_run(path) as run:
        d = IdData.from_run(run)
        assert d.input_names == ("act1", "act2") and d.output_names == ("sensor",)
        assert d.dt == pytest.approx(2e-4)
        np.testing.assert_array_equal(d.u, u)
        np.testing.assert_array_equal(d.y, y)
        one = IdData.from_run(run, input_columns=["act2"])
        np.testing.assert_array_equal(one.u[:, 0], u[:, 1])
        with pytest.raises(ValueError, match="no stream 'missing'"):
            IdData.from_run(run, input_stream="missing")
        with pytest.raises(ValueError, match="unknown channels"):
            IdData.from_run(run, output_columns=["nope"])


def test_from_run_reads_a_plain_hdf5_file(tmp_path):
    path = tmp_path / "plain.h5"
    with h5py.File(path, "w") as f:
        for name, chans, width in (("actuators", ["act1"], 1), ("sensors", ["s1", "s2"], 2)):
            ds = f.create_dataset(f"streams/{name}/data", data=np.arange(30.0).reshape(-1, 1)
                                  * np.ones(width))
            ds.attrs["channels"] = np.array(chans, dtype=h5py.string_dtype())
            ds.attrs["units"] = np.array(["V"] * width, dtype=h5py.string_dtype())
            ds.attrs["sample_rate_hz"] = 100.0
        f["streams/sensors/data"].attrs["units"] = np.array(["V", "mV"], dtype=h5py.string_dtype())
    with h5py.File(path, "r") as f:
        d = IdData.from_run(f)
        assert d.output_names == ("s1", "s2") and d.units["s2"] == "mV" and d.dt == 0.01
        with pytest.raises(ValueError, match="no dataset /streams/other/data"):
            IdData.from_run(f, output_stream="other")


def test_prefilter_moves_a_known_output_filter_onto_the_inputs():
    # y = G F u with a known first-order high-pass F after the plant G: the inputs filtered by F
    # relate to y through G alone (python-control simulates the reference)
    dt = 1e-3
    G = control.ss([[0.95, 0.2], [-0.2, 0.95]], [[1.0, 0.5], [0.0, 1.0]], [[1.0, 0.3]],
                   [[0.1, 0.0]], dt)
    F = control.tf([0.99, -0.99], [1.0, -0.98], dt)
    u = np.random.default_rng(4).normal(size=(3000, 2))
    y = control.forced_response(control.series(G, control.ss(F)), U=u.T).outputs.reshape(-1)
    data = IdData(u, y, dt).prefilter([0.99, -0.99], [1.0, -0.98], outputs=False)
    assert compare(G, data, x0="zero").fit_percent[0] > 100 - 1e-9
    both = IdData(u, y, dt).prefilter([0.99, -0.99], [1.0, -0.98])
    np.testing.assert_allclose(both.y[:, 0], signal.lfilter([0.99, -0.99], [1.0, -0.98], y))
    with pytest.raises(ValueError, match="unit circle"):
        IdData(u, y, dt).prefilter([1.0], [1.0, -1.0])
    with pytest.raises(ValueError, match="denominator"):
        IdData(u, y, dt).prefilter([1.0], [0.0, 1.0])
