"""Plate mode shapes to a real Rerun recording, read back from the file."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from labrig.models import beam, log_plate_modes, plate
from labrig.models.mesh_view import plate_triangles


def test_modes_are_logged_as_meshes_and_read_back(tmp_path):
    m = plate(n_x=6, n_y=6)
    path = tmp_path / "modes.rrd"
    rec = rr.RecordingStream("labrig-test", recording_id="modes")
    rec.save(str(path))
    freqs = log_plate_modes(m, rec, n_modes=3, entity="plate/modes")
    rec.flush()
    rec.disconnect()
    np.testing.assert_allclose(freqs, m.frequencies_hz[:3])
    positions = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/plate/modes/mode_"):
            batch = chunk.to_record_batch()
            col = [c for c in batch.schema.names if c.endswith("vertex_positions")][0]
            positions[chunk.entity_path] = np.array(batch.column(col)[0].as_py())
    assert sorted(positions) == [f"/plate/modes/mode_{k}" for k in (1, 2, 3)]
    n_nodes = m.node_xy_m.shape[0]
    for k, pos in enumerate(positions.values()):
        assert pos.shape == (n_nodes, 3)
        np.testing.assert_allclose(pos[:, :2], m.node_xy_m, atol=1e-7)
        assert np.max(np.abs(pos[:, 2])) == pytest.approx(0.1 * 0.365, rel=1e-6)
        clamp = np.isclose(m.node_xy_m[:, 1], 0.0)
        assert np.all(pos[clamp, 2] == 0), k


def test_triangles_cover_every_element_once():
    m = plate(n_x=3, n_y=2, patches=())
    tri = plate_triangles(m)
    assert tri.shape == (2 * 3 * 2, 3)
    assert tri.max() == m.node_xy_m.shape[0] - 1


def test_only_plates_are_drawn():
    with pytest.raises(TypeError, match="PlateModel"):
        log_plate_modes(beam(n_elements=5), rr.RecordingStream("x"))
