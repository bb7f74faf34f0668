"""labrig: active vibration suppression experiments on flexible structures with piezo patches.

The public entry points are imported lazily, so ``import labrig`` stays fast and a missing optional
part does not break the rest.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "Rig": "labrig.rig",
    "Experiment": "labrig.experiment",
    "open_run": "labrig.store",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'labrig' has no attribute {name!r}")


__all__ = ["Experiment", "Rig", "__version__", "open_run"]
