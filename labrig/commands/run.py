"""``labrig run NAME [args...]``: run an experiment script of ``experiments/``.

``NAME`` is the script's file name without ``.py`` and with ``-`` for ``_``
(``beam-modes`` runs ``experiments/beam_modes.py``). A script defines
``main(argv: list[str] | None = None) -> int``; the arguments after ``NAME`` are passed to it.
The folder is ``$LABRIG_EXPERIMENTS`` when set, else the repository's ``experiments/``.

The script runs inside :func:`labrig.blas.one_blas_thread` (OpenBLAS on one thread for the whole
process): the rig's real-time loop thread shares the cores with whatever BLAS does meanwhile
(identification, synthesis, analysis of the last block), and spinning OpenBLAS worker threads
take those cores from it and delay its ticks; the small matrices of these scripts gain nothing
from BLAS threads anyway. Scripts that want parallel work start processes (as
``plate-controllers`` does for its design starts).

Example::

    $ labrig run beam-modes --help
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import os
import sys
from pathlib import Path

from labrig.blas import one_blas_thread
from labrig.errors import LabrigError

ENV_EXPERIMENTS = "LABRIG_EXPERIMENTS"
REPOSITORY_EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def experiments_dir() -> Path:
    """The folder of experiment scripts."""
    env = os.environ.get(ENV_EXPERIMENTS)
    return Path(env).expanduser() if env else REPOSITORY_EXPERIMENTS


def available() -> dict[str, tuple[Path, str]]:
    """Experiment name -> (script, first line of its docstring), read without importing."""
    out = {}
    folder = experiments_dir()
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*.py")):
        if path.name.startswith("_"):
            continue
        try:
            doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        except (SyntaxError, UnicodeDecodeError, OSError):
            doc = "(cannot be read)"
        out[path.stem.replace("_", "-")] = (path, doc.strip().split("\n")[0])
    return out


def listing() -> str:
    """The list of experiments shown by ``labrig run --help``."""
    found = available()
    if not found:
        return f"no experiments in {experiments_dir()}"
    width = max(len(n) for n in found)
    rows = [f"  {name:<{width}}  {doc}" for name, (_, doc) in found.items()]
    return f"experiments in {experiments_dir()}:\n" + "\n".join(rows)


def run_experiment(name: str, argv: list[str]) -> int:
    """Import ``experiments/<name>.py`` and return ``main(argv)``, run with OpenBLAS on one
    thread (see the module docstring).

    Example::

        status = run_experiment("beam-80hz", ["--all", "--out", "runs"])
    """
    found = available()
    key = name.replace("_", "-")
    if key not in found:
        raise LabrigError(f"no experiment {name!r}; {listing()}")
    path = found[key][0]
    module_name = f"labrig_experiment_{path.stem}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
        main = getattr(module, "main", None)
        if not callable(main):
            raise LabrigError(f"{path}: an experiment script must define main(argv) -> int")
        with one_blas_thread():
            return int(main(list(argv)) or 0)
    finally:
        sys.modules.pop(module_name, None)


def run(args: argparse.Namespace) -> int:
    return run_experiment(args.experiment, args.args)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run an experiment script of experiments/",
        description="Run the experiment NAME (experiments/<NAME with - as _>.py, or from "
                    "$LABRIG_EXPERIMENTS); the arguments after NAME go to the script, so "
                    "'labrig run NAME --help' shows the script's own options.",
        epilog=listing(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", metavar="NAME", help="experiment name, e.g. beam-modes")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the experiment")
    parser.set_defaults(func=run)
