"""The ``labrig`` command line.

Each sub-command is a module of :mod:`labrig.commands` that defines ``add_parser(subparsers)``;
the parser it adds sets ``func(args) -> int``. :data:`COMMANDS` names every sub-command with its
module and one-line help, so ``labrig --help`` lists them all without importing any, and
``labrig COMMAND ...`` imports only ``COMMAND``'s module (and, through it, only the libraries that
command needs: a listing of runs never imports scipy, python-control or rerun).

Examples
--------
>>> import tempfile
>>> from labrig.cli import main
>>> main(["runs", tempfile.mkdtemp()]) == 0  # doctest: +ELLIPSIS
no runs in ...
True
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable, Sequence

from labrig.errors import LabrigError

#: Sub-command name -> (module, one-line help). The help is what ``labrig --help`` shows; it is
#: the same text the module's ``add_parser`` gives (tests/test_cli_startup.py checks both agree).
COMMANDS: dict[str, tuple[str, str]] = {
    "acquire": ("labrig.commands.acquire", "acquire every sensor of a rig for a while"),
    "init": ("labrig.commands.init", "write a lab workspace (calibrations, experiments, runs)"),
    "rigs": ("labrig.commands.rigs", "list the rigs with their channels"),
    "run": ("labrig.commands.run", "run an experiment script of experiments/"),
    "runs": ("labrig.commands.runs", "list the runs in a folder"),
    "show": ("labrig.commands.show", "print one run's metadata, streams, events and results"),
}


def _version() -> str:
    from labrig import __version__

    return f"labrig {__version__}"


class _VersionAction(argparse.Action):
    """``--version``: reads the installed version only when asked (importlib.metadata)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001
        print(_version())
        parser.exit()


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The ``labrig`` argument parser.

    Parameters
    ----------
    commands
        The sub-commands whose module is imported and whose full parser is built; the others get
        a parser with their one-line help only (enough for ``labrig --help``). ``None``: all.

    Returns
    -------
    argparse.ArgumentParser
        The parser; ``parse_args`` gives a namespace whose ``func(args)`` runs the command.

    Examples
    --------
    >>> parser = build_parser(["runs"])
    >>> args = parser.parse_args(["runs", "my-runs"])
    >>> args.command, args.folder
    ('runs', 'my-runs')
    """
    wanted = set(COMMANDS) if commands is None else set(commands)
    parser = argparse.ArgumentParser(
        prog="labrig",
        description="Active vibration suppression experiments on piezo rigs, simulated or real.",
        epilog="'labrig COMMAND --help' describes a command.")
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        if name in wanted:
            importlib.import_module(module_name).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def command_of(argv: Sequence[str]) -> str | None:
    """The sub-command named in ``argv``: its first word not starting with ``-``.

    The top-level options (``--help``, ``--version``) take no value, so the first other word is
    the sub-command.

    Parameters
    ----------
    argv
        The arguments after ``labrig``.

    Returns
    -------
    str or None
        The sub-command's name, or ``None`` when ``argv`` names none.

    Examples
    --------
    >>> command_of(["runs", "--help"]), command_of(["--help"])
    ('runs', None)
    """
    return next((word for word in argv if not word.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    """Run ``labrig`` with ``argv`` (default: ``sys.argv[1:]``) and return its exit code.

    Parameters
    ----------
    argv
        The arguments after ``labrig``, e.g. ``["runs", "runs/"]``.

    Returns
    -------
    int
        0 on success; 2 for a :class:`~labrig.errors.LabrigError` (printed as
        ``labrig: error: ...`` without a traceback) or a usage error; 130 when interrupted;
        otherwise the command's own code.

    Examples
    --------
    >>> main(["rigs"])  # doctest: +ELLIPSIS
    beam: 2 actuators, 1 sensors, daq sim, amplifier sim, 5000 Hz, ...
    0
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    command = command_of(argv)
    parser = build_parser([command] if command in COMMANDS else [])
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except LabrigError as exc:
        print(f"labrig: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("labrig: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
