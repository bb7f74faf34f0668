"""The link from the simulated CAN node to a physical power stage (duck-typed).

The stage is ``drivers.sim.PowerStage`` or anything with the same surface: ``channels``,
``enable(indices)``, ``disable(indices)``, ``configure(gain_v_per_v=..., limits_v=...)``,
``clear_faults()``, and arrays ``gain_v_per_v``, ``limits_v``, ``output_v``, ``temperature_c`` and a
list ``faults`` of ``drivers.base.Fault``. Node channel ``i`` is stage channel ``i``.

Example::

    >>> from drivers.sim.power import PowerStage
    >>> link = PowerStageLink(PowerStage(["ao0", "ao1"]), 2)
    >>> link.set_gain([1], 20.0); link.stage.gain_v_per_v.tolist()
    [1.0, 20.0]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.base import Fault

_REQUIRED = ("channels", "enable", "disable", "configure", "clear_faults", "gain_v_per_v",
             "limits_v", "output_v", "faults")


class PowerStageLink:
    """Commands ``stage`` on behalf of a node with ``channels`` channels. Every operation is done
    when it returns (``wait`` is for the same surface across processes, see
    :class:`drivers.canamp.nodeproc.RemoteStage`)."""

    def __init__(self, stage: Any, channels: int) -> None:
        missing = [name for name in _REQUIRED if not hasattr(stage, name)]
        if missing:
            raise TypeError(f"power_stage lacks {missing}; expected a drivers.sim PowerStage")
        if len(stage.channels) < channels:
            raise ValueError(
                f"power_stage has {len(stage.channels)} channels, the node {channels}"
            )
        self.stage = stage

    def enable(self, indices: Sequence[int], wait: bool = True) -> None:
        self.stage.enable(list(indices))

    def disable(self, indices: Sequence[int], wait: bool = True) -> None:
        self.stage.disable(list(indices))

    def set_gain(self, indices: Sequence[int], gain_v_per_v: float, wait: bool = True) -> None:
        gain = np.array(self.stage.gain_v_per_v, dtype=float)
        gain[list(indices)] = gain_v_per_v
        self.stage.configure(gain_v_per_v=gain)

    def set_limits(self, indices: Sequence[int], low_v: float, high_v: float,
                   wait: bool = True) -> None:
        limits = np.array(self.stage.limits_v, dtype=float)
        limits[list(indices)] = (low_v, high_v)
        self.stage.configure(limits_v=limits)

    def clear_faults(self, indices: Sequence[int], wait: bool = True) -> None:
        """Clear latched faults; the stage clears every channel's at once."""
        self.stage.clear_faults()

    def output_v(self, index: int) -> float:
        return float(self.stage.output_v[index])

    def temperature_c(self, index: int) -> float | None:
        temperature = getattr(self.stage, "temperature_c", None)
        return None if temperature is None else float(temperature[index])

    def faults(self, index: int) -> dict[str, bool]:
        fault = Fault(self.stage.faults[index])
        return {
            "output_trip": bool(fault & Fault.OUTPUT_TRIP),
            "over_temperature": bool(fault & Fault.OVER_TEMPERATURE),
            "over_current": bool(fault & Fault.OVER_CURRENT),
        }
