"""``labrig runs`` and ``labrig show`` on real run files: finished, failed, killed and live."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
from test_store import WRITER

from labrig.cli import main
from labrig.commands.runs import format_duration
from labrig.commands.show import resolve_run
from labrig.errors import LabrigError
from labrig.experiment import Experiment
from labrig.store import open_run


def make_runs(folder: Path) -> list[Experiment]:
    runs = []
    with Experiment("beam-80hz", out=folder, live="off", params={"f_hz": 80.0},
                    seeds={"noise": 5}) as run:
        for sink in run.sinks:
            sink.open_stream("sensors", ["sensor"], ["V"], 1000.0)
            sink.write_block("sensors", np.linspace(-1.0, 1.0, 2001)[:, None])
        run.event("controller_on", "K5 engaged", t=0.5)
        run.save_model("beam2", control.ss([[-1.0, 0], [0, -2.0]], [[1.0], [1.0]],
                                           [[1.0, 1.0]], [[0.0]], 0, inputs=["act1"],
                                           outputs=["sensor"]))
        run.headline("reduction_80hz", 81.5, "%")
    runs.append(run)
    with pytest.raises(RuntimeError):
        with Experiment("plate-distributed", out=folder, live="off") as failed:
            raise RuntimeError("amplifier fault on act07")
    runs.append(failed)
    return runs


def test_runs_lists_id_experiment_status_duration_headline(tmp_path: Path, capsys) -> None:
    good, failed = make_runs(tmp_path)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "run.h5").write_text("not a run")
    assert main(["runs", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["ID", "EXPERIMENT", "STATUS", "DURATION", "HEADLINE"]
    by_id = {line.split()[0]: line for line in lines[1:]}
    assert by_id[good.id].split()[1:3] == ["beam-80hz", "completed"]
    assert "reduction_80hz = 81.5 %" in by_id[good.id]
    assert by_id[failed.id].split()[1:3] == ["plate-distributed", "failed"]
    assert "unreadable" in by_id["junk"]
    assert main(["runs", str(tmp_path / "nothing")]) == 2
    assert "no such folder of runs" in capsys.readouterr().err


def test_show_by_path_by_id_and_by_prefix(tmp_path: Path, capsys, monkeypatch) -> None:
    good, failed = make_runs(tmp_path / "runs")
    assert main(["show", str(good.path)]) == 0
    text = capsys.readouterr().out
    assert f"run {good.id}" in text and "status       completed" in text
    assert "f_hz = 80.0" in text and "noise=5" in text
    assert "sensors: 2001 samples x 1 channels, 1000 Hz" in text
    row = next(line for line in text.splitlines() if line.strip().startswith("sensor "))
    assert row.split() == ["sensor", "V", "0", "0.5776", "-1", "1"]
    assert "0.5000 s  controller_on  K5 engaged" in text
    assert ("model       beam2: 2 states, inputs (act1), outputs (sensor), continuous"
            in text)
    assert "metric      reduction_80hz = 81.5 %  (headline)" in text
    monkeypatch.chdir(tmp_path)
    assert main(["show", failed.id]) == 0
    text = capsys.readouterr().out
    assert "status       failed" in text
    assert "error        RuntimeError: amplifier fault on act07" in text
    assert resolve_run(good.id[:-3]) == Path("runs") / good.id / "run.h5"
    assert resolve_run(str(good.folder)) == good.path
    with pytest.raises(LabrigError, match="ambiguous run id"):
        resolve_run(good.id[:4])
    assert main(["show", "no-such-run"]) == 2
    assert "no-such-run: no such run file or run id in runs" in capsys.readouterr().err


def test_show_follows_a_live_run_and_reports_a_killed_one(tmp_path: Path, capsys) -> None:
    path = tmp_path / "live.h5"
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path), "fast"],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    try:
        for line in child.stdout:
            if int(line) > 0:
                break
        assert main(["show", str(path)]) == 0
        text = capsys.readouterr().out
        assert f"status       running (writer pid {child.pid}" in text
        assert "sensors: " in text and "0.0000 s  start  child writer" in text
        assert main(["runs", str(tmp_path)]) == 0
        assert "running" in capsys.readouterr().out
    finally:
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=10)
    assert main(["runs", str(tmp_path)]) == 0
    assert "interrupted" in capsys.readouterr().out
    assert main(["show", str(path)]) == 0
    assert "its writer is gone" in capsys.readouterr().out


def test_labrig_command_in_a_subprocess(tmp_path: Path) -> None:
    make_runs(tmp_path)
    done = subprocess.run([sys.executable, "-m", "labrig.cli", "runs", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "beam-80hz" in done.stdout


def test_format_duration() -> None:
    assert format_duration(12.34) == "12.3 s"
    assert format_duration(245.0) == "4 min 05 s"
    assert format_duration(7380.0) == "2 h 03 min"


def test_acquire_records_a_run_with_its_seeds(tmp_path: Path, capsys) -> None:
    out = tmp_path / "runs"
    assert main(["acquire", "beam", "--duration", "0.2", "--excite", "act2:noise:3",
                 "--out", str(out), "--live", "off", "--quiet"]) == 0
    printed = capsys.readouterr().out
    (folder,) = list(out.iterdir())
    assert f"run {folder.name}: {folder / 'run.h5'}" in printed
    assert not (folder / "run.rrd").exists()
    with open_run(folder / "run.h5") as run:
        assert run.status == "completed" and run.experiment == "acquire-beam"
        seed = run.metadata["seeds"]["excite_act2"]
        assert run.metadata["parameters"]["excite"] == [f"act2:noise:3:{seed}"]
        drive = run.streams["actuators"]["act2"]
        np.testing.assert_array_equal(drive, 3.0 * np.random.default_rng(seed).standard_normal(
            drive.shape[0]))
        assert run.streams["sensors"].shape == (1000, 1)
        name, metric = run.headline
        assert name == "rms_sensor" and metric.unit == "V"
        assert metric.value == pytest.approx(np.sqrt(np.mean(run.streams["sensors"].data ** 2)))
    assert main(["runs", str(out)]) == 0
    assert "acquire-beam  completed" in capsys.readouterr().out


def test_acquire_saves_the_recording_and_refuses_typos_before_starting(tmp_path: Path,
                                                                       capsys) -> None:
    out = tmp_path / "runs"
    assert main(["acquire", "beam", "--duration", "0.1", "--out", str(out), "--quiet"]) == 0
    (folder,) = list(out.iterdir())
    assert (folder / "run.rrd").is_file()
    assert f"recording: {folder / 'run.rrd'}" in capsys.readouterr().out
    assert main(["acquire", "beam", "--duration", "0.1", "--excite", "act9:dc:1",
                 "--out", str(out)]) == 2
    assert "'act9' is not an actuator" in capsys.readouterr().err
    assert main(["acquire", "beam", "--duration", "0", "--out", str(out)]) == 2
    assert len(list(out.iterdir())) == 1
