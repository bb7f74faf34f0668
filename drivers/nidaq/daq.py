"""An NI-DAQmx device as a :class:`drivers.base.Daq`: analog inputs and outputs on one sample clock.

One DAQmx task holds the analog inputs, one the analog outputs; the outputs run on the inputs'
clock (``/Dev1/ai/SampleClock``) or on their own clock started by the inputs' start trigger, so a
sample written and a sample read share a tick. Three timing modes map onto DAQmx's:

- ``FINITE``: a finite buffered record; the output record is written before :meth:`start`.
- ``CONTINUOUS``: buffered streams; output regeneration is off, so a stalled program makes the
  generation stop (and the watchdog zero the outputs) instead of replaying old samples. DAQmx
  cannot start a generation on an empty buffer, so a start with nothing written yet launches the
  tasks at the first write (or read): output sample ``k`` still shares tick ``k`` with input
  sample ``k``, as in :mod:`drivers.sim`.
- ``SINGLE_POINT``: hardware-timed single point for a control loop. Each read first waits for the
  next tick with DAQmx Wait For Next Sample Clock (:mod:`drivers.nidaq.lateness`); a tick the loop
  had already missed, and a read or write DAQmx reports as late, count in
  :attr:`NidaqDaq.late_samples`.

Samples move through nidaqmx's stream readers and writers into buffers allocated at
:meth:`NidaqDaq.configure`. Output values beyond a channel's range are clipped into it (and
counted), as a DAC saturates; NaN is refused before anything reaches DAQmx. Every way out (stop,
close, an error in any DAQmx call, the interpreter exiting) stops the tasks and writes 0 V to
every output through an on-demand task; a DAQmx watchdog timer covers the ways out no Python code
sees.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from nidaqmx import Task
from nidaqmx.constants import (
    AcquisitionType,
    Edge,
    RegenerationMode,
    TaskMode,
    TerminalConfiguration,
)
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from drivers.base import (
    AnalogInput,
    AnalogOutput,
    ChannelSpec,
    Daq,
    DriverError,
    FaultError,
    Timing,
    TimingMode,
)
from drivers.nidaq import device as dev
from drivers.nidaq import lateness
from drivers.nidaq.settings import NidaqSettings, normalize_terminal
from drivers.nidaq.watchdog import OutputWatchdog

_TERMINALS = {
    "default": TerminalConfiguration.DEFAULT,
    "rse": TerminalConfiguration.RSE,
    "nrse": TerminalConfiguration.NRSE,
    "diff": TerminalConfiguration.DIFF,
    "pseudo_diff": TerminalConfiguration.PSEUDO_DIFF,
}
_ACQUISITION = {
    TimingMode.FINITE: AcquisitionType.FINITE,
    TimingMode.CONTINUOUS: AcquisitionType.CONTINUOUS,
    TimingMode.SINGLE_POINT: AcquisitionType.HW_TIMED_SINGLE_POINT,
}
LATE_READ_CODES = frozenset({
    DAQmxErrors.READ_NOT_COMPLETE_BEFORE_SAMP_CLK.value,
    DAQmxErrors.WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK.value,
    DAQmxErrors.WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS.value,
})
"""DAQmx errors meaning a hardware-timed single-point read came after its sample clock tick."""
LATE_WRITE_CODES = frozenset({DAQmxErrors.WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK.value})
"""DAQmx errors meaning a hardware-timed single-point write missed its sample clock tick."""


@dataclass(frozen=True)
class _Channel:
    name: str
    physical: str
    low_v: float
    high_v: float
    terminal: TerminalConfiguration = TerminalConfiguration.DEFAULT


class NidaqAnalogInput(AnalogInput):
    """The analog inputs of a configured :class:`NidaqDaq` (volts at the terminals)."""

    def __init__(self, daq: NidaqDaq, session: _Session) -> None:
        self._daq = daq
        self._session = session
        chans = session.inputs
        self.channels = tuple(c.name for c in chans)
        self.range_v = tuple((c.low_v, c.high_v) for c in chans)
        self.sample_rate_hz = session.timing.sample_rate_hz
        self._low = np.array([c.low_v for c in chans])
        self._high = np.array([c.high_v for c in chans])
        # The extremes seen since clear_over_range: two ufunc calls per sample on the hot path.
        self._seen_max = np.full(len(chans), -np.inf)
        self._seen_min = np.full(len(chans), np.inf)
        self._ch_max = np.zeros(len(chans))
        self._ch_min = np.zeros(len(chans))
        self._sample = np.zeros(len(chans))

    def read_into(self, buffer: np.ndarray) -> int:
        """Fill ``buffer`` (shape ``(n, channels)``, float64) with the next ``n`` samples (volts).

        Blocks until they are acquired. Example: ``ai.read_into(np.empty((1000, 2)))`` is 1000.
        """
        s = self._session
        if not isinstance(buffer, np.ndarray) or buffer.dtype != np.float64 or buffer.ndim != 2:
            raise ValueError("buffer must be a float64 numpy array shaped (samples, channels)")
        n, nch = buffer.shape
        if nch != len(self.channels):
            raise ValueError(f"buffer has {nch} columns, the DAQ has {len(self.channels)} inputs")
        s.require_reader()
        if s.timing.mode is TimingMode.SINGLE_POINT:
            raise DriverError("read_into() in SINGLE_POINT mode; use read_sample()")
        if n == 0:
            return 0
        if s.pending:
            try:
                s.prefill_and_launch()
            except DaqError as exc:
                self._daq._fail(exc, "starting the tasks")
        view = s.input_view(n)
        timeout = n / self.sample_rate_hz + s.settings.timeout_s
        try:
            got = s.reader.read_many_sample(view, n, timeout)
        except DaqError as exc:
            self._daq._fail(exc, f"reading {n} samples from {s.input_names}")
        s.feed_watchdog(self._daq)
        np.copyto(buffer[:got], view[:, :got].T)
        self._track_range(view[:, :got])
        return got

    def read_sample(self) -> np.ndarray:
        """One sample per channel (volts, shape ``(channels,)``), waiting for the next clock tick.

        Example: ``y = ai.read_sample()`` in a single-point control loop.
        """
        s = self._session
        if s.wait_ai is None:
            s.require_reader()
            raise DriverError("read_sample() needs SINGLE_POINT timing")
        late = s.wait_for_tick(s.wait_ai, self._daq)
        for _attempt in range(2):
            try:
                s.reader.read_one_sample(self._sample, s.settings.timeout_s)
                break
            except DaqError as exc:
                if exc.error_code not in LATE_READ_CODES:
                    self._daq._fail(exc, "single-point read")
                late = True
                if getattr(exc, "samps_per_chan_read", 0) >= 1:
                    break
        if late:  # one late sample, however many ways DAQmx said so
            s.late += 1
        s.feed_watchdog(self._daq)
        sample = self._sample
        np.maximum(self._seen_max, sample, out=self._seen_max)
        np.minimum(self._seen_min, sample, out=self._seen_min)
        return sample.copy()

    @property
    def over_range(self) -> np.ndarray:
        """Per channel: whether a sample since :meth:`clear_over_range` reached its range limit."""
        return (self._seen_max >= self._high) | (self._seen_min <= self._low)

    def clear_over_range(self) -> None:
        """Reset the over-range flags."""
        self._seen_max[:] = -np.inf
        self._seen_min[:] = np.inf

    def _track_range(self, block: np.ndarray) -> None:
        if block.shape[1] == 0:
            return
        np.maximum.reduce(block, axis=1, out=self._ch_max)
        np.minimum.reduce(block, axis=1, out=self._ch_min)
        np.maximum(self._seen_max, self._ch_max, out=self._seen_max)
        np.minimum(self._seen_min, self._ch_min, out=self._seen_min)


class NidaqAnalogOutput(AnalogOutput):
    """The analog outputs of a configured :class:`NidaqDaq` (volts at the terminals)."""

    def __init__(self, daq: NidaqDaq, session: _Session) -> None:
        self._daq = daq
        self._session = session
        chans = session.outputs
        self.channels = tuple(c.name for c in chans)
        self.range_v = tuple((c.low_v, c.high_v) for c in chans)
        self.sample_rate_hz = session.timing.sample_rate_hz
        self._low = np.array([c.low_v for c in chans])
        self._high = np.array([c.high_v for c in chans])
        self._ch_max = np.zeros(len(chans))
        self._ch_min = np.zeros(len(chans))
        self._sample = np.zeros(len(chans))
        self._changed = np.zeros(len(chans), dtype=bool)
        self._shape = (len(chans),)
        self.clipped_samples = 0
        """Output values clipped into their channel's range so far (as a DAC saturates)."""

    def write(self, block: np.ndarray) -> int:
        """Queue ``block`` (volts, shape ``(n, channels)``); returns the samples accepted.

        In ``FINITE`` mode the record is written before :meth:`NidaqDaq.start` (the rest of it is
        0 V); in ``CONTINUOUS`` mode blocks stream into the device buffer, before and after start.
        A continuous start with nothing written waits for the first block (or read), so output
        sample ``k`` always shares clock tick ``k`` with input sample ``k``.
        Values beyond a channel's range are clipped into it and counted in ``clipped_samples``.
        Example: ``ao.write(np.zeros((1000, 2)))`` is 1000.
        """
        s = self._session
        s.require_writer()
        if s.timing.mode is TimingMode.SINGLE_POINT:
            raise DriverError("write() in SINGLE_POINT mode; use write_sample()")
        block = np.asarray(block, dtype=np.float64)
        if block.ndim != 2 or block.shape[1] != len(self.channels):
            raise ValueError(f"block must be shaped (samples, {len(self.channels)}), "
                             f"got {block.shape}")
        n = block.shape[0]
        if n == 0:
            return 0
        if s.timing.mode is TimingMode.FINITE:
            return s.stage_finite(block, self._condition)
        if not s.launched and s.written + n > s.buffer_samples:
            raise DriverError(
                f"before the clock starts at most {s.buffer_samples} samples fit the output buffer "
                f"(Timing.samples_per_channel or [daq.nidaq] buffer_s); "
                f"{s.written + n} were written"
            )
        view = s.output_view(n)
        np.copyto(view, block.T)
        self._condition(view, "block")
        timeout = n / self.sample_rate_hz + s.settings.timeout_s
        try:
            done = s.writer.write_many_sample(view, timeout)
        except DaqError as exc:
            self._daq._fail(exc, f"writing {n} samples to {s.output_names}")
        s.written += done
        if s.pending:
            try:
                s.launch()
            except DaqError as exc:
                self._daq._fail(exc, "starting the tasks")
        s.feed_watchdog(self._daq)
        return done

    def write_sample(self, values: np.ndarray) -> None:
        """Write one sample per channel (volts, shape ``(channels,)``) for the next clock tick.

        Example: ``ao.write_sample(np.array([0.5, 0.0]))``.
        """
        s = self._session
        s.require_writer()
        if type(values) is not np.ndarray or values.dtype != np.float64:
            values = np.asarray(values, dtype=np.float64)
        if values.shape != self._shape:
            raise ValueError(f"values must be shaped ({len(self.channels)},), got {values.shape}")
        if s.timing.mode is not TimingMode.SINGLE_POINT:
            raise DriverError("write_sample() needs SINGLE_POINT timing")
        sample, changed = self._sample, self._changed
        np.minimum(values, self._high, out=sample)
        np.maximum(sample, self._low, out=sample)
        np.not_equal(sample, values, out=changed)  # clipped, or NaN (NaN != NaN)
        if changed.any():
            if np.isnan(values).any():
                i = int(np.flatnonzero(np.isnan(values))[0])
                raise ValueError(f"values: output {self.channels[i]!r} is not a number (NaN); "
                                 "nothing was written")
            self.clipped_samples += int(np.count_nonzero(changed))
        # Without inputs to pace the loop, the outputs' own clock does.
        late = s.wait_ao is not None and s.wait_for_tick(s.wait_ao, self._daq)
        try:
            s.writer.write_one_sample(self._sample, s.settings.timeout_s)
        except DaqError as exc:
            if exc.error_code not in LATE_WRITE_CODES:
                self._daq._fail(exc, "single-point write")
            late = True
        if late:
            s.late += 1
        s.feed_watchdog(self._daq)

    def _condition(self, view: np.ndarray, what: str) -> None:
        """Refuse NaN and clip ``view`` (``(channels, n)``, in place) into the channel ranges."""
        np.maximum.reduce(view, axis=1, out=self._ch_max)
        np.minimum.reduce(view, axis=1, out=self._ch_min)
        if np.isnan(self._ch_max).any():
            i = int(np.flatnonzero(np.isnan(self._ch_max))[0])
            raise ValueError(f"{what}: output {self.channels[i]!r} has values that are not "
                             "numbers (NaN); nothing was written")
        if (self._ch_max > self._high).any() or (self._ch_min < self._low).any():
            low, high = self._low[:, None], self._high[:, None]
            self.clipped_samples += int(np.count_nonzero((view > high) | (view < low)))
            np.clip(view, low, high, out=view)


class _Session:
    """The DAQmx tasks of one :meth:`NidaqDaq.configure` and their preallocated buffers."""

    def __init__(self, settings: NidaqSettings, timing: Timing, inputs: list[_Channel],
                 outputs: list[_Channel], clock: Callable[[], float]) -> None:
        self.settings = settings
        self.timing = timing
        self.inputs = inputs
        self.outputs = outputs
        self.input_names = ", ".join(c.physical for c in inputs)
        self.output_names = ", ".join(c.physical for c in outputs)
        self.running = False
        self.pending = False
        self.launched = False
        self.late = 0
        self.written = 0
        self.ai_task: Task | None = None
        self.ao_task: Task | None = None
        self.zero_task: Task | None = None
        self.watchdog: OutputWatchdog | None = None
        self.reader: AnalogMultiChannelReader | None = None
        self.writer: AnalogMultiChannelWriter | None = None
        self.zero_writer: AnalogMultiChannelWriter | None = None
        self.wait_ai: Callable[[], bool] | None = None
        self.wait_ao: Callable[[], bool] | None = None
        rate = timing.sample_rate_hz
        if timing.mode is TimingMode.FINITE:
            self.buffer_samples = int(timing.samples_per_channel)
        elif timing.mode is TimingMode.CONTINUOUS:
            self.buffer_samples = int(timing.samples_per_channel
                                      or max(2, round(settings.buffer_s * rate)))
        else:
            self.buffer_samples = 1
        self._in_flat = np.zeros(len(inputs) * self.buffer_samples)
        self._out_flat = np.zeros(len(outputs) * self.buffer_samples)
        self._zeros = np.zeros(len(outputs))
        self._staged = 0
        try:
            self._build(settings.device, clock)
        except BaseException:
            self.clear()
            raise

    def _build(self, device: str, clock: Callable[[], float]) -> None:
        t = self.timing
        mode = _ACQUISITION[t.mode]
        if self.inputs:
            self.ai_task = Task()
            self._require_lateness(self.ai_task)
            for c in self.inputs:
                self.ai_task.ai_channels.add_ai_voltage_chan(
                    c.physical, terminal_config=c.terminal, min_val=c.low_v, max_val=c.high_v)
            self.ai_task.timing.cfg_samp_clk_timing(
                t.sample_rate_hz, source="", active_edge=Edge.RISING, sample_mode=mode,
                samps_per_chan=self.buffer_samples)
            self.reader = AnalogMultiChannelReader(self.ai_task.in_stream)
            self.reader.verify_array_shape = False
            if t.mode is TimingMode.SINGLE_POINT:
                self.wait_ai = lateness.waiter(self.ai_task, self.settings.timeout_s)
        if not self.outputs:
            return
        self.ao_task = Task()
        self._require_lateness(self.ao_task)
        for c in self.outputs:
            self.ao_task.ao_channels.add_ao_voltage_chan(c.physical, min_val=c.low_v,
                                                         max_val=c.high_v)
        shared_clock = bool(self.inputs) and self.settings.sync == "ai_sample_clock"
        self.ao_task.timing.cfg_samp_clk_timing(
            t.sample_rate_hz, source=f"/{device}/ai/SampleClock" if shared_clock else "",
            active_edge=Edge.RISING, sample_mode=mode, samps_per_chan=self.buffer_samples)
        if self.inputs and not shared_clock:
            self.ao_task.triggers.start_trigger.cfg_dig_edge_start_trig(
                f"/{device}/ai/StartTrigger", trigger_edge=Edge.RISING)
        if t.mode is TimingMode.CONTINUOUS:
            self.ao_task.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        self.writer = AnalogMultiChannelWriter(self.ao_task.out_stream, auto_start=False)
        self.writer.verify_array_shape = False
        if t.mode is TimingMode.SINGLE_POINT and not self.inputs:
            self.wait_ao = lateness.waiter(self.ao_task, self.settings.timeout_s)
        self.zero_task = Task()
        for c in self.outputs:
            self.zero_task.ao_channels.add_ao_voltage_chan(c.physical, min_val=c.low_v,
                                                           max_val=c.high_v)
        self.zero_writer = AnalogMultiChannelWriter(self.zero_task.out_stream, auto_start=True)
        self.zero_writer.verify_array_shape = False
        if self.settings.watchdog:
            self.watchdog = OutputWatchdog(device, [c.physical for c in self.outputs],
                                           self.settings.watchdog_timeout_s, clock)

    def _require_lateness(self, task: Task) -> None:
        if self.timing.mode is TimingMode.SINGLE_POINT and not lateness.supported(
                task._interpreter):
            raise DriverError(
                f"{self.settings.device}: SINGLE_POINT timing needs DAQmx Wait For Next Sample "
                f"Clock, which nidaqmx's {type(task._interpreter).__name__} does not offer"
            )

    def require_reader(self) -> None:
        if self.reader is None:
            raise DriverError("no analog input channels were configured on this DAQ")

    def require_writer(self) -> None:
        if self.writer is None:
            raise DriverError("no analog output channels were configured on this DAQ")

    def input_view(self, n: int) -> np.ndarray:
        """A C-contiguous ``(channels, n)`` view of the input buffer (grown once if too small)."""
        size = len(self.inputs) * n
        if size > self._in_flat.size:
            self._in_flat = np.zeros(size)
        return self._in_flat[:size].reshape(len(self.inputs), n)

    def output_view(self, n: int) -> np.ndarray:
        """A C-contiguous ``(channels, n)`` view of the output buffer (grown once if too small)."""
        size = len(self.outputs) * n
        if size > self._out_flat.size:
            self._out_flat = np.zeros(size)
        return self._out_flat[:size].reshape(len(self.outputs), n)

    def stage_finite(self, block: np.ndarray,
                     condition: Callable[[np.ndarray, str], None]) -> int:
        """Append ``block`` (``(n, channels)``) to the finite output record written at start."""
        if self.running:
            raise DriverError("in FINITE mode the output record is written before start()")
        n = block.shape[0]
        total = self.buffer_samples
        if self._staged + n > total:
            raise DriverError(f"the FINITE output record is {total} samples "
                              f"(Timing.samples_per_channel); {self._staged + n} were written")
        view = self._out_flat.reshape(len(self.outputs), total)
        part = view[:, self._staged:self._staged + n]
        np.copyto(part, block.T)
        condition(part, "block")
        self._staged += n
        return n

    def wait_for_tick(self, wait: Callable[[], bool], daq: NidaqDaq) -> bool:
        """Wait for the next single-point clock tick with ``wait`` (a :func:`lateness.waiter`);
        returns whether the loop was late for it."""
        try:
            return wait()
        except DaqError as exc:
            if exc.error_code not in LATE_READ_CODES:
                daq._fail(exc, "waiting for the next sample clock")
            return True

    def feed_watchdog(self, daq: NidaqDaq) -> None:
        wd = self.watchdog
        if wd is not None and wd.running and wd.clock() >= wd.feed_due:
            try:
                wd.feed()
            except DaqError as exc:
                daq._fail(exc, "feeding the watchdog")

    def start(self) -> None:
        """Fill the outputs' first samples, then start watchdog, outputs and inputs, in order.

        DAQmx cannot start a generation with an empty buffer, so a ``CONTINUOUS`` start with
        nothing written is pending until the first write (or read) launches it.
        """
        timeout = self.settings.timeout_s
        self.running = True
        self.late = 0
        if self.writer is not None:
            mode = self.timing.mode
            if mode is TimingMode.FINITE:
                view = self._out_flat.reshape(len(self.outputs), self.buffer_samples)
                view[:, self._staged:] = 0.0
                self.writer.write_many_sample(view, timeout)
            elif mode is TimingMode.CONTINUOUS and self.written == 0:
                self.pending = True
                return
            elif mode is TimingMode.SINGLE_POINT:
                self.writer.write_one_sample(self._zeros, timeout)
        self.launch()

    def prefill_and_launch(self) -> None:
        """Launch a pending start that is read before anything was written: a buffer of 0 V."""
        view = self.output_view(self.buffer_samples)
        view[:] = 0.0
        self.written = self.writer.write_many_sample(view, self.settings.timeout_s)
        self.launch()

    def launch(self) -> None:
        """Start the watchdog, then the outputs (waiting for the inputs' clock), then the inputs."""
        self.pending = False
        if self.watchdog is not None:
            self.watchdog.start()
        self.launched = True
        if self.ao_task is not None:
            self.ao_task.start()
        if self.ai_task is not None:
            self.ai_task.start()

    def stop(self) -> list[BaseException]:
        """Stop every task and drive the outputs to 0 V; returns the errors met on the way.

        Every step runs even if an earlier one failed, so the outputs are zeroed whatever state
        the tasks are in.
        """
        errors: list[BaseException] = []
        was_started = self.launched
        self.running = self.pending = self.launched = False
        self._staged = 0
        self.written = 0
        for task in (self.ai_task, self.ao_task):
            if task is not None and was_started:
                _attempt(task.stop, errors)
        if self.watchdog is not None:
            _attempt(self.watchdog.stop, errors)
        if self.zero_writer is not None and not _attempt(self._write_zeros, errors):
            # The timed task may still hold the channels (an error left it running): abort it,
            # then try once more.
            _attempt(lambda: self.ao_task.control(TaskMode.TASK_ABORT), errors)
            _attempt(self._write_zeros, errors)
        return errors

    def _write_zeros(self) -> None:
        self.zero_writer.write_one_sample(self._zeros, self.settings.timeout_s)

    def clear(self) -> list[BaseException]:
        """Release every task (after :meth:`stop`); returns the errors met on the way."""
        errors: list[BaseException] = []
        for task in (self.ai_task, self.ao_task, self.zero_task, self.watchdog):
            if task is not None:
                _attempt(task.close, errors)
        self.ai_task = self.ao_task = self.zero_task = self.watchdog = None
        self.reader = self.writer = self.zero_writer = None
        self.wait_ai = self.wait_ao = None
        return errors


def _attempt(step: Callable[[], object], errors: list[BaseException]) -> bool:
    try:
        step()
    except Exception as exc:  # noqa: BLE001 - every exit step must run; errors are reported
        errors.append(exc)
        return False
    return True


def _shutdown(session: _Session) -> list[BaseException]:
    return session.stop() + session.clear()


class NidaqDaq(Daq):
    """An NI-DAQmx device (``settings.device``) with analog inputs and outputs on one clock.

    ``clock`` (seconds, monotonic) paces the watchdog feeding. Open it through the registry
    (``drivers.registry.get("nidaq").open_daq({"device": "Dev1"})``) or directly.

    Example::

        with NidaqDaq(NidaqSettings(device="Dev1")) as daq:
            ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 5000.0),
                                   {"sensor": ChannelSpec("ai0", (-10, 10), "diff")},
                                   {"act1": ChannelSpec("ao0")})
            daq.start()
            for _ in range(5000):
                ao.write_sample(-0.5 * ai.read_sample())
            print(daq.late_samples)
    """

    def __init__(self, settings: NidaqSettings,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        if not isinstance(settings, NidaqSettings):
            raise TypeError(f"settings must be NidaqSettings, got {type(settings).__name__}")
        self.settings = settings
        self._clock = clock
        nidaqmx = dev.load_nidaqmx()
        system = dev.local_system(nidaqmx)
        self._device, self.info = dev.find_device(system, settings.device)
        self._session: _Session | None = None
        self._finalizer: weakref.finalize | None = None

    def configure(
        self,
        timing: Timing,
        inputs: dict[str, ChannelSpec],
        outputs: dict[str, ChannelSpec],
    ) -> tuple[NidaqAnalogInput, NidaqAnalogOutput]:
        """Create the DAQmx tasks for ``inputs`` and ``outputs`` (logical name -> channel) on
        ``timing``; a previous configuration is stopped (outputs at 0 V) and released first.

        ``ChannelSpec.physical`` is ``"ai0"``/``"ao1"`` or ``"Dev1/ai0"``; ``ChannelSpec.terminal``
        is one of ``default, rse, nrse, diff, pseudo_diff`` (``default`` takes
        ``[daq.nidaq] terminal_config`` or ``terminals``). Example: see :class:`NidaqDaq`.
        """
        if not isinstance(timing, Timing):
            raise TypeError(f"timing must be a drivers.base.Timing, got {type(timing).__name__}")
        ins = self._channels(inputs, "inputs", "ai")
        outs = self._channels(outputs, "outputs", "ao")
        if not ins and not outs:
            raise ValueError("configure needs at least one input or output channel")
        self._check_device(timing, ins, outs)
        self._release()
        try:
            session = _Session(self.settings, timing, ins, outs, self._clock)
        except DaqError as exc:
            raise DriverError(f"{self._where()}: setting up the tasks failed: {exc}") from exc
        self._session = session
        self._finalizer = weakref.finalize(self, _shutdown, session)
        return NidaqAnalogInput(self, session), NidaqAnalogOutput(self, session)

    def start(self) -> None:
        """Start outputs and inputs together (the outputs wait for the inputs' clock)."""
        s = self._require_session()
        if s.running:
            raise DriverError(f"{self._where()}: already started")
        try:
            s.start()
        except DaqError as exc:
            self._fail(exc, "starting the tasks")

    def stop(self) -> None:
        """Stop the clock and drive every output to 0 V (also when a step fails on the way)."""
        if self._session is None:
            return
        self._raise_if(self._session.stop(), "stopping")

    def close(self) -> None:
        """Stop (outputs at 0 V) and release every DAQmx task; the DAQ can be configured again."""
        self._release()

    @property
    def late_samples(self) -> int:
        """Single-point reads and writes DAQmx reported as having missed their clock tick."""
        return self._session.late if self._session is not None else 0

    @property
    def watchdog_expired(self) -> bool:
        """Whether the hardware watchdog has expired (it then holds the outputs at 0 V)."""
        s = self._session
        return bool(s is not None and s.watchdog is not None and s.watchdog.expired)

    def _where(self) -> str:
        return f"{self.info.name} ({self.info.product_type})"

    def _require_session(self) -> _Session:
        if self._session is None:
            raise DriverError(f"{self._where()}: configure() the DAQ before using it")
        return self._session

    def _release(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        self._finalizer.detach()
        self._finalizer = None
        self._raise_if(_shutdown(session), "closing")

    def _raise_if(self, errors: list[BaseException], what: str) -> None:
        if errors:
            extra = f" (and {len(errors) - 1} more error(s))" if len(errors) > 1 else ""
            raise DriverError(f"{self._where()}: {what} failed: {errors[0]}{extra}") from errors[0]

    def _fail(self, exc: DaqError, what: str) -> NoReturn:
        """Shut everything down (outputs at 0 V), then raise a DriverError describing ``exc``."""
        s = self._session
        expired = False
        if s is not None and s.watchdog is not None:
            try:
                expired = s.watchdog.expired
            except DaqError:
                expired = False
        errors = s.stop() if s is not None else []
        text = f"{self._where()}: {what} failed: {exc}"
        if errors:
            text += f"; zeroing the outputs also reported: {errors[0]}"
        if expired:
            raise FaultError(
                f"{self._where()}: the watchdog expired (no feed for "
                f"{self.settings.watchdog_timeout_s:g} s), the device drove the outputs to 0 V; "
                f"{what} then failed: {exc}"
            ) from exc
        raise DriverError(text) from exc

    def _channels(self, specs: dict[str, ChannelSpec], what: str, kind: str) -> list[_Channel]:
        if not isinstance(specs, dict):
            raise TypeError(f"{what} must be a dict of name -> ChannelSpec, "
                            f"got {type(specs).__name__}")
        chans: list[_Channel] = []
        for name, spec in specs.items():
            if not isinstance(spec, ChannelSpec):
                raise TypeError(f"{what}[{name!r}] must be a ChannelSpec, got {spec!r}")
            full = dev.physical_channel(self.info, spec.physical, name, kind)
            if any(c.physical == full for c in chans):
                raise ValueError(f"{what}[{name!r}]: {full} is used twice")
            low, high = (float(v) for v in spec.range_v)
            terminal = normalize_terminal(spec.terminal, f"{what}[{name!r}].terminal")
            if kind == "ao":
                if terminal != "default":
                    raise ValueError(f"{what}[{name!r}].terminal: analog outputs take 'default', "
                                     f"got {spec.terminal!r}")
                chans.append(_Channel(name, full, low, high))
                continue
            if terminal == "default":
                terminal = self.settings.terminal_for(full)
            chans.append(_Channel(name, full, low, high, _TERMINALS[terminal]))
        return chans

    def _check_device(self, timing: Timing, ins: list[_Channel], outs: list[_Channel]) -> None:
        d = self._device
        try:
            if ins:
                ranges = list(d.ai_voltage_rngs)
                for c in ins:
                    dev.check_range(ranges, (c.low_v, c.high_v), c.name, c.physical, self.info)
                    if c.terminal is not TerminalConfiguration.DEFAULT:
                        dev.check_terminal(d, self.info, c.physical, c.terminal, c.name)
            if outs:
                ranges = list(d.ao_voltage_rngs)
                for c in outs:
                    dev.check_range(ranges, (c.low_v, c.high_v), c.name, c.physical, self.info)
            dev.check_rates(d, self.info, timing.sample_rate_hz, len(ins), len(outs))
        except DaqError as exc:
            raise DriverError(f"{self._where()}: reading its capabilities failed: {exc}") from exc
