"""Rig: channels by name, volts at the patches, clamping, the safety stops, every exit path of the
context manager, the sensor front end, and the plant sources (placeholder, file, fem)."""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import pytest
from _rigfiles import MemorySink, shipped, static_beam, write_calibration

from drivers.base import Fault, TimingMode
from labrig.errors import ConfigError, SafetyError
from labrig.modelfile import save_statespace
from labrig.rig import Rig


def _stage(rig: Rig):
    return rig.daq.power_stage


def _assert_safe(rig: Rig) -> None:
    stage = _stage(rig)
    assert np.all(stage.output_v == 0.0) and not stage.enabled.any()
    assert not rig.daq.running
    assert np.all(rig.daq._writer.latched == 0.0)


def test_open_by_name_gives_logical_channels_and_the_plant() -> None:
    with Rig.open("beam") as rig:
        assert rig.actuators == ("act1", "act2") and rig.sensors == ("sensor",)
        assert rig.plant.input_labels[:2] == ["act1", "act2"]  # then any force inputs
        assert rig.plant.output_labels == ["sensor"]
        assert rig.limits_v.tolist() == [[-50.0, 150.0], [-50.0, 150.0]]
        assert rig.backend == "sim" and "beam" in repr(rig)
        assert rig.calibration_text.startswith("# Calibration of the cantilever beam")
    with Rig.open("plate") as plate:
        assert plate.actuators[12] == "act13" and plate.sensors[-1] == "sen25"
        assert plate.plant.input_labels[:25] == list(plate.actuators)
        assert plate.plant.output_labels == list(plate.sensors)


def test_commands_are_volts_at_the_patch_and_readings_volts_at_the_sensor(tmp_path: Path) -> None:
    with Rig.open(static_beam(tmp_path)) as rig:
        acq = rig.acquire(n_samples=200, excitation={"act1": np.full(200, 100.0),
                                                     "act2": np.full(200, -25.0)})
    # The plant gives 0.05 * 100 + 0.02 * (-25) = 4.5 V at the sensor patch; the 10:1 buffer puts
    # 0.45 V on the ADC and the rig divides the buffer gain back out.
    lsb_at_sensor = 20 / 2**16 / 0.1
    np.testing.assert_allclose(acq.sensor("sensor"), 4.5, atol=2 * lsb_at_sensor)
    assert acq.actuator("act1").tolist() == [100.0] * 200
    assert acq.summary()[0]["name"] == "sensor"


def test_every_command_is_clamped_counted_and_reported(tmp_path: Path) -> None:
    sink = MemorySink()
    with Rig.open(static_beam(tmp_path)) as rig:
        rig.sinks.append(sink)
        excitation = np.zeros((400, 2))
        excitation[:, 0] = np.linspace(0.0, 300.0, 400)  # beyond +150 V from sample 200 on
        excitation[:50, 1] = -80.0  # below -50 V
        acq = rig.acquire(n_samples=400, excitation=excitation)
        assert acq.actuators[:, 0].max() == 150.0 and acq.actuators[:, 1].min() == -50.0
        assert acq.clamped == {"act1": int(np.sum(excitation[:, 0] > 150.0)), "act2": 50}
        assert rig.clamped_samples == sum(acq.clamped.values())
        # The patch never saw more than the limit: the sensor reads 0.05 * 150 at most.
        assert acq.sensor("sensor").max() <= 0.05 * 150 + 0.01
    assert "clamp" in sink.kinds()
    np.testing.assert_array_equal(sink.data("actuators"), acq.actuators)
    np.testing.assert_array_equal(sink.data("sensors"), acq.sensors)
    assert sink.streams["sensors"]["channels"] == ("sensor",)
    assert sink.streams["actuators"]["units"] == ("V", "V")


def test_sensor_over_range_stops_the_run_with_outputs_at_zero(tmp_path: Path) -> None:
    sink = MemorySink()
    rig = Rig.open(static_beam(tmp_path, gain=[[1.0, 0.0]]))  # 150 V -> 15 V on the ADC
    rig.sinks.append(sink)
    ramp = np.linspace(0.0, 150.0, 5000)
    with pytest.raises(SafetyError, match="over-range on sensor"):
        with rig:
            rig.acquire(n_samples=5000, excitation={"act1": ramp}, block_s=0.01)
    _assert_safe(rig)
    assert "over_range" in sink.kinds()
    assert sink.data("sensors").shape[0] < 5000  # stopped early


def test_an_amplifier_fault_stops_the_run_with_outputs_at_zero(tmp_path: Path) -> None:
    sink = MemorySink()
    with Rig.open(static_beam(tmp_path)) as rig:
        rig.sinks.append(sink)
        _stage(rig).inject_fault(Fault.OVER_TEMPERATURE, channels=[1], at_s=0.1)
        with pytest.raises(SafetyError, match="amplifier fault"):
            rig.acquire(1.0, excitation={"act2": np.full(5000, 10.0)}, block_s=0.02)
        _assert_safe(rig)
        assert rig.time_s == pytest.approx(0.12, abs=1e-9)  # end of the block holding 0.1 s
    assert "amplifier_fault" in sink.kinds()


@pytest.mark.parametrize("how", ["normal", "exception", "keyboard_interrupt"])
def test_every_exit_of_the_context_manager_zeroes_outputs_and_disables(how, tmp_path) -> None:
    rig = Rig.open(static_beam(tmp_path))
    errors = {"exception": RuntimeError("boom"), "keyboard_interrupt": KeyboardInterrupt()}
    try:
        with rig:
            reader, writer = rig.start(TimingMode.SINGLE_POINT)
            writer.write_sample(np.array([2.0, -1.0]))
            reader.read_sample()
            assert _stage(rig).output_v.tolist() == pytest.approx([40.0, -20.0], abs=0.01)
            assert _stage(rig).enabled.all()
            if how in errors:
                raise errors[how]
    except (RuntimeError, KeyboardInterrupt):
        pass
    _assert_safe(rig)


def test_voltage_mode_front_end_is_a_high_pass_at_one_over_2_pi_r_c(tmp_path: Path) -> None:
    # 1 MOhm DAQ input on a 50 nF patch: corner at 3.18 Hz (docs/physics.md).
    static_beam(tmp_path, gain=[[0.05, 0.0]])
    data = shipped("beam")
    data["rig"]["sample_rate_hz"] = 2000.0
    data["plant"] = {"source": "file", "model": "static.h5"}
    data["daq"]["sim"].update(noise_rms_v=0.0, resolution_bits=24)
    data["sensors"]["sensor"] = {"daq_channel": "ai0", "daq_range_v": [-10.0, 10.0],
                                 "front_end": "voltage", "input_impedance_ohm": 1e6,
                                 "patch_capacitance_f": 5e-8}
    path = write_calibration(tmp_path, data, "voltage_mode")
    f_c = 1 / (2 * np.pi * 1e6 * 5e-8)
    with Rig.open(path) as rig:
        t = np.arange(8000) / 2000.0
        acq = rig.acquire(n_samples=8000, excitation={"act1": 40 * np.sin(2 * np.pi * f_c * t)})
        measured = rig.measured_plant
    y = acq.sensor("sensor")[4000:]  # after the transient (tau = 50 ms)
    phase = 2 * np.pi * f_c * t[4000:]
    basis = np.column_stack([np.sin(phase), np.cos(phase)])
    amplitude = np.hypot(*np.linalg.lstsq(basis, y, rcond=None)[0])
    assert amplitude == pytest.approx(0.05 * 40 / np.sqrt(2), rel=0.01)
    gain = abs(complex(measured(2j * np.pi * f_c)[0, 0]))
    assert gain == pytest.approx(0.05 / np.sqrt(2), rel=1e-9)


def test_plant_from_a_model_file_is_reordered_to_the_channel_map(tmp_path: Path) -> None:
    sys = control.ss([[-10.0]], [[1.0, 2.0, 3.0]], [[1.0]], [[0.0, 0.0, 0.0]],
                     inputs=["force", "act2", "act1"], outputs=["sensor"])
    save_statespace(tmp_path / "models.h5", sys, "/results/models/m")
    data = shipped("beam")
    data["plant"] = {"source": "file", "model": "models.h5:/results/models/m"}
    with Rig.open(write_calibration(tmp_path, data)) as rig:
        assert rig.plant.input_labels == ["act1", "act2", "force"]
        np.testing.assert_array_equal(rig.plant.B, [[3.0, 2.0, 1.0]])
    sys_bad = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["act1"], outputs=["y"])
    save_statespace(tmp_path / "bad.h5", sys_bad)
    data["plant"]["model"] = "bad.h5"
    with pytest.raises(ConfigError, match=r"\[plant\] model must be a model with inputs act1"):
        Rig.open(write_calibration(tmp_path, data))


def test_plant_source_fem_asks_labrig_models(tmp_path: Path) -> None:
    data = shipped("beam")
    data["plant"] = {"source": "fem", "structure": {"kind": "beam", "n_elements": 20},
                     "reduction": {"n_modes": 4}}
    with Rig.open(write_calibration(tmp_path, data)) as rig:
        assert rig.plant.input_labels[:2] == ["act1", "act2"] and rig.plant.nstates == 8
        acq = rig.acquire(0.05)
        assert acq.sensors.shape == (250, 1)


def test_backend_errors_name_the_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"\[daq\] backend must be one of the known backends"):
        Rig.open("beam", backend="nosuchdaq")
    data = shipped("beam")
    data["daq"]["sim"]["unknown_option"] = 1
    with pytest.raises(ConfigError, match=r"\[daq.sim\] unknown_option must be one of"):
        Rig.open(write_calibration(tmp_path, data))
