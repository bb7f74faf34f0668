"""Backends by name: built-in ones and those a lab registers under the ``labrig.drivers`` group.

A backend is a module (or any object) with ``open_daq(settings: dict, **context) -> Daq`` and/or
``open_amplifier(settings: dict, **context) -> Amplifier``. ``settings`` is the backend's table from
the calibration file; ``context`` carries what the rig layer knows (for instance the simulated DAQ
an amplifier should act on). Register one in a package's ``pyproject.toml``::

    [project.entry-points."labrig.drivers"]
    mydaq = "mylab.mydaq"
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

ENTRY_POINT_GROUP = "labrig.drivers"

_BUILTIN: dict[str, str] = {
    "sim": "drivers.sim",
    "nidaq": "drivers.nidaq",
    "canamp": "drivers.canamp",
}
_registered: dict[str, Any] = {}


def register(name: str, backend: Any) -> None:
    """Register ``backend`` (an object with ``open_daq`` and/or ``open_amplifier``) as ``name``."""
    _registered[name] = backend


def available() -> list[str]:
    """Names of every backend known: built-in, registered, and from entry points."""
    names = set(_BUILTIN) | set(_registered)
    names |= {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}
    return sorted(names)


def get(name: str) -> Any:
    """The backend called ``name``; a ``KeyError`` naming the known backends if there is none."""
    if name in _registered:
        return _registered[name]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            backend = ep.load()
            _registered[name] = backend
            return backend
    if name in _BUILTIN:
        backend = importlib.import_module(_BUILTIN[name])
        _registered[name] = backend
        return backend
    raise KeyError(f"unknown driver backend {name!r}; known: {', '.join(available())}")
