"""drivers.nidaq against nidaqmx's interpreter replaced by an autospec: the exact DAQmx calls of
every mode (set-up, start, reads, writes, watchdog, stop, clear), also when something fails.

The NI-DAQmx C library is the one boundary nothing here can reach; everything above it (nidaqmx's
Task, stream readers and writers, WatchdogTask, System and Device) is the real package.
"""

from __future__ import annotations

import gc
import sys
import threading
from unittest.mock import create_autospec

import numpy as np
import pytest
from _nidaq_fake import (
    ARRAY,
    DEV_AI_MAX_MULTI_CHAN_RATE,
    DEV_AI_MAX_SINGLE_CHAN_RATE,
    DEV_AI_MIN_RATE,
    DEV_AI_PHYSICAL_CHANS,
    DEV_AI_SIMULTANEOUS_SAMPLING,
    DEV_AI_VOLTAGE_RNGS,
    DEV_AO_MAX_RATE,
    DEV_AO_MIN_RATE,
    DEV_AO_PHYSICAL_CHANS,
    DEV_AO_VOLTAGE_RNGS,
    DEV_PRODUCT_TYPE,
    PHYS_AI_TERM_CFGS,
    SYS_DEV_NAMES,
    TASK_NAME,
    WATCHDOG_HAS_EXPIRED,
    WRITE_REGEN_MODE,
    Driver,
    FakeDevice,
    call,
    sequence,
)
from nidaqmx.constants import (
    AcquisitionType,
    Edge,
    RegenerationMode,
    TerminalConfiguration,
    VoltageUnits,
    WatchdogAOExpirState,
)
from nidaqmx.errors import DaqError, DaqReadError

from drivers import registry
from drivers.base import ChannelSpec, DriverError, FaultError, Timing, TimingMode
from drivers.nidaq import open_daq
from drivers.nidaq.daq import LATE_READ_CODES, LATE_WRITE_CODES

VOLTS = VoltageUnits.VOLTS.value
RISING = Edge.RISING.value
GROUP_BY_CHANNEL = 0
DIFF = TerminalConfiguration.DIFF.value
DEFAULT = TerminalConfiguration.DEFAULT.value


class Clock:
    """A settable monotonic clock (seconds) for the watchdog feeding."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def driver(clock):
    d = Driver(clock=clock)  # the device's watchdog keeps the test's time, not the wall clock
    with d.installed():
        yield d


def opened(driver: Driver, clock: Clock, **settings):
    daq = open_daq({"backend": "nidaq", "device": "Dev1", **settings}, clock=clock)
    driver.reset_calls()
    return daq


OPEN_CALLS = [
    call.get_system_info_attribute_string(SYS_DEV_NAMES),
    call.get_device_attribute_string("Dev1", DEV_PRODUCT_TYPE),
    call.get_device_attribute_string("Dev1", DEV_AI_PHYSICAL_CHANS),
    call.get_device_attribute_string("Dev1", DEV_AO_PHYSICAL_CHANS),
]


def checks(n_ai: int, ao: bool, terminals: list[str] = ()) -> list:
    """The capability queries of configure: ranges, terminal support, rates."""
    out = []
    if n_ai:
        out.append(call.get_device_attribute_double_array("Dev1", DEV_AI_VOLTAGE_RNGS))
        out += [call.get_physical_chan_attribute_int32(t, PHYS_AI_TERM_CFGS) for t in terminals]
    if ao:
        out.append(call.get_device_attribute_double_array("Dev1", DEV_AO_VOLTAGE_RNGS))
    if n_ai:
        out.append(call.get_device_attribute_double("Dev1", DEV_AI_MAX_SINGLE_CHAN_RATE))
        if n_ai > 1:
            out += [call.get_device_attribute_double("Dev1", DEV_AI_MAX_MULTI_CHAN_RATE),
                    call.get_device_attribute_bool("Dev1", DEV_AI_SIMULTANEOUS_SAMPLING)]
        out.append(call.get_device_attribute_double("Dev1", DEV_AI_MIN_RATE))
    if ao:
        out += [call.get_device_attribute_double("Dev1", DEV_AO_MAX_RATE),
                call.get_device_attribute_double("Dev1", DEV_AO_MIN_RATE)]
    return out


def new_task(handle: str) -> list:
    return [call.create_task(""), call.get_task_attribute_string(handle, TASK_NAME)]


def ai_chan(handle: str, physical: str, terminal: int, low: float, high: float) -> list:
    return [call.create_ai_voltage_chan(handle, physical, "", terminal, low, high, VOLTS, ""),
            call.internal_get_last_created_chan()]


def ao_chan(handle: str, physical: str, low: float = -10.0, high: float = 10.0) -> list:
    return [call.create_ao_voltage_chan(handle, physical, "", low, high, VOLTS, ""),
            call.internal_get_last_created_chan()]


def watchdog_setup(channels: str, timeout_s: float = 0.1) -> list:
    return [call.create_watchdog_timer_task_ex("Dev1", "", timeout_s),
            call.get_task_attribute_string("watchdog", TASK_NAME),
            call.cfg_watchdog_ao_expir_states("watchdog", channels, ARRAY, ARRAY)]


def shutdown(ai: str | None, ao: str | None, zero: str, running: bool = True,
             expired: bool = False) -> list:
    """stop: inputs, outputs, watchdog (unlocking an expiry), then 0 V by the on-demand task."""
    out = []
    if running:
        out += [call.stop_task(h) for h in (ai, ao) if h]
        out.append(call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED))
        if expired:
            out.append(call.control_watchdog_task("watchdog", 1))
        out.append(call.stop_task("watchdog"))
    out.append(call.write_analog_f64(zero, 1, True, 10.0, GROUP_BY_CHANNEL, ARRAY))
    return out


def clear(*handles: str) -> list:
    return [call.clear_task(h) for h in handles]


BEAM_IN = {"sensor": ChannelSpec("ai0", (-5.0, 5.0))}
BEAM_OUT = {"act1": ChannelSpec("ao0"), "act2": ChannelSpec("Dev1/ao1")}


# -- the real situation on this machine ----------------------------------------------------------


def test_without_the_ni_runtime_open_daq_says_what_to_install():
    import nidaqmx.errors
    import nidaqmx.system

    try:
        nidaqmx.system.System.local()
    except nidaqmx.errors.DaqNotFoundError:
        pass
    else:
        pytest.skip("an NI-DAQmx runtime is installed on this machine")
    with pytest.raises(DriverError, match="driver runtime is not") as info:
        registry.get("nidaq").open_daq({"backend": "nidaq", "device": "Dev1"})
    assert "nidaqmx package (1." in str(info.value)
    assert "installdriver" in str(info.value)


def test_without_the_nidaqmx_package_open_daq_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # what `import nidaqmx` sees uninstalled
    with pytest.raises(DriverError, match=r"pip install 'labrig\[nidaq\]'"):
        open_daq({"device": "Dev1"})


# -- opening: device, channels, settings ---------------------------------------------------------


def test_open_reads_the_device_inventory_only(driver, clock):
    daq = open_daq({"backend": "nidaq", "device": "Dev1"}, clock=clock)
    assert driver.calls == OPEN_CALLS
    assert daq.info.product_type == "PCIe-6363"
    assert daq.info.ao_channels == ("Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3")
    assert daq.late_samples == 0


def test_a_missing_device_is_named_with_the_devices_found(driver):
    with pytest.raises(DriverError, match=r"device 'Dev7' does not exist.*'cDAQ1Mod1', 'Dev1'"):
        open_daq({"device": "Dev7"})
    assert driver.calls == [call.get_system_info_attribute_string(SYS_DEV_NAMES)]


def test_a_missing_channel_is_named_with_the_channels_that_exist(driver, clock):
    daq = opened(driver, clock)
    timing = Timing(TimingMode.CONTINUOUS, 1000.0)
    with pytest.raises(DriverError, match=r"'sensor'.*'Dev1/ai12' does not exist on Dev1 "
                                          r"\(PCIe-6363\).*Dev1/ai0, Dev1/ai1"):
        daq.configure(timing, {"sensor": ChannelSpec("ai12")}, {})
    with pytest.raises(DriverError, match=r"'act2'.*analog output 'Dev1/ao9' does not exist"):
        daq.configure(timing, {}, {"act2": ChannelSpec("ao9")})
    with pytest.raises(DriverError, match=r"'act1'.*on device 'Dev2'.*\[daq.nidaq\] device 'Dev1'"):
        daq.configure(timing, {}, {"act1": ChannelSpec("Dev2/ao0")})
    assert driver.calls == []


def test_a_range_beyond_the_device_is_named_with_its_ranges(driver, clock):
    daq = opened(driver, clock)
    timing = Timing(TimingMode.CONTINUOUS, 1000.0)
    with pytest.raises(DriverError, match=r"'sensor': range -20..20 V of Dev1/ai0 is beyond Dev1"
                                          r".*\[-10, 10\] V"):
        daq.configure(timing, {"sensor": ChannelSpec("ai0", (-20.0, 20.0))}, {})
    with pytest.raises(DriverError, match=r"'act1': range 0..12 V .*\[-5, 5\] V, \[-10, 10\] V"):
        daq.configure(timing, {}, {"act1": ChannelSpec("ao0", (0.0, 12.0))})
    assert not [c for c in driver.calls if "create" in str(c)]


def test_a_rate_beyond_the_device_is_refused_before_any_task_exists(driver, clock):
    daq = opened(driver, clock)
    four = {f"s{i}": ChannelSpec(f"ai{i}") for i in range(4)}
    # Multiplexed: 1 MS/s aggregate shared by 4 channels is 250 kS/s each.
    with pytest.raises(DriverError, match=r"sample_rate_hz=300000 is beyond Dev1 \(PCIe-6363\): "
                                          r"with 4 analog input.*0.1 and 250000 Hz"):
        daq.configure(Timing(TimingMode.CONTINUOUS, 300e3), four, {})
    with pytest.raises(DriverError, match=r"analog outputs update between 0.1 and 2.86e\+06 Hz"):
        daq.configure(Timing(TimingMode.CONTINUOUS, 3e6), {}, {"act1": ChannelSpec("ao0")})
    assert sequence(checks(4, False), checks(0, True)) == driver.calls


def test_a_simultaneous_sampling_device_allows_its_multichannel_rate_per_channel(clock):
    d = Driver(FakeDevice(product_type="PXIe-4499", ai_max_single_hz=204.8e3,
                          ai_max_multi_hz=204.8e3, simultaneous=True), clock=clock)
    with d.installed():
        daq = opened(d, clock)
        four = {f"s{i}": ChannelSpec(f"ai{i}") for i in range(4)}
        ai, _ = daq.configure(Timing(TimingMode.CONTINUOUS, 200e3), four, {})
        assert ai.channels == ("s0", "s1", "s2", "s3")
        daq.close()


def test_an_unsupported_terminal_configuration_is_named(clock):
    d = Driver(FakeDevice(term_cfgs=1), clock=clock)  # RSE only
    with d.installed():
        daq = opened(d, clock)
        with pytest.raises(DriverError, match=r"'sensor': terminal configuration DIFF is not "
                                              r"supported by Dev1/ai0.*supports RSE"):
            daq.configure(Timing(TimingMode.CONTINUOUS, 1e3),
                          {"sensor": ChannelSpec("ai0", terminal="differential")}, {})


@pytest.mark.parametrize(("settings", "error", "match"), [
    ({}, ValueError, r"\[daq.nidaq\] device is required"),
    ({"device": "Dev1/ai0"}, ValueError, r"\[daq.nidaq\] device must be a DAQmx device name"),
    ({"device": "Dev1", "watchdog_timeout": 1}, ValueError, r"unknown key\(s\) watchdog_timeout"),
    ({"device": "Dev1", "watchdog_timeout_s": -1}, ValueError, r"watchdog_timeout_s must be a "
                                                               r"positive number"),
    ({"device": "Dev1", "watchdog": "yes"}, TypeError, r"watchdog must be true or false"),
    ({"device": "Dev1", "terminals": {"ai0": "balanced"}}, ValueError,
     r"\[daq.nidaq.terminals\] ai0 must be one of"),
    ({"device": "Dev1", "extra": {"a": 1}}, ValueError, r"has unknown key\(s\) extra"),
    ({"device": "Dev1", "terminal_config": "single"}, ValueError, r"terminal_config must be one "
                                                                  r"of default, rse, nrse"),
    ({"device": "Dev1", "sync": "pfi0"}, ValueError, r"\[daq.nidaq\] sync must be one of"),
])
def test_bad_settings_name_the_key(driver, settings, error, match):
    with pytest.raises(error, match=match):
        open_daq(settings)
    assert driver.calls == []


# -- the three modes, call by call ---------------------------------------------------------------


def test_continuous_mode_calls_and_data(driver, clock):
    daq = opened(driver, clock, terminal_config="diff")
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 10e3, 1000), BEAM_IN, BEAM_OUT)
    assert driver.calls == sequence(
        checks(1, True, ["Dev1/ai0"]),
        new_task("task-1"), ai_chan("task-1", "Dev1/ai0", DIFF, -5.0, 5.0),
        [call.cfg_samp_clk_timing("task-1", 10e3, "", RISING, AcquisitionType.CONTINUOUS.value,
                                  1000)],
        new_task("task-2"), ao_chan("task-2", "Dev1/ao0"), ao_chan("task-2", "Dev1/ao1"),
        [call.cfg_samp_clk_timing("task-2", 10e3, "/Dev1/ai/SampleClock", RISING,
                                  AcquisitionType.CONTINUOUS.value, 1000),
         call.set_write_attribute_int32("task-2", WRITE_REGEN_MODE,
                                        RegenerationMode.DONT_ALLOW_REGENERATION.value)],
        new_task("task-3"), ao_chan("task-3", "Dev1/ao0"), ao_chan("task-3", "Dev1/ao1"),
        watchdog_setup("Dev1/ao0:1"),
    )
    assert (ai.channels, ao.channels) == (("sensor",), ("act1", "act2"))
    assert ai.range_v == ((-5.0, 5.0),) and ao.range_v == ((-10.0, 10.0), (-10.0, 10.0))

    driver.reset_calls()
    first = np.column_stack([np.linspace(0, 1, 200), np.linspace(0, -1, 200)])
    assert ao.write(first) == 200
    daq.start()
    buf = np.empty((50, 1))
    assert ai.read_into(buf) == 50
    clock.t = 0.03  # past a quarter of the 0.1 s watchdog timeout: the next call feeds it
    assert ao.write(first[:100]) == 100
    block = ai.read(20)
    assert driver.calls == [
        call.write_analog_f64("task-2", 200, False, 10.02, GROUP_BY_CHANNEL, ARRAY),
        call.start_task("watchdog"),
        call.start_task("task-2"),
        call.start_task("task-1"),
        call.read_analog_f64("task-1", 50, 10.005, GROUP_BY_CHANNEL, ARRAY),
        call.write_analog_f64("task-2", 100, False, 10.01, GROUP_BY_CHANNEL, ARRAY),
        call.control_watchdog_task("watchdog", 0),
        call.read_analog_f64("task-1", 20, 10.002, GROUP_BY_CHANNEL, ARRAY),
    ]
    # Samples reach DAQmx grouped by channel and come back as (samples, channels).
    np.testing.assert_array_equal(driver.writes[0][1], first.T)
    np.testing.assert_array_equal(driver.writes[1][1], first[:100].T)
    np.testing.assert_array_equal(buf[:, 0], np.arange(50.0))
    np.testing.assert_array_equal(block[:, 0], np.arange(50.0, 70.0))

    driver.reset_calls()
    daq.stop()
    assert driver.calls == shutdown("task-1", "task-2", "task-3")
    np.testing.assert_array_equal(driver.writes[-1][1], np.zeros((2, 1)))
    driver.reset_calls()
    daq.close()
    assert driver.calls == sequence(shutdown(None, None, "task-3", running=False),
                                    clear("task-1", "task-2", "task-3", "watchdog"))


def test_terminal_configuration_per_channel_overrides_the_default(clock):
    ins = {"a": ChannelSpec("ai0"), "b": ChannelSpec("ai1"), "c": ChannelSpec("ai2"),
           "d": ChannelSpec("ai3", terminal="pseudo_diff")}
    d = Driver(FakeDevice(term_cfgs=15), clock=clock)
    with d.installed():
        daq = opened(d, clock, terminal_config="diff",
                     terminals={"ai1": "rse", "Dev1/ai2": "nrse"})
        daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0), ins, {})
        made = [c for c in d.calls if c[0] == "create_ai_voltage_chan"]
        assert [(c[1][1], c[1][3]) for c in made] == [
            ("Dev1/ai0", TerminalConfiguration.DIFF.value),
            ("Dev1/ai1", TerminalConfiguration.RSE.value),
            ("Dev1/ai2", TerminalConfiguration.NRSE.value),
            ("Dev1/ai3", TerminalConfiguration.PSEUDO_DIFF.value),
        ]
        daq.close()


def test_a_continuous_start_waits_for_the_first_block_so_outputs_stay_aligned(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 2000.0, 400), BEAM_IN, BEAM_OUT)
    driver.reset_calls()
    daq.start()  # the rig's order: start, then write the first block
    assert driver.calls == []  # DAQmx cannot start a generation on an empty buffer
    ao.write(np.ones((100, 2)))
    ai.read(50)
    assert driver.calls == [
        call.write_analog_f64("task-2", 100, False, 10.05, GROUP_BY_CHANNEL, ARRAY),
        call.start_task("watchdog"), call.start_task("task-2"), call.start_task("task-1"),
        call.read_analog_f64("task-1", 50, 10.025, GROUP_BY_CHANNEL, ARRAY),
    ]
    daq.close()


def test_a_continuous_start_read_before_any_write_prefills_zeros(driver, clock):
    daq = opened(driver, clock, buffer_s=0.5)
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 2000.0), BEAM_IN, BEAM_OUT)
    assert call.cfg_samp_clk_timing("task-1", 2000.0, "", RISING,
                                    AcquisitionType.CONTINUOUS.value, 1000) in driver.calls
    driver.reset_calls()
    daq.start()
    ai.read(10)
    assert driver.calls == [
        call.write_analog_f64("task-2", 1000, False, 10.0, GROUP_BY_CHANNEL, ARRAY),
        call.start_task("watchdog"), call.start_task("task-2"), call.start_task("task-1"),
        call.read_analog_f64("task-1", 10, 10.005, GROUP_BY_CHANNEL, ARRAY),
    ]
    np.testing.assert_array_equal(driver.writes[0][1], np.zeros((2, 1000)))
    daq.stop()
    daq.start()
    driver.reset_calls()
    daq.stop()  # a start that never launched has nothing to stop but still zeroes
    assert driver.calls == shutdown(None, None, "task-3", running=False)
    daq.close()


def test_continuous_mode_refuses_more_than_the_buffer_before_start(driver, clock):
    daq = opened(driver, clock)
    _, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), {}, BEAM_OUT)
    ao.write(np.zeros((60, 2)))
    with pytest.raises(DriverError, match=r"at most 100 samples fit the output buffer"):
        ao.write(np.zeros((60, 2)))
    daq.close()


def test_finite_mode_writes_the_record_at_start_padded_with_zeros(driver, clock):
    daq = opened(driver, clock, sync="start_trigger")
    ai, ao = daq.configure(Timing(TimingMode.FINITE, 5000.0, 300), BEAM_IN, BEAM_OUT)
    finite = AcquisitionType.FINITE.value
    assert driver.calls == sequence(
        checks(1, True),
        new_task("task-1"), ai_chan("task-1", "Dev1/ai0", DEFAULT, -5.0, 5.0),
        [call.cfg_samp_clk_timing("task-1", 5000.0, "", RISING, finite, 300)],
        new_task("task-2"), ao_chan("task-2", "Dev1/ao0"), ao_chan("task-2", "Dev1/ao1"),
        [call.cfg_samp_clk_timing("task-2", 5000.0, "", RISING, finite, 300),
         call.cfg_dig_edge_start_trig("task-2", "/Dev1/ai/StartTrigger", RISING)],
        new_task("task-3"), ao_chan("task-3", "Dev1/ao0"), ao_chan("task-3", "Dev1/ao1"),
        watchdog_setup("Dev1/ao0:1"),
    )
    driver.reset_calls()
    step = np.ones((100, 2)) * [0.5, -0.25]
    assert ao.write(step) == 100
    assert ao.write(2 * step) == 100
    assert driver.calls == []  # staged until start: DAQmx sees the whole record at once
    daq.start()
    with pytest.raises(DriverError, match="written before start"):
        ao.write(step)
    data = ai.read(300)
    daq.stop()
    assert driver.calls == sequence(
        [call.write_analog_f64("task-2", 300, False, 10.0, GROUP_BY_CHANNEL, ARRAY),
         call.start_task("watchdog"), call.start_task("task-2"), call.start_task("task-1"),
         call.read_analog_f64("task-1", 300, 10.06, GROUP_BY_CHANNEL, ARRAY)],
        shutdown("task-1", "task-2", "task-3"),
    )
    record = driver.writes[0][1]
    np.testing.assert_array_equal(record[:, :100], step.T)
    np.testing.assert_array_equal(record[:, 100:200], 2 * step.T)
    np.testing.assert_array_equal(record[:, 200:], 0.0)
    assert data.shape == (300, 1)
    daq.close()


def test_finite_record_longer_than_the_timing_is_refused(driver, clock):
    daq = opened(driver, clock)
    _, ao = daq.configure(Timing(TimingMode.FINITE, 5000.0, 100), {}, BEAM_OUT)
    with pytest.raises(DriverError, match=r"FINITE output record is 100 samples.*101"):
        ao.write(np.zeros((101, 2)))
    daq.close()


def test_single_point_mode_calls_and_watchdog_feeding(driver, clock):
    daq = opened(driver, clock, watchdog_timeout_s=0.02)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    hwtsp = AcquisitionType.HW_TIMED_SINGLE_POINT.value
    assert driver.calls == sequence(
        checks(1, True),
        new_task("task-1"), ai_chan("task-1", "Dev1/ai0", DEFAULT, -5.0, 5.0),
        [call.cfg_samp_clk_timing("task-1", 1000.0, "", RISING, hwtsp, 1)],
        new_task("task-2"), ao_chan("task-2", "Dev1/ao0"), ao_chan("task-2", "Dev1/ao1"),
        [call.cfg_samp_clk_timing("task-2", 1000.0, "/Dev1/ai/SampleClock", RISING, hwtsp, 1)],
        new_task("task-3"), ao_chan("task-3", "Dev1/ao0"), ao_chan("task-3", "Dev1/ao1"),
        watchdog_setup("Dev1/ao0:1", 0.02),
    )
    driver.reset_calls()
    daq.start()
    outputs = []
    for k in range(4):
        y = ai.read_sample()
        assert y.shape == (1,)
        u = np.array([0.1 * k, -0.1 * k])
        ao.write_sample(u)
        outputs.append(u)
        clock.t += 0.003  # 3 ms per iteration; the watchdog is fed every 5 ms
    daq.stop()
    one_read = call.read_analog_f64("task-1", 1, 10.0, GROUP_BY_CHANNEL, ARRAY)
    one_write = call.write_analog_f64("task-2", 1, False, 10.0, GROUP_BY_CHANNEL, ARRAY)
    feed = call.control_watchdog_task("watchdog", 0)
    tick = call.wait_for_next_sample_clock("task-1", 10.0)
    assert driver.calls == sequence(
        [one_write,  # 0 V as the outputs' first sample
         call.start_task("watchdog"), call.start_task("task-2"), call.start_task("task-1")],
        [tick, one_read, one_write],              # t = 0
        [tick, one_read, one_write],              # t = 3 ms
        [tick, one_read, feed, one_write],        # t = 6 ms: fed
        [tick, one_read, one_write],              # t = 9 ms
        shutdown("task-1", "task-2", "task-3"),
    )
    written = [w for h, w in driver.writes if h == "task-2"]
    np.testing.assert_array_equal(written[0], np.zeros((2, 1)))
    np.testing.assert_array_equal(np.hstack(written[1:]), np.array(outputs).T)
    assert daq.late_samples == 0
    daq.close()


def test_single_point_late_reads_and_writes_are_counted_and_the_loop_goes_on(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    daq.start()
    codes = sorted(LATE_READ_CODES)
    driver.late_reads.extend(codes)
    driver.late_writes.extend(LATE_WRITE_CODES)
    for _ in range(len(codes)):
        ai.read_sample()
    ao.write_sample(np.zeros(2))
    ai.read_sample()
    assert daq.late_samples == len(codes) + 1
    daq.stop()
    daq.start()
    assert daq.late_samples == 0  # counted since start
    daq.close()


def test_single_point_ticks_missed_before_the_wait_are_counted(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    daq.start()
    # isLate, then DAQmx's missed-clock errors (reported as errors unless converted to warnings).
    driver.late_waits.extend([True, False, -209802, -209803])
    for _ in range(4):
        ai.read_sample()
    assert daq.late_samples == 3
    driver.late_waits.append(True)
    driver.late_reads.append(min(LATE_READ_CODES))
    ai.read_sample()
    assert daq.late_samples == 4  # one late sample, though both calls reported it
    driver.late_waits.append(-200088)  # any other error is no lateness: the run stops
    driver.reset_calls()
    with pytest.raises(DriverError, match="waiting for the next sample clock failed"):
        ai.read_sample()
    assert driver.calls == sequence(
        [call.wait_for_next_sample_clock("task-1", 10.0),
         call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED)],
        shutdown("task-1", "task-2", "task-3"),
    )
    daq.close()


def test_single_point_outputs_alone_wait_on_their_own_clock(driver, clock):
    daq = opened(driver, clock, watchdog=False)
    _, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 500.0), {}, BEAM_OUT)
    assert call.cfg_samp_clk_timing("task-1", 500.0, "", RISING,
                                    AcquisitionType.HW_TIMED_SINGLE_POINT.value, 1) in driver.calls
    daq.start()
    driver.reset_calls()
    ao.write_sample(np.array([0.1, 0.2]))
    ao.write_sample(np.array([0.3, 0.4]))
    tick = call.wait_for_next_sample_clock("task-1", 10.0)
    write = call.write_analog_f64("task-1", 1, False, 10.0, GROUP_BY_CHANNEL, ARRAY)
    assert driver.calls == [tick, write, tick, write]
    np.testing.assert_array_equal(np.hstack([w for _, w in driver.writes]),
                                  [[0.1, 0.3], [0.2, 0.4]])
    daq.close()


def test_lateness_checking_needs_the_library_interpreter_or_the_method():
    from nidaqmx._base_interpreter import BaseInterpreter

    from drivers.nidaq import lateness

    plain = create_autospec(BaseInterpreter, instance=True)  # e.g. nidaqmx's gRPC interpreter
    assert not lateness.supported(plain)

    class _Task:
        _interpreter = plain
        _handle = "task-1"

    with pytest.raises(DriverError, match="needs DAQmx Wait For Next Sample Clock"):
        lateness.wait_for_next_sample_clock(_Task(), 1.0)


class _CWait:
    """Stands for the C entry point ``DAQmxWaitForNextSampleClock`` as nidaqmx's library
    importer hands it out (a ctypes function with ``argtypes`` and an ``arg_lock``)."""

    def __init__(self, statuses: list[tuple[int, bool]]) -> None:
        self.argtypes = None
        self.arg_lock = threading.Lock()
        self.statuses = statuses
        self.calls: list[tuple] = []

    def __call__(self, handle, timeout, is_late_ref):
        self.calls.append((handle, timeout))
        status, late = self.statuses.pop(0)
        is_late_ref._obj.value = int(late)  # what the C function stores through bool32 *isLate
        return status


def test_lateness_through_the_c_library_sets_argtypes_reads_islate_and_checks_status(
        monkeypatch):
    import ctypes

    import nidaqmx._lib
    from nidaqmx._lib import c_bool32
    from nidaqmx._library_interpreter import LibraryInterpreter

    from drivers.nidaq import lateness

    interpreter = create_autospec(LibraryInterpreter, instance=True)
    c_wait = _CWait([(0, False), (0, True), (-209802, True)])

    class _Importer:
        task_handle = ctypes.c_void_p

        class windll:  # noqa: N801 - the attribute name nidaqmx uses
            DAQmxWaitForNextSampleClock = c_wait

    monkeypatch.setattr(nidaqmx._lib, "lib_importer", _Importer)

    class _Task:
        _interpreter = interpreter
        _handle = ctypes.c_void_p(1234)

    assert lateness.supported(interpreter)
    wait = lateness.waiter(_Task(), 0.5)
    assert c_wait.argtypes == [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(c_bool32)]
    assert [wait(), wait(), wait()] == [False, True, True]
    assert [c[1] for c in c_wait.calls] == [0.5, 0.5, 0.5]
    assert interpreter.check_for_error.call_args_list == [
        ((0,),), ((0,),), ((-209802,),)]


def test_a_late_read_without_data_reads_the_next_tick(driver, clock):
    daq = opened(driver, clock)
    ai, _ = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, {})
    daq.start()
    driver.reset_calls()
    driver.interpreter.read_analog_f64.side_effect = _late_then(driver, 0.75)
    assert ai.read_sample() == pytest.approx([0.75])
    assert [c for c in driver.calls if "read" in str(c)] == [
        call.read_analog_f64("task-1", 1, 10.0, GROUP_BY_CHANNEL, ARRAY)] * 2
    assert daq.late_samples == 1
    daq.close()


def _late_then(driver: Driver, value: float):
    state = {"n": 0}

    def read(task, n, timeout, layout, data):
        state["n"] += 1
        if state["n"] == 1:
            raise DaqReadError("late", min(LATE_READ_CODES), 0)
        data[:] = value
        return data, n

    return read


def test_watchdog_off_means_no_watchdog_calls(driver, clock):
    daq = opened(driver, clock, watchdog=False)
    daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), {}, BEAM_OUT)
    daq.start()
    daq.stop()
    daq.close()
    assert not [c for c in driver.calls if "watchdog" in str(c)]


def test_output_only_runs_on_its_own_clock_and_input_only_has_no_output_tasks(driver, clock):
    daq = opened(driver, clock)
    daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), {}, {"act1": ChannelSpec("ao0")})
    assert call.cfg_samp_clk_timing("task-1", 1000.0, "", RISING,
                                    AcquisitionType.CONTINUOUS.value, 100) in driver.calls
    driver.reset_calls()
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, {})
    assert driver.calls[:7] == sequence(checks(1, False),
                                        shutdown(None, None, "task-2", running=False),
                                        clear("task-1", "task-2", "watchdog"))
    with pytest.raises(DriverError, match="no analog output channels"):
        ao.write(np.zeros((1, 0)))
    driver.reset_calls()
    daq.close()
    assert driver.calls == clear("task-3")


# -- every way out zeroes the outputs ------------------------------------------------------------


def test_an_exception_in_the_experiment_zeroes_stops_and_clears(driver, clock):
    with pytest.raises(RuntimeError, match="controller diverged"):
        with opened(driver, clock) as daq:
            ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
            daq.start()
            ao.write_sample(np.array([2.0, 1.0]))
            driver.reset_calls()
            raise RuntimeError("controller diverged")
    assert driver.calls == sequence(shutdown("task-1", "task-2", "task-3"),
                                    clear("task-1", "task-2", "task-3", "watchdog"))
    np.testing.assert_array_equal(driver.writes[-1][1], np.zeros((2, 1)))


def test_a_daqmx_error_mid_run_zeroes_and_stops_before_raising(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    ao.write(np.zeros((10, 2)))  # the first block: start() launches at once
    daq.start()
    driver.reset_calls()
    driver.fail_on["read:task-1"] = DaqReadError("The application is not able to keep up",
                                                 -200279, 0)
    with pytest.raises(DriverError, match=r"Dev1 \(PCIe-6363\): reading 10 samples from Dev1/ai0 "
                                          r"failed: The application is not able to keep up"):
        ai.read(10)
    assert driver.calls == sequence(
        [call.read_analog_f64("task-1", 10, 10.01, GROUP_BY_CHANNEL, ARRAY),
         call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED)],
        shutdown("task-1", "task-2", "task-3"),
    )
    driver.reset_calls()
    daq.close()
    assert driver.calls == sequence(shutdown(None, None, "task-3", running=False),
                                    clear("task-1", "task-2", "task-3", "watchdog"))


def test_a_failing_start_zeroes_and_stops_what_had_started(driver, clock):
    daq = opened(driver, clock)
    _, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    ao.write(np.zeros((10, 2)))  # the first block: start() launches at once
    driver.reset_calls()
    driver.fail_on["start_task:task-1"] = DaqError("Resource is reserved", -50103)
    with pytest.raises(DriverError, match="starting the tasks failed: Resource is reserved"):
        daq.start()
    assert driver.calls == sequence(
        [call.start_task("watchdog"), call.start_task("task-2"), call.start_task("task-1"),
         call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED)],
        shutdown("task-1", "task-2", "task-3"),
    )
    daq.close()


def test_a_failing_stop_step_still_zeroes_the_outputs(driver, clock):
    daq = opened(driver, clock)
    _, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    ao.write(np.zeros((10, 2)))  # the first block: start() launches at once
    daq.start()
    driver.reset_calls()
    driver.interpreter.stop_task.side_effect = [DaqError("device removed", -50405), None, None]
    with pytest.raises(DriverError, match="stopping failed: device removed"):
        daq.stop()
    assert driver.calls == shutdown("task-1", "task-2", "task-3")
    driver.interpreter.stop_task.side_effect = None
    daq.close()


def test_when_zeroing_fails_the_timed_task_is_aborted_and_zeroing_retried(driver, clock):
    daq = opened(driver, clock, watchdog=False)
    _, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), {}, BEAM_OUT)
    ao.write(np.zeros((10, 2)))  # the first block: start() launches at once
    daq.start()
    driver.reset_calls()
    driver.fail_on["write:task-2"] = DaqError("resource reserved", -50103)
    with pytest.raises(DriverError, match="stopping failed: resource reserved"):
        daq.stop()
    zero = call.write_analog_f64("task-2", 1, True, 10.0, GROUP_BY_CHANNEL, ARRAY)
    assert driver.calls == [call.stop_task("task-1"), zero, call.task_control("task-1", 6), zero]
    daq.close()


def test_an_error_while_setting_up_clears_the_tasks_already_created(driver, clock):
    daq = opened(driver, clock)
    driver.fail_on["create_watchdog_timer_task_ex"] = DaqError("watchdog not supported", -200452)
    with pytest.raises(DriverError, match=r"could not create the DAQmx watchdog task"):
        daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    assert driver.calls[-4:] == [call.create_watchdog_timer_task_ex("Dev1", "", 0.1),
                                 *clear("task-1", "task-2", "task-3")]


def test_a_device_without_ao_watchdog_says_to_turn_it_off(driver, clock):
    daq = opened(driver, clock)
    driver.interpreter.cfg_watchdog_ao_expir_states.side_effect = DaqError("not supported", -200452)
    with pytest.raises(DriverError, match=r"(?s)cannot drive analog outputs Dev1/ao0, Dev1/ao1 to "
                                          r"0 V.*set \[daq.nidaq\] watchdog = false"):
        daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    assert driver.calls[-5:] == [
        call.cfg_watchdog_ao_expir_states("watchdog", "Dev1/ao0:1", ARRAY, ARRAY),
        *clear("watchdog", "task-1", "task-2", "task-3"),
    ]


def test_watchdog_expiry_is_a_fault_and_stop_unlocks_the_outputs(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    daq.start()
    driver.expired = True
    driver.fail_on["write:task-2"] = DaqError("watchdog timer expired", -201434)
    driver.reset_calls()
    with pytest.raises(FaultError, match=r"the watchdog expired .* drove the outputs to 0 V"):
        ao.write_sample(np.zeros(2))
    assert driver.calls == sequence(
        [call.write_analog_f64("task-2", 1, False, 10.0, GROUP_BY_CHANNEL, ARRAY),
         call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED)],
        shutdown("task-1", "task-2", "task-3", expired=True),
    )
    assert not daq.watchdog_expired
    daq.close()


def test_a_failing_watchdog_feed_stops_the_run_with_the_outputs_at_zero(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    daq.start()
    driver.reset_calls()
    driver.interpreter.control_watchdog_task.side_effect = DaqError("device removed", -50405)
    clock.t = 0.05  # a feed is due (every 25 ms); the 0.1 s timeout has not run out yet
    with pytest.raises(DriverError, match="feeding the watchdog failed: device removed"):
        ai.read_sample()
    assert driver.calls == sequence(
        [call.wait_for_next_sample_clock("task-1", 10.0),
         call.read_analog_f64("task-1", 1, 10.0, GROUP_BY_CHANNEL, ARRAY),
         call.control_watchdog_task("watchdog", 0),
         call.get_watchdog_attribute_bool("watchdog", "", WATCHDOG_HAS_EXPIRED)],
        shutdown("task-1", "task-2", "task-3"),
    )
    daq.close()


def test_the_expiration_state_of_every_output_is_zero_volts(driver, clock):
    daq = opened(driver, clock)
    daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), {}, BEAM_OUT)
    (_, args, _), = [c for c in driver.interpreter.method_calls
                     if c[0] == "cfg_watchdog_ao_expir_states"]
    np.testing.assert_array_equal(args[2], [0.0, 0.0])
    np.testing.assert_array_equal(args[3], [WatchdogAOExpirState.VOLTAGE.value] * 2)
    daq.close()


def test_a_forgotten_daq_is_zeroed_and_cleared_when_collected(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, BEAM_OUT)
    ao.write(np.zeros((10, 2)))  # the first block: start() launches at once
    daq.start()
    driver.reset_calls()
    del daq, ai, ao  # nothing refers to the DAQ any more
    gc.collect()
    assert driver.calls == sequence(shutdown("task-1", "task-2", "task-3"),
                                    clear("task-1", "task-2", "task-3", "watchdog"))


# -- values --------------------------------------------------------------------------------------


def test_over_range_flags_follow_the_channel_range(clock):
    two = {"a": ChannelSpec("ai0", (-10.0, 10.0)), "b": ChannelSpec("ai1", (-2000.0, 2000.0))}
    d2 = Driver(FakeDevice(ai_ranges=(-10.0, 10.0, -2000.0, 2000.0)), clock=clock)
    with d2.installed():
        daq = opened(d2, clock)
        ai, _ = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), two, {})
        daq.start()
        ai.read(5)  # ramp: a = 0..4, b = 1000..1004
        assert ai.over_range.tolist() == [False, False]
        ai.read(10)  # a = 5..14 reaches 10 V
        assert ai.over_range.tolist() == [True, False]
        ai.clear_over_range()
        assert ai.over_range.tolist() == [False, False]
        daq.close()


def test_output_values_beyond_the_range_are_clipped_and_nan_refused(driver, clock):
    daq = opened(driver, clock)
    outs = {"act1": ChannelSpec("ao0", (-5.0, 5.0)), "act2": ChannelSpec("ao1")}
    _, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), {}, outs)
    daq.start()
    driver.reset_calls()
    ao.write_sample(np.array([6.0, -12.0]))  # the DAC saturates at the range, as in drivers.sim
    np.testing.assert_array_equal(driver.writes[-1][1], [[5.0], [-10.0]])
    assert ao.clipped_samples == 2
    n_calls = len(driver.calls)
    with pytest.raises(ValueError, match=r"output 'act2' is not a number \(NaN\)"):
        ao.write_sample(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match=r"values must be shaped \(2,\)"):
        ao.write_sample(np.zeros(3))
    assert len(driver.calls) == n_calls
    daq.close()


def test_finite_records_are_clipped_too(driver, clock):
    daq = opened(driver, clock)
    _, ao = daq.configure(Timing(TimingMode.FINITE, 1000.0, 4), {}, {"act1": ChannelSpec("ao0")})
    ao.write(np.array([[1.0], [11.0], [-11.0]]))
    daq.start()
    np.testing.assert_array_equal(driver.writes[0][1], [[1.0, 10.0, -10.0, 0.0]])
    assert ao.clipped_samples == 2
    daq.close()


def test_the_single_point_and_block_calls_belong_to_their_modes(driver, clock):
    daq = opened(driver, clock)
    ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), BEAM_IN, BEAM_OUT)
    with pytest.raises(DriverError, match=r"read_into\(\) in SINGLE_POINT mode; use read_sample"):
        ai.read(10)
    with pytest.raises(DriverError, match=r"write\(\) in SINGLE_POINT mode; use write_sample"):
        ao.write(np.zeros((1, 2)))
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0), BEAM_IN, BEAM_OUT)
    with pytest.raises(DriverError, match=r"read_sample\(\) needs SINGLE_POINT timing"):
        ai.read_sample()
    with pytest.raises(DriverError, match=r"write_sample\(\) needs SINGLE_POINT timing"):
        ao.write_sample(np.zeros(2))
    daq.close()


def test_read_into_checks_the_buffer(driver, clock):
    daq = opened(driver, clock)
    ai, _ = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0, 100), BEAM_IN, {})
    with pytest.raises(ValueError, match="1 inputs"):
        ai.read_into(np.empty((10, 2)))
    with pytest.raises(ValueError, match="float64"):
        ai.read_into(np.empty((10, 1), dtype=np.float32))
    daq.close()


def test_the_registry_opens_this_backend(driver):
    daq = registry.get("nidaq").open_daq({"backend": "nidaq", "device": "Dev1"})
    assert daq.info.name == "Dev1"
    assert daq.late_samples == 0
