"""labrig: active vibration suppression experiments on flexible structures with piezo patches.

The public entry points are imported lazily, so ``import labrig`` imports neither numpy, scipy,
python-control, h5py nor rerun, and a missing optional part does not break the rest. The version
is the installed distribution's (``importlib.metadata``; pyproject.toml is its one source).

Examples
--------
>>> from importlib.metadata import version
>>> import labrig
>>> labrig.__version__ == version("labrig")
True
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "Rig": "labrig.rig",
    "Experiment": "labrig.experiment",
    "open_run": "labrig.store",
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("labrig")
    except PackageNotFoundError:  # a source tree on sys.path that was never installed
        return "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value = _version()
        globals()["__version__"] = value
        return value
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'labrig' has no attribute {name!r}")


__all__ = ["Experiment", "Rig", "__version__", "open_run"]
