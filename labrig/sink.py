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


@runtime_checkable
class TimingSink(Protocol):
    """A sink that keeps a run's per-tick lateness (the run file does; a live view need not).

    ``summary``: ``period_s``, ``ticks``, ``late``, ``p50_s``, ``p99_s``, ``max_s``; ``counts``
    per bin of ``edges_s`` (s); ``worker``: the real-time worker's scheduling (policy, priority,
    nice, affinity, memory lock, start time), empty for an in-process run.
    """

    def timing(self, stream: str, summary: dict, counts: np.ndarray, edges_s: np.ndarray,
               worker: dict) -> None:
        """Store the lateness of the ticks behind stream ``stream``."""
