"""The settings of the NI-DAQmx backend, checked before any DAQmx call.

A calibration file selects this backend with ``[daq] backend = "nidaq"``; the rig layer hands the
``[daq.nidaq]`` table to :func:`drivers.nidaq.open_daq`, and it is read here. Example::

    [daq]
    backend = "nidaq"

    [daq.nidaq]
    device = "Dev1"
    terminal_config = "diff"
    sync = "ai_sample_clock"
    watchdog = true
    watchdog_timeout_s = 0.1

    [daq.nidaq.terminals]
    ai3 = "rse"
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

TERMINAL_CONFIGS = ("default", "rse", "nrse", "diff", "pseudo_diff")
"""Terminal configurations of an analog input, as the settings and ``ChannelSpec.terminal`` spell
them: DAQmx's default for the channel, referenced single-ended, non-referenced single-ended,
differential, pseudo-differential."""

_TERMINAL_ALIASES = {
    "differential": "diff",
    "pseudodifferential": "pseudo_diff",
    "pseudo_differential": "pseudo_diff",
    "pseudo-diff": "pseudo_diff",
    "pseudo-differential": "pseudo_diff",
}

SYNC_MODES = ("ai_sample_clock", "start_trigger")
"""How the outputs share the inputs' clock: ``ai_sample_clock`` clocks the outputs from the
device's ``ai/SampleClock`` terminal; ``start_trigger`` runs the outputs on their own timing engine
at the same rate, started by the inputs' ``ai/StartTrigger``."""


@dataclass(frozen=True)
class NidaqSettings:
    """Validated settings of one NI-DAQmx device.

    ``device``: the DAQmx device name (as NI MAX shows it, e.g. ``"Dev1"``).
    ``terminal_config``: the input terminal configuration used where a channel says ``"default"``.
    ``sync``: see :data:`SYNC_MODES`.
    ``watchdog``: program a DAQmx watchdog timer that drives every analog output to 0 V when the
    program stops feeding it for ``watchdog_timeout_s`` seconds.
    ``timeout_s``: margin added to the expected duration of every blocking read or write.
    ``buffer_s``: length of the continuous-mode buffers when ``Timing.samples_per_channel`` is not
    given.
    ``terminals``: per analog input (``"ai3"`` or ``"Dev1/ai3"``), a terminal configuration that
    overrides ``terminal_config``.

    Example: ``NidaqSettings.from_dict({"backend": "nidaq", "device": "Dev1"}).watchdog`` is True.
    """

    device: str
    terminal_config: str = "default"
    sync: str = "ai_sample_clock"
    watchdog: bool = True
    watchdog_timeout_s: float = 0.1
    timeout_s: float = 10.0
    buffer_s: float = 1.0
    terminals: dict[str, str] = field(default_factory=dict)

    def terminal_for(self, physical: str) -> str:
        """The terminal configuration of analog input ``physical`` (``"Dev1/ai0"``).

        Example: ``NidaqSettings("Dev1", terminals={"ai0": "rse"}).terminal_for("Dev1/ai0")``
        is ``"rse"``.
        """
        short = physical.split("/", 1)[1] if "/" in physical else physical
        return self.terminals.get(physical, self.terminals.get(short, self.terminal_config))

    @classmethod
    def from_dict(cls, settings: dict[str, Any]) -> NidaqSettings:
        """Check the ``[daq.nidaq]`` table ``settings``; errors name the bad key."""
        if not isinstance(settings, dict):
            raise TypeError(
                f"settings must be the [daq.nidaq] table (a dict), got {type(settings).__name__}")
        known = set(cls.__dataclass_fields__) | {"backend"}
        unknown = sorted(k for k in settings if k not in known)
        if unknown:
            raise ValueError(
                f"[daq.nidaq] has unknown key(s) {', '.join(unknown)}; "
                f"known keys: {', '.join(sorted(known))}"
            )
        if "device" not in settings:
            raise ValueError("[daq.nidaq] device is required for backend 'nidaq' (a DAQmx "
                             "device name such as 'Dev1', as NI MAX shows it)")
        device = settings["device"]
        if not isinstance(device, str) or not device.strip() or "/" in device:
            raise ValueError(
                f"[daq.nidaq] device must be a DAQmx device name such as 'Dev1', got {device!r}")
        watchdog = settings.get("watchdog", True)
        if not isinstance(watchdog, bool):
            raise TypeError(f"[daq.nidaq] watchdog must be true or false, got {watchdog!r}")
        sync = settings.get("sync", "ai_sample_clock")
        if sync not in SYNC_MODES:
            raise ValueError(
                f"[daq.nidaq] sync must be one of {', '.join(SYNC_MODES)}, got {sync!r}")
        return cls(
            device=device.strip(),
            terminal_config=normalize_terminal(settings.get("terminal_config", "default"),
                                               "[daq.nidaq] terminal_config"),
            sync=sync,
            watchdog=watchdog,
            watchdog_timeout_s=_positive(settings, "watchdog_timeout_s", 0.1),
            timeout_s=_positive(settings, "timeout_s", 10.0),
            buffer_s=_positive(settings, "buffer_s", 1.0),
            terminals=_terminals(settings.get("terminals", {})),
        )


def normalize_terminal(value: object, where: str) -> str:
    """The canonical spelling (one of :data:`TERMINAL_CONFIGS`) of a terminal configuration.

    Example: ``normalize_terminal("Differential", "ChannelSpec.terminal")`` is ``"diff"``.
    """
    if not isinstance(value, str):
        raise TypeError(f"{where} must be one of {', '.join(TERMINAL_CONFIGS)}, got {value!r}")
    key = value.strip().lower()
    key = _TERMINAL_ALIASES.get(key, key)
    if key not in TERMINAL_CONFIGS:
        raise ValueError(f"{where} must be one of {', '.join(TERMINAL_CONFIGS)}, got {value!r}")
    return key


def _terminals(table: object) -> dict[str, str]:
    if not isinstance(table, dict):
        raise TypeError(
            f"[daq.nidaq] terminals must be a table of channel = terminal, got {table!r}")
    out = {}
    for channel, value in table.items():
        where = f"[daq.nidaq.terminals] {channel}"
        if not isinstance(channel, str) or not channel.strip():
            raise ValueError(f"{where}: the key must be an analog input such as 'ai0'")
        out[channel.strip().lstrip("/")] = normalize_terminal(value, where)
    return out


def _positive(settings: dict[str, Any], key: str, default: float) -> float:
    value = settings.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"[daq.nidaq] {key} must be a positive number of seconds, got {value!r}")
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"[daq.nidaq] {key} must be a positive number of seconds, got {value!r}")
    return float(value)
