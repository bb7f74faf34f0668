"""The Experiment context: metadata, sinks on the rig, results, and the fail-safe exit paths
(completed, failed, Ctrl-C and SIGTERM in a real subprocess, a failing safe stop)."""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import control
import h5py
import numpy as np
import pytest
from test_live import blueprint_view_names, envelope, read_rrd

from labrig.experiment import Experiment, new_run_id
from labrig.live import display_envelope
from labrig.rig import Rig
from labrig.store import RunFile, open_run, read_run

CALIBRATION = """# bench rig for the tests
name = "bench"
sample_rate_hz = 1000.0  # one kHz
[channels]
sensor = "ai0"
"""

BENCH_RIG = textwrap.dedent(
    '''
    import numpy as np

    class BenchRig:
        """A rig-shaped object: streams blocks to its sinks and zeroes its outputs on safe_stop."""

        def __init__(self, calibration_path, name="bench"):
            self.name = name
            self.calibration_path = calibration_path
            self.sinks = []
            self.outputs_v = np.zeros(2)
            self.amplifier_enabled = False
            self.safe_stops = []
            self.fail_safe_stop = False
            self.sent = 0
            self.runs_begun = 0

        def begin_run(self):
            self.runs_begun += 1

        def start(self):
            self.amplifier_enabled = True
            self.outputs_v[:] = [1.5, -2.0]
            for s in self.sinks:
                s.open_stream("sensors", ["sensor"], ["V"], 1000.0)
                s.open_stream("actuators", ["act1", "act2"], ["V", "V"], 1000.0)

        def step(self, n=100):
            k = np.arange(self.sent, self.sent + n)
            y = np.sin(2 * np.pi * 80.0 * k / 1000.0)[:, None]
            u = np.tile(self.outputs_v, (n, 1))
            for s in self.sinks:
                s.write_block("sensors", y)
                s.write_block("actuators", u)
            self.sent += n

        def safe_stop(self):
            self.safe_stops.append([getattr(s, "closed", None) for s in self.sinks])
            self.outputs_v[:] = 0.0
            self.amplifier_enabled = False
            if self.fail_safe_stop:
                raise RuntimeError("amplifier did not answer")
    '''
)
namespace: dict = {}
exec(compile(BENCH_RIG, "bench_rig", "exec"), namespace)
BenchRig = namespace["BenchRig"]


@pytest.fixture
def calibration(tmp_path: Path) -> Path:
    path = tmp_path / "bench.toml"
    path.write_text(CALIBRATION)
    return path


def test_completed_run_records_metadata_streams_results(tmp_path: Path,
                                                        calibration: Path) -> None:
    rig = BenchRig(calibration)
    plant = control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]], 0, inputs=["act1"],
                       outputs=["sensor"])
    with Experiment("beam-80hz", rig=rig, params={"f_hz": 80.0, "amp_v": [1, 2]},
                    out=tmp_path / "runs", seeds={"noise": 11}) as run:
        assert rig.sinks == run.sinks and len(rig.sinks) == 2
        rig.start()
        for _ in range(25):
            rig.step()
        run.event("controller_on", "K5 engaged", t=1.25)
        run.save_model("beam1", plant)
        run.save_controller("k1", control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 1e-3))
        run.metric("peak_v", 1.0, "V")
        run.headline("reduction_80hz", 80.5, "%")
        run.save_array("frf", np.arange(6.0).reshape(2, 3), unit="V/V")
        noise = run.rng("disturbance").standard_normal(3)
    assert run.status == "completed" and rig.runs_begun == 1
    assert rig.sinks == [] and rig.safe_stops == [[False, False]]
    assert rig.outputs_v.tolist() == [0.0, 0.0] and not rig.amplifier_enabled
    assert run.path == tmp_path / "runs" / run.id / "run.h5" and run.rrd_path.is_file()

    with open_run(run.path) as back:
        meta = back.metadata
        assert meta["status"] == "completed" and meta["experiment"] == "beam-80hz"
        assert meta["run_id"] == run.id and meta["rig"] == "bench"
        assert meta["parameters"] == {"f_hz": 80.0, "amp_v": [1, 2]}
        assert meta["seeds"]["noise"] == 11
        seed = meta["seeds"]["disturbance"]
        np.testing.assert_array_equal(np.random.default_rng(seed).standard_normal(3), noise)
        assert meta["calibration"] == CALIBRATION
        assert meta["calibration_sha256"] == hashlib.sha256(CALIBRATION.encode()).hexdigest()
        assert meta["calibration_path"] == str(calibration.resolve())
        assert meta["script_path"] == str(Path(__file__).resolve())
        assert meta["script_sha256"] == hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
        for lib in ("labrig", "numpy", "scipy", "control", "h5py", "rerun_sdk", "python"):
            assert meta[f"version_{lib}"], lib
        assert meta["version_numpy"] == np.__version__
        assert meta["start_time"].endswith("Z") and meta["end_time"] >= meta["start_time"]
        y = back.streams["sensors"].data
        assert y.shape == (2500, 1)
        np.testing.assert_array_equal(
            y[:, 0], np.sin(2 * np.pi * 80.0 * np.arange(2500) / 1000.0))
        np.testing.assert_array_equal(back.streams["actuators"].data[0], [1.5, -2.0])
        kinds = [e.kind for e in back.events]
        assert kinds == ["controller_on", "safe_stop"]
        assert back.events[0].t == 1.25
        res = back.results
        np.testing.assert_array_equal(res.models["beam1"].C, [[2.0]])
        assert res.controllers["k1"].dt == 1e-3
        assert back.headline == ("reduction_80hz", (80.5, "%"))
        assert res.metrics["peak_v"] == (1.0, "V")
        assert res.array_attrs["frf"] == {"unit": "V/V"}


def test_failed_run_records_the_error_and_zeroes_the_rig(tmp_path: Path,
                                                         calibration: Path) -> None:
    rig = BenchRig(calibration)
    with pytest.raises(ZeroDivisionError):
        with Experiment("breaks", rig=rig, out=tmp_path, live="off") as run:
            rig.start()
            rig.step()
            _ = 1 / 0
    assert run.status == "failed" and run.error == "ZeroDivisionError: division by zero"
    assert rig.outputs_v.tolist() == [0.0, 0.0] and rig.sinks == []
    assert not run.rrd_path.exists()
    with open_run(run.path) as back:
        assert back.status == "failed"
        assert back.metadata["error"] == "ZeroDivisionError: division by zero"
        assert "test_experiment.py" in back.metadata["traceback"]
        assert back.events[-1].kind == "safe_stop"
        assert back.streams["sensors"].n_samples == 100


def test_a_failing_safe_stop_fails_the_run(tmp_path: Path, calibration: Path) -> None:
    rig = BenchRig(calibration)
    rig.fail_safe_stop = True
    with Experiment("stuck", rig=rig, out=tmp_path, live="off") as run:
        rig.start()
    assert run.status == "failed"
    with open_run(run.path) as back:
        assert back.metadata["error"] == ("safe stop failed: RuntimeError: amplifier did not "
                                          "answer")
        assert back.events[-1].kind == "safe_stop_failed"


def test_run_without_rig_and_with_an_int_seed(tmp_path: Path) -> None:
    with Experiment("design-study", params={"order": 5}, out=tmp_path, live="off",
                    seeds=42) as run:
        run.metric("gamma", 1.7, "1")
    with open_run(run.path) as back:
        assert back.metadata["seeds"] == {"seed": 42}
        assert back.metadata["rig"] == "" and back.metadata["calibration"] == ""
        assert back.results.metrics["gamma"] == (1.7, "1")


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_git_commit_and_dirty_flag_of_the_scripts_working_tree(tmp_path: Path) -> None:
    repo = tmp_path / "lab"
    repo.mkdir()
    script = repo / "exp.py"
    script.write_text("print('experiment')\n")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@example.org"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "exp.py"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "first"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True,
                          text=True).stdout.strip()
    with Experiment("clean", out=tmp_path / "runs", live="off", script=script) as clean:
        pass
    script.write_text("print('edited')\n")
    with Experiment("dirty", out=tmp_path / "runs", live="off", script=script) as dirty:
        pass
    with open_run(clean.path) as a, open_run(dirty.path) as b:
        assert a.metadata["git_commit"] == head and a.metadata["git_dirty"] == "no"
        assert a.metadata["script"] == "print('experiment')\n"
        assert b.metadata["git_commit"] == head and b.metadata["git_dirty"] == "yes"


def test_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="live must be one of"):
        Experiment("x", live="stream", out=tmp_path)
    with pytest.raises(TypeError, match="lacks \\['sinks', 'safe_stop'\\]"):
        Experiment("x", rig=type("R", (), {"name": "r"})(), out=tmp_path)
    with pytest.raises(ValueError, match="name must be a non-empty string"):
        Experiment(" ", out=tmp_path)
    with pytest.raises(TypeError, match="params must be a mapping"):
        Experiment("x", params=[1, 2], out=tmp_path)
    run = Experiment("x", out=tmp_path, live="off")
    with pytest.raises(Exception, match="not running"):
        run.metric("m", 1.0)
    a, b = new_run_id(), new_run_id()
    assert a != b and len(a) == len("20261212T050102Z-3fa9c1") and a[8] == "T"


CALIBRATIONS = Path(__file__).resolve().parents[1] / "calibrations"


def excitation(rig: Rig, duration_s: float, amplitude_v: float = 20.0) -> dict:
    n = int(round(duration_s * rig.sample_rate_hz))
    t = np.arange(n) / rig.sample_rate_hz
    return {"act2": amplitude_v * np.sin(2 * np.pi * 80.0 * t)}


def test_real_simulated_beam_is_recorded_in_the_run_file_and_the_recording(
        tmp_path: Path) -> None:
    with Rig.open("beam", backend="sim") as rig:
        rig.time_s = 12.0
        with Experiment("beam-sim", rig=rig, out=tmp_path, params={"f_hz": 80.0}) as run:
            assert rig.time_s == 0.0
            first = rig.acquire(0.3, excitation=excitation(rig, 0.3))
            run.event("controller_on", "halfway")
            second = rig.acquire(0.2, excitation=excitation(rig, 0.2, 5.0))
        assert rig.sinks == []
        np.testing.assert_array_equal(rig.daq.power_stage.output_v, 0.0)
        assert not rig.daq.power_stage.enabled.any()
    calibration = CALIBRATIONS / "beam.toml"
    with open_run(run.path) as back:
        meta = back.metadata
        assert meta["rig"] == rig.name and meta["calibration"] == calibration.read_text()
        assert meta["calibration_sha256"] == hashlib.sha256(
            calibration.read_bytes()).hexdigest()
        for name, acq in (("sensors", first), ("sensors_2", second)):
            stream = back.streams[name]
            assert stream.channels == list(rig.sensors) and stream.t0 == acq.t0_s
            np.testing.assert_array_equal(stream.data, acq.sensors)
        np.testing.assert_array_equal(back.streams["actuators_2"].data, second.actuators)
        assert back.streams["sensors_2"].t0 == pytest.approx(0.3)
        events = [(e.kind, e.t) for e in back.events]
        assert ("controller_on", pytest.approx(0.3)) in events
        assert events[-1][0] == "safe_stop"
    data = read_rrd(run.rrd_path)  # the display envelope: min/max per 2 ms of each stream
    _, lo, hi = envelope(data["/rig/sensor"])
    ref = [display_envelope(a.sensors[:, :1], 10) for a in (first, second)]
    np.testing.assert_array_equal(lo, np.concatenate([r[0][:, 0] for r in ref]))
    np.testing.assert_array_equal(hi, np.concatenate([r[1][:, 0] for r in ref]))
    _, lo, hi = envelope(data["/rig/act2"])
    ref = [display_envelope(a.actuators[:, 1:], 10) for a in (first, second)]
    np.testing.assert_array_equal(lo, np.concatenate([r[0][:, 0] for r in ref]))
    np.testing.assert_array_equal(hi, np.concatenate([r[1][:, 0] for r in ref]))


CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from labrig.experiment import Experiment
    from labrig.rig import Rig
    rig = Rig.open("beam", backend="sim")
    n = int(round(0.2 * rig.sample_rate_hz))
    drive = {"act2": 20.0 * np.sin(2 * np.pi * 80.0 * np.arange(n) / rig.sample_rate_hz)}
    try:
        with Experiment("interrupted", rig=rig, out=sys.argv[1]) as run:
            print(run.path, flush=True)
            while True:
                rig.acquire(0.2, excitation=drive, paced=True)
    except KeyboardInterrupt as exc:
        stage = rig.daq.power_stage
        print(json.dumps({"outputs": stage.output_v.tolist(), "enabled": stage.enabled.tolist(),
                          "sinks": len(rig.sinks), "exc": type(exc).__name__}), flush=True)
        rig.close()
        sys.exit(130)
    """
)


@pytest.mark.parametrize(("signum", "error"), [(signal.SIGINT, "KeyboardInterrupt"),
                                               (signal.SIGTERM, "SIGTERM")])
def test_interrupting_a_real_process_aborts_with_outputs_zeroed_and_file_complete(
        tmp_path: Path, signum: int, error: str) -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    path = Path(child.stdout.readline().strip())
    assert path.name == "run.h5"
    # the signal must reach the child inside the acquisition: wait (generously, the machine may be
    # busy) until the live file shows samples; read_run reads again while the child's writer
    # adds the streams (a live file not ready to be read raises RunFileNotReady)
    deadline = time.monotonic() + 60.0

    def has_samples(live: RunFile) -> bool:
        return "sensors" in live.streams and live.streams["sensors"].n_samples > 0

    while not read_run(path, has_samples, wait_s=max(0.0, deadline - time.monotonic())):
        assert time.monotonic() < deadline, "the child wrote no samples within 60 s"
        time.sleep(0.05)
    child.send_signal(signum)
    out, _ = child.communicate(timeout=30)
    assert child.returncode == 130
    state = json.loads(out.strip().splitlines()[-1])
    assert state == {"outputs": [0.0, 0.0], "enabled": [False, False], "sinks": 0,
                     "exc": "RunTerminated" if signum == signal.SIGTERM else "KeyboardInterrupt"}
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "aborted" and f.attrs["error"] == error
        assert f.attrs["end_time"]
        assert f["streams/sensors/data"].shape[0] > 0
        actuators = f["streams/actuators/data"]
        fs = actuators.attrs["sample_rate_hz"]
        k = np.arange(actuators.shape[0]) % int(round(0.2 * fs))
        np.testing.assert_array_equal(actuators[:, 1], 20.0 * np.sin(2 * np.pi * 80.0 * k / fs))
        np.testing.assert_array_equal(actuators[:, 0], 0.0)
        assert f["events"][-1]["kind"].decode() == "safe_stop"
    with open_run(path) as back:
        assert back.effective_status == "aborted"


def test_plate_run_gets_the_5x5_rms_view_of_what_the_run_file_holds(tmp_path: Path) -> None:
    with Rig.open("plate", backend="sim") as rig:
        n = int(round(1.2 * rig.sample_rate_hz))
        drive = {"act13": 30.0 * np.sin(2 * np.pi * 10.533 * np.arange(n) / rig.sample_rate_hz)}
        with Experiment("plate-rms", rig=rig, out=tmp_path) as run:
            rig.acquire(n_samples=n, excitation=drive)
    with open_run(run.path) as back:
        y = back.streams["sensors"].data
        fs = back.streams["sensors"].sample_rate_hz
    data = read_rrd(run.rrd_path)
    (tensor,) = data["/grid/rms"]["Tensor:data"]
    window = int(round(fs))
    last = int(round(data["/grid/rms"]["time"][0] * 1e-9 * fs))
    expected = np.sqrt(np.mean(y[last + 1 - window : last + 1] ** 2, axis=0)).reshape(5, 5)
    np.testing.assert_allclose(np.reshape(tensor[0]["buffer"], (5, 5)), expected, rtol=1e-12)
    assert "RMS per patch (5 x 5)" in blueprint_view_names(run.rrd_path)
