"""The driver interfaces: analog input, analog output, amplifier, and timing.

Every backend (``drivers.sim``, ``drivers.nidaq``, ``drivers.canamp``, or a lab's own package
registered under the entry-point group ``labrig.drivers``) implements these small abstract classes.
They speak volts at the DAQ terminals (inputs and outputs) and volts at the amplifier output
(amplifier); logical channel names, units and safety limits live one layer up, in ``labrig.rig``.

Arrays are ``float64`` and shaped ``(samples, channels)``; a single sample is shaped
``(channels,)``.
Nothing in this package imports ``labrig``.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np


class DriverError(RuntimeError):
    """A backend could not do what it was asked (device missing, bad rate, hardware error)."""


class FaultError(DriverError):
    """The hardware reported a condition that must stop the run (amplifier fault, over-range)."""


class TimingMode(enum.Enum):
    """How the shared sample clock runs.

    ``FINITE``: a fixed number of samples per channel, then stop.
    ``CONTINUOUS``: a buffered stream until stopped.
    ``SINGLE_POINT``: hardware-timed single point, one sample per clock tick, for a control loop.
    """

    FINITE = "finite"
    CONTINUOUS = "continuous"
    SINGLE_POINT = "single_point"


@dataclass(frozen=True)
class Timing:
    """One sample clock shared by the inputs and outputs of a DAQ.

    ``samples_per_channel`` is the record length in ``FINITE`` mode and the buffer size hint in
    ``CONTINUOUS`` mode. ``paced`` asks a simulated backend to follow the wall clock (real hardware
    is always paced by its own clock).
    """

    mode: TimingMode
    sample_rate_hz: float
    samples_per_channel: int | None = None
    paced: bool = False

    def __post_init__(self) -> None:
        if not (self.sample_rate_hz > 0 and np.isfinite(self.sample_rate_hz)):
            raise ValueError(
                f"sample_rate_hz must be a positive number, got {self.sample_rate_hz!r}"
            )
        if self.mode is TimingMode.FINITE and not self.samples_per_channel:
            raise ValueError("FINITE timing needs samples_per_channel > 0")


@dataclass(frozen=True)
class ChannelSpec:
    """A physical channel of a DAQ: the backend's own name and its range in volts."""

    physical: str
    range_v: tuple[float, float] = (-10.0, 10.0)
    terminal: str = "default"


class AnalogInput(ABC):
    """Analog input channels sampled on the DAQ's clock, in volts at the terminals."""

    channels: tuple[str, ...]
    range_v: tuple[tuple[float, float], ...]
    sample_rate_hz: float

    @abstractmethod
    def read_into(self, buffer: np.ndarray) -> int:
        """Fill ``buffer`` (shape ``(n, channels)``, float64) with the next ``n`` samples.

        Returns the number of samples written. Allocates nothing on the hot path.
        """

    def read(self, n: int) -> np.ndarray:
        """Return the next ``n`` samples as a new ``(n, channels)`` array."""
        buffer = np.empty((n, len(self.channels)))
        got = self.read_into(buffer)
        return buffer[:got]

    @abstractmethod
    def read_sample(self) -> np.ndarray:
        """Return one sample per channel (single-point mode), shape ``(channels,)``."""

    @property
    @abstractmethod
    def over_range(self) -> np.ndarray:
        """Per channel: whether any sample since the last call to ``clear_over_range`` clipped."""

    @abstractmethod
    def clear_over_range(self) -> None:
        """Reset the over-range flags."""

    def over_range_seen(self) -> bool:
        """Whether any channel clipped since the last :meth:`clear_over_range`: the per-tick
        safety check of a control loop. Backends override it with something cheaper than
        :attr:`over_range` (which returns a new array)."""
        return bool(np.any(self.over_range))


class AnalogOutput(ABC):
    """Analog output channels updated on the DAQ's clock, in volts at the terminals."""

    channels: tuple[str, ...]
    range_v: tuple[tuple[float, float], ...]
    sample_rate_hz: float

    @abstractmethod
    def write(self, block: np.ndarray) -> int:
        """Queue ``block`` (shape ``(n, channels)``) for output; returns samples accepted."""

    @abstractmethod
    def write_sample(self, values: np.ndarray) -> None:
        """Write one sample per channel (single-point mode), shape ``(channels,)``."""


class Fault(enum.IntFlag):
    """Fault flags an amplifier channel can report."""

    NONE = 0
    OUTPUT_TRIP = 1
    OVER_TEMPERATURE = 2
    OVER_CURRENT = 4
    HEARTBEAT_LOST = 8
    BUS_OFF = 16
    COMMAND_FAILED = 32


@dataclass
class AmplifierStatus:
    """A snapshot of an amplifier's state, per channel."""

    enabled: np.ndarray
    faults: list[Fault]
    output_v: np.ndarray | None = None
    current_a: np.ndarray | None = None
    temperature_c: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(f == Fault.NONE for f in self.faults)


class Amplifier(ABC):
    """A multi-channel piezo amplifier: gain in V/V, output limits in volts, enable, status."""

    channels: tuple[str, ...]

    @property
    @abstractmethod
    def gain_v_per_v(self) -> np.ndarray:
        """Voltage gain per channel, volts at the patch per volt at the amplifier input."""

    @property
    @abstractmethod
    def limits_v(self) -> np.ndarray:
        """Output limits per channel, shape ``(channels, 2)``: (low, high) in volts."""

    @abstractmethod
    def set_limits(self, limits_v: np.ndarray) -> None:
        """Program the output limits per channel (shape ``(channels, 2)``)."""

    @abstractmethod
    def enable(self) -> None:
        """Enable every channel's output stage."""

    @abstractmethod
    def disable(self) -> None:
        """Disable every channel's output stage (outputs go to 0 V)."""

    @abstractmethod
    def status(self) -> AmplifierStatus:
        """The latest status of every channel."""

    def fault_pending(self) -> bool:
        """Whether a channel reports a fault: the per-tick safety check of a control loop. The
        default asks :meth:`status`; backends override it with something cheaper."""
        return not self.status().ok

    def close(self) -> None:
        """Release the device; the default disables the outputs."""
        self.disable()


class Daq(ABC):
    """A DAQ device: analog inputs and outputs on one shared sample clock and start trigger."""

    @abstractmethod
    def configure(
        self,
        timing: Timing,
        inputs: dict[str, ChannelSpec],
        outputs: dict[str, ChannelSpec],
    ) -> tuple[AnalogInput, AnalogOutput]:
        """Set up input and output channels (keys: the names the readers report) on ``timing``."""

    @abstractmethod
    def start(self) -> None:
        """Start inputs and outputs together on the shared trigger."""

    @abstractmethod
    def stop(self) -> None:
        """Stop the clock; outputs are driven to 0 V."""

    @property
    def late_samples(self) -> int:
        """Samples that missed their clock tick since ``start`` (paced and single-point modes)."""
        return 0

    @property
    def clock_start_s(self) -> float | None:
        """The instant of tick 0 on ``time.perf_counter``'s clock (s), when the backend knows it
        (the simulator does); ``None`` lets the loop take the instant :meth:`start` returned."""
        return None

    def close(self) -> None:
        """Release the device; the default stops it."""
        self.stop()

    def __enter__(self) -> Daq:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- optional capabilities ---------------------------------------------------------------------
# A backend offers these by having the members; the rig and ``labrig show`` ask with isinstance()
# instead of probing attributes or importing a backend.


@runtime_checkable
class TrafficLogging(Protocol):
    """An amplifier that can log its bus traffic next to a run file (``drivers.canamp``).

    ``log_format`` is the format its settings ask for (``"blf"``, ``"asc"``) or ``None``;
    :meth:`log_traffic` starts a log and returns its path, :meth:`stop_traffic_log` ends it, and
    ``last_traffic_log`` describes the last one (``path``, ``frames``, ``error``).

    Example:
        >>> from drivers.sim.amplifier import SimAmplifier
        >>> issubclass(SimAmplifier, TrafficLogging)
        False
    """

    log_format: str | None
    last_traffic_log: Any

    def log_traffic(self, next_to: str | Path, fmt: str = "blf") -> Path:
        """Start logging the bus next to the file ``next_to``; returns the log's path."""

    def stop_traffic_log(self) -> Path | None:
        """Stop the log; returns its path (``None`` without one)."""


@runtime_checkable
class ShowsLogs(Protocol):
    """A backend module that writes logs next to run files and can summarise them for
    ``labrig show`` (``drivers.canamp``: its CAN traffic logs).

    Example:
        >>> import drivers.sim
        >>> isinstance(drivers.sim, ShowsLogs)
        False
    """

    def is_log(self, path: str | Path) -> bool:
        """Whether ``path`` is a log this backend writes."""

    def log_summary(self, path: str | Path, settings: dict) -> str:
        """The text ``labrig show`` prints for the log ``path`` (``settings``: the backend's
        table of the run's calibration)."""
