"""The control loop and the discrete controllers: equality with python-control's simulation, the
one-sample latency, bumpless switch-on, clamping, safety stops, pacing with late samples counted."""

from __future__ import annotations

import time
from pathlib import Path

import control
import numpy as np
import pytest
from _rigfiles import MemorySink, shipped, static_beam, write_calibration

from drivers.base import Fault
from labrig.controllers import StateSpaceController
from labrig.errors import SafetyError
from labrig.loop import run_loop
from labrig.rig import Rig

RATE = 5000.0


def _velocity_feedback(gain: float = 0.2) -> control.StateSpace:
    w = 2 * np.pi * 60.0
    k = control.tf([-gain * w, 0.0], [1.0, 2 * 0.7 * w, w * w])
    kd = control.c2d(control.ss(k), 1 / RATE, "tustin")
    return control.ss(kd.A, kd.B, kd.C, kd.D, 1 / RATE, inputs=["sensor"], outputs=["act1"])


def _quiet_beam(tmp_path: Path) -> Path:
    data = shipped("beam")
    data["daq"]["sim"].update(noise_rms_v=0.0, resolution_bits=24)
    del data["amplifier"]["sim"]  # an ideal power stage
    return write_calibration(tmp_path, data, "quiet_beam")


def test_state_space_controller_matches_control_forced_response() -> None:
    sys = control.drss(5, 2, 3)
    sys = control.ss(sys.A, sys.B, sys.C, sys.D, 1e-3, inputs=["a", "b", "c"], outputs=["u", "v"])
    ctl = StateSpaceController(sys, ramp_s=0.0)
    y = np.random.default_rng(1).standard_normal((300, 3))
    got = np.array([ctl.step(row).copy() for row in y])
    ref = np.asarray(control.forced_response(sys, U=y.T).outputs).T
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    assert ctl.inputs == ("a", "b", "c") and ctl.outputs == ("u", "v") and ctl.order == 5
    ctl.reset()
    assert not ctl.state.any()


def test_switch_on_is_bumpless_for_a_tracking_controller() -> None:
    sys = _velocity_feedback()
    tracked = StateSpaceController(sys, ramp_s=10 / RATE)
    always = StateSpaceController(sys, ramp_s=0.0)
    y = np.sin(2 * np.pi * 80.0 * np.arange(400) / RATE)
    tracked.switch_off()
    out, ref = [], []
    for k, v in enumerate(y):
        if k == 200:
            tracked.switch_on()
        out.append(float(tracked.step(np.array([v]))[0]))
        ref.append(float(always.step(np.array([v]))[0]))
    out, ref = np.array(out), np.array(ref)
    assert not out[:200].any()
    np.testing.assert_allclose(out[200:210], ref[200:210] * np.arange(1, 11) / 10, rtol=1e-12)
    np.testing.assert_allclose(out[210:], ref[210:], rtol=1e-12)
    steady_step = np.abs(np.diff(ref[220:])).max()
    switch_step = np.abs(np.diff(out[195:215])).max()
    assert switch_step <= 1.2 * steady_step  # a step switch-on would jump by |ref[200]|
    assert switch_step < 0.2 * abs(ref[200])


def test_an_unstable_controller_rests_while_off_and_starts_from_zero() -> None:
    sys = control.ss([[1.001]], [[1.0]], [[1.0]], [[0.0]], 1e-3, inputs=["s"], outputs=["u"])
    ctl = StateSpaceController(sys, ramp_s=0.0)
    assert not ctl.stable and not ctl.track_when_off
    ctl.switch_off()
    for _ in range(50):
        ctl.step(np.array([1.0]))
    assert not ctl.state.any()
    ctl.switch_on()
    assert ctl.step(np.array([1.0]))[0] == 0.0 and ctl.step(np.array([1.0]))[0] == 1.0


def test_controllers_must_be_discrete_and_from_continuous_uses_c2d() -> None:
    k = control.ss([[-100.0]], [[100.0]], [[1.0]], [[0.0]], inputs=["s"], outputs=["u"])
    with pytest.raises(ValueError, match="discrete"):
        StateSpaceController(k)
    ctl = StateSpaceController.from_continuous(k, 1000.0, "zoh")
    np.testing.assert_allclose(ctl.sys.A, control.c2d(k, 1e-3, "zoh").A)


def test_the_loop_has_exactly_one_sample_of_latency(tmp_path: Path) -> None:
    with Rig.open(static_beam(tmp_path, gain=[[0.05, 0.0]], resolution_bits=24)) as rig:
        pulse = np.zeros(50)
        pulse[20] = 100.0
        res = run_loop(rig, None, n_samples=50, excitation={"act1": pulse})
    y = res.sensor("sensor")
    assert np.flatnonzero(np.abs(y) > 1e-3).tolist() == [21]
    assert y[21] == pytest.approx(5.0, rel=1e-4)


def test_closed_loop_matches_an_independent_simulation_with_one_sample_delay(tmp_path) -> None:
    sys_k = _velocity_feedback(0.5)
    n = 3000
    disturbance = 20.0 * np.sin(2 * np.pi * 80.0 * np.arange(n) / RATE)
    with Rig.open(_quiet_beam(tmp_path)) as rig:
        res = run_loop(rig, StateSpaceController(sys_k, ramp_s=0.0), n_samples=n,
                       excitation={"act2": disturbance})
        g = control.c2d(rig.measured_plant, 1 / RATE, "zoh")
    # Reference: python-control's ZOH plant, the controller's matrices, the latched command.
    xg, xk = np.zeros(g.nstates), np.zeros(sys_k.nstates)
    applied = np.zeros(2)
    y_ref, c_ref = np.empty(n), np.empty((n, 2))
    for k in range(n):
        y = (g.C @ xg + g.D @ applied)[0]
        xg = g.A @ xg + g.B @ applied
        u = (sys_k.C @ xk + sys_k.D[:, 0] * y)[0]
        xk = sys_k.A @ xk + sys_k.B[:, 0] * y
        c_ref[k] = (u, disturbance[k])
        y_ref[k] = y
        applied = c_ref[k]
    scale = np.abs(y_ref).max()
    np.testing.assert_allclose(res.sensor("sensor"), y_ref, atol=1e-4 * scale)
    np.testing.assert_allclose(res.actuators, c_ref, atol=1e-4 * np.abs(c_ref).max())
    assert res.clamped == {"act1": 0, "act2": 0}


def test_loop_clamps_counts_reports_and_feeds_the_sinks_in_blocks(tmp_path: Path) -> None:
    sink = MemorySink()
    with Rig.open(static_beam(tmp_path)) as rig:
        rig.sinks.append(sink)
        over = np.linspace(0.0, 400.0, 1000)
        res = run_loop(rig, None, n_samples=1000, excitation={"act2": over}, block_s=0.01)
    assert res.actuators[:, 1].max() == 150.0
    assert res.clamped["act2"] == int(np.sum(over > 150.0))
    assert "clamp" in sink.kinds()
    assert [b.shape[0] for b in sink.blocks["sensors"]] == [50] * 20
    np.testing.assert_array_equal(sink.data("actuators"), res.actuators)


def test_an_amplifier_fault_in_the_loop_stops_it_with_outputs_at_zero(tmp_path: Path) -> None:
    sink = MemorySink()
    with Rig.open("beam") as rig:
        rig.sinks.append(sink)
        rig.daq.power_stage.inject_fault(Fault.OUTPUT_TRIP, channels=[0], at_s=0.05)
        ctl = StateSpaceController(_velocity_feedback())
        with pytest.raises(SafetyError, match="amplifier fault"):
            run_loop(rig, ctl, 0.2, switch_on_s=0.02, excitation={"act2": np.full(1000, 5.0)})
        stage = rig.daq.power_stage
        assert not stage.output_v.any() and not stage.enabled.any() and not rig.daq.running
    assert sink.kinds()[:1] == ["controller_on"] and "amplifier_fault" in sink.kinds()
    # safety is checked on every tick: the run stops on the tick the fault appeared (0.05 s)
    assert sink.data("sensors").shape[0] == 251


class _Failing:
    """A controller that raises after a number of steps (a bug in user code)."""

    inputs, outputs, enabled, dt_s = ("sensor",), ("act1",), True, 1 / RATE

    def __init__(self, after: int, error: BaseException):
        self.after, self.error, self.count = after, error, 0

    def step(self, y):
        self.count += 1
        if self.count > self.after:
            raise self.error
        return np.array([30.0])

    def reset(self): ...
    def switch_on(self): ...
    def switch_off(self): ...


@pytest.mark.parametrize("error", [RuntimeError("bug"), KeyboardInterrupt()])
def test_a_failing_controller_leaves_the_outputs_at_zero(error, tmp_path: Path) -> None:
    sink = MemorySink()
    with Rig.open(static_beam(tmp_path)) as rig:
        rig.sinks.append(sink)
        with pytest.raises(type(error)):
            run_loop(rig, _Failing(123, error), 0.2)
        stage = rig.daq.power_stage
        assert not stage.output_v.any() and not stage.enabled.any()
        assert not rig.daq._writer.latched.any()
    assert sink.data("actuators").shape[0] == 123  # the interrupted block reached the sinks too


class _Slow(_Failing):
    """Stalls once for 10 ms at step 100."""

    def step(self, y):
        self.count += 1
        if self.count == 100:
            time.sleep(0.01)
        return np.zeros(1)


def test_a_paced_loop_counts_late_samples_and_overruns(tmp_path: Path) -> None:
    with Rig.open(static_beam(tmp_path)) as rig:
        start = time.perf_counter()
        res = run_loop(rig, _Slow(0, RuntimeError()), n_samples=1000, paced=True)
        elapsed = time.perf_counter() - start
        assert elapsed >= 0.199
        assert res.late_samples >= 10 and res.overruns >= 1
        assert any(kind == "late_samples" for _, kind, _ in rig.events)
        fast = run_loop(rig, None, n_samples=1000)
        assert fast.late_samples == 0


def test_loop_arguments_are_checked(tmp_path: Path) -> None:
    with Rig.open("beam") as rig:
        wrong_rate = control.ss([], [], [], [[1.0]], 1e-3, inputs=["sensor"], outputs=["act1"])
        with pytest.raises(ValueError, match="sampled at 1000 Hz"):
            run_loop(rig, StateSpaceController(wrong_rate), 0.01)
        wrong_name = control.ss([], [], [], [[1.0]], 1 / RATE, inputs=["sen"], outputs=["act1"])
        with pytest.raises(ValueError, match="inputs \\['sen'\\]"):
            run_loop(rig, StateSpaceController(wrong_name), 0.01)
