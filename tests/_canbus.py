"""Helpers shared by the CAN amplifier tests: frame ids, supervision settings, polling, and a
process that owns an amplifier (a stand-in for the real-time worker)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: Arbitration ids of the command and acknowledgement frames (drivers/canamp/amplifier.dbc).
CMD, ACK = 0x101, 0x181
#: The message names of one command/acknowledgement exchange.
EXCHANGE = ("AmpCommand", "AmpAck")
#: Supervision times for tests that are not about them: wide enough for a loaded CI machine.
RELAXED = {"status_timeout_s": 0.5, "heartbeat_timeout_s": 1.0, "node_watchdog_s": 1.0,
           "ack_timeout_s": 0.2}


def wait_until(predicate: Callable[[], bool], timeout_s: float = 1.0) -> bool:
    """Poll ``predicate`` every 2 ms until it holds or ``timeout_s`` passes; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return bool(predicate())


# -- processes ---------------------------------------------------------------------------------

TESTS = Path(__file__).resolve().parent


def process_gone(pid: int) -> bool:
    """The process ``pid`` has exited (no such process, or a zombie no one has reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True
    return state in ("Z", "X")


def process_state(pid: int) -> str:
    """The one-letter state of ``pid`` from ``/proc`` (``R``, ``S``, ``T`` stopped, ``Z``)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def start_owner(settings: dict, channels: list[str], **popen: Any) -> tuple[subprocess.Popen,
                                                                             dict]:
    """Start a process that opens the CAN amplifier from ``settings`` (as the real-time worker
    does), enables it and reports on stdout as JSON lines; returns the process and its first
    report (``{"pid", "node_pid"}``). See :func:`owner_main`."""
    code = (f"import sys; sys.path.insert(0, {str(TESTS)!r}); import _canbus; "
            f"_canbus.owner_main({json.dumps(settings)!r}, {json.dumps(channels)!r})")
    process = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                               stdout=subprocess.PIPE, text=True, **popen)
    line = process.stdout.readline()
    if not line:
        process.wait(timeout=10)
        raise RuntimeError(f"the amplifier owner exited with {process.returncode} at start")
    return process, json.loads(line)


def owner_main(settings_json: str, channels_json: str) -> None:
    """The amplifier owner: open, enable, then report each fault event (``{"fault": ...}``)
    until SIGINT or SIGTERM, then close and report ``{"closed": true}``."""
    import signal

    from drivers.canamp import open_amplifier

    def report(**fields: Any) -> None:
        print(json.dumps(fields), flush=True)

    signal.signal(signal.SIGTERM, signal.default_int_handler)
    amp = open_amplifier(json.loads(settings_json), channels=json.loads(channels_json),
                         on_fault=lambda ev: report(fault=ev.message,
                                                    acknowledged=ev.disable_acknowledged))
    amp.enable()
    try:
        report(pid=os.getpid(), node_pid=amp.sim_node.pid)
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    amp.close()
    report(closed=True, faulted=amp.faulted is not None)
