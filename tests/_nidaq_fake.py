"""The NI-DAQmx boundary for tests: nidaqmx's interpreter replaced by an autospec.

nidaqmx routes every DAQmx C call through one interpreter object (``nidaqmx._base_interpreter.
BaseInterpreter``) chosen by ``nidaqmx.utils._select_interpreter``; nidaqmx's own unit tests patch
that function to return ``create_autospec(BaseInterpreter)``. Here the autospec answers like a
device would (its channels, ranges, rates) and records every call, so a test asserts the exact
sequence of DAQmx calls. With ``loopback=True`` the analog inputs read back what the analog outputs
generated (output ``k`` wired to input ``k``), one sample clock later.
"""

from __future__ import annotations

import contextlib
import gc
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from unittest.mock import Mock, call, create_autospec, patch

import numpy as np
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.errors import DaqError, DaqReadError, DaqWriteError

# DAQmx attribute identifiers nidaqmx queries (NIDAQmx.h).
SYS_DEV_NAMES = 0x193B
DEV_PRODUCT_TYPE = 0x631
DEV_AI_PHYSICAL_CHANS = 0x231E
DEV_AO_PHYSICAL_CHANS = 0x231F
DEV_AI_MAX_SINGLE_CHAN_RATE = 0x298C
DEV_AI_MAX_MULTI_CHAN_RATE = 0x298D
DEV_AI_MIN_RATE = 0x298E
DEV_AI_SIMULTANEOUS_SAMPLING = 0x298F
DEV_AI_VOLTAGE_RNGS = 0x2990
DEV_AO_MAX_RATE = 0x2997
DEV_AO_MIN_RATE = 0x2998
DEV_AO_VOLTAGE_RNGS = 0x299B
PHYS_AI_TERM_CFGS = 0x2342
TASK_NAME = 0x1276
WRITE_REGEN_MODE = 0x1453
WATCHDOG_HAS_EXPIRED = 0x21A8

# Bit field of PhysicalChannel.ai_term_cfgs: RSE 1, NRSE 2, DIFF 4, PSEUDO_DIFF 8.
TERM_RSE, TERM_NRSE, TERM_DIFF, TERM_PSEUDO_DIFF = 1, 2, 4, 8


@dataclass
class FakeDevice:
    """What the autospec reports for one device (defaults: a multiplexed X-series card)."""

    name: str = "Dev1"
    product_type: str = "PCIe-6363"
    n_ai: int = 8
    n_ao: int = 4
    ai_max_single_hz: float = 2.0e6
    ai_max_multi_hz: float = 1.0e6
    ai_min_hz: float = 0.1
    simultaneous: bool = False
    ao_max_hz: float = 2.86e6
    ao_min_hz: float = 0.1
    ai_ranges: tuple[float, ...] = (-0.1, 0.1, -0.2, 0.2, -0.5, 0.5, -1, 1, -2, 2, -5, 5, -10, 10)
    ao_ranges: tuple[float, ...] = (-5.0, 5.0, -10.0, 10.0)
    term_cfgs: int = TERM_RSE | TERM_NRSE | TERM_DIFF
    other_devices: tuple[str, ...] = ("cDAQ1Mod1",)

    def ai(self) -> list[str]:
        return [f"{self.name}/ai{i}" for i in range(self.n_ai)]

    def ao(self) -> list[str]:
        return [f"{self.name}/ao{i}" for i in range(self.n_ao)]


_SHARED: list[Mock] = []


class InterpreterWithWait(BaseInterpreter):
    """nidaqmx 1.7's interpreter interface plus the one DAQmx function it does not wrap and
    drivers.nidaq.lateness calls: ``DAQmxWaitForNextSampleClock(task, timeout, *isLate)``."""

    def wait_for_next_sample_clock(self, task, timeout):
        """Returns ``isLate``; raises ``DaqError`` as ``check_for_error`` would."""
        raise NotImplementedError


def _autospec() -> Mock:
    """``create_autospec`` of :class:`InterpreterWithWait`, built once per process (it has ~400
    methods) and reset to a blank state for every use."""
    if not _SHARED:
        _SHARED.append(create_autospec(InterpreterWithWait, instance=True))
    mock = _SHARED[0]
    mock.reset_mock(return_value=True, side_effect=True)
    return mock


class Driver:
    """An autospec of ``BaseInterpreter`` answering for ``device``; patch it in with
    :meth:`installed`.

    Reads return the ramp ``channel * 1000 + sample index``, unless ``loopback``: then input ``k``
    reads what output ``k`` generated one sample clock earlier (0 V before anything). The
    watchdog expires like the device's when it is not reset within its timeout, measured by
    ``clock`` (seconds; the wall clock unless a test passes the simulated clock it also gives the
    driver, so device and program agree on how much time passed); expiry drives the outputs to
    0 V. ``late_reads``/``late_writes`` hold DAQmx error codes that
    the next single-sample reads/writes report (as DAQmx reports a missed clock tick);
    ``late_waits`` the next Wait For Next Sample Clock answers (``isLate``, or an error code).
    """

    def __init__(self, device: FakeDevice | None = None, loopback: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.device = device or FakeDevice()
        self.loopback = loopback
        self.clock = clock
        self.interpreter: Mock = _autospec()
        self.writes: list[tuple[str, np.ndarray]] = []
        self.late_reads: deque[int] = deque()
        self.late_writes: deque[int] = deque()
        self.late_waits: deque[bool | int] = deque()
        self.fail_on: dict[str, Exception] = {}
        self.expired = False
        self._handles = 0
        self._n_ai: dict[str, int] = {}
        self._timed: set[str] = set()
        self._running: set[str] = set()
        self._fifo: deque[np.ndarray] = deque()
        self._level = np.zeros(0)
        self._ramp = 0
        self._watchdog_timeout_s = 0.0
        self._last_feed = 0.0
        i = self.interpreter
        i.get_system_info_attribute_string.side_effect = self._system_string
        i.get_device_attribute_string.side_effect = self._device_string
        i.get_device_attribute_double.side_effect = self._device_double
        i.get_device_attribute_bool.side_effect = self._device_bool
        i.get_device_attribute_double_array.side_effect = self._device_double_array
        i.get_physical_chan_attribute_int32.side_effect = lambda chan, attr: self.device.term_cfgs
        i.create_task.side_effect = self._create_task
        i.get_task_attribute_string.side_effect = lambda handle, attr: f"name-of-{handle}"
        i.internal_get_last_created_chan.return_value = ""
        i.create_ai_voltage_chan.side_effect = self._create_ai
        i.cfg_samp_clk_timing.side_effect = self._timing
        i.create_watchdog_timer_task_ex.side_effect = self._create_watchdog
        i.get_watchdog_attribute_bool.side_effect = self._watchdog_expired
        i.control_watchdog_task.side_effect = self._control_watchdog
        i.start_task.side_effect = self._start
        i.stop_task.side_effect = self._stop
        i.read_analog_f64.side_effect = self._read
        i.write_analog_f64.side_effect = self._write
        i.wait_for_next_sample_clock.side_effect = self._wait

    @contextlib.contextmanager
    def installed(self):
        """A context manager routing every nidaqmx object created inside it to the autospec.

        On the way out, objects left for the garbage collector are collected, so their
        finalizers (which zero the outputs) talk to this autospec and not the next test's.
        """
        with patch("nidaqmx.utils._select_interpreter", autospec=True,
                   return_value=self.interpreter):
            try:
                yield self
            finally:
                gc.collect()

    @property
    def calls(self) -> list:
        """Every DAQmx call so far, in order; numpy arguments replaced by :data:`ARRAY`."""
        out = []
        for c in self.interpreter.method_calls:
            name, args, kwargs = c
            args = tuple(ARRAY if isinstance(a, np.ndarray) else a for a in args)
            out.append(getattr(call, name)(*args, **kwargs))
        return out

    def reset_calls(self) -> None:
        """Forget the calls so far (and the data written)."""
        self.interpreter.reset_mock(return_value=False, side_effect=False)
        self.writes.clear()

    # -- device answers -------------------------------------------------------------------------

    def _system_string(self, attr: int) -> str:
        assert attr == SYS_DEV_NAMES
        return ", ".join((*self.device.other_devices, self.device.name))

    def _device_string(self, name: str, attr: int) -> str:
        assert name == self.device.name
        return {
            DEV_PRODUCT_TYPE: self.device.product_type,
            DEV_AI_PHYSICAL_CHANS: ", ".join(self.device.ai()),
            DEV_AO_PHYSICAL_CHANS: ", ".join(self.device.ao()),
        }[attr]

    def _device_double(self, name: str, attr: int) -> float:
        d = self.device
        return {
            DEV_AI_MAX_SINGLE_CHAN_RATE: d.ai_max_single_hz,
            DEV_AI_MAX_MULTI_CHAN_RATE: d.ai_max_multi_hz,
            DEV_AI_MIN_RATE: d.ai_min_hz,
            DEV_AO_MAX_RATE: d.ao_max_hz,
            DEV_AO_MIN_RATE: d.ao_min_hz,
        }[attr]

    def _device_bool(self, name: str, attr: int) -> bool:
        assert attr == DEV_AI_SIMULTANEOUS_SAMPLING
        return self.device.simultaneous

    def _device_double_array(self, name: str, attr: int) -> list[float]:
        return list({DEV_AI_VOLTAGE_RNGS: self.device.ai_ranges,
                     DEV_AO_VOLTAGE_RNGS: self.device.ao_ranges}[attr])

    # -- tasks ----------------------------------------------------------------------------------

    def _maybe_fail(self, what: str) -> None:
        if what in self.fail_on:
            raise self.fail_on.pop(what)

    def _create_task(self, name: str) -> tuple[str, bool]:
        self._maybe_fail("create_task")
        self._handles += 1
        return f"task-{self._handles}", True

    def _create_ai(self, task, physical, name, terminal, low, high, units, scale) -> None:
        self._maybe_fail("create_ai_voltage_chan")
        self._n_ai[task] = self._n_ai.get(task, 0) + 1

    def _timing(self, task, rate, source, edge, mode, samps) -> None:
        self._timed.add(task)

    def _create_watchdog(self, device, name, timeout):
        self._maybe_fail("create_watchdog_timer_task_ex")
        self._watchdog_timeout_s = timeout
        return "watchdog", True

    def _start(self, task) -> None:
        self._maybe_fail(f"start_task:{task}")
        self._running.add(task)
        if task == "watchdog":
            self._last_feed = self.clock()

    def _stop(self, task) -> None:
        self._running.discard(task)

    def _control_watchdog(self, task, action) -> None:
        if action == 0:  # WDTTaskAction.RESET_TIMER
            self._check_watchdog()
            self._last_feed = self.clock()
        else:  # CLEAR_EXPIRATION
            self.expired = False

    def _check_watchdog(self) -> None:
        if "watchdog" in self._running and not self.expired and (
                self.clock() - self._last_feed > self._watchdog_timeout_s):
            self.expired = True
            self._fifo.clear()
            self._level = np.zeros_like(self._level)

    def _watchdog_expired(self, task, lines, attr) -> bool:
        assert attr == WATCHDOG_HAS_EXPIRED
        self._check_watchdog()
        return self.expired

    def _wait(self, task, timeout) -> bool:
        if not self.late_waits:
            return False
        late = self.late_waits.popleft()
        if late is True or late is False:
            return late
        raise DaqError("missed sample clock", late)

    # -- data -----------------------------------------------------------------------------------

    def _write(self, task, n, auto_start, timeout, layout, data) -> int:
        self._maybe_fail(f"write:{task}")
        block = np.array(data, dtype=float).reshape(-1, n)
        self.writes.append((task, block))
        if n == 1 and self.late_writes and task in self._timed:
            code = self.late_writes.popleft()
            raise DaqWriteError("late write", code, 1)
        if task in self._timed:
            self._check_watchdog()
            if not self.expired:
                self._fifo.extend(block.T.copy())
        else:
            self._fifo.clear()
            self._level = block[:, -1].copy()
        return n

    def _read(self, task, n, timeout, layout, data):
        self._maybe_fail(f"read:{task}")
        n_ch = self._n_ai[task]
        view = data.reshape(n_ch, n)
        if n == 1 and self.late_reads:
            code = self.late_reads.popleft()
            view[:, 0] = 0.0
            raise DaqReadError("late read", code, 1)
        if not self.loopback:
            view[:] = np.arange(n_ch)[:, None] * 1000.0 + self._ramp + np.arange(n)
            self._ramp += n
            return data, n
        self._check_watchdog()
        for k in range(n):
            m = min(n_ch, self._level.size)
            view[:, k] = 0.0
            view[:m, k] = self._level[:m]
            if self._fifo:
                self._level = self._fifo.popleft()
        return data, n


ARRAY = "<numpy array>"
"""Stands for a numpy argument in :attr:`Driver.calls` (the data is checked through
:attr:`Driver.writes`)."""


def sequence(*groups: list) -> list:
    """Concatenate lists of expected calls."""
    return [c for g in groups for c in g]


__all__ = ["ARRAY", "Driver", "FakeDevice", "call", "sequence"]
