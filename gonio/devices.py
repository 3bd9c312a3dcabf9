"""The device interfaces the run loop talks to, and the values they return.

``drivers/`` (real hardware) and ``sim/`` (the simulated rig) implement these
Protocols; ``gonio`` itself never imports either (the CLI picks one by the rig
file's ``kind``). All quantities are SI: radians, seconds.

Decisions
---------
* Structural typing (``typing.Protocol``), so a driver needs no gonio base class
  and a test double is checked by shape with ``isinstance`` where useful.
* ``JointState.hardware_error`` keeps the servo's raw Hardware Error Status bits;
  the servo-bus issue names them. ``0`` means healthy.
* ``Camera.capture`` takes ``on_trigger``, called just before the shutter is
  released, so the shutter ledger counts an actuation even when no file arrives.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

__all__ = ["Camera", "CaptureInfo", "JointState", "Light", "ServoBus", "ShutterKind"]

ShutterKind = Literal["mechanical", "electronic"]


@dataclass(frozen=True)
class JointState:
    """One joint as its servo reports it.

    Attributes
    ----------
    position:
        Joint angle in radians (after gear ratio, direction and zero offset).
    moving:
        True while the servo is still travelling to its goal.
    hardware_error:
        The servo's Hardware Error Status bits; 0 when healthy.
    """

    position: float
    moving: bool
    hardware_error: int = 0

    @property
    def healthy(self) -> bool:
        return self.hardware_error == 0


@dataclass(frozen=True)
class CaptureInfo:
    """What a camera actually did for one capture.

    Attributes
    ----------
    path:
        Where the RAW file was written.
    exposure_s:
        Exposure time actually used, in seconds (the nearest the body offers).
    iso:
        ISO actually used.
    shutter:
        ``"mechanical"`` or ``"electronic"``.
    fired:
        True when the shutter was released (and so counts in the ledger).
    """

    path: Path
    exposure_s: float
    iso: int
    shutter: ShutterKind
    fired: bool


@runtime_checkable
class ServoBus(Protocol):
    """The servos that move the rig's joints."""

    def move(self, goals: Mapping[str, float]) -> None:
        """Start moving each named joint to its goal angle in radians."""
        ...

    def state(self) -> Mapping[str, JointState]:
        """Read every joint's present position, moving flag and error bits."""
        ...

    def wait_settled(self, timeout_s: float) -> Mapping[str, JointState]:
        """Block until no joint is moving (or raise after ``timeout_s`` seconds)."""
        ...

    def torque(self, on: bool) -> None:
        """Enable or disable torque on every joint."""
        ...

    def close(self) -> None:
        """Release the port."""
        ...


@runtime_checkable
class Camera(Protocol):
    """A camera body that writes RAW files."""

    serial: str
    shutter: ShutterKind

    def capture(
        self, exposure_s: float, iso: int, path: Path, on_trigger: Callable[[], None]
    ) -> CaptureInfo:
        """Expose one frame to ``path``; call ``on_trigger`` just before release."""
        ...


@runtime_checkable
class Light(Protocol):
    """The light source on the light arm."""

    def set(self, on: bool, level: float = 1.0) -> None:
        """Switch the light; ``level`` is the relative output in [0, 1]."""
        ...
