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
from scipy import signal

from labrig.live import RerunSink, amplitude_spectrum, make_live_sink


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


def test_recording_holds_every_acquired_sample_with_time_units_and_events(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "run.rrd"
    fs, t0 = 10_000.0, 0.25
    sink = RerunSink(path, run_id="beam-test", batch_s=0.05)
    sink.open_stream("sensors", ["sensor"], ["V"], fs, t0=t0)
    sink.open_stream("actuators", ["act1", "act2"], ["V", "V"], fs, t0=t0)
    sensors, actuators = [], []
    for n in [37, 1000, 3000, 5, 499, 1]:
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
    expected_ns = np.round(t0 * 1e9 + np.arange(len(y)) * 1e5).astype(np.int64)

    data = read_rrd(path)
    t, v = scalars(data["/rig/sensor"])
    np.testing.assert_array_equal(v, y[:, 0])
    np.testing.assert_array_equal(t, expected_ns)
    for j, name in enumerate(["act1", "act2"]):
        t, v = scalars(data[f"/rig/{name}"])
        np.testing.assert_array_equal(v, u[:, j])
        np.testing.assert_array_equal(t, expected_ns)
    assert data["/rig/act2"]["SeriesLines:names"] == [["act2 [V]"]]
    assert data["/rig/sensor"]["SeriesLines:names"] == [["sensor [V]"]]
    events = data["/events"]
    assert [row[0] for row in events["TextLog:text"]] == ["controller_on: K5 engaged",
                                                          "clamp: act1 at 100 V"]
    assert [row[0] for row in events["TextLog:level"]] == ["INFO", "WARN"]
    assert events["time"] == [500_000_000, 600_000_000]
    names = blueprint_view_names(path)
    assert {"Sensors", "Actuators", "Sensor amplitude spectrum", "Events"} <= names
    assert not any(n.startswith("RMS per patch") for n in names)


def test_plate_spectrum_and_rms_per_patch(tmp_path: Path) -> None:
    """25 sensors, sensor i a sine of amplitude a_i on a bin: the spectrum peaks at a_i, and the
    5 x 5 tensor holds the RMS of the last window, row by row."""
    fs, f_hz = 2000.0, 40.0
    channels = [f"sen{i:02d}" for i in range(1, 26)]
    amplitudes = np.linspace(0.1, 2.5, 25)
    t = np.arange(int(1.5 * fs)) / fs
    y = np.sin(2 * np.pi * f_hz * t)[:, None] * amplitudes[None, :]
    path = tmp_path / "plate.rrd"
    sink = RerunSink(path, grid=(5, 5), spectrum_window_s=1.0, spectrum_period_s=0.5,
                     spectrum_max_hz=200.0)
    sink.open_stream("sensors", channels, ["V"] * 25, fs)
    for k in range(0, len(t), 250):
        sink.write_block("sensors", y[k : k + 250])
    sink.close()

    data = read_rrd(path)
    rms_rows = data["/grid/rms"]["Tensor:data"]
    assert len(rms_rows) == 2
    tensor = rms_rows[-1][0]
    assert tensor["shape"] == [5, 5] and tensor["names"] == ["row", "column"]
    window = y[-int(fs):]
    np.testing.assert_allclose(np.reshape(tensor["buffer"], (5, 5)),
                               np.sqrt(np.mean(window**2, axis=0)).reshape(5, 5), rtol=1e-12)
    assert data["/grid/rms"]["time"][-1] == int(round((len(t) - 1) / fs * 1e9))
    bars = data["/spectrum/sen07"]
    values = np.asarray(bars["BarChart:values"][-1][0]["buffer"])
    assert len(bars["BarChart:values"]) == 2 and len(bars["BarChart:abscissa"]) == 1
    freqs = np.asarray(bars["BarChart:abscissa"][0][0]["buffer"])
    assert freqs[-1] == 200.0 and len(values) == len(freqs)
    assert freqs[np.argmax(values)] == f_hz
    assert values.max() == pytest.approx(amplitudes[6], rel=1e-9)
    assert "RMS per patch (5 x 5)" in blueprint_view_names(path)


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
def test_serve_mode_runs_server_and_web_viewer_on_localhost_only(tmp_path: Path) -> None:
    grpc_port, web_port = _free_port(), _free_port()
    sink = RerunSink(tmp_path / "run.rrd", "serve", grpc_port=grpc_port, web_port=web_port)
    try:
        assert sink.viewer_pid is not None, "the server did not start"
        assert sink.viewer_url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp")
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        assert _listening_addresses(grpc_port) == {"0100007F"}
        assert _listening_addresses(web_port) == {"0100007F"}
        sink.open_stream("sensors", ["sensor"], ["V"], 1000.0)
        sink.write_block("sensors", np.arange(500.0)[:, None])
        sink.close()
        _, v = scalars(read_rrd(tmp_path / "run.rrd")["/rig/sensor"])
        np.testing.assert_array_equal(v, np.arange(500.0))
    finally:
        pid = sink.viewer_pid
        sink.stop_viewer()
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
    _, v = scalars(read_rrd(tmp_path / "run.rrd")["/rig/sensor"])
    np.testing.assert_array_equal(v, np.ones(10))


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
        _, v = scalars(read_rrd(path)["/rig/sensor"])
    assert len(v) >= flushed[-1]
    np.testing.assert_array_equal(v, np.arange(len(v), dtype=float))
