"""Errors that reach the user: each names the file, key or argument, and what was expected."""

from __future__ import annotations

from pathlib import Path


class LabrigError(Exception):
    """Base of every error labrig reports to a user (the CLI prints it without a traceback)."""


class ConfigError(LabrigError, ValueError):
    """A bad calibration, model or parameter file.

    ``ConfigError("calibrations/beam.toml", "amplifier.act1.gain_v_per_v",
    "a positive number", -20)`` reads
    ``calibrations/beam.toml: [amplifier.act1] gain_v_per_v must be a positive number, got -20``.
    """

    def __init__(self, path: str | Path | None, key: str, expected: str, got: object = ...):
        self.path = str(path) if path is not None else None
        self.key = key
        self.expected = expected
        self.got = got
        table, _, leaf = key.rpartition(".")
        where = f"[{table}] {leaf}" if table else leaf
        text = f"{where} must be {expected}"
        if got is not ...:
            text += f", got {got!r}"
        if self.path:
            text = f"{self.path}: {text}"
        super().__init__(text)


class SafetyError(LabrigError):
    """The run was stopped to protect the rig (sensor over-range, amplifier fault, watchdog)."""
