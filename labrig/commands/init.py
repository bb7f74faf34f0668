"""``labrig init DIR``: write a lab workspace (see :mod:`labrig.workspace`).

The workspace holds copies of the shipped calibrations and experiments, which the lab edits and
versions, and an empty ``runs/``; started in it (or below it), labrig finds its files first.

Examples
--------
>>> import tempfile
>>> from labrig.cli import main
>>> main(["init", tempfile.mkdtemp() + "/lab"])  # doctest: +ELLIPSIS
lab workspace .../lab:
  calibrations/  beam.toml, plate.toml
  experiments/   beam_80hz.py, ...
  runs/
next: cd .../lab && labrig rigs
0
"""

from __future__ import annotations

import argparse
import shlex

from labrig.workspace import init_workspace


def run(args: argparse.Namespace) -> int:
    """Write the workspace ``args.folder`` and print what it holds.

    Parameters
    ----------
    args
        ``folder`` (str) and ``force`` (bool), as parsed by :func:`add_parser`'s parser.

    Returns
    -------
    int
        0 (a folder that cannot be written raises :class:`~labrig.errors.LabrigError`).
    """
    root = init_workspace(args.folder, force=args.force)
    print(f"lab workspace {root}:")
    for kind in ("calibrations", "experiments"):
        names = ", ".join(sorted(p.name for p in (root / kind).iterdir() if p.is_file()))
        print(f"  {kind + '/':<14} {names}")
    print("  runs/")
    print(f"next: cd {shlex.quote(str(root))} && labrig rigs")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig init`` to the ``labrig`` parser's sub-commands."""
    parser = subparsers.add_parser(
        "init", help="write a lab workspace (calibrations, experiments, runs)",
        description="Write a lab workspace into DIR: copies of the shipped calibrations/ and "
                    "experiments/ to edit and version, an empty runs/, a README.md, a .gitignore "
                    "and the marker labrig.toml. Started in DIR or below it, labrig looks up rig "
                    "and experiment names in DIR first ($LABRIG_CALIBRATIONS and "
                    "$LABRIG_EXPERIMENTS still come before it).")
    parser.add_argument("folder", metavar="DIR", help="the workspace folder (created if needed)")
    parser.add_argument("--force", action="store_true",
                        help="overwrite files of an earlier workspace in DIR")
    parser.set_defaults(func=run)
