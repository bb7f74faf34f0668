"""The sink protocol: where acquired blocks, events and results go (HDF5 run file, Rerun, memory).

The rig and the control loop call these methods; ``labrig.experiment`` attaches the sinks of a run.
Time of sample ``k`` of a stream is ``t0 + k / sample_rate_hz`` seconds since the run's start.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Sink(Protocol):
    def open_stream(
        self,
        name: str,
        channels: Sequence[str],
        units: Sequence[str],
        sample_rate_hz: float,
        t0: float = 0.0,
    ) -> None:
        """Declare a stream before its first block (``channels`` and ``units`` in column order)."""

    def write_block(self, name: str, data: np.ndarray) -> None:
        """Append ``data`` (shape ``(samples, channels)``) to stream ``name``."""

    def event(self, t: float, kind: str, message: str = "") -> None:
        """Record an event at time ``t`` seconds (e.g. kind ``"controller_on"``)."""
