"""Make the calling process as real-time as Linux allows, and say what it got.

In order: ``SCHED_FIFO`` at ``priority`` (:func:`os.sched_setscheduler`; needs root or
``CAP_SYS_NICE``), else the lowest nice value allowed (-10 as root); the CPUs of ``cpus``
(:func:`os.sched_setaffinity`) when given; ``mlockall`` (no page faults in the tick loop); a short
GIL switch interval, so that a helper thread of a driver (CAN supervision) hands the interpreter
back to the tick loop within a fraction of a period. Each step that fails is recorded, never
fatal: the worker still runs, and the run file says how.

Examples
--------
>>> info = describe_scheduling()
>>> sorted(info)[:2]
['affinity', 'nice']
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from typing import Any

DEFAULT_PRIORITY = 50
NICE_FALLBACK = -10
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def describe_scheduling() -> dict[str, Any]:
    """The calling process's policy, priority, nice value and CPUs."""
    policy = os.sched_getscheduler(0)
    names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH",
                                         "SCHED_IDLE") if hasattr(os, n)}
    return {"policy": names.get(policy, str(policy)),
            "priority": os.sched_getparam(0).sched_priority,
            "nice": os.getpriority(os.PRIO_PROCESS, 0),
            "affinity": sorted(os.sched_getaffinity(0))}


def make_realtime(priority: int = DEFAULT_PRIORITY, cpus: list[int] | None = None,
                  lock_memory: bool = True, switch_interval_s: float = 5e-5) -> dict[str, Any]:
    """Raise the calling process's scheduling as far as allowed; returns what it got.

    Parameters
    ----------
    priority : int
        ``SCHED_FIFO`` priority (1..99); 0 skips ``SCHED_FIFO``.
    cpus : list of int, optional
        CPUs to run on (default: leave the affinity alone).
    lock_memory : bool
        Lock the process's memory (``mlockall``).
    switch_interval_s : float
        The interpreter's GIL switch interval (s).

    Returns
    -------
    dict
        ``policy``, ``priority``, ``nice``, ``affinity``, ``memory_locked``, ``notes`` (why a
        step did not take).

    Examples
    --------
    ``make_realtime()`` in the worker -> ``{"policy": "SCHED_FIFO", "priority": 50, ...}``.
    """
    notes: list[str] = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO refused ({exc}); nice {NICE_FALLBACK} instead")
    if os.sched_getscheduler(0) != getattr(os, "SCHED_FIFO", -1):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, NICE_FALLBACK)
        except OSError as exc:
            notes.append(f"nice {NICE_FALLBACK} refused ({exc})")
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except OSError as exc:
            notes.append(f"affinity {cpus} refused ({exc})")
    locked = False
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            locked = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0
            if not locked:
                notes.append(f"mlockall refused (errno {ctypes.get_errno()})")
        except OSError as exc:
            notes.append(f"mlockall unavailable ({exc})")
    sys.setswitchinterval(switch_interval_s)
    info = describe_scheduling()
    info.update(memory_locked=locked, switch_interval_s=switch_interval_s, notes="; ".join(notes))
    return info


def set_parent_death_signal(signum: int) -> bool:
    """Ask Linux to send ``signum`` to this process when its parent dies (``prctl``
    ``PR_SET_PDEATHSIG``); returns whether it took."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(1, int(signum), 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return False
