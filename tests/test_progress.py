"""Progress of ``labrig acquire``: a live line on a terminal (a real pseudo-terminal here), whole
lines every 10 % or 5 s into a pipe, nothing with ``--quiet``."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys

import pytest

from labrig.progress import Progress

ACQUIRE = [sys.executable, "-m", "labrig", "acquire", "beam", "--duration", "2", "--live", "off"]


def _acquire(tmp_path, *extra: str, stderr=subprocess.PIPE) -> subprocess.CompletedProcess:
    return subprocess.run([*ACQUIRE, "--out", str(tmp_path / "runs"), *extra], stderr=stderr,
                          stdout=subprocess.PIPE, timeout=240, check=True)


def test_a_pipe_gets_whole_lines_at_each_tenth(tmp_path) -> None:
    err = _acquire(tmp_path).stderr.decode()
    assert "\r" not in err
    lines = [line for line in err.splitlines() if line.startswith("acquire beam:")]
    percents = [int(line.split()[2].rstrip("%")) for line in lines]
    assert percents[0] < 10 and percents[-1] == 100 and lines[-1].endswith("(2.00 / 2.00 s)")
    assert sorted({p // 10 for p in percents}) == list(range(11))  # one line per tenth at least
    assert len(lines) <= 11 + 2  # and not many more (a 5 s line may fall between two tenths)


def test_quiet_writes_no_progress(tmp_path) -> None:
    assert "acquire beam" not in _acquire(tmp_path, "--quiet").stderr.decode()


def test_a_terminal_gets_one_live_line(tmp_path) -> None:
    leader, follower = pty.openpty()
    proc = subprocess.Popen([*ACQUIRE, "--out", str(tmp_path / "runs")], stderr=follower,
                            stdout=subprocess.DEVNULL)
    os.close(follower)  # the child holds the terminal now; read until it closes it
    chunks = []
    try:
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # EIO: every holder of the terminal's other end has closed it
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(leader)
        assert proc.wait(timeout=240) == 0
    shown = b"".join(chunks).decode().replace("\r\n", "\n")  # the terminal's newline mapping
    updates = shown.split("\r")
    assert len(updates) > 11  # rewritten in place at each percent, not one line each
    assert updates[-1].startswith("acquire beam: 100% (2.00 / 2.00 s)\n")
    assert shown.count("\n") == 1  # the line is ended once, when the acquisition is done


def test_every_five_seconds_a_line_between_tenths() -> None:
    now = [0.0]
    log = io.StringIO()
    progress = Progress("slow job", stream=log, clock=lambda: now[0])
    for done in range(0, 101):
        now[0] = done * 1.0  # 1 % per second: a tenth takes 10 s
        progress(done, 100)
    percents = [int(line.split()[-1].rstrip("%")) for line in log.getvalue().splitlines()]
    assert percents == list(range(0, 101, 5))


def test_nonpositive_intervals_are_refused() -> None:
    with pytest.raises(ValueError, match="every_percent and every_s must be positive"):
        Progress("x", every_s=0)
