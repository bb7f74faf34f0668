"""The ANSYS route without ANSYS: our FEM written as HBMAT files, read back and reduced."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from labrig.errors import ConfigError
from labrig.models import (
    beam,
    export_ansys,
    import_ansys,
    plate,
    read_mapping,
    write_hb,
    write_mapping,
)


def test_beam_round_trip_gives_the_same_structure_and_plant(tmp_path):
    m = beam(n_elements=20)
    tip = int(m.structure.dof_node.max())
    files = export_ansys(m.structure, tmp_path, "beam", forces={"f_tip": (tip, "UZ")})
    back = import_ansys(*files)
    s, r = m.structure, back.structure
    assert (r.actuators, r.sensors) == (s.actuators, s.sensors)
    for name in ("M", "K", "K_ua", "K_us"):
        assert abs(getattr(r, name) - getattr(s, name)).max() == 0
    np.testing.assert_array_equal(r.K_ss, s.K_ss)
    np.testing.assert_allclose(back.frequencies_hz, m.frequencies_hz, rtol=1e-12)
    a = m.state_space(6, forces={"f_tip": 0.25})
    b = back.state_space(6, forces=["f_tip"])
    assert b.input_labels == ["act1", "act2", "f_tip"]
    for f_hz in (5.0, 80.0):
        np.testing.assert_allclose(b(2j * np.pi * f_hz), a(2j * np.pi * f_hz), rtol=1e-9)


def test_plate_round_trip(tmp_path):
    m = plate(n_x=6, n_y=6)
    back = import_ansys(*export_ansys(m.structure, tmp_path, "plate"))
    assert back.structure.actuators == m.structure.actuators
    assert abs(back.structure.K - m.structure.K).max() == 0
    np.testing.assert_allclose(back.frequencies_hz, m.frequencies_hz, rtol=1e-9)


def _split_electrode(tmp_path):
    """A beam whose act1 electrode has two VOLT nodes and whose sensor has an internal potential."""
    m = beam(n_elements=10)
    K, M, dofs = m.structure.full_matrices()
    n = K.shape[0]
    act1 = n - 3  # [.., act1, act2, sensor]
    # split act1 into two equations carrying 40 % / 60 % of its coupling and half its capacitance
    T = sp.lil_matrix((n + 1, n))
    T[:n, :n] = sp.eye(n)
    K2 = sp.lil_matrix((n + 1, n + 1))
    K2[:n, :n] = K
    col = K[:, act1].toarray().ravel()
    K2[:n, act1] = (0.4 * col)[:, None]
    K2[act1, :n] = 0.4 * col
    K2[:n, n] = (0.6 * col)[:, None]
    K2[n, :n] = 0.6 * col
    K2[act1, act1] = 0.5 * K[act1, act1]
    K2[n, n] = 0.5 * K[act1, act1]
    K2[act1, n] = K2[n, act1] = 0.0
    # an internal potential: coupled to the sensor electrode only, condensed on import
    K3 = sp.lil_matrix((n + 2, n + 2))
    K3[: n + 1, : n + 1] = K2
    K3[n - 1, n + 1] = K3[n + 1, n - 1] = 1e-9
    K3[n + 1, n + 1] = -4e-8
    M3 = sp.block_diag([M, sp.csr_matrix((2, 2))]).tocsr()
    node_act1 = dofs[act1][0]
    dofs3 = dofs + [(node_act1 + 100, "VOLT"), (node_act1 + 101, "VOLT")]
    write_hb(tmp_path / "k.matrix", K3.tocsr())
    write_hb(tmp_path / "m.matrix", M3)
    write_mapping(tmp_path / "s.mapping", dofs3)
    names = {dofs[n - 3][0]: "act1", dofs[n - 2][0]: "act2", dofs[n - 1][0]: "sensor"}
    lines = [
        "[electrodes.act1]", 'role = "actuator"', f"nodes = [{node_act1}, {node_act1 + 100}]",
        "[electrodes.act2]", 'role = "actuator"', f"nodes = [{dofs[n - 2][0]}]",
        "[electrodes.sensor]", 'role = "sensor"', f"nodes = [{dofs[n - 1][0]}]",
    ]
    (tmp_path / "e.toml").write_text("\n".join(lines) + "\n")
    assert len(names) == 3
    return m, [tmp_path / f for f in ("k.matrix", "m.matrix", "s.mapping", "e.toml")]


def test_equipotential_electrodes_and_internal_potentials(tmp_path):
    m, files = _split_electrode(tmp_path)
    back = import_ansys(*files)
    s, r = m.structure, back.structure
    np.testing.assert_allclose(r.K_ua.toarray(), s.K_ua.toarray(), rtol=1e-15, atol=0)
    np.testing.assert_allclose(r.K_aa, s.K_aa, rtol=1e-15)
    # condensing the internal potential: K_ss - 1e-9^2 / (-4e-8)
    np.testing.assert_allclose(r.K_ss, s.K_ss + 1e-18 / 4e-8, rtol=1e-12)
    assert len(read_mapping(files[2])) == s.n_dof + 5


def test_errors_name_the_file_and_key(tmp_path):
    m = beam(n_elements=5)
    files = list(export_ansys(m.structure, tmp_path, "b"))
    bad = tmp_path / "bad.toml"
    bad.write_text('[electrodes.act1]\nrole = "actuator"\nnodes = [99999]\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: \[electrodes\.act1\] nodes"):
        import_ansys(*files[:3], bad)
    bad.write_text('[electrodes.act1]\nrole = "speaker"\nnodes = [1]\n')
    with pytest.raises(ConfigError, match="role must be one of"):
        import_ansys(*files[:3], bad)
    small = tmp_path / "small.matrix"
    write_hb(small, sp.eye(3))
    with pytest.raises(ConfigError, match="small.matrix"):
        import_ansys(small, *files[1:])
