"""Where labrig finds calibrations and experiments: a lab workspace, then the shipped files.

A *lab workspace* is a folder made by ``labrig init DIR``: its own ``calibrations/``,
``experiments/`` and ``runs/``, a short ``README.md``, and the marker file ``labrig.toml`` by
which labrig recognises it. Inside a workspace (the current folder or any folder below it),
a rig name or an experiment name is looked up in this order:

1. ``$LABRIG_CALIBRATIONS`` / ``$LABRIG_EXPERIMENTS`` (one folder, or several separated by
   ``os.pathsep``), when set;
2. the workspace's ``calibrations/`` / ``experiments/``;
3. the files shipped with labrig: the repository's top-level ``calibrations/`` and
   ``experiments/`` in a source checkout (an editable install), or their copies in the installed
   package (``labrig/_data/``, put there when the wheel is built; see pyproject.toml).

The first folder that has a name wins, so a lab's edited ``beam.toml`` shadows the shipped one.

Examples
--------
>>> import tempfile
>>> ws = init_workspace(Path(tempfile.mkdtemp()) / "lab")
>>> sorted(p.name for p in ws.iterdir())
['.gitignore', 'README.md', 'calibrations', 'experiments', 'labrig.toml', 'runs']
>>> find_workspace(ws / "runs") == ws
True
>>> search_dirs("calibrations", start=ws)[0] == ws / "calibrations"
True
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Literal

Kind = Literal["calibrations", "experiments"]

#: The marker file at the root of a lab workspace.
WORKSPACE_FILE = "labrig.toml"
#: The environment variables naming extra folders, searched before the workspace.
ENV = {"calibrations": "LABRIG_CALIBRATIONS", "experiments": "LABRIG_EXPERIMENTS"}
#: The file patterns of each kind that are shipped and copied into a new workspace.
PATTERNS = {"calibrations": "*.toml", "experiments": "*.py"}

_PACKAGE = Path(__file__).resolve().parent
_KINDS = tuple(ENV)

_MARKER_TEXT = """\
# This folder is a labrig lab workspace (made by `labrig init`). Inside it, labrig looks up rig
# names in calibrations/ and experiment names in experiments/ before the files shipped with
# labrig. Runs go to runs/ when labrig is started here.
[workspace]
created_by = "labrig {version}"
"""

_README_TEXT = """\
# {name}: a labrig lab workspace

Made by `labrig init` (labrig {version}). Edit and version these files; labrig finds them first
whenever it is started in this folder or below it.

- `calibrations/`: one TOML file per rig (`labrig rigs` lists them, `labrig acquire beam` finds
  `calibrations/beam.toml` by its name). Copied from labrig's shipped calibrations: set
  `[daq] backend` and the channel tables for the real rig.
- `experiments/`: the lab's experiment scripts (`labrig run beam-80hz --all` runs
  `experiments/beam_80hz.py`; `labrig run --help` lists them).
- `runs/`: one folder per run (`labrig runs`, `labrig show RUN`); ignored by `.gitignore`.

`labrig rigs` prints the file each rig was found in.
"""

_GITIGNORE_TEXT = """\
# Run files are data, often large: keep them out of version control (archive them elsewhere).
/runs/
*.rrd
__pycache__/
"""


def _check_kind(kind: str) -> None:
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {', '.join(_KINDS)}, got {kind!r}")


def shipped_dir(kind: Kind) -> Path:
    """The folder of the calibrations or experiments shipped with labrig.

    Parameters
    ----------
    kind
        ``"calibrations"`` or ``"experiments"``.

    Returns
    -------
    pathlib.Path
        ``labrig/_data/<kind>`` in an installed wheel, else the repository's top-level
        ``<kind>/`` (a source checkout or an editable install).

    Raises
    ------
    ValueError
        ``kind`` is neither of the two.

    Examples
    --------
    >>> (shipped_dir("calibrations") / "beam.toml").is_file()
    True
    """
    _check_kind(kind)
    installed = _PACKAGE / "_data" / kind
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / kind


def find_workspace(start: str | os.PathLike | None = None) -> Path | None:
    """The lab workspace that ``start`` lies in: the nearest folder at or above it holding
    ``labrig.toml``.

    Parameters
    ----------
    start
        A folder (default: the current working directory).

    Returns
    -------
    pathlib.Path or None
        The workspace's root folder, or ``None`` outside any workspace.

    Examples
    --------
    >>> find_workspace("/") is None
    True
    """
    here = Path(start if start is not None else Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / WORKSPACE_FILE).is_file():
            return folder
    return None


def search_dirs(kind: Kind, start: str | os.PathLike | None = None) -> list[Path]:
    """The folders searched for calibrations or experiments, first match first.

    Parameters
    ----------
    kind
        ``"calibrations"`` or ``"experiments"``.
    start
        Where the workspace is looked for (default: the current working directory).

    Returns
    -------
    list of pathlib.Path
        ``$LABRIG_<KIND>`` entries, then the workspace's ``<kind>/``, then :func:`shipped_dir`.
        Folders that do not exist are kept (a listing can say where it looked).

    Raises
    ------
    ValueError
        ``kind`` is neither of the two.

    Examples
    --------
    >>> search_dirs("experiments", start="/")[-1] == shipped_dir("experiments")
    True
    """
    _check_kind(kind)
    dirs: list[Path] = []
    env = os.environ.get(ENV[kind])
    if env:
        dirs.extend(Path(p).expanduser() for p in env.split(os.pathsep) if p)
    workspace = find_workspace(start)
    if workspace is not None:
        dirs.append(workspace / kind)
    shipped = shipped_dir(kind)
    if shipped not in dirs:
        dirs.append(shipped)
    return dirs


def init_workspace(folder: str | os.PathLike, *, force: bool = False) -> Path:
    """Write a lab workspace into ``folder`` (created if needed) and return its resolved path.

    The workspace gets copies of the shipped calibrations and experiments, an empty ``runs/``,
    a ``README.md``, a ``.gitignore`` (runs are not versioned) and the marker ``labrig.toml``.

    Parameters
    ----------
    folder
        The workspace's root folder; it may exist, but must not hold any of the files written.
    force
        Overwrite files that exist instead of refusing.

    Returns
    -------
    pathlib.Path
        The workspace's root folder.

    Raises
    ------
    labrig.errors.LabrigError
        ``folder`` is a file, or (without ``force``) already holds a file the workspace would
        write; the message names them.

    Examples
    --------
    >>> import tempfile
    >>> ws = init_workspace(Path(tempfile.mkdtemp()) / "lab")
    >>> sorted(p.name for p in (ws / "calibrations").iterdir())
    ['beam.toml', 'plate.toml']
    >>> init_workspace(ws)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    labrig.errors.LabrigError: .../lab: already holds labrig.toml, README.md, ... (use --force ...)
    """
    from labrig import __version__
    from labrig.errors import LabrigError

    root = Path(folder).expanduser().resolve()
    if root.exists() and not root.is_dir():
        raise LabrigError(f"{root}: exists and is not a folder")
    texts = {WORKSPACE_FILE: _MARKER_TEXT, "README.md": _README_TEXT, ".gitignore": _GITIGNORE_TEXT}
    copies: dict[str, Path] = {}
    for kind in _KINDS:
        for source in sorted(shipped_dir(kind).glob(PATTERNS[kind])):
            if not source.name.startswith("_"):
                copies[f"{kind}/{source.name}"] = source
    targets = [*texts, *copies]
    existing = [name for name in targets if (root / name).exists()]
    if existing and not force:
        shown = ", ".join(existing[:3]) + (", ..." if len(existing) > 3 else "")
        raise LabrigError(f"{root}: already holds {shown} (use --force to overwrite, or choose "
                          "an empty folder)")
    for sub in (*_KINDS, "runs"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (root / name).write_text(text.format(version=__version__, name=root.name),
                                 encoding="utf-8")
    for name, source in copies.items():
        shutil.copyfile(source, root / name)
    return root
