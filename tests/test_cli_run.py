"""``labrig run``: experiments are listed, found by name, and get their arguments."""

from __future__ import annotations

import pytest
from _rigfiles import shipped, write_calibration

from labrig.cli import main


def test_run_help_lists_the_experiments(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "beam-modes" in out and "Resonance frequencies of the beam" in out


def test_run_passes_arguments_and_returns_the_exit_code(tmp_path, monkeypatch, capsys) -> None:
    (tmp_path / "echo_args.py").write_text(
        '"""Print the arguments."""\n'
        "def main(argv=None):\n"
        "    print('got', argv)\n"
        "    return 3 if argv and argv[0] == '--fail' else 0\n")
    (tmp_path / "no_main.py").write_text('"""No main here."""\n')
    monkeypatch.setenv("LABRIG_EXPERIMENTS", str(tmp_path))
    assert main(["run", "echo-args", "--x", "1", "extra"]) == 0
    assert "got ['--x', '1', 'extra']" in capsys.readouterr().out
    assert main(["run", "echo_args", "--fail"]) == 3
    assert main(["run", "no-main"]) == 2
    assert "must define main(argv)" in capsys.readouterr().err
    assert main(["run", "missing"]) == 2
    assert "no experiment 'missing'" in capsys.readouterr().err


def test_beam_modes_finds_the_plant_resonances(tmp_path, capsys) -> None:
    data = shipped("beam")
    data["plant"] = {"source": "placeholder"}  # the five documented placeholder modes
    rig = write_calibration(tmp_path, data, "beam")
    figure = tmp_path / "modes.png"
    assert main(["run", "beam-modes", "--rig", str(rig), "--period", "4", "--periods", "2",
                 "--figure", str(figure)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    errors = [abs(float(r[4])) for r in rows]
    assert len(rows) == 5, out  # the five placeholder modes between 4.5 and 533 Hz
    assert max(errors[1:]) < 0.3 and errors[0] < 2.0, out  # resolution 0.25 Hz at 7.35 Hz
    assert "not found" not in out and figure.stat().st_size > 10_000
