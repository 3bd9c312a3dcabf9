"""The SDK's own port handler, with a reply allowance fit for a loaded CI machine.

The SDK allows 34 ms for a reply beyond its bytes' time; a 2-core machine
running the suite can occasionally take longer to schedule the emulator's
thread, which would turn a correct reply into a spurious timeout.  Only the
allowance changes; every byte still goes through the SDK.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import dynamixel_sdk as sdk

ALLOWANCE_MS = 250.0


class PatientPort(sdk.PortHandler):  # type: ignore[misc]
    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + ALLOWANCE_MS


def open_port(path: str, baudrate: int = 57600) -> PatientPort:
    port = PatientPort(path)
    assert port.openPort()
    assert port.setBaudRate(baudrate)
    return port


def wait_until(condition: Callable[[], bool], what: str, limit_s: float = 30.0) -> None:
    """Poll ``condition`` until true; fail (never hang) after ``limit_s`` wall-clock seconds."""
    deadline = time.monotonic() + limit_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting: {what}")
        time.sleep(0.001)
