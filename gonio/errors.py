"""The gonio exception family.

Every error a user can cause or meet (a bad config, a servo that does not answer,
a RAW file that will not decode, a run over budget) is a :class:`GonioError`.
The CLI turns one into a single line on stderr naming the file, key or device
involved and what would be accepted, and exits with code 2; any other exception
is a bug and keeps its traceback.

Decisions
---------
* One subclass per area, as DESIGN.md lists them. ``ModelError`` (bad BRDF
  model names, options or parameters) is also a ``ValueError`` so that numerical
  code calling the models can treat it as the bad argument it is.
* ``Unreachable`` carries a machine-readable ``.reason`` from a closed set, so
  the planner can count why poses were dropped without parsing messages.
"""

from __future__ import annotations

__all__ = [
    "UNREACHABLE_REASONS",
    "BudgetError",
    "CaptureError",
    "CommError",
    "ConfigError",
    "DataError",
    "GonioError",
    "ModelError",
    "ServoHardwareError",
    "Unreachable",
]


class GonioError(Exception):
    """Base of every error gonio reports to a user."""


class ConfigError(GonioError):
    """A config file (rig, scene, plan, calibration) or a CLI option is invalid."""


class ModelError(GonioError, ValueError):
    """An unknown BRDF model, option or parameter, or a parameter out of bounds."""


class CommError(GonioError):
    """A device did not answer, or answered with a corrupt or unexpected packet."""


class ServoHardwareError(GonioError):
    """A servo reports a hardware error (overload, overheating, voltage, ...)."""


class CaptureError(GonioError):
    """A camera failed to capture or deliver an image."""


class BudgetError(GonioError):
    """A run would spend more shutter actuations than the budget allows."""


class DataError(GonioError):
    """Stored or imported data (samples CSV, RAW file, run store) is malformed."""


UNREACHABLE_REASONS = (
    "below-horizon",
    "joint-limit",
    "camera-blocks-light",
    "light-hides-camera",
    "arms-collide",
)


class Unreachable(GonioError):
    """A pair of directions the rig cannot realise.

    Parameters
    ----------
    reason:
        One of :data:`UNREACHABLE_REASONS`.
    message:
        Human-readable detail; defaults to the reason.
    """

    def __init__(self, reason: str, message: str | None = None) -> None:
        if reason not in UNREACHABLE_REASONS:
            raise ValueError(
                f"unknown Unreachable reason {reason!r}; accepted: {', '.join(UNREACHABLE_REASONS)}"
            )
        self.reason = reason
        super().__init__(message or reason)
