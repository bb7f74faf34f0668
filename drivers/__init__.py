"""Hardware behind small interfaces: DAQ inputs and outputs, piezo amplifiers, timing.

Backends are chosen by name through :mod:`drivers.registry`. This package knows nothing of labrig.
"""

from drivers.base import (
    Amplifier,
    AmplifierStatus,
    AnalogInput,
    AnalogOutput,
    ChannelSpec,
    Daq,
    DriverError,
    Fault,
    FaultError,
    Timing,
    TimingMode,
)
from drivers.registry import available, get, register

__all__ = [
    "Amplifier",
    "AmplifierStatus",
    "AnalogInput",
    "AnalogOutput",
    "ChannelSpec",
    "Daq",
    "DriverError",
    "Fault",
    "FaultError",
    "Timing",
    "TimingMode",
    "available",
    "get",
    "register",
]
