"""Progress of a long job on stderr: a live line on a terminal, sparse whole lines elsewhere.

A :class:`Progress` is the ``progress(done, total)`` callback that
:meth:`labrig.rig.Rig.acquire` and :func:`labrig.loop.run_loop` call after each block:

- on a terminal it keeps one line up to date (rewritten with a carriage return when the whole
  percentage changes) and ends it when the job is done or :meth:`Progress.close` is called;
- on anything else (a file, a pipe, a CI log) it writes whole lines, one each time the job passes
  another ``every_percent`` (10 %) or ``every_s`` (5 s) has gone by since the last line, and
  a last one at 100 %, so a log gets a handful of readable lines instead of one line of carriage
  returns;
- with ``quiet=True`` (``--quiet``) it writes nothing.

Examples
--------
>>> import io
>>> log = io.StringIO()                          # not a terminal: sparse whole lines
>>> progress = Progress("acquire beam:", rate_hz=1000.0, stream=log)
>>> for done in range(0, 2001, 100):
...     progress(done, 2000)
>>> print(log.getvalue(), end="")
acquire beam:   0% (0.00 / 2.00 s)
acquire beam:  10% (0.20 / 2.00 s)
acquire beam:  20% (0.40 / 2.00 s)
acquire beam:  30% (0.60 / 2.00 s)
acquire beam:  40% (0.80 / 2.00 s)
acquire beam:  50% (1.00 / 2.00 s)
acquire beam:  60% (1.20 / 2.00 s)
acquire beam:  70% (1.40 / 2.00 s)
acquire beam:  80% (1.60 / 2.00 s)
acquire beam:  90% (1.80 / 2.00 s)
acquire beam: 100% (2.00 / 2.00 s)
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import IO


class Progress:
    """A ``progress(done, total)`` callback that reports on ``stream`` (default: stderr).

    Parameters
    ----------
    label
        What is progressing, written before the percentage, e.g. ``"acquire beam:"`` or
        ``"beam-modes: acquiring"``.
    rate_hz
        Samples per second: when given, the line shows the seconds done and in all.
    stream
        Where to write (default: ``sys.stderr`` at the time of each call). A stream whose
        ``isatty()`` is true gets the live line, any other the sparse lines.
    quiet
        Write nothing.
    every_percent
        Sparse mode: a line each time the job passes another multiple of this percentage.
    every_s
        Sparse mode: a line at least this often (s of wall time), even between two multiples.
    clock
        The wall clock (s), for tests.

    Examples
    --------
    >>> import io
    >>> class Terminal(io.StringIO):
    ...     def isatty(self):
    ...         return True
    >>> tty = Terminal()
    >>> with Progress("beam-80hz: running", stream=tty) as progress:
    ...     for done in (0, 1, 2, 3, 4):
    ...         progress(done, 4)
    >>> for part in tty.getvalue().split("\\r")[1:]:
    ...     print(repr(part))
    'beam-80hz: running   0%'
    'beam-80hz: running  25%'
    'beam-80hz: running  50%'
    'beam-80hz: running  75%'
    'beam-80hz: running 100%\\n'
    >>> Progress("quiet", quiet=True)(1, 2)        # writes nothing
    """

    def __init__(self, label: str, *, rate_hz: float | None = None, stream: IO[str] | None = None,
                 quiet: bool = False, every_percent: int = 10, every_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not every_percent > 0 or not every_s > 0:
            raise ValueError(f"every_percent and every_s must be positive, got {every_percent} "
                             f"and {every_s}")
        self.label, self.rate_hz, self.quiet = label, rate_hz, quiet
        self.every_percent, self.every_s, self.clock = every_percent, every_s, clock
        self._stream = stream
        self._percent: int | None = None    # the last percentage written
        self._time = 0.0                    # when the last sparse line was written
        self._open = False                  # a live line is on the terminal, not yet ended

    @property
    def stream(self) -> IO[str]:
        """The stream written to."""
        return self._stream if self._stream is not None else sys.stderr

    def text(self, done: int, total: int) -> str:
        """The progress text for ``done`` of ``total`` samples.

        Parameters
        ----------
        done, total
            Samples done and in all (``total`` > 0).

        Returns
        -------
        str
            ``"<label>  42%"``, with ``" (0.84 / 2.00 s)"`` when ``rate_hz`` is known.

        Examples
        --------
        >>> Progress("acquire beam:", rate_hz=5000.0).text(4200, 10000)
        'acquire beam:  42% (0.84 / 2.00 s)'
        """
        percent = 100 * done // total if total > 0 else 100
        text = f"{self.label} {percent:3d}%"
        if self.rate_hz:
            text += f" ({done / self.rate_hz:.2f} / {total / self.rate_hz:.2f} s)"
        return text

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        percent = 100 * done // total if total > 0 else 100
        finished = done >= total
        stream = self.stream
        if _is_terminal(stream):
            if percent != self._percent:
                self._percent = percent
                print(f"\r{self.text(done, total)}", end="", file=stream, flush=True)
                self._open = True
            if finished:
                self.close()
            return
        now = self.clock()
        first = self._percent is None
        if self._percent is not None and percent < self._percent:  # a new job on this callback
            first = True
        passed = (not first and percent // self.every_percent
                  > self._percent // self.every_percent)
        due = not first and now - self._time >= self.every_s and percent != self._percent
        if first or passed or due or (finished and percent != self._percent):
            self._percent, self._time = percent, now
            print(self.text(done, total), file=stream, flush=True)

    def close(self) -> None:
        """End the live line on a terminal (so what is printed next starts on a new line)."""
        if self._open:
            print(file=self.stream, flush=True)
            self._open = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
