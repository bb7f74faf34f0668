"""Plate mode shapes to Rerun as coloured 3-D meshes.

Each mode is logged as an ``rr.Mesh3D`` (two triangles per element, the deflection scaled to a
visible height, vertices coloured by the signed deflection on a blue-white-red scale) at
``<entity>/mode_<k>``, with the mode's frequency as an ``rr.TextDocument`` beside it; a sequence
timeline ``mode`` steps through the modes, so the viewer's time slider pages through them. The patch
outlines are logged once as ``rr.LineStrips3D`` at ``<entity>/patches``.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from labrig.models.plate import PlateModel


def _colours(w: np.ndarray) -> np.ndarray:
    """Blue (negative) - white - red (positive) RGBA colours (n, 4) uint8 for values in [-1, 1]."""
    t = np.clip(w, -1.0, 1.0)
    r = np.where(t > 0, 1.0, 1.0 + t)
    g = 1.0 - np.abs(t)
    b = np.where(t < 0, 1.0, 1.0 - t)
    return (np.column_stack([r, g, b, np.ones_like(t)]) * 255).round().astype(np.uint8)


def plate_triangles(model: PlateModel) -> np.ndarray:
    """Triangle vertex indices (2 * n_elements, 3) over the nodes, node = j * (nx + 1) + i."""
    nx1, ny1 = model.x_lines_m.size, model.y_lines_m.size
    j, i = np.meshgrid(np.arange(ny1 - 1), np.arange(nx1 - 1), indexing="ij")
    n0 = (j * nx1 + i).ravel()
    n1, n2, n3 = n0 + 1, n0 + nx1 + 1, n0 + nx1
    return np.concatenate([np.column_stack([n0, n1, n2]), np.column_stack([n0, n2, n3])])


def log_plate_modes(
    model: PlateModel,
    recording: rr.RecordingStream,
    *,
    n_modes: int = 6,
    entity: str = "plate/modes",
    height_m: float | None = None,
) -> np.ndarray:
    """Log the lowest ``n_modes`` mode shapes of a plate to a Rerun recording.

    Args:
        model: the plate (``labrig.models.plate(...)``).
        recording: the ``rr.RecordingStream`` to log to.
        n_modes: how many modes.
        entity: entity path under which ``mode_<k>`` (k from 1) and ``patches`` are logged.
        height_m: peak deflection drawn (m); default a tenth of the plate's larger side.

    Returns:
        The logged frequencies (Hz), shape (n_modes,).

    Example:
        >>> import rerun as rr
        >>> from labrig.models import plate
        >>> rec = rr.RecordingStream("labrig-doc")
        >>> log_plate_modes(plate(n_x=8, n_y=8), rec, n_modes=2).shape
        (2,)
    """
    if not isinstance(model, PlateModel):
        raise TypeError(f"model must be a PlateModel, got {type(model).__name__}")
    if n_modes < 1:
        raise ValueError(f"n_modes must be >= 1, got {n_modes}")
    freqs, phi = model.mode_shapes(n_modes)
    xy = model.node_xy_m
    height = height_m if height_m is not None else 0.1 * float(xy.max())
    tri = plate_triangles(model)
    w_all = model.deflection(phi)
    outlines = []
    for p in model.patches:
        x0, x1, y0, y1 = p.bounds
        z = 0.0 if p.face == "top" else -1e-3
        outlines.append([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z], [x0, y0, z]])
    recording.log(f"{entity}/patches", rr.LineStrips3D(outlines), static=True)
    for k in range(freqs.size):
        w = w_all[:, k] / np.max(np.abs(w_all[:, k]))
        recording.set_time("mode", sequence=k + 1)
        recording.log(
            f"{entity}/mode_{k + 1}",
            rr.Mesh3D(vertex_positions=np.column_stack([xy, height * w]),
                      triangle_indices=tri, vertex_colors=_colours(w)),
        )
        recording.log(f"{entity}/label", rr.TextDocument(f"mode {k + 1}: {freqs[k]:.3f} Hz"))
    return freqs
