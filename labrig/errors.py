"""Errors that reach the user: each names the file, key or argument, and what was expected.

The ``labrig`` command prints a :class:`LabrigError` as ``labrig: error: <message>`` without a
traceback and exits with code 2.

Examples
--------
>>> try:
...     raise SafetyError("sensor over-range on sen13 at 2.41 s; outputs zeroed")
... except LabrigError as exc:
...     print(exc)
sensor over-range on sen13 at 2.41 s; outputs zeroed
"""

from __future__ import annotations

from pathlib import Path


class LabrigError(Exception):
    """Base of every error labrig reports to a user (the CLI prints it without a traceback).

    Examples
    --------
    >>> issubclass(ConfigError, LabrigError) and issubclass(SafetyError, LabrigError)
    True
    """


class ConfigError(LabrigError, ValueError):
    """A bad calibration, model or parameter file (also a ``ValueError``).

    Parameters
    ----------
    path
        The file, or ``None`` when there is none (e.g. a rig name that was not found).
    key
        The dotted key, ``"table.subtable.leaf"``; shown as ``[table.subtable] leaf``.
    expected
        What the key must be, read after "must be".
    got
        The value found, shown with ``repr``; leave it out when there is none.

    Examples
    --------
    >>> print(ConfigError("calibrations/beam.toml", "amplifier.act1.gain_v_per_v",
    ...                   "a positive number", -20))
    calibrations/beam.toml: [amplifier.act1] gain_v_per_v must be a positive number, got -20
    >>> print(ConfigError(None, "rig", "a known rig name", "bem"))
    rig must be a known rig name, got 'bem'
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
    """The run was stopped to protect the rig (sensor over-range, amplifier fault, watchdog).

    The outputs are at zero and the amplifiers disabled when it is raised.

    Examples
    --------
    >>> str(SafetyError("amplifier fault on act1"))
    'amplifier fault on act1'
    """
