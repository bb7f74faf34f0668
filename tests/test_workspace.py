"""Lab workspaces (``labrig init``): what one holds, and that labrig finds its files first, below
$LABRIG_CALIBRATIONS / $LABRIG_EXPERIMENTS and above the shipped ones, from any folder inside it.
The end-to-end run from an installed wheel is tests/test_packaging.py."""

from __future__ import annotations

import pytest

from labrig.calibration import find_calibration, list_calibrations, load_calibration
from labrig.cli import main
from labrig.commands.run import SHIPPED_EXPERIMENTS, available, run_experiment
from labrig.errors import LabrigError
from labrig.workspace import find_workspace, init_workspace, search_dirs, shipped_dir


@pytest.fixture
def lab(tmp_path, monkeypatch):
    monkeypatch.delenv("LABRIG_CALIBRATIONS", raising=False)
    monkeypatch.delenv("LABRIG_EXPERIMENTS", raising=False)
    return init_workspace(tmp_path / "lab")


def test_init_copies_the_shipped_files_and_writes_readme_gitignore_and_marker(lab, capsys) -> None:
    for kind, pattern in (("calibrations", "*.toml"), ("experiments", "*.py")):
        shipped = sorted(p.name for p in shipped_dir(kind).glob(pattern))
        assert sorted(p.name for p in (lab / kind).iterdir()) == shipped
        for name in shipped:
            assert (lab / kind / name).read_bytes() == (shipped_dir(kind) / name).read_bytes()
    assert (lab / "runs").is_dir() and not any((lab / "runs").iterdir())
    assert "/runs/" in (lab / ".gitignore").read_text().splitlines()
    assert "[workspace]" in (lab / "labrig.toml").read_text()
    assert "labrig run beam-80hz --all" in (lab / "README.md").read_text()


def test_init_refuses_to_overwrite_unless_forced(lab, capsys) -> None:
    (lab / "calibrations" / "beam.toml").write_text("# edited\n")
    assert main(["init", str(lab)]) == 2
    assert "already holds labrig.toml" in capsys.readouterr().err
    assert (lab / "calibrations" / "beam.toml").read_text() == "# edited\n"
    assert main(["init", str(lab), "--force"]) == 0
    assert (lab / "calibrations" / "beam.toml").read_text() != "# edited\n"
    with pytest.raises(LabrigError, match="exists and is not a folder"):
        init_workspace(lab / "labrig.toml")


def test_inside_a_workspace_its_calibrations_come_first(lab, tmp_path, monkeypatch) -> None:
    edited = (lab / "calibrations" / "beam.toml").read_text().replace(
        'description = "Steel cantilever', '# description = "Steel cantilever', 1).replace(
        'name = "beam"', 'name = "beam"\ndescription = "our beam, re-measured"', 1)
    (lab / "calibrations" / "beam.toml").write_text(edited)
    monkeypatch.chdir(lab / "runs")                 # anywhere below the workspace
    assert find_workspace() == lab
    assert find_calibration("beam") == lab / "calibrations" / "beam.toml"
    assert load_calibration(find_calibration("beam")).description == "our beam, re-measured"
    assert search_dirs("calibrations") == [lab / "calibrations", shipped_dir("calibrations")]

    override = tmp_path / "override"
    override.mkdir()
    (override / "beam.toml").write_text(edited)
    monkeypatch.setenv("LABRIG_CALIBRATIONS", str(override))
    assert find_calibration("beam") == override / "beam.toml"
    assert list_calibrations()["plate"] == lab / "calibrations" / "plate.toml"

    monkeypatch.chdir(tmp_path)                     # outside: the shipped files
    monkeypatch.delenv("LABRIG_CALIBRATIONS")
    assert find_workspace() is None
    assert find_calibration("beam") == shipped_dir("calibrations") / "beam.toml"


def test_inside_a_workspace_its_experiments_come_first(lab, monkeypatch, capsys) -> None:
    (lab / "experiments" / "lab_only.py").write_text(
        '"""An experiment only this lab has."""\n'
        "def main(argv=None):\n"
        "    print('lab only', argv)\n"
        "    return 0\n")
    (lab / "experiments" / "beam_modes.py").write_text(
        '"""The lab\'s own beam-modes."""\ndef main(argv=None):\n    return 7\n')
    monkeypatch.chdir(lab)
    found = available()
    assert found["lab-only"][0] == lab / "experiments" / "lab_only.py"
    assert found["beam-modes"] == (lab / "experiments" / "beam_modes.py",
                                   "The lab's own beam-modes.")
    assert run_experiment("beam-modes", []) == 7
    assert main(["run", "lab-only", "x"]) == 0
    assert "lab only ['x']" in capsys.readouterr().out
    (lab / "experiments" / "plate_model.py").unlink()  # a lab may drop one: the shipped one shows
    assert available()["plate-model"][0] == SHIPPED_EXPERIMENTS / "plate_model.py"
