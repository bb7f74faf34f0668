"""The examples of the README and of the documentation's guides run as written.

Every fenced ```python block of README.md and docs/*.md runs (but those of the format references
in REFERENCES, whose snippets read a file the reader already has): the blocks of one page in
order in one namespace (a page builds up its example), in an empty working directory with no
$LABRIG_CALIBRATIONS / $LABRIG_EXPERIMENTS, on the simulator. A block that cannot run here says
why in its first line, ``# not run: <reason>`` (e.g. it needs NI hardware), and is only compiled.
The doctests of the modules whose docstrings are in the numpydoc layout run too.
"""

from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Format references: their snippets read a run file or a bus the reader has; not run here.
REFERENCES = {"docs/run-file.md", "docs/canamp-protocol.md"}
PAGES = [p for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("**/*.md"))]
         if p.relative_to(ROOT).as_posix() not in REFERENCES]
FENCE = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)
NOT_RUN = "# not run:"

#: Modules with numpydoc docstrings whose examples are doctests.
DOCTEST_MODULES = ["labrig", "labrig.cli", "labrig.workspace", "labrig.progress",
                   "labrig.modelfile", "labrig.errors", "labrig.commands.init",
                   "labrig.commands.run", "labrig.commands.runs", "labrig.commands.rigs",
                   "labrig.clusters"]


def blocks(page: Path) -> list[tuple[int, str]]:
    """(line number, code) of each ```python block of ``page``."""
    text = page.read_text(encoding="utf-8")
    return [(text.count("\n", 0, m.start()) + 2, m.group(1)) for m in FENCE.finditer(text)]


PAGES_WITH_CODE = [p for p in PAGES if blocks(p)]


def test_pages_with_examples_are_found() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in PAGES_WITH_CODE}
    assert {"README.md", "docs/getting-started.md", "docs/rigs.md"} <= names


@pytest.mark.parametrize("page", PAGES_WITH_CODE, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_examples_run_as_written(page: Path, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("LABRIG_CALIBRATIONS", raising=False)
    monkeypatch.delenv("LABRIG_EXPERIMENTS", raising=False)
    namespace: dict = {"__name__": "__docs__"}
    where = page.relative_to(ROOT)
    for line, code in blocks(page):
        compiled = compile(code, f"{where}:{line}", "exec")
        first = code.lstrip().splitlines()[0] if code.strip() else ""
        if first.startswith(NOT_RUN):
            assert len(first) > len(NOT_RUN) + 5, f"{where}:{line}: say why it is not run"
            continue
        exec(compiled, namespace)  # noqa: S102 - the documentation's own examples


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples(name: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
