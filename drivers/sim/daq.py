"""The simulated DAQ: analog outputs -> power stage -> plant -> sensor noise -> ADC -> inputs.

What it models: DAC and ADC range clipping and quantisation (16 bits by default) with per-channel
over-range flags, seeded Gaussian sensor noise (the same sequence in block and single-point mode),
the power stage (:class:`drivers.sim.power.PowerStage`), one sample of input-to-output latency in
single-point mode (a value written after reading sample ``k`` reaches the patches at tick
``k + 1``), and two clock modes: as fast as possible, or paced to the wall clock with late samples
counted.

In block mode (``FINITE`` / ``CONTINUOUS``) the output sample written at position ``k`` of the
output stream drives tick ``k``; reads consume the queue, and once it runs dry the last value is
held (as a DAC holds its last code); such samples are counted in ``output_underflow_samples``. The
plant's state persists across stop and start (simulated time stands still while stopped).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from drivers.base import (
    AnalogInput,
    AnalogOutput,
    ChannelSpec,
    Daq,
    DriverError,
    Timing,
    TimingMode,
)
from drivers.sim.plant import DiscretePlant, zoh_discretise
from drivers.sim.power import PowerStage

NOISE_CHUNK_SAMPLES = 4096
SCALAR_CHANNELS = 8
_SLEEP_MARGIN_S = 1.5e-3


class Converter:
    """Range clipping and uniform quantisation of a converter (ADC or DAC) with ``bits`` bits.

    ``range_v`` is shaped ``(channels, 2)``. Codes run from 0 (the low end) to ``2**bits - 1``;
    a value beyond either end saturates and is reported as over-range.

    Example:
        >>> conv = Converter(np.array([[-10.0, 10.0]]), 16)
        >>> out, over = conv.convert(np.array([[0.1], [12.0]]))
        >>> round(float(out[0, 0]), 6), float(out[1, 0]) < 10.0, over.tolist()
        (0.100098, True, [True])
    """

    def __init__(self, range_v: np.ndarray, bits: int):
        self.low = np.ascontiguousarray(range_v[:, 0], dtype=float)
        self.high = np.ascontiguousarray(range_v[:, 1], dtype=float)
        self.lsb_v = (self.high - self.low) / 2.0**bits
        self.inv_lsb = 1.0 / self.lsb_v
        self.offset = -self.low * self.inv_lsb
        self.max_code = float(2**bits - 1)
        self._code = np.zeros(len(self.low))
        self.sample = np.zeros(len(self.low))
        # Few channels: plain float arithmetic beats a chain of numpy calls on tiny arrays.
        self._scalar = len(self.low) <= SCALAR_CHANNELS
        self._terms = list(zip(self.inv_lsb.tolist(), self.offset.tolist(), self.lsb_v.tolist(),
                               self.low.tolist(), strict=True))

    def convert(self, values_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Quantise a block ``(N, channels)``; returns the volts and per-channel over-range."""
        code = values_v * self.inv_lsb
        code += self.offset
        np.rint(code, out=code)
        # Whole-array extremes first: a reduction along axis 0 of a narrow array is slow in numpy.
        if code.size and (code.min() < 0.0 or code.max() > self.max_code):
            over = np.any((code < 0.0) | (code > self.max_code), axis=0)
            np.maximum(code, 0.0, out=code)
            np.minimum(code, self.max_code, out=code)
        else:
            over = np.zeros(code.shape[1], dtype=bool)
        code *= self.lsb_v
        code += self.low
        return code, over

    def convert_sample(self, values_v: np.ndarray, out: np.ndarray | None = None) -> bool:
        """Quantise one sample into ``out`` (default :attr:`sample`); returns whether any channel
        saturated."""
        out = self.sample if out is None else out
        if self._scalar:
            top = self.max_code
            result = []
            saturated = False
            for v, (inv, off, lsb, low) in zip(values_v.tolist(), self._terms, strict=True):
                code = round(v * inv + off)
                if code < 0:
                    code, saturated = 0, True
                elif code > top:
                    code, saturated = top, True
                result.append(code * lsb + low)
            out[:] = result
            return saturated
        code = self._code
        np.multiply(values_v, self.inv_lsb, out=code)
        code += self.offset
        np.rint(code, out=code)
        codes = code.tolist()
        saturated = min(codes) < 0.0 or max(codes) > self.max_code
        if saturated:
            np.clip(code, 0.0, self.max_code, out=code)
        np.multiply(code, self.lsb_v, out=out)
        out += self.low
        return saturated

    def saturated_channels(self, values_v: np.ndarray) -> np.ndarray:
        """Which channels of one sample lie beyond the converter's codes."""
        code = np.rint(values_v * self.inv_lsb + self.offset)
        return (code < 0.0) | (code > self.max_code)


class NoiseSource:
    """Seeded Gaussian noise drawn in fixed chunks, so blocks and single samples see one sequence.

    Example:
        >>> a, b = NoiseSource([1.0], seed=3), NoiseSource([1.0], seed=3)
        >>> bool(np.array_equal(a.block(5), np.vstack([b.row().copy() for _ in range(5)])))
        True
    """

    def __init__(self, rms_v: Sequence[float], seed: int | None):
        self.rms_v = np.asarray(rms_v, dtype=float)
        self.active = bool(np.any(self.rms_v > 0))
        self._rng = np.random.default_rng(seed)
        self._chunk = np.zeros((0, len(self.rms_v)))
        self._pos = 0

    def _refill(self) -> None:
        self._chunk = self._rng.standard_normal((NOISE_CHUNK_SAMPLES, len(self.rms_v))) * self.rms_v
        self._pos = 0

    def row(self) -> np.ndarray:
        """The next sample, shape ``(channels,)`` (a view into the current chunk)."""
        if self._pos >= self._chunk.shape[0]:
            self._refill()
        row = self._chunk[self._pos]
        self._pos += 1
        return row

    def block(self, n: int) -> np.ndarray:
        """The next ``n`` samples, shape ``(n, channels)``."""
        parts = []
        while n > 0:
            if self._pos >= self._chunk.shape[0]:
                self._refill()
            take = min(n, self._chunk.shape[0] - self._pos)
            parts.append(self._chunk[self._pos:self._pos + take])
            self._pos += take
            n -= take
        return np.vstack(parts) if parts else np.zeros((0, len(self.rms_v)))


def _plant_matrices(plant: Any) -> tuple[np.ndarray, ...]:
    if isinstance(plant, Mapping):
        get = plant.get
        a, b, c, d, dt = (get(k) for k in ("a", "b", "c", "d", "dt"))
    else:
        a, b, c, d, dt = plant.A, plant.B, plant.C, plant.D, plant.dt
    dt = 0.0 if dt is None or dt is False else (1.0 if dt is True else float(dt))
    return (*_shaped(a, b, c, d), dt)


def _shaped(a: Any, b: Any, c: Any, d: Any) -> tuple[np.ndarray, ...]:
    """Matrices as float arrays of consistent shapes, also for a plant without states."""
    d = np.atleast_2d(np.asarray(d, dtype=float))
    p, m = d.shape
    a = np.asarray(a, dtype=float)
    n = a.shape[0] if a.size else 0
    return (a.reshape(n, n), np.asarray(b, dtype=float).reshape(n, m),
            np.asarray(c, dtype=float).reshape(p, n), d)


class SimDaq(Daq):
    """A simulated DAQ wired to a state-space plant.

    ``plant``: a ``control.StateSpace`` or any object with ``A, B, C, D, dt`` (or a mapping with
    keys ``a, b, c, d, dt``), continuous (``dt = 0``) or discrete; its inputs are volts at the
    patches, its outputs volts at the ADC terminals. ``ao_channels`` name the DAQ outputs driving
    the first ``len(ao_channels)`` plant inputs through :attr:`power_stage` (further plant inputs
    are held at zero); ``ai_channels`` name the plant outputs in order. ``noise_rms_v`` is the
    sensor noise (scalar or per output), ``seed`` its random seed, ``resolution_bits`` the
    converters' bits.

    Example:
        >>> import control
        >>> beam = control.ss([[0, 1], [-(2*np.pi*10)**2, -1.0]], [[0], [1]], [[1, 0]], [[0]])
        >>> daq = SimDaq(beam, ai_channels=["ai0"], ao_channels=["ao0"], seed=1)
        >>> ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0),
        ...                        {"y": ChannelSpec("ai0")}, {"u": ChannelSpec("ao0")})
        >>> daq.start(); ai.read(100).shape
        (100, 1)
    """

    def __init__(
        self,
        plant: Any,
        ai_channels: Sequence[str],
        ao_channels: Sequence[str],
        *,
        noise_rms_v: float | Sequence[float] = 0.0,
        seed: int | None = None,
        resolution_bits: int = 16,
    ):
        self._a, self._b, self._c, self._d, self._dt = _plant_matrices(plant)
        self.ai_channels = tuple(ai_channels)
        self.ao_channels = tuple(ao_channels)
        if len(self.ai_channels) != self._c.shape[0]:
            raise ValueError(
                f"ai_channels names {len(self.ai_channels)} channels but the plant has "
                f"{self._c.shape[0]} outputs")
        if len(self.ao_channels) > self._b.shape[1]:
            raise ValueError(
                f"ao_channels names {len(self.ao_channels)} channels but the plant has only "
                f"{self._b.shape[1]} inputs")
        if not (isinstance(resolution_bits, int) and 2 <= resolution_bits <= 32):
            raise ValueError(f"resolution_bits must be an integer 2..32, got {resolution_bits!r}")
        rms = np.broadcast_to(np.asarray(noise_rms_v, dtype=float), (len(self.ai_channels),))
        if np.any(rms < 0) or not np.all(np.isfinite(rms)):
            raise ValueError(f"noise_rms_v must be finite and >= 0, got {noise_rms_v!r}")
        self.seed = seed
        self.resolution_bits = resolution_bits
        self.noise = NoiseSource(rms, seed)
        self.power_stage = PowerStage(self.ao_channels)
        self.plant: DiscretePlant | None = None
        self.timing: Timing | None = None
        self.running = False
        self.sample_index = 0
        self.output_underflow_samples = 0
        self._late = 0
        self._plants: dict[float, DiscretePlant] = {}
        self._reader: SimAnalogInput | None = None
        self._writer: SimAnalogOutput | None = None
        self._t0 = 0.0
        self._paced = False
        self._dt_s = 0.0
        self._u = np.zeros(self._b.shape[1])
        self._y = np.zeros(len(self.ai_channels))
        #: How long before a paced tick the clock stops sleeping and spins (s). The default
        #: suits an ordinary process; the real-time worker lowers it when it runs SCHED_FIFO
        #: (its wake-ups are then punctual) so that it spins less.
        self.sleep_margin_s = _SLEEP_MARGIN_S

    # -- set-up --------------------------------------------------------------------------------
    def _discrete_plant(self, rate_hz: float) -> DiscretePlant:
        """The plant discretised for ``rate_hz`` (cached), carrying on from the current state."""
        plant = self._plants.get(rate_hz) or self._discretise(rate_hz)
        if self.plant is not None and plant is not self.plant:
            plant.state = self.plant.state
        self._plants[rate_hz] = plant
        return plant

    def _discretise(self, rate_hz: float) -> DiscretePlant:
        if self._a.shape[0] == 0:
            ad, bd = self._a, self._b
        elif self._dt == 0.0:
            ad, bd = zoh_discretise(self._a, self._b, 1.0 / rate_hz)
        else:
            if abs(self._dt * rate_hz - 1.0) > 1e-9:
                raise DriverError(
                    f"the plant is discrete with dt = {self._dt} s but the clock runs at "
                    f"{rate_hz} Hz (dt = {1.0 / rate_hz} s); give a continuous plant or match "
                    "the rates")
            ad, bd = self._a, self._b
        return DiscretePlant(ad, bd, self._c, self._d)

    def configure(
        self,
        timing: Timing,
        inputs: dict[str, ChannelSpec],
        outputs: dict[str, ChannelSpec],
    ) -> tuple[SimAnalogInput, SimAnalogOutput]:
        """Set up the reader (``inputs``, names -> physical AI channels) and the writer
        (``outputs``, names -> physical AO channels) on ``timing``."""
        if self.running:
            raise DriverError("configure() while the simulated DAQ is running; stop() it first")
        for kind, specs, known in (("input", inputs, self.ai_channels),
                                   ("output", outputs, self.ao_channels)):
            for name, spec in specs.items():
                if spec.physical not in known:
                    raise DriverError(
                        f"analog {kind} {name!r}: no physical channel {spec.physical!r} on the "
                        f"simulated DAQ (it has {', '.join(known)})")
        self.plant = self._discrete_plant(timing.sample_rate_hz)
        self.power_stage.set_sample_rate(timing.sample_rate_hz)
        self.timing = timing
        self._paced = timing.paced
        self._dt_s = 1.0 / timing.sample_rate_hz
        self.power_stage.bind_output(self.plant.input_buffer[:len(self.ao_channels)])
        self._reader = SimAnalogInput(self, inputs, timing)
        self._writer = SimAnalogOutput(self, outputs, timing)
        span = np.zeros(len(self.ao_channels))
        for spec in outputs.values():
            span[self.ao_channels.index(spec.physical)] = spec.range_v[1] - spec.range_v[0]
        self.power_stage.set_command_span(span)
        self.sample_index = 0
        self.power_stage.reset_clock()
        return self._reader, self._writer

    def start(self) -> None:
        """Start the shared clock (the first tick is now)."""
        if self.timing is None:
            raise DriverError("start() before configure()")
        self.running = True
        self._late = 0
        self.output_underflow_samples = 0
        self._t0 = time.perf_counter()

    def stop(self) -> None:
        """Stop the clock; the DAC and the power stage outputs go to 0 V."""
        self.running = False
        if self._writer is not None:
            self._writer.zero()
        self.power_stage.output_v[:] = 0.0

    @property
    def late_samples(self) -> int:
        """Samples read after their clock had already ticked again (paced mode), since ``start``."""
        return self._late

    @property
    def clock_start_s(self) -> float | None:
        """Tick 0 of a paced run on ``time.perf_counter``'s clock (s); ``None`` when not paced."""
        return self._t0 if self._paced and self.running else None

    def reset_state(self) -> None:
        """Bring the simulated structure to rest (plant state zero)."""
        for plant in self._plants.values():
            plant.reset()

    # -- the clock -----------------------------------------------------------------------------
    def _wait_until(self, deadline: float) -> float:
        now = time.perf_counter()
        remaining = deadline - now
        margin = self.sleep_margin_s
        if remaining > margin:
            time.sleep(remaining - margin)
        while now < deadline:
            now = time.perf_counter()
        return now

    def _tick_sample(self) -> np.ndarray:
        """One tick in single-point mode: latch the DAC, step the plant, sample the ADC."""
        if not self.running:
            raise DriverError("read_sample() while the simulated DAQ is stopped")
        if self._paced:
            now = self._wait_until(self._t0 + self.sample_index * self._dt_s)
            if now > self._t0 + (self.sample_index + 1) * self._dt_s:
                self._late += 1
        self.power_stage.step(self._writer.latched)  # writes into the plant's input buffer
        y = self.plant.step_in_place()
        if self.noise.active:
            np.add(y, self.noise.row(), out=self._y)
            y = self._y
        self.sample_index += 1
        return y

    def _tick_block(self, n: int) -> np.ndarray:
        timing = self.timing
        if not self.running:
            raise DriverError("read() while the simulated DAQ is stopped")
        if timing.mode is TimingMode.FINITE and self.sample_index + n > timing.samples_per_channel:
            raise DriverError(
                f"finite acquisition of {timing.samples_per_channel} samples: cannot read "
                f"{n} more after {self.sample_index}")
        command = self._writer.take(n)
        patch_v = self.power_stage.process(command)
        if patch_v.shape[1] < self._u.shape[0]:
            u = np.zeros((n, self._u.shape[0]))
            u[:, :patch_v.shape[1]] = patch_v
        else:
            u = patch_v
        y = self.plant.simulate(u)
        if self.noise.active:
            y += self.noise.block(n)
        if timing.paced:
            dt = 1.0 / timing.sample_rate_hz
            t_last = self._t0 + (self.sample_index + n - 1) * dt
            now = self._wait_until(t_last)
            buffer_samples = timing.samples_per_channel or int(timing.sample_rate_hz)
            behind = int((now - t_last) / dt) - buffer_samples
            if behind > 0:
                self._late += behind
        self.sample_index += n
        return y


class SimAnalogInput(AnalogInput):
    """The simulated DAQ's analog inputs (created by :meth:`SimDaq.configure`)."""

    def __init__(self, daq: SimDaq, inputs: dict[str, ChannelSpec], timing: Timing):
        self._daq = daq
        self.channels = tuple(inputs)
        self.range_v = tuple(tuple(map(float, spec.range_v)) for spec in inputs.values())
        self.sample_rate_hz = timing.sample_rate_hz
        self._single_point = timing.mode is TimingMode.SINGLE_POINT
        self._index = np.array([daq.ai_channels.index(s.physical) for s in inputs.values()], int)
        self._identity = np.array_equal(self._index, np.arange(len(daq.ai_channels)))
        self._selected = np.zeros(len(self.channels))
        ranges = np.array(self.range_v, dtype=float).reshape(-1, 2)
        self._adc = Converter(ranges, daq.resolution_bits)
        self._over = np.zeros(len(self.channels), dtype=bool)
        self._any_over = False

    def read_into(self, buffer: np.ndarray) -> int:
        """Fill ``buffer`` (shape ``(n, channels)``) with the next ``n`` samples (block mode)."""
        if self._single_point:
            raise DriverError("read_into() in SINGLE_POINT mode; use read_sample()")
        y = self._daq._tick_block(buffer.shape[0])
        volts, over = self._adc.convert(y if self._identity else y[:, self._index])
        self._over |= over
        self._any_over = self._any_over or bool(over.any())
        buffer[:] = volts
        return buffer.shape[0]

    def read_sample(self) -> np.ndarray:
        """One sample per channel (single-point mode): an internal buffer, valid until the next
        read."""
        if not self._single_point:
            raise DriverError("read_sample() needs SINGLE_POINT timing")
        y = self._daq._tick_sample()
        if not self._identity:
            np.take(y, self._index, out=self._selected)
            y = self._selected
        if self._adc.convert_sample(y):
            self._over |= self._adc.saturated_channels(y)
            self._any_over = True
        return self._adc.sample

    @property
    def over_range(self) -> np.ndarray:
        """Per channel: whether any sample since the last :meth:`clear_over_range` saturated."""
        return self._over.copy()

    def over_range_seen(self) -> bool:
        """Whether any channel saturated since the last :meth:`clear_over_range` (per tick)."""
        return self._any_over

    def clear_over_range(self) -> None:
        """Reset the over-range flags."""
        self._over[:] = False
        self._any_over = False


class SimAnalogOutput(AnalogOutput):
    """The simulated DAQ's analog outputs (created by :meth:`SimDaq.configure`)."""

    def __init__(self, daq: SimDaq, outputs: dict[str, ChannelSpec], timing: Timing):
        self._daq = daq
        self.channels = tuple(outputs)
        self.range_v = tuple(tuple(map(float, spec.range_v)) for spec in outputs.values())
        self.sample_rate_hz = timing.sample_rate_hz
        self._single_point = timing.mode is TimingMode.SINGLE_POINT
        n_ao = len(daq.ao_channels)
        self._index = np.array([daq.ao_channels.index(s.physical) for s in outputs.values()], int)
        self._identity = np.array_equal(self._index, np.arange(n_ao))
        ranges = np.array(self.range_v, dtype=float).reshape(-1, 2)
        self._dac = Converter(ranges, daq.resolution_bits)
        self.latched = np.zeros(n_ao)
        self._queue: deque[np.ndarray] = deque()
        self._last = np.zeros(n_ao)
        self.clipped_samples = 0

    def zero(self) -> None:
        """Drop queued samples and drive every output to 0 V."""
        self._queue.clear()
        self._last[:] = 0.0
        self.latched[:] = 0.0

    def write(self, block: np.ndarray) -> int:
        """Queue ``block`` (shape ``(n, channels)``, volts at the DAQ terminals)."""
        if self._single_point:
            raise DriverError("write() in SINGLE_POINT mode; use write_sample()")
        block = np.asarray(block, dtype=float).reshape(-1, len(self.channels))
        volts, over = self._dac.convert(block)
        self.clipped_samples += int(np.count_nonzero(over))
        if self._identity:
            full = volts
        else:
            full = np.zeros((block.shape[0], len(self._last)))
            full[:, self._index] = volts
        self._queue.append(full)
        return block.shape[0]

    def write_sample(self, values: np.ndarray) -> None:
        """Set the outputs (shape ``(channels,)``); they reach the plant at the next tick."""
        if not self._single_point:
            raise DriverError("write_sample() needs SINGLE_POINT timing")
        if self._identity:
            saturated = self._dac.convert_sample(values, self.latched)
        else:
            saturated = self._dac.convert_sample(values)
            self.latched[self._index] = self._dac.sample
        if saturated:
            self.clipped_samples += 1

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` queued output samples, shape ``(n, all AO channels)``."""
        out = np.empty((n, len(self._last)))
        filled = 0
        while filled < n and self._queue:
            head = self._queue[0]
            use = min(n - filled, head.shape[0])
            out[filled:filled + use] = head[:use]
            filled += use
            if use == head.shape[0]:
                self._queue.popleft()
            else:
                self._queue[0] = head[use:]
        if filled:
            self._last[:] = out[filled - 1]
        if filled < n:
            out[filled:] = self._last
            self._daq.output_underflow_samples += n - filled
        return out
