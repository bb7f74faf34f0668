"""Actuator and sensor clusters: electrodes wired in parallel, for the cluster study."""

from __future__ import annotations

import numpy as np
import pytest

from labrig.models import (
    condense_sensors,
    export_ansys,
    group_inputs,
    import_ansys,
    join_electrodes,
    modal_gramians,
    plate,
)

ROW1 = ["act01", "act02", "act03", "act04", "act05"]


@pytest.fixture(scope="module")
def small_plate():
    return plate(n_x=8, n_y=8)


def test_actuator_cluster_equals_grouped_inputs(small_plate):
    clustered = small_plate.with_clusters(actuators={"row1": ROW1})
    a = clustered.state_space(6)
    b = group_inputs(small_plate.state_space(6), {"row1": ROW1})
    np.testing.assert_allclose(clustered.frequencies_hz, small_plate.frequencies_hz, rtol=1e-9)
    assert a.input_labels[0] == "row1" and len(a.input_labels) == 21
    np.testing.assert_allclose(a(2j * np.pi * 5.0)[:, :1], b(2j * np.pi * 5.0), rtol=1e-8)


def test_sensor_cluster_reads_the_capacitance_weighted_mean(small_plate):
    s = small_plate.structure
    joined = join_electrodes(s, sensors={"pair": ["sen01", "sen02"]})
    c_one = condense_sensors(s).C
    # for a prescribed displacement the joined electrode carries the sum of the charges over
    # the sum of the capacitances
    cap = -np.diag(s.K_ss)
    k_sum = (s.K_us[:, [0]] + s.K_us[:, [1]]).toarray().ravel()
    expected = k_sum / (cap[0] + cap[1])
    np.testing.assert_allclose(-joined.K_us.toarray()[:, 0] / joined.K_ss[0, 0], expected)
    mean = (cap[0] * c_one[0] + cap[1] * c_one[1]) / (cap[0] + cap[1])
    np.testing.assert_allclose(-joined.K_us.toarray()[:, 0] / joined.K_ss[0, 0], mean, rtol=1e-12)
    assert joined.sensors[0] == "pair" and len(joined.sensors) == 24


def test_clusters_agree_with_the_ansys_route(tmp_path, small_plate):
    files = export_ansys(small_plate.structure, tmp_path, "plate")
    text = files[3].read_text()
    node = {}
    for block in text.split("[electrodes.")[1:]:
        name, rest = block.split("]", 1)
        node[name] = int(rest.split("nodes = [")[1].split("]")[0])
    lines = ["[electrodes.row1]", 'role = "actuator"',
             f"nodes = [{', '.join(str(node[a]) for a in ROW1)}]"]
    lines += ["[electrodes.pair]", 'role = "sensor"', f"nodes = [{node['sen01']}, {node['sen02']}]"]
    for name, n in node.items():
        if name not in ROW1 + ["sen01", "sen02"]:
            role = "actuator" if name.startswith("act") else "sensor"
            lines += [f"[electrodes.{name}]", f'role = "{role}"', f"nodes = [{n}]"]
    files[3].write_text("\n".join(lines) + "\n")
    via_ansys = import_ansys(*files)
    direct = small_plate.with_clusters({"row1": ROW1}, {"pair": ["sen01", "sen02"]})
    assert via_ansys.structure.actuators == direct.structure.actuators
    assert via_ansys.structure.sensors == direct.structure.sensors
    np.testing.assert_allclose(via_ansys.frequencies_hz, direct.frequencies_hz, rtol=1e-9)
    g1 = via_ansys.state_space(6)(2j * np.pi * 4.0)
    g2 = direct.state_space(6)(2j * np.pi * 4.0)
    np.testing.assert_allclose(g1, g2, rtol=1e-7, atol=1e-9 * np.abs(g2).max())


def test_cluster_controllability_ranks_rows(small_plate):
    rows = {f"row{r + 1}": [f"act{5 * r + c + 1:02d}" for c in range(5)] for r in range(5)}
    g = modal_gramians(small_plate.state_space(4), rows)
    # the first bending mode is driven hardest by the row next to the clamp (largest curvature)
    assert np.argmax(g.controllability[0]) == 0
    assert g.inputs == list(rows)


def test_bad_clusters_are_named(small_plate):
    with pytest.raises(ValueError, match="act99"):
        small_plate.with_clusters({"c": ["act99"]})
    with pytest.raises(ValueError, match="in clusters"):
        small_plate.with_clusters({"a": ["act01"], "b": ["act01", "act02"]})
    with pytest.raises(ValueError, match="differ"):
        small_plate.with_clusters({"act03": ["act01", "act02"]})
