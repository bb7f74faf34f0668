"""The simulated DAQ, power stage and plant of drivers.sim, checked against scipy and python-control
and against the analytic behaviour of converters, lags and slew limits."""

from __future__ import annotations

import time

import control
import numpy as np
import pytest
import scipy.signal

from drivers import registry
from drivers.base import ChannelSpec, DriverError, Fault, Timing, TimingMode
from drivers.sim import DiscretePlant, PowerStage, SimAmplifier, SimDaq, zoh_discretise
from labrig.placeholder import beam_placeholder


def _random_stable(rng: np.random.Generator, n: int, m: int, p: int) -> control.StateSpace:
    sys = control.rss(n, p, m)
    return control.ss(sys.A - 0.1 * np.eye(n), sys.B, sys.C, np.zeros((p, m)))


def test_zoh_discretisation_matches_scipy_cont2discrete() -> None:
    rng = np.random.default_rng(1)
    a = rng.standard_normal((6, 6)) - 3 * np.eye(6)
    b = rng.standard_normal((6, 2))
    for dt in (1e-4, 2e-3, 0.05):
        ad, bd = zoh_discretise(a, b, dt)
        ref = scipy.signal.cont2discrete((a, b, np.eye(6), np.zeros((6, 2))), dt, "zoh")
        np.testing.assert_allclose(ad, ref[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(bd, ref[1], rtol=1e-12, atol=1e-14)


def test_modal_block_simulation_matches_control_forced_response_across_blocks() -> None:
    beam = beam_placeholder()
    dt = 1 / 5000
    ad, bd = zoh_discretise(beam.A, beam.B, dt)
    plant = DiscretePlant(ad, bd, beam.C, beam.D)
    u = np.random.default_rng(2).standard_normal((3000, 2)) * 20
    pieces = [plant.simulate(u[:1]), plant.simulate(u[1:1234]), plant.simulate(u[1234:])]
    y = np.vstack(pieces)
    ref = np.asarray(control.forced_response(control.c2d(beam, dt, "zoh"), U=u.T).outputs)[0]
    np.testing.assert_allclose(y[:, 0], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_single_samples_and_blocks_share_one_state() -> None:
    rng = np.random.default_rng(3)
    sys = control.c2d(_random_stable(rng, 8, 2, 3), 1e-3)
    u = rng.standard_normal((400, 2))
    one = DiscretePlant(sys.A, sys.B, sys.C, sys.D)
    mixed = DiscretePlant(sys.A, sys.B, sys.C, sys.D)
    y_steps = np.array([one.step(row).copy() for row in u])
    y_mixed = np.vstack([mixed.simulate(u[:150])]
                        + [mixed.step(row).copy()[None] for row in u[150:250]]
                        + [mixed.simulate(u[250:])])
    np.testing.assert_allclose(y_mixed, y_steps, rtol=1e-10, atol=1e-12)


def test_defective_plant_falls_back_to_dense_stepping() -> None:
    a = np.array([[0.9, 1.0], [0.0, 0.9]])  # a Jordan block: not diagonalisable
    b, c, d = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))
    u = np.random.default_rng(4).standard_normal((200, 1))
    y = DiscretePlant(a, b, c, d).simulate(u)
    ref = np.asarray(control.forced_response(control.ss(a, b, c, d, 1.0), U=u.T).outputs).ravel()
    np.testing.assert_allclose(y[:, 0], ref, rtol=1e-10, atol=1e-12)


def _daq(plant, n_in=1, n_out=1, rate=1000.0, mode=TimingMode.SINGLE_POINT, paced=False,
         noise=0.0, seed=1, bits=16, gain=1.0, limits=(-1e3, 1e3), **stage):
    daq = SimDaq(plant, [f"ai{i}" for i in range(n_out)], [f"ao{i}" for i in range(n_in)],
                 noise_rms_v=noise, seed=seed, resolution_bits=bits)
    amp = SimAmplifier(daq.power_stage, [f"a{i}" for i in range(n_in)],
                       gain_v_per_v=[gain] * n_in, limits_v=[limits] * n_in, **stage)
    amp.enable()
    ai, ao = daq.configure(Timing(mode, rate, None if mode is not TimingMode.FINITE else 10**6,
                                  paced),
                           {f"s{i}": ChannelSpec(f"ai{i}") for i in range(n_out)},
                           {f"u{i}": ChannelSpec(f"ao{i}") for i in range(n_in)})
    daq.start()
    return daq, amp, ai, ao


def _static(gain: float = 1.0) -> control.StateSpace:
    return control.ss([], [], [], [[gain]])


def test_single_point_has_one_sample_of_latency() -> None:
    lag = control.ss([[-50.0]], [[50.0]], [[1.0]], [[0.0]])  # strictly proper: no feedthrough
    daq, _, ai, ao = _daq(lag)
    readings = []
    for k in range(6):
        readings.append(float(ai.read_sample()[0]))
        ao.write_sample(np.array([1.0 if k == 1 else 0.0]))
    # Written after reading sample 1 -> at the patch from tick 2 -> first seen in sample 3.
    assert readings[:3] == [0.0, 0.0, 0.0] and readings[3] > 0.0
    static_daq, _, ai2, ao2 = _daq(_static(1.0))
    seen = []
    for k in range(4):
        seen.append(float(ai2.read_sample()[0]))
        ao2.write_sample(np.array([0.5 if k == 1 else 0.0]))
    assert seen[2] == pytest.approx(0.5, abs=1e-3) and seen[1] == 0.0 and seen[3] == 0.0


def test_block_and_single_point_modes_give_the_same_samples() -> None:
    beam = beam_placeholder()
    u = np.random.default_rng(5).standard_normal((600, 2)) * 0.2
    kw = dict(n_in=2, rate=5000.0, noise=1e-3, seed=7, gain=20.0, limits=(-50.0, 150.0))
    _, _, ai, ao = _daq(beam, mode=TimingMode.CONTINUOUS, **kw)
    ao.write(u)
    block = ai.read(600)[:, 0]
    _, _, ai2, ao2 = _daq(beam, **kw)
    ao2.write_sample(u[0])
    single = []
    for k in range(600):
        single.append(float(ai2.read_sample()[0]))
        if k + 1 < 600:
            ao2.write_sample(u[k + 1])
    np.testing.assert_allclose(single, block, atol=1e-9)


def test_adc_quantises_to_16_bits_and_flags_over_range_per_channel() -> None:
    two = control.ss([], [], [], [[1.0], [3.0]])
    daq, _, ai, ao = _daq(two, n_out=2, mode=TimingMode.CONTINUOUS)
    lsb = 20.0 / 2**16
    levels = np.linspace(-4.0, 4.0, 201)
    ao.write(levels[:, None])
    got = ai.read(201)
    np.testing.assert_allclose(got[:, 0], levels, atol=lsb / 2 + 1e-12)
    assert np.allclose(np.round((got[:, 0] + 10.0) / lsb), (got[:, 0] + 10.0) / lsb)
    assert got[:, 1].max() == pytest.approx(10.0 - lsb) and got[:, 1].min() == -10.0
    assert ai.over_range.tolist() == [False, True]
    ai.clear_over_range()
    assert not ai.over_range.any()


def test_dac_clips_to_its_range_and_counts() -> None:
    daq, _, ai, ao = _daq(_static(1.0), gain=10.0, limits=(-500.0, 500.0))
    ao.write_sample(np.array([12.0]))
    ai.read_sample()
    assert ao.clipped_samples == 1
    assert daq.power_stage.output_v[0] == pytest.approx(10.0 * (10.0 - 20 / 2**16))


def test_sensor_noise_is_seeded_and_has_the_requested_rms() -> None:
    def run(seed):
        _, _, ai, _ = _daq(_static(0.0), mode=TimingMode.CONTINUOUS, noise=0.01, seed=seed)
        return ai.read(20000)[:, 0]

    a, b, c = run(11), run(11), run(12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(0.01, rel=0.03)


def test_power_stage_gain_limits_slew_and_bandwidth() -> None:
    rate = 10000.0
    stage = PowerStage(["ao0"])
    stage.configure(gain_v_per_v=[20.0], limits_v=[[-50.0, 150.0]], slew_rate_v_per_s=2e4)
    stage.set_sample_rate(rate)
    stage.enable()
    out = stage.process(np.full((20, 1), 5.0))[:, 0]  # target 100 V, 2 V per sample at most
    np.testing.assert_allclose(out[:10], 2.0 * np.arange(1, 11))
    stage.configure(slew_rate_v_per_s=np.inf)
    assert stage.process(np.array([[10.0], [-10.0]]))[:, 0].tolist() == [150.0, -50.0]

    bw = PowerStage(["ao0"])
    bw.configure(gain_v_per_v=[2.0], bandwidth_hz=[500.0])
    bw.set_sample_rate(rate)
    bw.enable()
    step = bw.process(np.ones((50, 1)))[:, 0]
    t = np.arange(1, 51) / rate  # the lag of a held step, sampled at the end of each period
    np.testing.assert_allclose(step, 2.0 * (1 - np.exp(-2 * np.pi * 500.0 * t)), rtol=1e-12)


def test_power_stage_block_and_step_paths_agree_with_every_nonlinearity() -> None:
    cmd = np.random.default_rng(6).standard_normal((500, 2)) * 4

    def stage():
        s = PowerStage(["ao0", "ao1"])
        s.configure(gain_v_per_v=[20.0, 10.0], limits_v=[[-50.0, 60.0], [-30.0, 30.0]],
                    bandwidth_hz=[3000.0, 800.0], slew_rate_v_per_s=[3e5, 1e5])
        s.set_sample_rate(10000.0)
        s.set_command_span([20.0, 20.0])
        s.enable()
        return s

    block = stage().process(cmd)
    single = stage()
    steps = np.array([single.step(row).copy() for row in cmd])
    np.testing.assert_allclose(block, steps, rtol=1e-12, atol=1e-12)
    assert np.abs(np.diff(steps[:, 1])).max() <= 10.0 + 1e-9  # 1e5 V/s at 10 kHz


def test_injected_faults_drop_the_output_and_are_reported() -> None:
    daq, amp, ai, ao = _daq(_static(1.0), mode=TimingMode.CONTINUOUS, gain=10.0)
    daq.power_stage.inject_fault(Fault.OUTPUT_TRIP, at_s=0.010)
    ao.write(np.full((30, 1), 0.5))
    y = ai.read(30)[:, 0]
    assert np.allclose(y[:10], 5.0, atol=5e-3) and np.all(y[10:] == 0.0)
    status = amp.status()
    assert not status.ok and status.faults[0] & Fault.OUTPUT_TRIP and not status.enabled[0]
    amp.enable()
    assert not amp.status().ok  # a latched fault survives enable()
    daq.power_stage.inject_fault(Fault.OVER_TEMPERATURE)
    assert amp.status().temperature_c[0] > 80.0
    daq.power_stage.clear_faults()
    amp.enable()
    assert amp.status().ok
    amp.disable()
    ao.write(np.full((5, 1), 0.5))
    assert np.all(ai.read(5) == 0.0)


def test_paced_single_point_counts_late_samples() -> None:
    daq, _, ai, ao = _daq(_static(1.0), rate=2000.0, paced=True)
    start = time.perf_counter()
    for k in range(200):
        ai.read_sample()
        ao.write_sample(np.zeros(1))
        if k == 50:
            time.sleep(0.01)  # the loop stalls for 20 ticks
    elapsed = time.perf_counter() - start
    assert elapsed >= 0.099
    assert daq.late_samples >= 5
    fast, _, ai2, ao2 = _daq(_static(1.0), rate=2000.0)
    t0 = time.perf_counter()
    for _ in range(200):
        ai2.read_sample()
    assert time.perf_counter() - t0 < 0.09 and fast.late_samples == 0


def test_paced_block_mode_follows_the_wall_clock() -> None:
    daq, _, ai, _ = _daq(_static(1.0), rate=1000.0, mode=TimingMode.CONTINUOUS, paced=True)
    t0 = time.perf_counter()
    for _ in range(5):
        ai.read(20)
    assert time.perf_counter() - t0 >= 0.098
    assert daq.late_samples == 0


def test_driver_errors_name_what_is_wrong() -> None:
    daq = SimDaq(_static(), ["ai0"], ["ao0"])
    with pytest.raises(DriverError, match="ai7"):
        daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0), {"s": ChannelSpec("ai7")},
                      {"u": ChannelSpec("ao0")})
    ai, ao = daq.configure(Timing(TimingMode.CONTINUOUS, 1000.0), {"s": ChannelSpec("ai0")},
                           {"u": ChannelSpec("ao0")})
    daq.start()
    with pytest.raises(DriverError, match="SINGLE_POINT"):
        ai.read_sample()
    discrete = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 1e-3)
    with pytest.raises(DriverError, match="dt = 0.001"):
        SimDaq(discrete, ["ai0"], ["ao0"]).configure(
            Timing(TimingMode.CONTINUOUS, 2000.0), {"s": ChannelSpec("ai0")}, {})
    with pytest.raises(ValueError, match="noise_rms_v"):
        SimDaq(_static(), ["ai0"], ["ao0"], noise_rms_v=-1.0)


def test_the_registry_opens_the_sim_backend_with_settings() -> None:
    sim = registry.get("sim")
    daq = sim.open_daq({"seed": 3, "noise_rms_v": 0.0}, plant=_static(2.0),
                       ai_channels=["ai0"], ao_channels=["ao0"])
    amp = sim.open_amplifier({"bandwidth_hz": 1e5}, daq=daq, channels=["act"],
                             gains_v_per_v=[20.0], limits_v=[[-50.0, 150.0]])
    assert amp.channels == ("act",) and amp.gain_v_per_v.tolist() == [20.0]
    assert amp.limits_v.tolist() == [[-50.0, 150.0]]
    with pytest.raises(ValueError, match="unknown simulated DAQ setting"):
        sim.open_daq({"sede": 3}, plant=_static(), ai_channels=["ai0"], ao_channels=["ao0"])


def test_the_structure_keeps_vibrating_across_rate_changes() -> None:
    lag = control.ss([[-5.0]], [[5.0]], [[1.0]], [[0.0]])
    daq, _, ai, ao = _daq(lag, mode=TimingMode.CONTINUOUS, rate=1000.0)
    ao.write(np.ones((200, 1)))
    before = ai.read(200)[-1, 0]
    for rate in (2000.0, 1000.0):
        daq.stop()
        ai, _ = daq.configure(Timing(TimingMode.CONTINUOUS, rate), {"s": ChannelSpec("ai0")},
                              {"u": ChannelSpec("ao0")})
        daq.start()
        first = ai.read(1)[0, 0]
        assert first == pytest.approx(before, abs=0.01)  # no jump: the state carried over
        before = ai.read(50)[-1, 0]
