"""experiments/nidaq_loopback.py: its measurements against analytic signals, its verdicts against
the autospec'd NI-DAQmx boundary wired as a loopback (and as a broken wire), and its behaviour on
this machine, which has no NI-DAQmx runtime."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from _nidaq_fake import Driver

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "nidaq_loopback.py"


@pytest.fixture(scope="module")
def loopback():
    spec = importlib.util.spec_from_file_location("nidaq_loopback", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules[spec.name]


ARGS = ["--device", "Dev1", "--ao", "ao0", "--ai", "ai0", "--duration-s", "0.2",
        "--rate-hz", "5000", "--single-point-hz", "500"]


@pytest.mark.parametrize("delay", [0.0, 1.0, 2.0, 0.37])
def test_sine_gain_and_delay_recover_an_analytic_shift(loopback, delay):
    fs, f = 10e3, 200.0
    k = np.arange(2000)
    written = np.sin(2 * np.pi * f * k / fs)
    read = 0.9 * np.sin(2 * np.pi * f * (k - delay) / fs) + 0.01
    gain, measured = loopback.sine_gain_and_delay(written, read, fs, f)
    assert gain == pytest.approx(0.9, rel=1e-9)
    assert measured == pytest.approx(delay, abs=1e-9)


def test_step_latency_counts_samples_to_half_the_step(loopback):
    read = np.r_[np.zeros(10), 0.2, 0.7, np.ones(5)]
    assert loopback.step_latency(read, 9, 1.0) == 2
    assert loopback.step_latency(np.zeros(20), 5, 1.0) is None


def test_without_ni_hardware_the_script_stops_with_the_driver_error(loopback, capsys):
    import nidaqmx.errors
    import nidaqmx.system

    try:
        nidaqmx.system.System.local()
    except nidaqmx.errors.DaqNotFoundError:
        pass
    else:
        pytest.skip("an NI-DAQmx runtime is installed on this machine")
    assert loopback.main(ARGS) == 2
    out = capsys.readouterr()
    assert out.err.startswith("nidaq_loopback: error: backend 'nidaq': the nidaqmx package")
    assert "Traceback" not in out.err and out.out == ""


def test_a_working_loopback_passes_every_check(loopback, capsys):
    driver = Driver(loopback=True)
    with driver.installed():
        assert loopback.main(ARGS) == 0
    table = capsys.readouterr().out
    assert "FAIL" not in table
    assert table.count("PASS") == 15
    assert "15 of 15 checks passed: the nidaq backend works on this device" in table
    for mode in ("finite", "continuous", "single point", "stop", "watchdog"):
        assert f"\n{mode} " in table


def test_a_broken_wire_fails_and_the_run_still_ends_with_zero_volts(loopback, capsys):
    driver = Driver(loopback=False)  # the input reads a ramp, not the output
    with driver.installed():
        assert loopback.main(ARGS) == 1
    table = capsys.readouterr().out
    assert "FAIL" in table and "checks passed" in table
    zero_task_writes = [w for handle, w in driver.writes if w.shape[1] == 1 and not w.any()]
    assert zero_task_writes, "the outputs were never set to 0 V"
    assert driver.calls[-1][0] == "clear_task"


def test_a_watchdog_that_never_expires_is_reported(loopback, capsys):
    driver = Driver(loopback=True)
    driver.interpreter.get_watchdog_attribute_bool.side_effect = lambda *a: False
    driver.interpreter.control_watchdog_task.side_effect = None
    driver._check_watchdog = lambda: None  # the device ignores its timeout
    with driver.installed():
        assert loopback.main(ARGS) == 1
    table = capsys.readouterr().out
    failed = [line for line in table.splitlines() if line.endswith("FAIL")]
    assert [line.split("  ")[0] for line in failed] == ["watchdog", "watchdog"]
    assert "watchdog expired after the stall  False" in table


def test_bad_arguments_are_refused(loopback, capsys):
    assert loopback.main([*ARGS, "--amplitude-v", "12"]) == 2
    assert "--amplitude-v must be positive and below --range-v" in capsys.readouterr().err
