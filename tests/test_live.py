"""The Rerun sink: recordings read back with ``rerun.chunk.RrdReader`` hold exactly what was
acquired; the spectrum and RMS views agree with independent computations; serve mode runs a real
server and web viewer bound to 127.0.0.1."""

from __future__ import annotations

import os
import socket
import sys
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader
from rerun.components import AggregationPolicy
from scipy import signal

from labrig.live import (
    ExperimentView,
    RerunSink,
    amplitude_spectrum,
    display_envelope,
    make_live_sink,
    spectrum_x,
)
from labrig.store import open_run


def read_rrd(path: Path) -> dict[str, dict[str, list]]:
    """Per entity path: the ``time`` column (ns) and every component column, rows in order."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            column = batch.column(name)
            if name == "time":
                column = column.cast(pa.int64())
            out[chunk.entity_path][name].extend(column.to_pylist())
    return out


def scalars(entity: dict[str, list]) -> tuple[np.ndarray, np.ndarray]:
    """(time in ns, value) of a scalar entity, sorted by time."""
    t = np.array(entity["time"], dtype=np.int64)
    v = np.array([row[0] for row in entity["Scalars:scalars"]])
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def blueprint_view_names(path: Path) -> set[str]:
    reader = RrdReader(path)
    names: set[str] = set()
    for entry in reader.blueprints():
        for chunk in reader.stream(store=entry):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                for row in batch.column("ViewBlueprint:display_name").to_pylist():
                    names.update(row or [])
    return names


def envelope(entity: dict[str, list]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time in ns, minimum, maximum) of a display-envelope entity, sorted by time."""
    t = np.array(entity["time"], dtype=np.int64)
    rows = np.array(entity["Scalars:scalars"], dtype=float)
    order = np.argsort(t, kind="stable")
    return t[order], rows[order, 0], rows[order, 1]


def strip_of(entity: dict[str, list], row: int = -1, strip: int = 0) -> np.ndarray:
    """Line strip ``strip`` of a LineStrips2D entity's row ``row``, shape (points, 2)."""
    return np.array(entity["LineStrips2D:strips"][row][strip], dtype=float)


def test_recording_holds_the_display_envelope_with_minmax_aggregation_and_events(
        tmp_path: Path) -> None:
    """Every display interval (2 ms = 20 samples at 10 kHz, blocks not aligned to it) carries
    the exact minimum and maximum of its samples, stamped at its first sample; the last,
    shorter interval too. The series are drawn with MinMax aggregation (never averaged)."""
    rng = np.random.default_rng(3)
    path = tmp_path / "run.rrd"
    fs, t0 = 10_000.0, 0.25
    sink = RerunSink(path, run_id="beam-test", batch_s=0.05, envelope_hz=500.0)
    sink.open_stream("sensors", ["sensor"], ["V"], fs, t0=t0)
    sink.open_stream("actuators", ["act1", "act2"], ["V", "V"], fs, t0=t0)
    sensors, actuators = [], []
    for n in [37, 1000, 3000, 5, 499, 1, 3]:
        y = rng.standard_normal((n, 1))
        u = rng.uniform(-100, 100, (n, 2))
        sink.write_block("sensors", y)
        sink.write_block("actuators", u)
        sensors.append(y)
        actuators.append(u)
    sink.event(0.5, "controller_on", "K5 engaged")
    sink.event(0.6, "clamp", "act1 at 100 V")
    sink.close()
    y, u = np.vstack(sensors), np.vstack(actuators)
    n_whole = len(y) // 20 * 20
    expected_ns = np.round(t0 * 1e9 + np.arange(0, len(y), 20) * 1e5).astype(np.int64)

    data = read_rrd(path)
    for name, x in (("sensor", y[:, 0]), ("act1", u[:, 0]), ("act2", u[:, 1])):
        t, lo, hi = envelope(data[f"/rig/{name}"])
        np.testing.assert_array_equal(t, expected_ns)
        np.testing.assert_array_equal(lo[:-1], x[:n_whole].reshape(-1, 20).min(axis=1))
        np.testing.assert_array_equal(hi[:-1], x[:n_whole].reshape(-1, 20).max(axis=1))
        assert (lo[-1], hi[-1]) == (x[n_whole:].min(), x[n_whole:].max())
        policy = data[f"/rig/{name}"]["SeriesLines:aggregation_policy"]
        assert policy == [[AggregationPolicy.MinMax.value]]
    assert data["/rig/act2"]["SeriesLines:names"] == [["act2 min [V]", "act2 max [V]"]]
    assert data["/rig/sensor"]["SeriesLines:names"] == [["sensor min [V]", "sensor max [V]"]]
    events = data["/events"]
    assert [row[0] for row in events["TextLog:text"]] == ["controller_on: K5 engaged",
                                                          "clamp: act1 at 100 V"]
    assert [row[0] for row in events["TextLog:level"]] == ["INFO", "WARN"]
    assert events["time"] == [500_000_000, 600_000_000]
    # the switch-on is a vertical line over the largest sensor value sent (its time, given after
    # the blocks, does not matter); a clamp is not marked
    mark = data["/marks/controller_on_1"]
    assert mark["time"] == [500_000_000, 500_000_001]
    top = np.abs(y[:n_whole]).max()
    assert np.ravel(mark["Scalars:scalars"]) == pytest.approx([-1.2 * top, 1.2 * top])
    assert not any(p.startswith("/marks/clamp") for p in data)
    names = blueprint_view_names(path)
    assert any(n.startswith("Sensors (min/max per 2 ms") for n in names)
    assert any(n.startswith("Sensor spectrum, dB") for n in names)
    assert "Events" in names and not any(n.startswith("RMS per patch") for n in names)


def test_plate_spectrum_in_db_peak_hold_and_rms_per_patch_on_table_and_mesh(
        tmp_path: Path) -> None:
    """25 sensors, sensor i a sine of amplitude a_i on a bin: the drawn spectrum (dB re 1 V on
    the log axis) peaks at 20 log10(a_i) at the sine's frequency; the peak hold keeps the largest
    level; the 5 x 5 tensor and the plate's patch quads hold the RMS of the last window."""
    fs, f_hz = 2000.0, 40.0
    channels = [f"sen{i:02d}" for i in range(1, 26)]
    amplitudes = np.linspace(0.1, 2.5, 25)
    t = np.arange(int(1.5 * fs)) / fs
    gain = np.where(t < 1.2, 1.0, 0.25)  # the sine drops to a quarter: the peak hold keeps it
    y = (gain * np.sin(2 * np.pi * f_hz * t))[:, None] * amplitudes[None, :]
    path = tmp_path / "plate.rrd"
    band = (2.0, 500.0)
    sink = RerunSink(path, grid=(5, 5), spectrum_window_s=1.0, spectrum_period_s=0.25,
                     band_hz=band, modes_hz=[3.6, 10.4, 22.5, 900.0],
                     plate_m=(0.335, 0.365, 0.025, 0.05))
    sink.open_stream("sensors", channels, ["V"] * 25, fs)
    for k in range(0, len(t), 250):
        sink.write_block("sensors", y[k : k + 250])
    sink.close()

    data = read_rrd(path)
    rms_rows = data["/grid/rms"]["Tensor:data"]
    assert len(rms_rows) == 3  # at 1.0, 1.25 and 1.5 s
    tensor = rms_rows[-1][0]
    assert tensor["shape"] == [5, 5] and tensor["names"] == ["row", "column"]
    window = y[-int(fs):]
    rms = np.sqrt(np.mean(window**2, axis=0))
    np.testing.assert_allclose(np.reshape(tensor["buffer"], (5, 5)), rms.reshape(5, 5),
                               rtol=1e-12)
    assert data["/grid/rms"]["time"][-1] == int(round((len(t) - 1) / fs * 1e9))
    # the plate mesh: 4 vertices per patch, lifted in proportion to the patch's RMS
    z = np.array(data["/plate/patches"]["Mesh3D:vertex_positions"][-1])[:, 2].reshape(25, 4)
    np.testing.assert_allclose(z[:, 0] / z[:, 0].max(), rms / rms.max(), rtol=1e-6)
    assert len(data["/plate/patches"]["Mesh3D:vertex_colors"][-1]) == 100
    # the spectrum: x = spectrum_x(f), y = -dB
    first = strip_of(data["/spectrum/sensors"], 0, strip=6)
    last = strip_of(data["/spectrum/sensors"], strip=6)
    held = strip_of(data["/spectrum/peak_hold"], strip=6)
    assert len(data["/spectrum/sensors"]["LineStrips2D:strips"][-1]) == 25
    assert data["/spectrum/sensors"]["LineStrips2D:labels"] == [channels]
    # each of the 1000 display columns draws the largest bin it covers, at that bin
    bins = np.arange(2, 501)  # the bins of a 1 s window inside the band (1 Hz apart)
    x_bins = spectrum_x(bins.astype(float), band)
    column = np.floor(x_bins * 1000 / 300)
    reference = amplitude_spectrum(y[: int(fs), 6], fs)[1][bins, 0]
    assert len(first) == len(np.unique(column)) < len(bins)
    for point, c in zip(first, np.unique(column), strict=True):
        inside = column == c
        k = np.flatnonzero(inside)[np.argmax(reference[inside])]
        assert point[0] == pytest.approx(x_bins[k], abs=1e-4)
        floor_db = sink.top_db - 120.0  # levels below the axis are drawn at its bottom
        assert -point[1] == pytest.approx(max(20 * np.log10(reference[k]), floor_db), abs=1e-4)
    assert first[:, 0].min() == pytest.approx(0.0) and first[:, 0].max() == pytest.approx(300.0)
    j = int(np.argmin(first[:, 1]))
    f = 10 ** (np.log10(band[0]) + first[:, 0] / 300.0 * np.log10(band[1] / band[0]))
    assert f[j] == pytest.approx(f_hz)
    assert -first[j, 1] == pytest.approx(20 * np.log10(amplitudes[6]), abs=1e-4)
    spectrum_now = amplitude_spectrum(window, fs)[1][40, 6]
    assert -last[j, 1] == pytest.approx(20 * np.log10(spectrum_now), abs=1e-4)
    assert -held[j, 1] == pytest.approx(20 * np.log10(amplitudes[6]), abs=1e-4)
    assert np.all(held[:, 1] <= last[:, 1] + 1e-4)  # held levels are at or above (y = -dB)
    # the modes inside the band are marked, the one outside is not
    labels = data["/spectrum/modes/labels"]["Points2D:labels"][0]
    assert labels == ["mode 3.6 Hz", "mode 10.4 Hz", "mode 22.5 Hz"]
    names = blueprint_view_names(path)
    assert {"RMS per patch (5 x 5)", "Plate: RMS per patch (5 x 5)"} <= names


def test_amplitude_spectrum_matches_scipy_periodogram() -> None:
    rng = np.random.default_rng(0)
    for n in (1000, 1001):
        x = rng.standard_normal((n, 3))
        f, amp = amplitude_spectrum(x, 500.0)
        f_ref, pxx = signal.periodogram(x, 500.0, window="hann", detrend=False,
                                        scaling="spectrum", axis=0)
        np.testing.assert_allclose(f, f_ref)
        ref = np.sqrt(2.0 * pxx)
        ref[0] = np.sqrt(pxx[0])
        if n % 2 == 0:
            ref[-1] = np.sqrt(pxx[-1])
        np.testing.assert_allclose(amp, ref, rtol=1e-10, atol=1e-14)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening_addresses(port: int) -> set[str]:
    """Local addresses listening on ``port``, from /proc/net/tcp and tcp6 (Linux)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="reads listening sockets from /proc/net/tcp, which only Linux has")
def test_serve_mode_runs_server_and_web_viewer_on_localhost_only(tmp_path: Path,
                                                                 capfd) -> None:
    """The server and web viewer listen on 127.0.0.1 only; the sink prints the address that
    shows the run (with ``?url=``), serves newest data first to late viewers, and says at the
    end that the viewer stays up and how to stop it."""
    grpc_port, web_port = _free_port(), _free_port()
    sink = RerunSink(tmp_path / "run.rrd", "serve", grpc_port=grpc_port, web_port=web_port)
    try:
        assert sink.viewer_pid is not None, "the server did not start"
        assert sink.viewer_url == (f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F"
                                   f"127.0.0.1%3A{grpc_port}%2Fproxy")
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        assert _listening_addresses(grpc_port) == {"0100007F"}
        assert _listening_addresses(web_port) == {"0100007F"}
        command = Path(f"/proc/{sink.viewer_pid}/cmdline").read_bytes().split(b"\0")
        assert b"--newest-first" in command
        sink.open_stream("sensors", ["sensor"], ["V"], 1000.0)
        sink.write_block("sensors", np.arange(500.0)[:, None])
        sink.close()
        _, lo, hi = envelope(read_rrd(tmp_path / "run.rrd")["/rig/sensor"])
        np.testing.assert_array_equal(lo, np.arange(0.0, 500.0, 2.0))
        np.testing.assert_array_equal(hi, np.arange(1.0, 500.0, 2.0))
        said = capfd.readouterr().err
        assert f"open {sink.viewer_url}" in said
        assert "stays up after the run" in said and f"kill {sink.viewer_pid}" in said
        os.killpg(sink.viewer_pid, 0)  # still up after close
    finally:
        pid = sink.viewer_pid
        sink.stop_viewer()
    with pytest.raises(ProcessLookupError):
        for _ in range(100):
            os.killpg(pid, 0)
            time.sleep(0.05)


def test_serve_mode_stops_the_viewer_at_close_unless_kept(tmp_path: Path) -> None:
    sink = RerunSink(tmp_path / "run.rrd", "serve", grpc_port=_free_port(),
                     web_port=_free_port(), keep_viewer=False, announce=False)
    pid = sink.viewer_pid
    assert pid is not None
    sink.close()
    assert sink.viewer_pid is None
    with pytest.raises(ProcessLookupError):
        for _ in range(100):
            os.killpg(pid, 0)
            time.sleep(0.05)


def test_spawn_without_a_viewer_warns_and_still_saves(tmp_path: Path) -> None:
    """A viewer that exits at once (as on a machine without a display) must not stop the run."""
    dead_viewer = [sys.executable, "-c", "raise SystemExit(3)"]
    with pytest.warns(RuntimeWarning, match="did not come up.*exit code 3"):
        sink = RerunSink(tmp_path / "run.rrd", "spawn", grpc_port=_free_port(),
                         viewer_command=dead_viewer)
    assert sink.viewer_url is None
    sink.open_stream("sensors", ["sensor"], ["V"], 100.0)
    sink.write_block("sensors", np.ones((10, 1)))
    sink.close()
    _, lo, hi = envelope(read_rrd(tmp_path / "run.rrd")["/rig/sensor"])
    assert lo.tolist() == hi.tolist() == [1.0] * 10  # 100 Hz: one sample per interval


def test_modes_and_bad_arguments(tmp_path: Path) -> None:
    assert make_live_sink("off", tmp_path / "x.rrd") is None
    with pytest.raises(ValueError, match="live mode must be one of"):
        make_live_sink("stream", tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="batch_s"):
        RerunSink(tmp_path / "x.rrd", batch_s=0)
    with pytest.raises(ValueError, match="grid must be"):
        RerunSink(tmp_path / "x.rrd", grid=(5,))
    sink = RerunSink(tmp_path / "y.rrd")
    sink.open_stream("sensors", ["a", "b"], ["V", "V"], 100.0)
    with pytest.raises(ValueError, match=r"shape \(samples, 2\)"):
        sink.write_block("sensors", np.zeros((3, 3)))
    with pytest.raises(KeyError, match="not opened"):
        sink.write_block("other", np.zeros((3, 2)))
    sink.close()


KILLED_WRITER = """
import sys
import numpy as np
from labrig.live import RerunSink
sink = RerunSink(sys.argv[1], batch_s=0.01)
sink.open_stream("sensors", ["sensor"], ["V"], 1000.0)
k = 0
while True:
    sink.write_block("sensors", np.arange(k, k + 100, dtype=float)[:, None])
    k += 100
    sink.recording.flush()
    print(k, flush=True)
"""


def test_recording_of_a_killed_process_reads_back_up_to_its_last_flush(tmp_path: Path) -> None:
    import signal as sig
    import subprocess

    path = tmp_path / "killed.rrd"
    child = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    flushed = [int(child.stdout.readline()) for _ in range(5)]
    child.send_signal(sig.SIGKILL)
    flushed += [int(x) for x in child.communicate(timeout=10)[0].split()]
    with pytest.warns(Warning, match="no footer"):  # the writer never closed the file
        _, lo, hi = envelope(read_rrd(path)["/rig/sensor"])
    assert 2 * len(lo) >= flushed[-1]  # 2 samples per display interval at 1 kHz
    np.testing.assert_array_equal(lo, np.arange(0, 2 * len(lo), 2, dtype=float))
    np.testing.assert_array_equal(hi, lo + 1)


def test_beam_run_display_envelope_spectrum_and_lockin_agree_with_the_run_file(
        tmp_path: Path) -> None:
    """A run on the simulated beam (FEM plant, noise, 16-bit ADC) with the 80 Hz test's view:
    the recording's envelope is the run file's min/max over each 2 ms display interval, the
    drawn spectrum peaks at 80 Hz at the lock-in amplitude of the same window of the run file,
    the lock-in series is that amplitude, and act1 is drawn against its calibrated limits."""
    from labrig.analysis import amplitude_at
    from labrig.experiment import Experiment
    from labrig.rig import Rig

    view = ExperimentView("80 Hz test", sensor="sensor", lockin_hz=80.0, actuator="act1")
    with Rig.open("beam", backend="sim") as rig:
        fs = rig.sample_rate_hz
        n = int(2.5 * fs)
        t = np.arange(n) / fs
        drive = {"act2": 40.0 * np.sin(2 * np.pi * 80.0 * t), "act1": 5.0 * np.sin(7.0 * t)}
        with Experiment("beam-live", rig=rig, out=tmp_path, live_options={"view": view}) as run:
            rig.acquire(n_samples=n, excitation=drive)
            run.event("controller_on", "K5", t=1.5)
    with open_run(run.path) as back:
        y = back.streams["sensors"].data
        u = back.streams["actuators"].data
    data = read_rrd(run.rrd_path)
    per = int(fs / 500)  # samples per 2 ms display interval
    for name, x in (("sensor", y[:, 0]), ("act1", u[:, 0]), ("act2", u[:, 1])):
        times, lo, hi = envelope(data[f"/rig/{name}"])
        lo_ref, hi_ref = display_envelope(x[:, None], per)
        np.testing.assert_array_equal(lo, lo_ref[:, 0])
        np.testing.assert_array_equal(hi, hi_ref[:, 0])
        np.testing.assert_array_equal(times, np.round(np.arange(0, n, per) / fs * 1e9))
    # the spectrum's peak is the lock-in amplitude over the same window
    spectrum = data["/spectrum/sensors"]
    last = int(round(spectrum["time"][-1] * 1e-9 * fs))
    window = y[last + 1 - int(fs) : last + 1, 0]
    lockin, _ = amplitude_at(window, fs, 80.0)
    strip = strip_of(spectrum)
    band = (2.0, 2000.0)
    f = 10 ** (np.log10(band[0]) + strip[:, 0] / 300.0 * np.log10(band[1] / band[0]))
    near = np.flatnonzero((f > 60.0) & (f < 100.0))  # the 80 Hz line, not act1's 1.1 Hz drive
    j = near[np.argmin(strip[near, 1])]
    assert f[j] == pytest.approx(80.0)
    assert 10 ** (-strip[j, 1] / 20) == pytest.approx(lockin, rel=2e-3)
    assert data["/lockin/sensor"]["Scalars:scalars"][-1][0] == pytest.approx(lockin, rel=1e-9)
    assert data["/lockin/sensor"]["time"][-1] == spectrum["time"][-1]
    top = int(np.argmin(strip[:, 1]))  # the label names the highest peak drawn
    label = data["/spectrum/peak"]["Points2D:labels"][-1][0]
    assert label == (f"sensor peak {f[top]:.4g} Hz: {10 ** (-strip[top, 1] / 20):.4g} V "
                     f"({-strip[top, 1]:.1f} dB)")
    # the beam's modes in the band, act1's limits, the switch-on mark
    modes = data["/spectrum/modes/labels"]["Points2D:labels"][0]
    assert modes[:3] == ["mode 9.96 Hz", "mode 52.43 Hz", "mode 126 Hz"]
    assert np.unique(np.array(data["/limits/act1"]["Scalars:scalars"]), axis=0).tolist() == [
        [-50.0, 150.0]]
    assert "/limits/act2" not in data
    assert data["/marks/controller_on_1"]["time"] == [1_500_000_000, 1_500_000_001]
    names = blueprint_view_names(run.rrd_path)
    assert {"sensor: lock-in amplitude at 80 Hz",
            "act1 against its limits (min/max per 2 ms)"} <= names
    assert any(n.startswith("sensor: whole run") and "controller_on marked" in n for n in names)
