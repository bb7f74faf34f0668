"""Strict lateness checking for hardware-timed single point: DAQmx Wait For Next Sample Clock.

NI-DAQmx offers three ways to notice a single-point loop falling behind its clock (NI tutorial 3215,
"NI-DAQmx Hardware-Timed Single Point Lateness Checking"): strict checking with Wait For Next Sample
Clock, FIFO-overflow checking with the real-time Report Missed Samples attribute, or none. nidaqmx
1.7 wraps neither ``DAQmxWaitForNextSampleClock`` nor the real-time attributes, so this module calls
the C function itself, through the very library nidaqmx loaded, and reports DAQmx's status through
nidaqmx's own error checking. An interpreter that has the method (a later nidaqmx) is used as is.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

from drivers.base import DriverError


def supported(interpreter: Any) -> bool:
    """Whether :func:`wait_for_next_sample_clock` can run through ``interpreter``.

    Example: ``supported(task._interpreter)`` is True for nidaqmx's library interpreter.
    """
    if callable(getattr(interpreter, "wait_for_next_sample_clock", None)):
        return True
    from nidaqmx._library_interpreter import LibraryInterpreter

    return isinstance(interpreter, LibraryInterpreter)


def waiter(task: Any, timeout_s: float) -> Callable[[], bool]:
    """A function that waits for the next sample clock tick of the hardware-timed single-point
    ``task`` (a ``nidaqmx.Task``) and returns DAQmx's ``isLate``: whether the loop had already
    missed a tick. Everything but the call itself is looked up once, here.

    DAQmx also reports a missed tick as error -209802/-209803 unless late errors are converted to
    warnings; nidaqmx raises those as ``DaqError``. Example::

        wait = waiter(ai_task, timeout_s=1.0)
        late = wait()
    """
    interpreter = task._interpreter
    handle = task._handle
    method = getattr(interpreter, "wait_for_next_sample_clock", None)
    if callable(method):
        return lambda: bool(method(handle, timeout_s))
    if not supported(interpreter):
        raise DriverError(
            "hardware-timed single point needs DAQmx Wait For Next Sample Clock, which this "
            f"nidaqmx interpreter ({type(interpreter).__name__}) does not offer"
        )
    return _library_waiter(interpreter, handle, timeout_s)


def wait_for_next_sample_clock(task: Any, timeout_s: float) -> bool:
    """Wait once for the next tick of ``task``; see :func:`waiter`.

    Example: ``late = wait_for_next_sample_clock(ai_task, 1.0)``.
    """
    return waiter(task, timeout_s)()


def _library_waiter(interpreter: Any, handle: Any, timeout_s: float) -> Callable[[], bool]:
    # int32 DAQmxWaitForNextSampleClock(TaskHandle taskHandle, float64 timeout, bool32 *isLate)
    from nidaqmx._lib import c_bool32, lib_importer

    c_func = lib_importer.windll.DAQmxWaitForNextSampleClock
    if c_func.argtypes is None:
        with c_func.arg_lock:
            if c_func.argtypes is None:
                c_func.argtypes = [lib_importer.task_handle, ctypes.c_double,
                                   ctypes.POINTER(c_bool32)]
    is_late = c_bool32()
    is_late_ref = ctypes.byref(is_late)
    check = interpreter.check_for_error

    def wait() -> bool:
        check(c_func(handle, timeout_s, is_late_ref))
        return bool(is_late.value)

    return wait
