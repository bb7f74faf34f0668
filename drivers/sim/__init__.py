"""The simulated rig backend (``"sim"``): a DAQ wired to a state-space plant, and its amplifier.

``open_daq(settings, plant=..., ai_channels=..., ao_channels=...)`` builds a :class:`SimDaq`;
``open_amplifier(settings, daq=..., channels=..., gains_v_per_v=..., limits_v=...)`` a
:class:`SimAmplifier` commanding ``daq.power_stage``. ``settings`` is the backend's table of the
calibration file:

- DAQ (``[daq.sim]``): ``seed`` (int), ``noise_rms_v`` (V rms at the ADC, scalar or per sensor),
  ``resolution_bits`` (int, 16 by default).
- amplifier (``[amplifier.sim]``): ``bandwidth_hz`` (Hz, small-signal -3 dB), ``slew_rate_v_per_s``
  (V/s); both optional (infinite when absent).

Example:
    >>> import control
    >>> plant = control.ss([[-10.0]], [[10.0]], [[1.0]], [[0.0]])
    >>> daq = open_daq({"seed": 1}, plant=plant, ai_channels=["ai0"], ao_channels=["ao0"])
    >>> amp = open_amplifier({}, daq=daq, channels=["act"], gains_v_per_v=[20.0])
    >>> amp.channels
    ('act',)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from drivers.sim.amplifier import SimAmplifier
from drivers.sim.daq import Converter, NoiseSource, SimAnalogInput, SimAnalogOutput, SimDaq
from drivers.sim.plant import DiscretePlant, zoh_discretise
from drivers.sim.power import PowerStage

DAQ_SETTINGS = ("seed", "noise_rms_v", "resolution_bits")
AMPLIFIER_SETTINGS = ("bandwidth_hz", "slew_rate_v_per_s")


def _check_keys(settings: dict, known: Sequence[str], what: str) -> None:
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ValueError(
            f"unknown {what} setting(s) {', '.join(unknown)}; known: {', '.join(known)}")


def open_daq(settings: dict, **context: Any) -> SimDaq:
    """A :class:`SimDaq` from its settings table and the rig's ``plant``, ``ai_channels`` (plant
    outputs in order) and ``ao_channels`` (the first plant inputs in order)."""
    _check_keys(settings, DAQ_SETTINGS, "simulated DAQ")
    for key in ("plant", "ai_channels", "ao_channels"):
        if key not in context:
            raise TypeError(f"open_daq() of the sim backend needs the context argument {key}=")
    return SimDaq(
        context["plant"],
        context["ai_channels"],
        context["ao_channels"],
        noise_rms_v=settings.get("noise_rms_v", 0.0),
        seed=settings.get("seed"),
        resolution_bits=settings.get("resolution_bits", 16),
    )


def open_amplifier(settings: dict, **context: Any) -> SimAmplifier:
    """A :class:`SimAmplifier` on ``daq.power_stage`` (``daq=`` a :class:`SimDaq`), with the rig's
    ``channels`` (names), ``gains_v_per_v`` and ``limits_v`` (shape ``(channels, 2)``)."""
    _check_keys(settings, AMPLIFIER_SETTINGS, "simulated amplifier")
    daq = context.get("daq")
    if not isinstance(daq, SimDaq):
        raise TypeError("open_amplifier() of the sim backend needs daq= a drivers.sim.SimDaq")
    channels = context.get("channels", daq.ao_channels)
    return SimAmplifier(
        daq.power_stage,
        channels,
        gain_v_per_v=context.get("gains_v_per_v"),
        limits_v=context.get("limits_v"),
        bandwidth_hz=settings.get("bandwidth_hz"),
        slew_rate_v_per_s=settings.get("slew_rate_v_per_s"),
    )


__all__ = [
    "AMPLIFIER_SETTINGS",
    "Converter",
    "DAQ_SETTINGS",
    "DiscretePlant",
    "NoiseSource",
    "PowerStage",
    "SimAmplifier",
    "SimAnalogInput",
    "SimAnalogOutput",
    "SimDaq",
    "open_amplifier",
    "open_daq",
    "zoh_discretise",
]
