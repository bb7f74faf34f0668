"""The ``labrig`` command. Each sub-command is a module in :mod:`labrig.commands` that defines
``add_parser(subparsers)``; the parser it adds sets ``func(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from labrig import __version__
from labrig.errors import LabrigError


def build_parser() -> argparse.ArgumentParser:
    import labrig.commands

    parser = argparse.ArgumentParser(
        prog="labrig",
        description="Active vibration suppression experiments on piezo rigs, simulated or real.",
    )
    parser.add_argument("--version", action="version", version=f"labrig {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(labrig.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"labrig.commands.{info.name}")
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
