"""The simulated power stage: the piezo amplifier channels between the DAQ outputs and the patches.

Per channel: the DAQ output times the gain (V/V), a first-order lag of the stage's bandwidth, a
slew-rate limit (V/s), and clipping of the output to its limits (V); a disabled or faulted channel
outputs 0 V. The lag is the zero-order-hold equivalent of ``1 / (s / (2 pi f_bw) + 1)`` (Franklin,
Powell & Workman 1998, "Digital Control of Dynamic Systems", sec. 6.2) without its one-sample delay,
so that an ideal stage (infinite bandwidth) adds no latency: ``w[k] = a w[k-1] + (1 - a) g u[k]``,
``a = exp(-2 pi f_bw dt)``. The slew limit bounds ``|s[k] - s[k-1]|`` by ``slew_rate * dt``, and the
output is ``clip(s[k], low, high)``: the rails clip the output stage, not the small-signal lag.

:class:`drivers.sim.SimAmplifier` commands this object, and so does the simulated CAN amplifier node
of ``drivers.canamp``: whoever supervises the amplifier, the physics is here. Faults can be injected
(now or at a given time) to test that a rig stops safely.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.signal

from drivers.base import Fault

AMBIENT_TEMPERATURE_C = 30.0
OVER_TEMPERATURE_C = 95.0
IDEAL_POLE = 1e-9
SCALAR_CHANNELS = 8

ChannelSelector = Sequence[int | str] | int | str | None


class PowerStage:
    """Amplifier channels ``channels`` (one per DAQ output, in the same order).

    Starts disabled, with gain 1 V/V, limits +-inf, infinite bandwidth and slew rate. The owner (the
    simulated DAQ) calls :meth:`set_sample_rate` when its clock is configured, then
    :meth:`process` (a block) or :meth:`step` (one sample) at every tick. ``output_v`` holds the
    latest output of each channel (volts at the patches).

    Example:
        >>> stage = PowerStage(["ao0"])
        >>> stage.configure(gain_v_per_v=[20.0], limits_v=[[-50.0, 150.0]])
        >>> stage.set_sample_rate(1000.0)
        >>> stage.enable()
        >>> stage.process(np.array([[1.0], [10.0]]))[:, 0].tolist()
        [20.0, 150.0]
    """

    def __init__(self, channels: Sequence[str]):
        self.channels = tuple(channels)
        n = len(self.channels)
        self.gain_v_per_v = np.ones(n)
        self.limits_v = np.tile([-np.inf, np.inf], (n, 1))
        self.bandwidth_hz = np.full(n, np.inf)
        self.slew_rate_v_per_s = np.full(n, np.inf)
        self.command_span_v = np.full(n, np.inf)
        self.enabled = np.zeros(n, dtype=bool)
        self.faults: list[Fault] = [Fault.NONE] * n
        self.faulted = False  # whether any channel latched a fault (a cheap per-tick check)
        self.temperature_c = np.full(n, AMBIENT_TEMPERATURE_C)
        self.output_v = np.zeros(n)
        self.sample_index = 0
        self._lag_v = np.zeros(n)
        self._slew_v = np.zeros(n)
        self._tmp = np.zeros(n)
        self._dt_s = 0.0
        self._scheduled: list[tuple[int, Fault, tuple[int, ...]]] = []
        self._pending_time_s: list[tuple[float, Fault, tuple[int, ...]]] = []
        self._refresh()

    # -- configuration -------------------------------------------------------------------------
    def configure(
        self,
        gain_v_per_v: Sequence[float] | None = None,
        limits_v: Sequence[Sequence[float]] | np.ndarray | None = None,
        bandwidth_hz: Sequence[float] | float | None = None,
        slew_rate_v_per_s: Sequence[float] | float | None = None,
    ) -> None:
        """Set per-channel gain (V/V), output limits (shape ``(channels, 2)``, V), bandwidth (Hz)
        and slew rate (V/s); ``inf`` turns the last two off. ``None`` leaves a setting unchanged."""
        n = len(self.channels)

        def per_channel(value: object, name: str, shape: tuple[int, ...]) -> np.ndarray:
            arr = np.broadcast_to(np.asarray(value, dtype=float), shape).copy()
            if np.any(np.isnan(arr)):
                raise ValueError(f"{name} must be numbers, got {value!r}")
            return arr

        if gain_v_per_v is not None:
            gain = per_channel(gain_v_per_v, "gain_v_per_v", (n,))
            if np.any(gain <= 0) or not np.all(np.isfinite(gain)):
                raise ValueError(f"gain_v_per_v must be positive and finite, got {gain_v_per_v!r}")
            self.gain_v_per_v = gain
        if limits_v is not None:
            limits = per_channel(limits_v, "limits_v", (n, 2))
            if np.any(limits[:, 0] > limits[:, 1]):
                raise ValueError(f"limits_v must be (low, high) pairs with low <= high: {limits}")
            self.limits_v = limits
        for name, value in (("bandwidth_hz", bandwidth_hz),
                            ("slew_rate_v_per_s", slew_rate_v_per_s)):
            if value is not None:
                arr = per_channel(value, name, (n,))
                if np.any(arr <= 0):
                    raise ValueError(f"{name} must be positive (inf for none), got {value!r}")
                setattr(self, name, arr)
        self._refresh()

    def bind_output(self, buffer: np.ndarray) -> None:
        """Make :attr:`output_v` live in ``buffer`` (shape ``(channels,)``, e.g. the plant's input
        vector), so that each tick writes the patch voltages where the plant reads them."""
        if buffer.shape != self.output_v.shape:
            raise ValueError(f"buffer must have shape {self.output_v.shape}, got {buffer.shape}")
        buffer[:] = self.output_v
        self.output_v = buffer

    def set_command_span(self, span_v: Sequence[float]) -> None:
        """Tell the stage the widest step its input can make (the DAQ output span, V), so that a
        slew limit that can never bind costs nothing per sample."""
        self.command_span_v = np.asarray(span_v, dtype=float).copy()
        self._refresh()

    def set_sample_rate(self, sample_rate_hz: float) -> None:
        """Discretise the lag and the slew limit for a clock of ``sample_rate_hz``."""
        self._dt_s = 1.0 / float(sample_rate_hz)
        self._refresh()
        for at_s, fault, channels in self._pending_time_s:
            self._scheduled.append((int(round(at_s / self._dt_s)), fault, channels))
        self._pending_time_s.clear()
        self._scheduled.sort(key=lambda item: item[0])

    def _refresh(self) -> None:
        dt = self._dt_s
        finite = np.isfinite(self.bandwidth_hz) & (dt > 0)
        pole = np.where(finite, np.exp(-2.0 * np.pi * np.where(finite, self.bandwidth_hz, 0) * dt),
                        0.0)
        # A pole below IDEAL_POLE (bandwidth above ~3.3 times the sample rate) changes the output by
        # less than 1e-9 of a step, far below a converter's resolution: the stage is then ideal.
        self._pole = np.where(pole < IDEAL_POLE, 0.0, pole)
        self._lag = bool(np.any(self._pole > 0.0))
        self._drive = (1.0 - self._pole) * self.gain_v_per_v
        self._slew_step = self.slew_rate_v_per_s * dt if dt > 0 else np.full(len(self.channels),
                                                                             np.inf)
        self._neg_slew_step = -self._slew_step
        widest_step = self.gain_v_per_v * self.command_span_v
        self._slew = bool(np.any(self._slew_step < widest_step))
        self._low = self.limits_v[:, 0].copy()
        self._high = self.limits_v[:, 1].copy()
        self._update_active()

    def _update_active(self) -> None:
        ok = np.array([f == Fault.NONE for f in self.faults], dtype=bool)
        self._active = (self.enabled & ok).astype(float)
        self._all_active = bool(np.all(self._active == 1.0))
        # An ideal stage with few channels is cheaper in plain floats than in numpy calls.
        self._scalar = (self._all_active and not self._lag and not self._slew
                        and len(self.channels) <= SCALAR_CHANNELS)
        self._terms = list(zip(self.gain_v_per_v.tolist(), self._low.tolist(),
                               self._high.tolist(), strict=True))
        off = self._active == 0.0
        for state in (self.output_v, self._lag_v, self._slew_v):
            state[off] = 0.0

    def _channel_indices(self, channels: ChannelSelector) -> tuple[int, ...]:
        if channels is None:
            return tuple(range(len(self.channels)))
        if isinstance(channels, int | str):
            channels = [channels]
        out = []
        for ch in channels:
            if isinstance(ch, str):
                if ch not in self.channels:
                    raise ValueError(f"channel {ch!r} is not one of {self.channels}")
                out.append(self.channels.index(ch))
            else:
                if not 0 <= int(ch) < len(self.channels):
                    raise ValueError(f"channel index {ch} out of range 0..{len(self.channels) - 1}")
                out.append(int(ch))
        return tuple(out)

    # -- enable, faults ------------------------------------------------------------------------
    def enable(self, channels: ChannelSelector = None) -> None:
        """Enable channels (all by default); a faulted one stays off until :meth:`clear_faults`."""
        for i in self._channel_indices(channels):
            self.enabled[i] = True
        self._update_active()

    def disable(self, channels: ChannelSelector = None) -> None:
        """Disable channels (all by default): their outputs go to 0 V at once."""
        for i in self._channel_indices(channels):
            self.enabled[i] = False
        self._update_active()

    def inject_fault(
        self,
        fault: Fault,
        channels: ChannelSelector = None,
        at_s: float | None = None,
    ) -> None:
        """Make ``channels`` (all by default) report ``fault`` and drop to 0 V, now or once the
        stage's clock reaches ``at_s`` seconds after the DAQ's clock was configured."""
        idx = self._channel_indices(channels)
        if at_s is None:
            self._apply_fault(fault, idx)
        elif self._dt_s > 0:
            self._scheduled.append((int(round(at_s / self._dt_s)), fault, idx))
            self._scheduled.sort(key=lambda item: item[0])
        else:
            self._pending_time_s.append((float(at_s), fault, idx))

    def _apply_fault(self, fault: Fault, idx: tuple[int, ...]) -> None:
        for i in idx:
            self.faults[i] = self.faults[i] | fault
            if fault & Fault.OVER_TEMPERATURE:
                self.temperature_c[i] = OVER_TEMPERATURE_C
        self.faulted = any(self.faults)
        self._update_active()

    def clear_faults(self) -> None:
        """Reset every latched fault and scheduled fault (the enable state is unchanged)."""
        self.faults = [Fault.NONE] * len(self.channels)
        self.faulted = False
        self._scheduled.clear()
        self._pending_time_s.clear()
        self.temperature_c[:] = AMBIENT_TEMPERATURE_C
        self._update_active()

    def reset_clock(self) -> None:
        """Restart the stage's sample counter (the DAQ calls this when its clock is configured)."""
        self.sample_index = 0

    def _fire_due(self, upto: int) -> None:
        while self._scheduled and self._scheduled[0][0] <= upto:
            _, fault, idx = self._scheduled.pop(0)
            self._apply_fault(fault, idx)

    # -- signal path ---------------------------------------------------------------------------
    def step(self, command_v: np.ndarray) -> np.ndarray:
        """One tick: the DAQ output ``command_v`` (shape ``(channels,)``) to volts at the patches.

        Updates :attr:`output_v` in place and returns it."""
        if self._scheduled and self._scheduled[0][0] <= self.sample_index:
            self._fire_due(self.sample_index)
        self.sample_index += 1
        if self._scalar:
            result = []
            for value, (gain, low, high) in zip(command_v.tolist(), self._terms, strict=True):
                value *= gain
                result.append(low if value < low else high if value > high else value)
            self.output_v[:] = result
            return self.output_v
        source = self._tmp
        np.multiply(command_v, self._drive, out=source)
        if self._lag:
            lag = self._lag_v
            lag *= self._pole
            lag += source
            source = lag
        if self._slew:
            slew, tmp = self._slew_v, self._tmp
            np.subtract(source, slew, out=tmp)
            np.minimum(tmp, self._slew_step, out=tmp)
            np.maximum(tmp, self._neg_slew_step, out=tmp)
            slew += tmp
            source = slew
        result = self.output_v
        np.minimum(source, self._high, out=result)
        np.maximum(result, self._low, out=result)
        if not self._all_active:
            result *= self._active
            self._lag_v *= self._active
            self._slew_v *= self._active
        return result

    def process(self, command_v: np.ndarray) -> np.ndarray:
        """A block of DAQ outputs ``command_v`` (``(N, channels)``) to patch volts (a new array)."""
        command_v = np.asarray(command_v, dtype=float)
        n = command_v.shape[0]
        out = np.empty_like(command_v)
        start = 0
        while start < n:
            if self._scheduled and self._scheduled[0][0] <= self.sample_index:
                self._fire_due(self.sample_index)
            stop = n
            if self._scheduled:
                stop = min(n, start + max(1, self._scheduled[0][0] - self.sample_index))
            out[start:stop] = self._process_segment(command_v[start:stop])
            self.sample_index += stop - start
            start = stop
        return out

    def _process_segment(self, command_v: np.ndarray) -> np.ndarray:
        active = self._active
        source = command_v * self.gain_v_per_v
        if self._lag:
            for j, pole in enumerate(self._pole):
                source[:, j] = scipy.signal.lfilter(
                    [1.0 - pole], [1.0, -pole], source[:, j], zi=[pole * self._lag_v[j]]
                )[0]
            self._lag_v[:] = source[-1] * active
        if self._slew:
            steps = np.diff(np.vstack([self._slew_v, source]), axis=0)
            if np.any(np.abs(steps) > self._slew_step):
                source = self._slew_limited(source)
            self._slew_v[:] = source[-1] * active
        out = np.minimum(source, self._high)
        np.maximum(out, self._low, out=out)
        if not self._all_active:
            out *= active
        self.output_v[:] = out[-1]
        return out

    def _slew_limited(self, source: np.ndarray) -> np.ndarray:
        """The slew-rate recursion, sample by sample (only when some step exceeds the limit)."""
        result = np.empty_like(source)
        state = self._slew_v.copy()
        for k in range(source.shape[0]):
            state += np.clip(source[k] - state, self._neg_slew_step, self._slew_step)
            result[k] = state
        return result
