"""A DAQmx watchdog timer that drives every analog output to 0 V when the program stops feeding it.

The timer runs in the device: if the program stalls, crashes or is killed, the device itself sets
the outputs to their expiration state (0 V) once ``timeout_s`` passes without a reset. Feeding is
rate-limited to every quarter of the timeout so a fast control loop does not pay a DAQmx call per
sample.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from nidaqmx.constants import WatchdogAOExpirState
from nidaqmx.errors import DaqError
from nidaqmx.system import WatchdogTask
from nidaqmx.types import AOExpirationState

from drivers.base import DriverError


class OutputWatchdog:
    """The watchdog task of ``device`` guarding the analog outputs ``channels`` (full DAQmx names).

    ``clock`` returns seconds (monotonic); it decides when a :meth:`feed` reaches the device.

    Example::

        wd = OutputWatchdog("Dev1", ["Dev1/ao0", "Dev1/ao1"], timeout_s=0.1)
        wd.start()
        wd.feed()      # from the loop, at least every 0.1 s
        wd.stop()
        wd.close()
    """

    def __init__(self, device: str, channels: Sequence[str], timeout_s: float,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.device = device
        self.channels = tuple(channels)
        self.timeout_s = float(timeout_s)
        self.clock = clock
        self._feed_interval_s = self.timeout_s / 4.0
        self.feed_due = 0.0
        """The ``clock`` time from which :meth:`feed` resets the timer (callers may test it first,
        to skip a call)."""
        self.running = False
        try:
            self._task = WatchdogTask(device, timeout=self.timeout_s)
        except DaqError as exc:
            raise DriverError(
                f"{device}: could not create the DAQmx watchdog task "
                f"([daq.nidaq] watchdog_timeout_s = {self.timeout_s:g}): {exc}"
            ) from exc
        states = [AOExpirationState(ch, 0.0, WatchdogAOExpirState.VOLTAGE) for ch in self.channels]
        try:
            self._task.cfg_watchdog_ao_expir_states(states)
        except DaqError as exc:
            self._task.close()
            raise DriverError(
                f"{device}: the watchdog cannot drive analog outputs {', '.join(self.channels)} to "
                f"0 V on expiration ({exc}); if this device has no analog-output watchdog, set "
                "[daq.nidaq] watchdog = false to run with software zeroing only"
            ) from exc

    def start(self) -> None:
        """Start the timer (before the outputs start, so their first sample is guarded)."""
        self._task.start()
        self.running = True
        self.feed_due = self.clock() + self._feed_interval_s

    def feed(self) -> None:
        """Reset the timer if a quarter of the timeout has passed since the last reset."""
        now = self.clock()
        if now >= self.feed_due:
            self._task.reset_timer()
            self.feed_due = now + self._feed_interval_s

    @property
    def expired(self) -> bool:
        """Whether the timer expired (the device then holds the outputs at 0 V)."""
        return bool(self._task.expired)

    def stop(self) -> bool:
        """Stop the timer and unlock the outputs if it had expired; returns whether it had."""
        if not self.running:
            return False
        self.running = False
        expired = self.expired
        if expired:
            self._task.clear_expiration()
        self._task.stop()
        return expired

    def close(self) -> None:
        """Release the watchdog task."""
        self._task.close()
