"""Helpers shared by the CAN amplifier tests: frame ids, supervision settings, polling."""

from __future__ import annotations

import time
from collections.abc import Callable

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
