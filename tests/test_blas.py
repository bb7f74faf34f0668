"""labrig.blas: one OpenBLAS thread inside, the previous counts outside, on the real libraries."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from labrig import blas
from labrig.blas import blas_thread_counts, one_blas_thread
from labrig.commands import run as run_command


@pytest.fixture
def two_threads() -> Iterator[dict[str, int]]:
    """Every OpenBLAS copy at two threads (the session runs at one), restored afterwards."""
    pools = blas._pools()
    if not pools:
        pytest.skip("this numpy/scipy/slycot use no OpenBLAS: there is no thread count to manage")
    before = blas_thread_counts()
    for pool in pools:
        pool.put(2)
    try:
        yield blas_thread_counts()
    finally:
        for pool in pools:
            pool.put(before[pool.name])


def test_the_wheels_openblas_copies_are_found() -> None:
    # numpy and scipy are installed from wheels here, each with its own OpenBLAS
    names = list(blas_thread_counts())
    assert any("openblas64_" in name for name in names), names
    assert sum("openblas" in name for name in names) >= 2, names


def test_one_thread_inside_restored_outside(two_threads: dict[str, int]) -> None:
    assert set(two_threads.values()) == {2}
    with one_blas_thread():
        assert set(blas_thread_counts().values()) == {1}
        a = np.random.default_rng(0).standard_normal((150, 150))
        np.testing.assert_allclose(scipy.linalg.solve(a, a), np.eye(150), atol=1e-8)
    assert blas_thread_counts() == two_threads


def test_restored_after_an_exception(two_threads: dict[str, int]) -> None:
    with pytest.raises(np.linalg.LinAlgError), one_blas_thread():
        assert set(blas_thread_counts().values()) == {1}
        np.linalg.cholesky(-np.eye(3))
    assert blas_thread_counts() == two_threads


def test_nested_restores_only_when_the_outermost_leaves(two_threads: dict[str, int]) -> None:
    with one_blas_thread():
        with one_blas_thread():
            assert set(blas_thread_counts().values()) == {1}
        assert set(blas_thread_counts().values()) == {1}
    assert blas_thread_counts() == two_threads


def test_two_python_threads(two_threads: dict[str, int]) -> None:
    # A enters, then B; A leaves while B is still inside (the count stays 1); B leaves: restored
    a_inside, b_inside, a_left, b_may_leave = (threading.Event() for _ in range(4))
    seen: dict[str, set[int]] = {}
    errors: list[BaseException] = []

    def thread_a() -> None:
        try:
            with one_blas_thread():
                a_inside.set()
                assert b_inside.wait(10)
                seen["a inside"] = set(blas_thread_counts().values())
        except BaseException as error:  # reported by the main thread
            errors.append(error)
        finally:
            a_inside.set()
            a_left.set()

    def thread_b() -> None:
        try:
            assert a_inside.wait(10)
            with one_blas_thread():
                b_inside.set()
                assert a_left.wait(10)
                seen["b inside after a left"] = set(blas_thread_counts().values())
                assert b_may_leave.wait(10)
        except BaseException as error:
            errors.append(error)
        finally:
            b_inside.set()

    workers = [threading.Thread(target=thread_a), threading.Thread(target=thread_b)]
    for worker in workers:
        worker.start()
    assert a_left.wait(10)
    seen["main while b inside"] = set(blas_thread_counts().values())
    b_may_leave.set()
    for worker in workers:
        worker.join(10)
    assert not errors, errors
    assert seen == {"a inside": {1}, "b inside after a left": {1}, "main while b inside": {1}}
    assert blas_thread_counts() == two_threads


def test_labrig_run_runs_the_script_on_one_blas_thread(
        two_threads: dict[str, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the rig's loop thread shares the cores with the script's BLAS calls: one thread inside
    script = tmp_path / "count_threads.py"
    script.write_text(
        '"""Writes the OpenBLAS thread counts it sees."""\n'
        "import json, sys\n"
        "from labrig.blas import blas_thread_counts\n"
        "def main(argv):\n"
        "    open(argv[0], 'w').write(json.dumps(blas_thread_counts()))\n"
        "    return 3\n", encoding="utf-8")
    monkeypatch.setenv(run_command.ENV_EXPERIMENTS, str(tmp_path))
    seen = tmp_path / "seen.json"
    assert run_command.run_experiment("count-threads", [str(seen)]) == 3
    assert set(json.loads(seen.read_text(encoding="utf-8")).values()) == {1}
    assert blas_thread_counts() == two_threads
