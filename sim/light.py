"""The simulated light: an in-process :class:`gonio.devices.Light`.

The simulated camera reads its state when it renders, so a frame taken with
the light off is dark, and one taken at half level is half as bright.  (A
later issue may put an emulated serial controller in front of it, as the
servo emulator stands in front of the servos.)
"""

from __future__ import annotations

import math
import threading

__all__ = ["SimLight"]


class SimLight:
    """A light that is on or off, at a level in [0, 1]."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._on = False
        self._level = 1.0
        #: How many times it was switched (for tests and the run log).
        self.switches = 0

    def set(self, on: bool, level: float = 1.0) -> None:
        """Switch the light; ``level`` is its output relative to full, in [0, 1]."""
        if not (math.isfinite(level) and 0.0 <= level <= 1.0):
            raise ValueError(f"light level must be in [0, 1], got {level}")
        with self._lock:
            if bool(on) != self._on:
                self.switches += 1
            self._on = bool(on)
            self._level = float(level)

    @property
    def output(self) -> float:
        """The output the camera sees now: 0 when off, else the level."""
        with self._lock:
            return self._level if self._on else 0.0
