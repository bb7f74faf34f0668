"""The simulated piezo amplifier: the :class:`drivers.base.Amplifier` commanding a power stage."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.base import Amplifier, AmplifierStatus
from drivers.sim.power import PowerStage


class SimAmplifier(Amplifier):
    """An amplifier whose channels ``channels`` are the channels of ``power_stage``, in order.

    Example:
        >>> stage = PowerStage(["ao0", "ao1"])
        >>> amp = SimAmplifier(stage, ["act1", "act2"], gain_v_per_v=[20.0, 20.0])
        >>> amp.enable(); amp.status().ok, amp.gain_v_per_v.tolist()
        (True, [20.0, 20.0])
    """

    def __init__(
        self,
        power_stage: PowerStage,
        channels: Sequence[str],
        *,
        gain_v_per_v: Sequence[float] | None = None,
        limits_v: Sequence[Sequence[float]] | None = None,
        bandwidth_hz: float | Sequence[float] | None = None,
        slew_rate_v_per_s: float | Sequence[float] | None = None,
    ):
        if len(channels) != len(power_stage.channels):
            raise ValueError(
                f"channels names {len(channels)} amplifier channels but the power stage has "
                f"{len(power_stage.channels)}")
        self.channels = tuple(channels)
        self.power_stage = power_stage
        power_stage.configure(gain_v_per_v=gain_v_per_v, limits_v=limits_v,
                              bandwidth_hz=bandwidth_hz, slew_rate_v_per_s=slew_rate_v_per_s)

    @property
    def gain_v_per_v(self) -> np.ndarray:
        """Voltage gain per channel (V/V)."""
        return self.power_stage.gain_v_per_v.copy()

    @property
    def limits_v(self) -> np.ndarray:
        """Output limits per channel, shape ``(channels, 2)``, volts."""
        return self.power_stage.limits_v.copy()

    def set_limits(self, limits_v: np.ndarray) -> None:
        """Program the output limits per channel (shape ``(channels, 2)``, volts)."""
        self.power_stage.configure(limits_v=limits_v)

    def enable(self) -> None:
        """Enable every channel (faulted channels stay off)."""
        self.power_stage.enable()

    def disable(self) -> None:
        """Disable every channel: outputs to 0 V."""
        self.power_stage.disable()

    def fault_pending(self) -> bool:
        """Whether a channel of the power stage latched a fault (checked on every tick)."""
        return self.power_stage.faulted

    def status(self) -> AmplifierStatus:
        """Enable state, latched faults, output voltage and temperature of every channel."""
        stage = self.power_stage
        return AmplifierStatus(
            enabled=stage.enabled & np.array([f == 0 for f in stage.faults], dtype=bool),
            faults=list(stage.faults),
            output_v=stage.output_v.copy(),
            temperature_c=stage.temperature_c.copy(),
        )
