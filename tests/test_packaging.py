"""The built wheel, installed outside the repository, runs the main job with the files it ships,
and a lab workspace made by ``labrig init`` takes precedence over them.

This is the slow test of the suite (about 1.5-2.5 min on two busy cores). To stay that fast it
builds the wheel with ``pip wheel --no-deps`` (the build backend, hatchling, comes from pip's
cache) and installs it with ``--no-deps`` into a fresh virtual environment whose dependencies are
this environment's: a ``.pth`` file in the new environment names this one's site-packages.
(``python -m venv --system-site-packages`` would not do: from a virtual environment it links the
base interpreter's site-packages, not the environment's.) Paths in a ``.pth`` file are added
as plain entries, so this environment's editable install of labrig (its own ``.pth`` hook) is
not active there, and the test checks that ``labrig`` is imported from the new environment.
The main job runs shortened (short identification records, one design start, a 4 s test), as
tests/test_experiment_beam.py runs it.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
from pathlib import Path

import pytest

from labrig.store import iter_run_files, open_run

ROOT = Path(__file__).resolve().parents[1]
MAIN_JOB = ["run", "beam-80hz", "--all", "--seed", "3", "--live", "off", "--quiet",
            "--identify-args", "--periods 3 --validation-periods 2",
            "--design-args", "--starts 0 --workers 1 --no-reference",
            "--duration", "4", "--switch-on", "2", "--settle", "0.5", "--fade-in", "0.2"]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LABRIG_CALIBRATIONS", "LABRIG_EXPERIMENTS", "VIRTUAL_ENV")}
    env["OPENBLAS_NUM_THREADS"] = "1"
    return env


def _run(argv: list[str], cwd: Path, timeout: float = 900) -> str:
    """Run ``argv``; it must succeed. The timeout only guards against a hang: at a load
    average of 28 on two cores one shortened chain took more than 240 s."""
    done = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, f"{argv}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel built from this repository; its bin/."""
    base = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(base / "dist"),
          str(ROOT)], cwd=base)
    (wheel,) = (base / "dist").glob("labrig-*.whl")
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=base)
    python = venv / "bin" / "python"
    purelib = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_path("
                         "'purelib'))"], cwd=base).strip())
    (purelib / "project_dependencies.pth").write_text(
        "\n".join(site.getsitepackages()) + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
          "--quiet", str(wheel)], cwd=base)
    return venv / "bin"


def _chain(folder: Path) -> dict[str, dict]:
    """experiment -> metadata of each run in ``folder``'s runs/."""
    out = {}
    for path in iter_run_files(folder / "runs"):
        with open_run(path) as run:
            assert run.status == "completed", (path, run.status)
            out[run.experiment] = dict(run.metadata)
    return out


@pytest.mark.slow
@pytest.mark.timeout(2400)  # a hang guard: two chains are about 1 min of CPU, minutes of wall
                            # time on a busy machine
def test_the_wheel_runs_the_main_job_from_an_empty_folder_and_from_a_workspace(
        installed, tmp_path) -> None:
    labrig = str(installed / "labrig")
    where = _run([str(installed / "python"), "-c", "import labrig; print(labrig.__file__)"],
                 cwd=tmp_path)
    assert str(installed.parent) in where, where  # the wheel's labrig, not this repository's

    empty = tmp_path / "empty"
    empty.mkdir()
    printed = _run([labrig, *MAIN_JOB], cwd=empty)
    assert "reduction:" in printed
    runs = _chain(empty)
    assert set(runs) == {"beam-identify", "beam-design", "beam-80hz"}
    shipped = installed.parent / "lib"
    assert Path(runs["beam-80hz"]["calibration_path"]).is_relative_to(shipped)
    assert "/labrig/_data/calibrations/beam.toml" in runs["beam-80hz"]["calibration_path"]
    assert "/labrig/_data/experiments/beam_80hz.py" in runs["beam-80hz"]["script_path"]

    lab = (tmp_path / "lab").resolve()
    assert "lab workspace" in _run([labrig, "init", str(lab)], cwd=tmp_path)
    calibration = (lab / "calibrations" / "beam.toml").resolve()
    text = calibration.read_text()
    edited = text.replace('[rig]\n', '[rig]\n# edited by the lab: our beam\n', 1)
    assert edited != text
    calibration.write_text(edited)
    listing = _run([labrig, "rigs"], cwd=lab / "runs")  # anywhere below the workspace
    assert f"file: {calibration}" in listing
    printed = _run([labrig, *MAIN_JOB], cwd=lab)
    assert "reduction:" in printed
    runs = _chain(lab)
    assert set(runs) == {"beam-identify", "beam-design", "beam-80hz"}
    for meta in runs.values():
        assert meta["calibration_path"] == str(calibration)
        assert "# edited by the lab: our beam" in meta["calibration"]
    assert runs["beam-80hz"]["script_path"] == str(lab / "experiments" / "beam_80hz.py")
    assert runs["beam-identify"]["script_path"] == str(lab / "experiments" / "beam_identify.py")
