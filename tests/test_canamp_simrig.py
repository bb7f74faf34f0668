"""A simulated rig supervised over the inter-process CAN bus: the canamp backend opened from
settings with simulate_node starts the node in a process of its own, which drives the power stage
of drivers.sim's SimDaq (in this process) over its control link, and a stage fault ends the run
through the CAN supervision."""

from __future__ import annotations

import uuid

import control
import numpy as np
import pytest
from _canbus import RELAXED, wait_until

from drivers.base import ChannelSpec, Fault, FaultError, Timing, TimingMode
from drivers.canamp import open_amplifier
from drivers.registry import get
from drivers.sim import SimDaq


def test_the_registry_resolves_canamp_to_this_package():
    backend = get("canamp")
    assert backend.open_amplifier is open_amplifier


def test_a_sim_daq_power_stage_is_configured_enabled_and_tripped_over_can():
    # a first-order plant (time constant 5 ms) with DC gain 0.05 V per V at the patch
    plant = control.ss([[-200.0]], [[10.0]], [[1.0]], [[0.0]])
    daq = SimDaq(plant, ai_channels=["ai0"], ao_channels=["ao0"])
    events = []
    amp = open_amplifier(
        {"backend": "canamp", "interface": "ipc", "channel": f"simrig-{uuid.uuid4().hex}",
         "simulate_node": True, "gain_v_per_v": 20.0, "limits_v": [-50.0, 150.0], **RELAXED},
        daq=daq, channels=["act1"], on_fault=events.append,
    )
    try:
        stage = daq.power_stage
        assert amp.sim_node.power_stage is stage
        assert stage.gain_v_per_v.tolist() == [20.0]
        assert stage.limits_v.tolist() == [[-50.0, 150.0]]
        ai, ao = daq.configure(Timing(TimingMode.SINGLE_POINT, 1000.0),
                               {"y": ChannelSpec("ai0")}, {"u": ChannelSpec("ao0")})
        daq.start()
        amp.enable()
        assert stage.enabled.tolist() == [True]
        u = amp.clamp_input_v(np.array([10.0]))  # 10 V x 20 would be 200 V: clamped to 7.5 V
        assert u.tolist() == [7.5]
        ao.write_sample(u)
        for _ in range(100):
            y = ai.read_sample()
        assert stage.output_v[0] == pytest.approx(150.0, rel=1e-3)
        assert y[0] == pytest.approx(150.0 * 0.05, rel=0.01)
        assert wait_until(lambda: amp.status().output_v[0] == pytest.approx(150.0, abs=0.01))

        stage.inject_fault(Fault.OVER_CURRENT, [0])
        assert amp.wait_fail_safe(2.0)
        assert not stage.enabled.any() and stage.output_v.tolist() == [0.0]
        assert len(events) == 1 and events[0].fault == Fault.OVER_CURRENT
        assert amp.status().faults == [Fault.OVER_CURRENT]
        for _ in range(100):
            y = ai.read_sample()
        assert abs(y[0]) < 0.01  # the plant decays once the stage is off
        with pytest.raises(FaultError, match="over-current"):
            amp.enable()
    finally:
        daq.stop()
        amp.close()
    assert not amp.sim_node.enabled.any()
