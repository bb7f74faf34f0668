"""``labrig run NAME [args...]``: run an experiment script of ``experiments/``.

``NAME`` is the script's file name without ``.py`` and with ``-`` for ``_``
(``beam-modes`` runs ``experiments/beam_modes.py``). A script defines
``main(argv: list[str] | None = None) -> int``; the arguments after ``NAME`` are passed to it.
Scripts are looked up in ``$LABRIG_EXPERIMENTS`` (when set), the lab workspace's
``experiments/`` (see :mod:`labrig.workspace`), then the experiments shipped with labrig; the first
folder holding a name wins.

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
import sys
from pathlib import Path

from labrig.blas import one_blas_thread
from labrig.errors import LabrigError
from labrig.workspace import ENV, search_dirs, shipped_dir

ENV_EXPERIMENTS = ENV["experiments"]
#: The experiments shipped with labrig (the repository's experiments/, or the wheel's copy).
SHIPPED_EXPERIMENTS = shipped_dir("experiments")
REPOSITORY_EXPERIMENTS = SHIPPED_EXPERIMENTS  # the name used before the wheel shipped them


def experiments_dirs() -> list[Path]:
    """The folders searched for experiment scripts, first match first.

    Returns
    -------
    list of pathlib.Path
        ``$LABRIG_EXPERIMENTS`` entries, the workspace's ``experiments/``, the shipped folder.

    Examples
    --------
    >>> experiments_dirs()[-1] == SHIPPED_EXPERIMENTS
    True
    """
    return search_dirs("experiments")


def available() -> dict[str, tuple[Path, str]]:
    """The experiments found, read without importing them.

    Returns
    -------
    dict
        Experiment name (file stem with ``-`` for ``_``) -> (script, first line of its
        docstring), the first folder of :func:`experiments_dirs` holding a name winning.

    Examples
    --------
    >>> path, doc = available()["beam-80hz"]
    >>> path.name
    'beam_80hz.py'
    """
    out: dict[str, tuple[Path, str]] = {}
    for folder in experiments_dirs():
        if not folder.is_dir():
            continue
        for path in sorted(folder.glob("*.py")):
            name = path.stem.replace("_", "-")
            if path.name.startswith("_") or name in out:
                continue
            try:
                doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            except (SyntaxError, UnicodeDecodeError, OSError):
                doc = "(cannot be read)"
            out[name] = (path, doc.strip().split("\n")[0])
    return out


def listing() -> str:
    """The list of experiments shown by ``labrig run --help``, with the folder of each.

    Examples
    --------
    >>> print(listing())  # doctest: +ELLIPSIS
    experiments in .../experiments:
      beam-80hz ...
    """
    found = available()
    if not found:
        return "no experiments in " + ", ".join(map(str, experiments_dirs()))
    width = max(len(n) for n in found)
    blocks: dict[Path, list[str]] = {}
    for name, (path, doc) in found.items():
        blocks.setdefault(path.parent, []).append(f"  {name:<{width}}  {doc}")
    return "\n".join(f"experiments in {folder}:\n" + "\n".join(rows)
                     for folder, rows in blocks.items())


def run_experiment(name: str, argv: list[str]) -> int:
    """Import the experiment script ``name`` and return ``main(argv)``, run with OpenBLAS on one
    thread (see the module docstring).

    Parameters
    ----------
    name
        The experiment's name (``beam-80hz`` or ``beam_80hz``), looked up in
        :func:`experiments_dirs`.
    argv
        The script's arguments.

    Returns
    -------
    int
        The script's exit code.

    Raises
    ------
    labrig.errors.LabrigError
        No such experiment (the message lists those found), or a script without ``main``.

    Examples
    --------
    >>> run_experiment("beam-80hz", ["--help"])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    SystemExit: 0
    >>> run_experiment("no-such-experiment", [])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    labrig.errors.LabrigError: no experiment 'no-such-experiment'; experiments in ...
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
    """Run ``args.experiment`` with ``args.args`` (``labrig run``); its exit code."""
    return run_experiment(args.experiment, args.args)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig run`` to the ``labrig`` parser's sub-commands (its epilog lists the
    experiments found)."""
    parser = subparsers.add_parser(
        "run", help="run an experiment script of experiments/",
        description="Run the experiment NAME (experiments/<NAME with - as _>.py, or from "
                    "$LABRIG_EXPERIMENTS); the arguments after NAME go to the script, so "
                    "'labrig run NAME --help' shows the script's own options.",
        epilog=listing(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", metavar="NAME", help="experiment name, e.g. beam-modes")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the experiment")
    parser.set_defaults(func=run)
