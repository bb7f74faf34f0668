"""What drivers.nidaq adds to a hardware-timed single-point control-loop tick, in Python time.

Both loops run against a null NI-DAQmx interpreter (every DAQmx call returns at once), so the
figures are the Python cost above the driver, not DAQmx's own latency:

- anchor: a hand-written nidaqmx loop, ``AnalogMultiChannelReader.read_one_sample`` then
  ``AnalogMultiChannelWriter.write_one_sample`` into preallocated arrays;
- backend: ``NidaqAnalogInput.read_sample`` then ``NidaqAnalogOutput.write_sample``, which also
  wait for the tick (lateness check), feed the watchdog, track over-range and clip the outputs.

Run with ``python benchmarks/bench_nidaq_single_point.py``; it prints microseconds per tick and the
ratio backend / anchor.
"""

from __future__ import annotations

import time
from unittest.mock import patch

import numpy as np
from nidaqmx import Task
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import AcquisitionType
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from drivers.base import ChannelSpec, Timing, TimingMode
from drivers.nidaq import open_daq

N_TICKS = 20000
STRINGS = {0x193B: "Dev1", 0x631: "PCIe-6363", 0x231E: "Dev1/ai0, Dev1/ai1",
           0x231F: "Dev1/ao0, Dev1/ao1"}
DOUBLES = {0x298C: 2e6, 0x298D: 1e6, 0x298E: 0.1, 0x2997: 2.86e6, 0x2998: 0.1}


def _noop(*args, **kwargs):
    return None


def null_interpreter() -> BaseInterpreter:
    """An interpreter whose every DAQmx call returns at once with a plausible answer."""
    answers = {
        "create_task": lambda self, name: ("task", True),
        "create_watchdog_timer_task_ex": lambda self, dev, name, timeout: ("watchdog", True),
        "get_task_attribute_string": lambda self, handle, attr: "task",
        "internal_get_last_created_chan": lambda self: "",
        "get_system_info_attribute_string": lambda self, attr: STRINGS[attr],
        "get_device_attribute_string": lambda self, dev, attr: STRINGS[attr],
        "get_device_attribute_double": lambda self, dev, attr: DOUBLES[attr],
        "get_device_attribute_bool": lambda self, dev, attr: False,
        "get_device_attribute_double_array": lambda self, dev, attr: [-10.0, 10.0],
        "get_watchdog_attribute_bool": lambda self, handle, lines, attr: False,
        "read_analog_f64": lambda self, task, n, timeout, layout, data: (data, n),
        "write_analog_f64": lambda self, task, n, auto, timeout, layout, data: n,
        "wait_for_next_sample_clock": lambda self, task, timeout: False,
    }
    methods = {name: _noop for name in BaseInterpreter.__abstractmethods__}
    methods.update(answers)
    return type("NullInterpreter", (BaseInterpreter,), methods)()


def anchor_us(interpreter: BaseInterpreter) -> float:
    """Microseconds per tick of a bare nidaqmx single-point read and write."""
    with patch("nidaqmx.utils._select_interpreter", return_value=interpreter):
        ai, ao = Task(), Task()
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(5000.0, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0:1")
        ao.timing.cfg_samp_clk_timing(5000.0, "/Dev1/ai/SampleClock",
                                      sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
        reader = AnalogMultiChannelReader(ai.in_stream)
        writer = AnalogMultiChannelWriter(ao.out_stream, auto_start=False)
        reader.verify_array_shape = writer.verify_array_shape = False
        y, u = np.zeros(1), np.zeros(2)
        t0 = time.perf_counter()
        for _ in range(N_TICKS):
            reader.read_one_sample(y, 10.0)
            u[0] = -0.5 * y[0]
            writer.write_one_sample(u, 10.0)
        elapsed = time.perf_counter() - t0
        ai.close()
        ao.close()
    return elapsed / N_TICKS * 1e6


def backend_us(interpreter: BaseInterpreter) -> float:
    """Microseconds per tick of drivers.nidaq's read_sample and write_sample."""
    with patch("nidaqmx.utils._select_interpreter", return_value=interpreter):
        with open_daq({"device": "Dev1"}) as daq:
            ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 5000.0),
                                   {"sensor": ChannelSpec("ai0")},
                                   {"act1": ChannelSpec("ao0"), "act2": ChannelSpec("ao1")})
            daq.start()
            u = np.zeros(2)
            t0 = time.perf_counter()
            for _ in range(N_TICKS):
                y = ai.read_sample()
                u[0] = -0.5 * y[0]
                ao.write_sample(u)
            elapsed = time.perf_counter() - t0
    return elapsed / N_TICKS * 1e6


def main() -> None:
    interpreter = null_interpreter()
    anchor_us(interpreter)  # warm-up
    anchors, backends = [], []
    for _ in range(5):  # interleaved, so a busy machine slows both alike; the best run of each
        anchors.append(anchor_us(interpreter))
        backends.append(backend_us(interpreter))
    anchor, backend = min(anchors), min(backends)
    print(f"single-point tick, {N_TICKS} ticks, null DAQmx interpreter")
    print(f"  anchor  (bare nidaqmx read + write):        {anchor:7.2f} us/tick")
    print(f"  backend (drivers.nidaq read_sample + write): {backend:7.2f} us/tick")
    print(f"  ratio backend / anchor:                      {backend / anchor:7.2f}")
    print(f"  added per tick:                              {backend - anchor:7.2f} us "
          f"({(backend - anchor) / 200.0 * 100:.1f} % of a 5 kHz period)")


if __name__ == "__main__":
    main()
