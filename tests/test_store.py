"""Run files: round trip through the SWMR writer and the reader, the on-disk layout any HDF5 tool
sees, errors, and the durability promises (SIGKILL, live readers) with real processes."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import control
import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig.cli import main
from labrig.commands.runs import run_rows
from labrig.errors import ConfigError, LabrigError
from labrig.modelfile import load_statespace
from labrig.store import SCHEMA, RunFile, RunFileNotReady, RunWriter, open_run, read_run


def ramp(start: int, n: int, channels: int) -> np.ndarray:
    """Rows ``start .. start+n-1``; row k, column j holds ``k + j / 8`` (exact in float64)."""
    k = np.arange(start, start + n, dtype=float)[:, None]
    return k + np.arange(channels)[None, :] / 8.0


def test_round_trip_metadata_streams_events_results(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    plant = control.ss(
        [[0.0, 1.0], [-400.0, -0.4]], [[0.0, 0.0], [1.0, 0.5]], [[2.0, 0.0]], [[0.0, 0.0]], 0,
        inputs=["act1", "act2"], outputs=["sensor"],
    )
    ctrl = control.ss([[0.5]], [[1.0]], [[-0.2]], [[0.0]], 1e-4, inputs=["sensor"],
                      outputs=["act1"])
    meta = {"experiment": "beam-80hz", "run_id": "r1", "parameters": {"f_hz": 80.0, "n": 3},
            "seeds": {"noise": 7}, "rig": "beam"}
    with RunWriter(path, meta) as w:
        w.open_stream("sensors", ["sensor"], ["V"], 10_000.0, t0=0.5)
        w.open_stream("actuators", ["act1", "act2"], ["V", "V"], 10_000.0, t0=0.5)
        sizes = [1, 999, 70_000, 3, 65_536, 20]
        start = 0
        for n in sizes:
            w.write_block("sensors", ramp(start, n, 1))
            w.write_block("actuators", -ramp(start, n, 2))
            start += n
        w.event(11.5, "controller_on", "K5 engaged")
        w.event(12.0, "clamp", "act1 at 100 V")
        ref = w.save_model("beam14", plant, method="pem")
        w.save_controller("k5", ctrl)
        w.metric("reduction_80hz", 81.25, "%")
        w.metric("rms_per_sensor", [0.1, 0.2], "V")
        w.save_array("frf", np.ones((4, 3)) * 2.0, unit="V/V", note="test")
        w.set_metadata(headline="reduction_80hz")
    assert ref == f"{path}:/results/models/beam14"

    with open_run(path) as run:
        assert run.status == "completed" and run.effective_status == "completed"
        assert run.experiment == "beam-80hz" and run.run_id == "r1"
        meta_back = run.metadata
        assert meta_back["schema"] == SCHEMA
        assert meta_back["parameters"] == {"f_hz": 80.0, "n": 3}
        assert meta_back["seeds"] == {"noise": 7}
        assert run.end_time >= run.start_time and run.duration_s >= 0.0
        s = run.streams["sensors"]
        assert s.shape == (start, 1) and s.channels == ["sensor"] and s.units == ["V"]
        np.testing.assert_array_equal(s.data, ramp(0, start, 1))
        np.testing.assert_allclose(s.time[[0, -1]], [0.5, 0.5 + (start - 1) / 10_000.0])
        a = run.streams["actuators"]
        np.testing.assert_array_equal(a["act2"], -ramp(0, start, 2)[:, 1])
        t, y = a.read(1.0, 1.0002)
        np.testing.assert_allclose(t, [1.0, 1.0001])
        np.testing.assert_array_equal(y, -ramp(5000, 2, 2))
        assert run.events == [(11.5, "controller_on", "K5 engaged"), (12.0, "clamp",
                                                                    "act1 at 100 V")]
        res = run.results
        back = res.models["beam14"]
        for key in "ABCD":
            np.testing.assert_array_equal(getattr(back, key), getattr(plant, key))
        assert back.dt == 0 and back.input_labels == ["act1", "act2"]
        assert back.output_labels == ["sensor"]
        assert res.controllers["k5"].dt == 1e-4
        np.testing.assert_array_equal(res.controllers["k5"].C, [[-0.2]])
        assert res.metrics["reduction_80hz"] == (81.25, "%")
        np.testing.assert_array_equal(res.metrics["rms_per_sensor"].value, [0.1, 0.2])
        np.testing.assert_array_equal(res.arrays["frf"], np.full((4, 3), 2.0))
        assert res.array_attrs["frf"] == {"unit": "V/V", "note": "test"}
        assert run.headline == ("reduction_80hz", (81.25, "%"))


def test_layout_is_plain_hdf5_with_gzip_shuffle_chunks(tmp_path: Path) -> None:
    """What h5dump or MATLAB sees: chunked gzip+shuffle datasets and plain attributes."""
    path = tmp_path / "run.h5"
    with RunWriter(path, {"experiment": "layout", "run_id": "x"}) as w:
        w.open_stream("sensors", [f"sen{i:02d}" for i in range(1, 26)], ["V"] * 25, 5000.0)
        w.write_block("sensors", ramp(0, 3000, 25))
        w.event(0.1, "controller_on")
        w.save_model("m", control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], 0))
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == SCHEMA and f.attrs["status"] == "completed"
        data = f["/streams/sensors/data"]
        assert data.chunks is not None and data.chunks[1] == 25
        assert data.compression == "gzip" and data.shuffle
        assert data.maxshape == (None, 25)
        assert list(data.attrs["channels"])[0] == "sen01"
        assert data.attrs["sample_rate_hz"] == 5000.0 and data.attrs["t0"] == 0.0
        events = f["/events"]
        assert events.compression == "gzip" and events.shuffle
        assert events.dtype.names == ("time", "kind", "message")
        assert events[0]["kind"].decode() == "controller_on"
        model = f["/results/models/m"]
        assert set(model) == {"A", "B", "C", "D"} and model.attrs["dt"] == 0.0


def test_chunks_deflated_in_the_compressor_thread_decode_through_hdf5s_own_filters(
        tmp_path: Path) -> None:
    """Whole chunks go to HDF5 as stored bytes (shuffled and deflated by the writer's compressor
    thread); HDF5's own shuffle and deflate filters must decode them to the samples, for chunks
    filled block by block, chunks written straight from a long block, and the last partial
    chunk (written through the filters at close); a flush writes every finished chunk."""
    rng = np.random.default_rng(5)
    path = tmp_path / "run.h5"
    blocks = [rng.standard_normal((n, 25)) for n in (100, 2048 * 3 + 7, 1, 2040, 500)]
    with RunWriter(path, {"experiment": "deflate"}, compression_level=6) as w:
        w.open_stream("sensors", [f"sen{i:02d}" for i in range(1, 26)], ["V"] * 25, 10_000.0)
        rows = w._streams["sensors"].rows
        w.write_block("sensors", blocks[0])
        w.write_block("sensors", blocks[1])
        w.flush()
        assert w.samples_flushed == {"sensors": sum(len(b) for b in blocks[:2])}
        with h5py.File(path, "r", swmr=True) as live:  # what a reader sees after the flush
            np.testing.assert_array_equal(live["/streams/sensors/data"][: 3 * rows],
                                          np.vstack(blocks[:2])[: 3 * rows])
        for block in blocks[2:]:
            w.write_block("sensors", block)
    expected = np.vstack(blocks)
    with h5py.File(path, "r") as f:
        data = f["/streams/sensors/data"]
        assert data.shape == expected.shape and data.chunks == (rows, 25)
        np.testing.assert_array_equal(data[()], expected)
        mask, stored = data.id.read_direct_chunk((rows, 0))
        assert mask == 0 and len(stored) < rows * 25 * 8  # compressed, every filter applied
        assert data.compression_opts == 6


def test_modelfile_reads_models_from_a_run_file(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    plant = control.ss([[-2.0, 0.0], [0.0, -3.0]], [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]], 0.001,
                       inputs=["act1"], outputs=["sensor"])
    with RunWriter(path, {"run_id": "m"}) as w:
        ref = w.save_model("beam2", plant)
    back = load_statespace(ref)
    np.testing.assert_array_equal(back.A, plant.A)
    assert back.dt == 0.001 and back.input_labels == ["act1"]


@settings(max_examples=20, deadline=None)
@given(sizes=st.lists(st.integers(0, 3000), min_size=1, max_size=12),
       channels=st.integers(1, 4))
def test_any_block_sizes_read_back_in_order(sizes: list[int], channels: int) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "run.h5"
        with RunWriter(path, {"run_id": "h"}) as w:
            w.open_stream("s", [f"c{i}" for i in range(channels)], ["V"] * channels, 1000.0)
            start = 0
            for n in sizes:
                w.write_block("s", ramp(start, n, channels))
                start += n
        with open_run(path) as run:
            np.testing.assert_array_equal(run.streams["s"].data, ramp(0, start, channels))


def test_reopened_stream_name_becomes_a_new_segment(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    with RunWriter(path) as w:
        w.open_stream("sensors", ["sensor"], ["V"], 100.0)
        w.write_block("sensors", np.ones((10, 1)))
        w.open_stream("sensors", ["sensor"], ["V"], 200.0, t0=5.0)
        w.write_block("sensors", np.full((4, 1), 2.0))
    with open_run(path) as run:
        assert set(run.streams) == {"sensors", "sensors_2"}
        assert run.streams["sensors"].n_samples == 10
        seg = run.streams["sensors_2"]
        assert seg.sample_rate_hz == 200.0 and seg.t0 == 5.0
        np.testing.assert_array_equal(seg.data, np.full((4, 1), 2.0))


def test_timer_flushes_without_further_blocks(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run.h5", flush_interval_s=0.1) as w:
        w.open_stream("s", ["a"], ["V"], 1000.0)
        w.write_block("s", np.zeros((10, 1)))
        assert w.samples_flushed == {"s": 0}
        deadline = time.monotonic() + 3.0
        while w.samples_flushed["s"] == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert w.samples_flushed == {"s": 10}


def test_failed_status_and_error_text(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    with pytest.raises(RuntimeError, match="sensor over range"):
        with RunWriter(path):
            raise RuntimeError("sensor over range")
    with open_run(path) as run:
        assert run.status == "failed"
        assert run.metadata["error"] == "RuntimeError: sensor over range"


def test_bad_input_errors_name_the_argument(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run.h5") as w:
        w.open_stream("s", ["a", "b"], ["V", "V"], 1000.0)
        with pytest.raises(ValueError, match=r"shape \(samples, 2\), got \(5, 3\)"):
            w.write_block("s", np.zeros((5, 3)))
        with pytest.raises(KeyError, match="'nope' was not opened"):
            w.write_block("nope", np.zeros((5, 2)))
        with pytest.raises(ValueError, match="units of stream 'u'"):
            w.open_stream("u", ["a"], [], 10.0)
        with pytest.raises(ValueError, match="sample_rate_hz"):
            w.open_stream("r", ["a"], ["V"], 0.0)
        with pytest.raises(TypeError, match="control.StateSpace"):
            w.save_model("m", np.eye(2))
        with pytest.raises(ValueError, match="dt=True"):
            w.save_model("m", control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True))
        with pytest.raises(ValueError, match="result name"):
            w.metric("a/b", 1.0, "V")
    with pytest.raises(FileExistsError, match="already exists"):
        RunWriter(tmp_path / "run.h5")
    with pytest.raises(LabrigError, match="closed"):
        w.event(0.0, "late")
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = 1
    with pytest.raises(ConfigError, match="plain.h5: schema must be 'labrig-run/1'"):
        open_run(plain)
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(LabrigError, match="text.h5: not a readable HDF5 run file"):
        open_run(tmp_path / "text.h5")


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import control
    from labrig.store import RunWriter
    path, paced = sys.argv[1], sys.argv[2] == "paced"
    w = RunWriter(path, {"experiment": "child", "run_id": "c1"}, flush_interval_s=0.2)
    w.open_stream("sensors", ["a", "b", "c"], ["V", "V", "V"], 10000.0)
    w.save_model("m", control.ss([[-1.0]], [[2.0]], [[3.0]], [[0.0]], 0))
    w.event(0.0, "start", "child writer")
    start, last = 0, -1
    while True:
        k = np.arange(start, start + 500, dtype=float)[:, None]
        w.write_block("sensors", k + np.arange(3)[None, :] / 8.0)
        start += 500
        flushed = w.samples_flushed["sensors"]
        if flushed != last:
            print(flushed, flush=True)
            last = flushed
        if paced:
            time.sleep(0.01)
            if start >= 100_000:
                break
    w.close("completed")
    """
)


def test_sigkill_leaves_every_flushed_row(tmp_path: Path) -> None:
    path = tmp_path / "killed.h5"
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path), "fast"],
                             stdout=subprocess.PIPE, text=True)
    flushed = []
    assert child.stdout is not None
    for line in child.stdout:
        flushed.append(int(line))
        if len(flushed) >= 5 and flushed[-1] > 0:
            break
    child.send_signal(signal.SIGKILL)
    rest = child.communicate(timeout=10)[0].split()
    flushed += [int(x) for x in rest]
    assert child.returncode == -signal.SIGKILL
    last = flushed[-1]
    assert last > 0
    with open_run(path) as run:
        assert run.status == "running" and run.effective_status == "interrupted"
        assert run.writer_alive is False
        data = run.streams["sensors"].data
        assert data.shape[0] >= last
        np.testing.assert_array_equal(data, ramp(0, data.shape[0], 3))
        assert run.events[0] == (0.0, "start", "child writer")
        np.testing.assert_array_equal(run.results.models["m"].B, [[2.0]])


def test_reader_follows_a_live_run_from_another_process(tmp_path: Path) -> None:
    path = tmp_path / "live.h5"
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path), "paced"],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    assert int(child.stdout.readline()) == 0
    seen: list[int] = []
    run = open_run(path)
    try:
        deadline = time.monotonic() + 30.0
        while child.poll() is None and time.monotonic() < deadline:
            run.refresh()
            if run.status == "running":
                assert run.writer_alive is True
                data = run.streams["sensors"].data
                np.testing.assert_array_equal(data, ramp(0, data.shape[0], 3))
                seen.append(data.shape[0])
            time.sleep(0.1)
        child.communicate(timeout=30)
        run.refresh()
        assert run.status == "completed"
        assert run.streams["sensors"].n_samples == 100_000
    finally:
        run.close()
    growing = sorted(set(n for n in seen if 0 < n < 100_000))
    assert len(growing) >= 3, f"the reader saw too few intermediate states: {seen}"
    assert seen == sorted(seen)


# --- live files a reader cannot read right now, and writers killed at any point ----------------

PAUSED = textwrap.dedent(
    """
    import pathlib, sys, time
    import numpy as np
    from labrig.store import RunWriter
    path, release = sys.argv[1], pathlib.Path(sys.argv[2])

    def hold(f):
        # the file is laid out and still locked: SWMR mode starts when this returns
        print("in layout", flush=True)
        while not release.exists():
            time.sleep(0.01)

    w = RunWriter(path, {"experiment": "paused", "run_id": "p1"}, layout=hold)
    w.open_stream("sensors", ["a"], ["V"], 1000.0)
    w.write_block("sensors", np.arange(10.0)[:, None])
    w.flush()
    print("streaming", flush=True)
    sys.stdin.readline()
    w.close("completed")
    """
)


def start_paused_writer(tmp_path: Path) -> tuple[subprocess.Popen, Path, Path]:
    """A writer process held inside its layout window until the returned release file exists."""
    path, release = tmp_path / "run.h5", tmp_path / "release"
    child = subprocess.Popen([sys.executable, "-c", PAUSED, str(path), str(release)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "in layout"
    return child, path, release


def test_a_file_being_laid_out_is_not_ready_and_a_waiting_reader_gets_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    child, path, release = start_paused_writer(tmp_path)
    try:
        with pytest.raises(RunFileNotReady) as caught:
            open_run(path)
        assert str(caught.value) == (f"run file {path} is being created by a running "
                                     "experiment; not ready yet, retry in a second")
        assert caught.value.path == path and isinstance(caught.value, LabrigError)
        started = time.monotonic()
        with pytest.raises(RunFileNotReady):
            open_run(path, wait_s=0.3)  # the writer is still held: the deadline passes
        assert time.monotonic() - started >= 0.3
        assert main(["show", str(path), "--wait", "0"]) == 2
        err = capsys.readouterr().err
        assert err == (f"labrig: error: run file {path} is being created by a running "
                       "experiment; not ready yet, retry in a second\n")
        (row,) = run_rows(tmp_path, wait_s=0.0)
        assert row["status"] == "starting"

        got: dict[str, object] = {}

        def wait_for_it() -> None:
            got["seen"] = read_run(path, lambda run: (run.status, sorted(run.streams)),
                                   wait_s=60.0)

        reader = threading.Thread(target=wait_for_it)
        reader.start()
        release.touch()
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "streaming"
        reader.join(timeout=60.0)
        assert not reader.is_alive()
        # the reader got the file once SWMR mode started: before or after the stream was added
        assert got["seen"] in (("running", []), ("running", ["sensors"]))
        assert read_run(path, lambda run: run.streams["sensors"].n_samples) == 10
        assert main(["show", str(path)]) == 0
        assert "status       running (writer pid" in capsys.readouterr().out
    finally:
        release.touch()
        child.communicate("\n", timeout=30)
    assert child.returncode == 0
    with open_run(path) as run:
        assert run.status == "completed" and run.streams["sensors"].n_samples == 10


def test_a_writer_killed_while_laying_out_leaves_a_file_reported_as_such(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    child, path, release = start_paused_writer(tmp_path)
    child.send_signal(signal.SIGKILL)
    child.communicate(timeout=30)
    assert child.returncode == -signal.SIGKILL
    expected = (f"run file {path} was left unfinished: its writer stopped (was killed) while "
                "laying the file out, before the run recorded anything; it holds no samples, "
                "events or results")
    for wait_s in (0.0, 5.0):  # nothing to wait for: the same answer at once
        with pytest.raises(LabrigError) as caught:
            open_run(path, wait_s=wait_s)
        assert not isinstance(caught.value, RunFileNotReady)
        assert str(caught.value) == expected
    (row,) = run_rows(tmp_path)
    assert row["status"] == "unreadable" and row["headline"] == expected
    assert main(["show", str(path)]) == 2
    assert capsys.readouterr().err == f"labrig: error: {expected}\n"


def test_an_empty_file_is_not_ready_at_first_then_reported_as_left_empty(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    path.touch()
    with pytest.raises(RunFileNotReady, match="is being created by a running experiment"):
        open_run(path)
    old = time.time() - 60.0
    os.utime(path, (old, old))
    with pytest.raises(LabrigError, match=r"run.h5 is empty: its writer stopped \(was killed\) "
                                          r"as it created the file") as caught:
        open_run(path)
    assert not isinstance(caught.value, RunFileNotReady)


def test_wait_arguments_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="wait_s must be a finite number of seconds >= 0"):
        open_run(tmp_path / "run.h5", wait_s=-1.0)
    with pytest.raises(ValueError, match="poll_s must be a positive number"):
        read_run(tmp_path / "run.h5", lambda run: None, poll_s=0.0)
    with pytest.raises(LabrigError, match="no such run file"):
        open_run(tmp_path / "never.h5", wait_s=0.1)  # waited for it to appear, then said so
    with pytest.raises(TypeError, match="layout must be a callable"):
        RunWriter(tmp_path / "run.h5", layout="no")


def test_a_layout_hook_adds_structure_readers_see_and_a_failing_one_closes_the_file(
        tmp_path: Path) -> None:
    def extra(f: h5py.File) -> None:
        f.create_group("results/arrays").attrs["note"] = "clashes with labrig's own group"

    with pytest.raises(ValueError, match="already exists"):
        RunWriter(tmp_path / "bad.h5", layout=extra)
    with h5py.File(tmp_path / "bad.h5", "r") as f:  # closed: readable by any HDF5 tool
        assert f.attrs["status"] == "running"

    def mine(f: h5py.File) -> None:
        f.create_group("rig_setup").attrs["wiring"] = "act2 -> amp ch 2"

    with RunWriter(tmp_path / "run.h5", layout=mine) as w:
        with open_run(w.path) as live:
            assert live.h5["rig_setup"].attrs["wiring"] == "act2 -> amp ch 2"


BUSY = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import control
    from labrig.store import RunWriter
    version = {f"version_{i}": "1.2.3" for i in range(16)}  # dense root attribute storage
    w = RunWriter(sys.argv[1], {"experiment": "busy", "run_id": "b1", **version},
                  flush_interval_s=0.05)
    print("open", flush=True)
    for i in range(int(sys.argv[2])):
        w.open_stream("sensors", ["a", "b"], ["V", "V"], 1000.0)
        for _ in range(5):
            w.write_block("sensors", np.ones((700, 2)))
            w.event(0.0, "tick", str(i))
        w.metric(f"m{i}", float(i), "V")
        w.save_model(f"k{i}", control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], 0))
        w.set_metadata(headline=f"m{i}")
        time.sleep(0.005)
    print("done", flush=True)
    sys.stdin.readline()
    w.close("completed")
    """
)


def read_everything(run: RunFile) -> tuple[str, int]:
    """What ``labrig show`` reads: metadata, every stream's samples, events, results; returns the
    status and the number of samples. (A live or killed writer's last event row, metric or
    attribute may be there without its content yet: only the reading is checked here.)"""
    assert run.metadata["experiment"] == "busy"
    total = sum(int(s.data.shape[0]) for s in run.streams.values())
    assert isinstance(run.events, list) and isinstance(run.results.metrics, dict)
    headline = run.headline
    assert headline is None or isinstance(headline[1].value, float)
    return run.status, total


def test_live_reads_while_the_writer_adds_streams_and_results_succeed_or_are_not_ready(
        tmp_path: Path) -> None:
    """HDF5's SWMR covers appends only; a reader meeting a new object mid-write leaves that
    stream or result out, or gets RunFileNotReady (never an h5py error, never a hang), and
    reading again works."""
    path = tmp_path / "run.h5"
    child = subprocess.Popen([sys.executable, "-c", BUSY, str(path), "30"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "open"
    read, not_ready = 0, 0
    try:
        while child.poll() is None and read + not_ready < 2000:
            try:
                status, _ = read_run(path, read_everything)
                assert status == "running"
                read += 1
            except RunFileNotReady:
                not_ready += 1
            if select_ready(child.stdout):
                break
        assert read + not_ready > 0
        # the writer is idle now: reading again (if it meets the last additions) gets it whole
        status, total = read_run(path, read_everything, wait_s=30.0)
        assert status == "running" and total == 30 * 3500
    finally:
        child.communicate("\n", timeout=30)
    assert child.returncode == 0
    with open_run(path) as run:
        assert len(run.streams) == 30 and run.headline == ("m29", (29.0, "V"))
        assert [e.message for e in run.events] == [str(i) for i in range(30) for _ in range(5)]
        assert len(run.results.models) == 30


def select_ready(stream: object) -> bool:
    """Whether the child's stdout has a line to read (it printed "done")."""
    return bool(select.select([stream], [], [], 0)[0])


def test_a_writer_killed_while_adding_streams_and_results_leaves_a_readable_or_clear_file(
        tmp_path: Path) -> None:
    """SIGKILL at an arbitrary moment of a busy writer (repeated): the file reads back whole, or
    a LabrigError names the part that was being written; never an h5py error."""
    for attempt, delay_s in enumerate((0.05, 0.3)):
        path = tmp_path / f"killed{attempt}.h5"
        child = subprocess.Popen([sys.executable, "-c", BUSY, str(path), "1000"],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "open"
        time.sleep(delay_s)
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=30)
        try:
            status, total = read_run(path, read_everything)
        except RunFileNotReady as exc:
            pytest.fail(f"a dead writer's file reported as not ready: {exc}")
        except LabrigError as exc:
            assert "its writer was killed while writing it" in str(exc)
        else:
            assert status == "running" and total % 700 == 0
        with open_run(path) as run:
            assert run.effective_status == "interrupted"
