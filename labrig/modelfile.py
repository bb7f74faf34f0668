"""State-space models in HDF5 files: the layout shared by model files and run files.

A model is a group holding datasets ``A``, ``B``, ``C``, ``D`` and attributes ``dt`` (seconds,
0.0 for a continuous model), ``input_names`` and ``output_names`` (string arrays), plus any extra
attributes. A reference ``"file.h5:/results/models/beam14"`` names a group inside a file; a bare
path means the file's root group. Run files store models with the same layout under
``/results/models/<name>``.

python-control is imported by the functions that build or check a model, not by this module, so
:mod:`labrig.store` (which writes models with :func:`write_statespace_group`) and the commands
that only list runs start without it.

Examples
--------
>>> import tempfile
>>> import control
>>> sys = control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]], inputs=["u"], outputs=["y"])
>>> path = Path(tempfile.mkdtemp()) / "m.h5"
>>> save_statespace(path, sys, "/models/first")
>>> load_statespace(f"{path}:/models/first").input_labels
['u']
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from labrig.errors import ConfigError

if TYPE_CHECKING:
    import control

_STR = h5py.string_dtype(encoding="utf-8")


def split_reference(path_or_ref: str | os.PathLike) -> tuple[Path, str]:
    """Split a model reference into its file and its group.

    Parameters
    ----------
    path_or_ref
        ``"file.h5:/group/path"``, or a bare path (meaning the file's root group).

    Returns
    -------
    tuple of (pathlib.Path, str)
        The file and the absolute group path inside it.

    Examples
    --------
    >>> split_reference("model.h5:/results/models/beam14")
    (PosixPath('model.h5'), '/results/models/beam14')
    >>> split_reference("model.h5")
    (PosixPath('model.h5'), '/')
    """
    text = os.fspath(path_or_ref)
    file_part, sep, group = text.rpartition(":")
    if sep and group.startswith("/") and len(file_part) > 1:
        return Path(file_part), group
    return Path(text), "/"


def write_statespace_group(group: h5py.Group, sys: control.StateSpace, **attrs: object) -> None:
    """Write ``sys`` into an open HDF5 ``group`` (datasets ``A, B, C, D`` replaced if present).

    Parameters
    ----------
    group
        An open, writable HDF5 group.
    sys
        The model; its sample time ``dt`` (s, 0 for continuous) and signal names are stored as
        attributes ``dt``, ``input_names`` and ``output_names``.
    **attrs
        Extra attributes (a list of strings is stored as a string array).

    Raises
    ------
    TypeError
        ``sys`` is not a ``control.StateSpace``.
    ValueError
        ``sys`` has an unspecified sample time (``dt=True``).

    Examples
    --------
    >>> import tempfile, control
    >>> with h5py.File(Path(tempfile.mkdtemp()) / "run.h5", "w") as f:
    ...     write_statespace_group(f.require_group("/results/models/lag"),
    ...                            control.ss(-1.0, 1.0, 1.0, 0.0), note="first order")
    ...     sorted(f["/results/models/lag"])
    ['A', 'B', 'C', 'D']
    """
    import control

    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    if sys.dt is True:
        raise ValueError("sys has an unspecified sample time (dt=True); give it in seconds")
    for name, value in zip("ABCD", (sys.A, sys.B, sys.C, sys.D), strict=True):
        if name in group:
            del group[name]
        group.create_dataset(name, data=np.asarray(value, dtype=float))
    group.attrs["dt"] = float(sys.dt or 0.0)
    group.attrs["input_names"] = np.array(sys.input_labels, dtype=_STR)
    group.attrs["output_names"] = np.array(sys.output_labels, dtype=_STR)
    for key, value in attrs.items():
        is_names = isinstance(value, list | tuple) and value and all(
            isinstance(v, str) for v in value)
        group.attrs[key] = np.array(value, dtype=_STR) if is_names else value


def save_statespace(path: str | os.PathLike, sys: control.StateSpace, group: str = "/",
                    **attrs: object) -> None:
    """Write ``sys`` into ``group`` of the HDF5 file ``path``.

    Parameters
    ----------
    path
        The HDF5 file, created or appended to.
    sys
        The model (see :func:`write_statespace_group` for what is stored).
    group
        The group to write into; an existing model there is replaced.
    **attrs
        Extra attributes of the group.

    Raises
    ------
    TypeError
        ``sys`` is not a ``control.StateSpace``.

    Examples
    --------
    >>> import tempfile, control
    >>> sys = control.ss([[-1.0]], [[1.0]], [[2.0]], [[0.0]], inputs=["u"], outputs=["y"])
    >>> f = Path(tempfile.mkdtemp()) / "m.h5"
    >>> save_statespace(f, sys, "/models/first", note="a first-order lag")
    >>> load_statespace(f"{f}:/models/first").output_labels
    ['y']
    """
    import control

    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    with h5py.File(path, "a") as f:
        write_statespace_group(f.require_group(group), sys, **attrs)


def _names(g: h5py.Group, key: str, count: int, where: str) -> list[str]:
    if key not in g.attrs:
        raise ConfigError(where, f"{g.name}.{key}", f"an attribute with {count} names")
    names = [v.decode() if isinstance(v, bytes) else str(v) for v in np.atleast_1d(g.attrs[key])]
    if len(names) != count:
        raise ConfigError(where, f"{g.name}.{key}", f"{count} names", names)
    return names


def read_statespace_group(g: h5py.Group) -> control.StateSpace:
    """Read a model group of an open HDF5 file.

    Parameters
    ----------
    g
        A group written by :func:`write_statespace_group`.

    Returns
    -------
    control.StateSpace
        The model, with its sample time and signal names.

    Raises
    ------
    labrig.errors.ConfigError
        A dataset or attribute is missing or inconsistent; the message names the file and it.

    Examples
    --------
    >>> import tempfile, control
    >>> f = Path(tempfile.mkdtemp()) / "m.h5"
    >>> save_statespace(f, control.ss(-2.0, 1.0, 1.0, 0.0, 0.001), "/m")
    >>> with h5py.File(f, "r") as h5:
    ...     read_statespace_group(h5["/m"]).dt
    0.001
    """
    import control

    where = g.file.filename
    mats = {}
    for name in "ABCD":
        if name not in g or not isinstance(g[name], h5py.Dataset):
            raise ConfigError(where, f"{g.name}/{name}", "a dataset (matrix)")
        mats[name] = np.atleast_2d(np.asarray(g[name][()], dtype=float))
    a, b, c, d = (mats[k] for k in "ABCD")
    if a.size == 0:
        a, b, c = np.zeros((0, 0)), np.zeros((0, d.shape[1])), np.zeros((d.shape[0], 0))
    n = a.shape[0]
    if a.shape != (n, n) or b.shape[0] != n or c.shape[1] != n \
            or d.shape != (c.shape[0], b.shape[1]):
        raise ConfigError(where, g.name, "consistent shapes A (n, n), B (n, m), C (p, n), "
                          "D (p, m)", {k: v.shape for k, v in mats.items()})
    dt = float(g.attrs.get("dt", 0.0))
    inputs = _names(g, "input_names", b.shape[1], where)
    outputs = _names(g, "output_names", c.shape[0], where)
    return control.ss(a, b, c, d, dt, inputs=inputs, outputs=outputs)


def load_statespace(path_or_ref: str | os.PathLike) -> control.StateSpace:
    """Read a model written by :func:`save_statespace` (or a run file's ``/results/models/x``).

    Parameters
    ----------
    path_or_ref
        A path (the file's root group) or a ``"file.h5:/group"`` reference.

    Returns
    -------
    control.StateSpace
        The model.

    Raises
    ------
    labrig.errors.ConfigError
        The file does not exist or is not HDF5, the group is missing, or the model in it is
        inconsistent.

    Examples
    --------
    >>> load_statespace("no-such-model.h5")
    Traceback (most recent call last):
    ...
    labrig.errors.ConfigError: no-such-model.h5: file must be an existing HDF5 model file
    """
    path, group = split_reference(path_or_ref)
    where = str(path)
    if not path.is_file():
        raise ConfigError(where, "file", "an existing HDF5 model file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(where, "file", "an HDF5 file", str(exc)) from None
    with f:
        if group not in f or not isinstance(f[group], h5py.Group):
            raise ConfigError(where, "group", "a group holding datasets A, B, C, D", group)
        return read_statespace_group(f[group])
