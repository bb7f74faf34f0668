"""A single-producer, single-consumer ring of sample rows in shared memory.

The real-time worker writes each tick's row (sensors, commands, lateness, clamp mask) straight into
the ring's next slot and, once per block, publishes how many rows are complete; the host copies the
published rows out and publishes how many it has read. The two counters are 64-bit integers in a
header in front of the rows; each side writes only its own, so no lock is needed (x86-64 and
AArch64 store aligned 64-bit words atomically, and the writer publishes a block only after its rows
are written). Built on :class:`multiprocessing.shared_memory.SharedMemory`.

Examples
--------
>>> ring = SampleRing.create(capacity=8, width=3)
>>> ring.rows[0] = [1.0, 2.0, 3.0]; ring.publish(1)
>>> out = np.empty((4, 3)); ring.copy_out(0, 1, out), out[0].tolist()
(1, [1.0, 2.0, 3.0])
>>> ring.close(); ring.unlink()
"""

from __future__ import annotations

from multiprocessing import resource_tracker, shared_memory

import numpy as np

HEADER_WORDS = 8
#: Header words: rows published, rows read, the run's state, its end's reason, when the outputs
#: were zeroed (``time.monotonic_ns``, one clock for every process), amplifier channels still
#: enabled after that (-1: unknown), the largest output left (uV; -1: unknown).
WRITTEN, READ, STATE, REASON, SAFE_NS, ENABLED_AFTER, OUTPUT_UV_AFTER = range(7)
#: Values of the STATE word.
IDLE, RUNNING, SAFE, SAFE_STOP_FAILED = 0, 1, 2, 3
#: Values of the REASON word.
REASONS = {0: "", 1: "completed", 2: "tripped", 3: "stopped by the host", 4: "error",
           5: "SIGTERM", 6: "host gone"}


class SampleRing:
    """Rows ``(capacity, width)`` of float64 in shared memory, with a written / read header.

    Use :meth:`create` on the host (it owns and unlinks the memory) and :meth:`attach` in the
    worker (by :attr:`name`).
    """

    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, width: int,
                 owner: bool) -> None:
        self.shm = shm
        self.capacity = int(capacity)
        self.width = int(width)
        self.owner = owner
        self.header = np.ndarray((HEADER_WORDS,), dtype=np.int64, buffer=shm.buf)
        self.rows = np.ndarray((self.capacity, self.width), dtype=np.float64, buffer=shm.buf,
                               offset=HEADER_WORDS * 8)

    @classmethod
    def create(cls, capacity: int, width: int) -> SampleRing:
        """A new ring (zeroed counters) of ``capacity`` rows of ``width`` values."""
        if capacity <= 0 or width <= 0:
            raise ValueError(f"capacity and width must be positive, got {capacity}, {width}")
        size = HEADER_WORDS * 8 + capacity * width * 8
        shm = shared_memory.SharedMemory(create=True, size=size)
        ring = cls(shm, capacity, width, True)
        ring.header[:] = 0
        return ring

    @classmethod
    def attach(cls, name: str, capacity: int, width: int) -> SampleRing:
        """The ring called ``name`` made by another process. The creator unlinks it, so this
        process does not register it with ``multiprocessing``'s resource tracker (which would
        also start a tracker process: from the worker, one inheriting its SCHED_FIFO)."""
        register = resource_tracker.register
        resource_tracker.register = _no_register
        try:
            shm = shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = register
        return cls(shm, capacity, width, False)

    @property
    def name(self) -> str:
        """The shared memory's name (for :meth:`attach`)."""
        return self.shm.name

    # -- the writer (worker) -------------------------------------------------------------------
    def publish(self, written: int) -> None:
        """Declare rows ``0 .. written - 1`` (counted since the start, not modulo) complete."""
        self.header[WRITTEN] = written

    @property
    def read_count(self) -> int:
        """Rows the reader has copied out so far."""
        return int(self.header[READ])

    # -- the reader (host) ---------------------------------------------------------------------
    @property
    def written(self) -> int:
        """Rows published so far."""
        return int(self.header[WRITTEN])

    def copy_out(self, first: int, stop: int, out: np.ndarray) -> int:
        """Copy rows ``first .. stop - 1`` into ``out`` (rows from 0) and mark them read;
        returns the number copied."""
        n = stop - first
        if n <= 0:
            return 0
        if n > self.capacity:
            raise ValueError(f"{n} rows asked, the ring holds {self.capacity}")
        a = first % self.capacity
        b = a + n
        if b <= self.capacity:
            out[:n] = self.rows[a:b]
        else:
            head = self.capacity - a
            out[:head] = self.rows[a:]
            out[head:n] = self.rows[:n - head]
        self.header[READ] = stop
        return n

    def close(self) -> None:
        """Release this process's view (the numpy views first)."""
        self.rows = None  # type: ignore[assignment]
        self.header = None  # type: ignore[assignment]
        try:
            self.shm.close()
        except BufferError:
            pass

    def unlink(self) -> None:
        """Remove the shared memory (the creator, once both sides are done)."""
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


def _no_register(name: str, rtype: str) -> None:
    """Stands in for ``resource_tracker.register`` while a ring is attached."""
