"""Start-up of the ``labrig`` command: each command imports only what it needs.

Each check runs a fresh Python process (the imports of this test session would hide a module
imported at start-up) and reads ``sys.modules`` after the command has run; timings are in
benchmarks/bench_startup.py, not here.
"""

from __future__ import annotations

import argparse
import json
import pkgutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

import labrig.commands
from labrig.cli import COMMANDS, build_parser, command_of
from labrig.store import RunWriter

#: Libraries whose import alone takes from a tenth of a second to seconds.
HEAVY = ("numpy", "scipy", "h5py", "control", "matplotlib", "rerun", "cvxpy", "slycot", "can",
         "cantools")

PROBE = """
import contextlib, io, json, sys
from labrig.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(HEAVY))
print(json.dumps({"code": code, "heavy": heavy, "out": out.getvalue()}))
"""


def probe(*argv: str, cwd: Path | None = None) -> dict:
    """Run ``labrig argv`` in a fresh interpreter; its exit code, output and heavy imports."""
    code = f"HEAVY = {HEAVY!r}\n{PROBE}"
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          cwd=cwd, timeout=120, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_import_labrig_imports_nothing_heavy() -> None:
    done = subprocess.run([sys.executable, "-c", "import sys, labrig; print(*sys.modules)"],
                          capture_output=True, text=True, check=True)
    loaded = {m.split(".")[0] for m in done.stdout.split()}
    assert loaded.isdisjoint(HEAVY), loaded & set(HEAVY)


def test_help_lists_every_command_without_importing_any() -> None:
    result = probe("--help")
    assert result["code"] == 0 and result["heavy"] == []
    for name, (_, help_text) in COMMANDS.items():
        assert f"{name}" in result["out"] and help_text in result["out"]


def test_rigs_and_init_import_nothing_heavy(tmp_path) -> None:
    assert probe("rigs")["heavy"] == []
    result = probe("init", str(tmp_path / "lab"))
    assert result["code"] == 0 and result["heavy"] == []


def test_runs_and_show_read_run_files_without_scipy_control_or_rerun(tmp_path) -> None:
    with RunWriter(tmp_path / "r1" / "run.h5", {"experiment": "demo", "run_id": "r1"}) as w:
        w.open_stream("sensors", ["sensor"], ["V"], sample_rate_hz=100.0)
        w.write_block("sensors", np.ones((10, 1)))
    for argv in (("runs", str(tmp_path)), ("show", "r1", "--folder", str(tmp_path))):
        result = probe(*argv)
        assert result["code"] == 0 and "demo" in result["out"]
        assert set(result["heavy"]) <= {"numpy", "h5py"}, (argv, result["heavy"])


def test_python_dash_m_labrig_runs_the_command_and_reports_the_installed_version() -> None:
    done = subprocess.run([sys.executable, "-m", "labrig", "--version"], capture_output=True,
                          text=True, check=True)
    assert done.stdout.strip() == f"labrig {version('labrig')}"
    bad = subprocess.run([sys.executable, "-m", "labrig", "no-such-command"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "invalid choice: 'no-such-command'" in bad.stderr


def test_every_command_module_is_listed_with_the_help_its_parser_gives() -> None:
    modules = {m.name for m in pkgutil.iter_modules(labrig.commands.__path__)
               if not m.name.startswith("_")}
    assert modules == {module.rpartition(".")[2] for module, _ in COMMANDS.values()}
    parser = build_parser()  # every module's full parser
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    shown = {choice.dest: choice.help for choice in sub._choices_actions}
    assert shown == {name: help_text for name, (_, help_text) in COMMANDS.items()}


@pytest.mark.parametrize(("argv", "expected"), [
    (["runs", "x"], "runs"), (["--help"], None), ([], None), (["-h", "rigs"], "rigs")])
def test_the_command_is_the_first_word_that_is_not_an_option(argv, expected) -> None:
    assert command_of(argv) == expected
