"""A calibration session: the rig's devices, the shutter ledger and the frames of one procedure.

Every procedure of ``calib/`` drives the rig through a :class:`Session`, on the
simulated rig and on a real one alike: the devices come from
:func:`gonio.connect.open_devices` (as an acquisition's do), every frame is
counted in the shutter ledger before its trigger is released (run id
``calib-<uuid>``, one ledger "pose" per frame), and the DNGs land in the
session's folder under ``frames/``.

Targets
-------
A procedure says which target it needs in front of the camera with
:meth:`Session.place` (``"white"``, ``"uniform"``, ``"cap"``, ``"board"`` or
``"sample"``).  On the simulated rig the camera swaps it in itself
(``SimCamera.set_target``); on a real rig the session asks the operator
through its ``ask`` callback (the CLI prints the instruction and waits for
Enter) and the ``spec`` (the simulator's description of the target) is not
used.

Decisions
---------
* Moves wait for the servos to settle; the joint angles a procedure computes
  with are the ones the servos *report* after settling (as an acquisition's).
* Closing parks the arms at zero, turns the torque and the light off and
  closes the devices and the ledger, whatever ended the procedure.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from gonio.capture import ShutterLedger, ledger_path
from gonio.connect import Devices, open_devices
from gonio.devices import CaptureInfo
from gonio.errors import CaptureError, GonioError
from gonio.rig import Rig

__all__ = ["Session", "provenance", "stamp"]

#: How long a settle may take beyond the planned move, seconds (wall clock).
SETTLE_MARGIN_S = 5.0


def stamp() -> str:
    """Now, as the calibration file's ``date`` (UTC, seconds, ``Z``)."""
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def provenance(
    base_source: str, base_captures: tuple[str, ...], mine: str, files: list[Path]
) -> tuple[str, tuple[str, ...]]:
    """``source`` and ``captures`` of a calibration one procedure updated.

    A base measured by another procedure keeps its name and frames beside this
    one's (``"gonio calib geometric + radiometric"``); a base that nobody
    measured (the simulator's truth) is replaced.
    """
    names = tuple(p.name for p in files)
    if not base_source.startswith("gonio calib"):
        return f"gonio calib {mine}", names
    done = base_source.removeprefix("gonio calib ").split(" + ")
    procedures = [*[d for d in done if d != mine], mine]
    return "gonio calib " + " + ".join(procedures), tuple(dict.fromkeys((*base_captures, *names)))


class Session:
    """The devices of a rig, opened for a calibration procedure (see the module docstring).

    Parameters
    ----------
    rig:
        The rig (kinematics and device tables).
    devices:
        Its opened devices.
    folder:
        Where the frames are written (``folder / "frames"``).
    ledger:
        The shutter ledger (default :func:`gonio.capture.ledger_path`).
    ask:
        Called with an instruction for the operator on a real rig (returns when done).
    """

    def __init__(
        self,
        rig: Rig,
        devices: Devices,
        folder: Path,
        *,
        ledger: ShutterLedger | None = None,
        ask: Callable[[str], None] | None = None,
    ) -> None:
        self.rig = rig
        self.devices = devices
        self.folder = Path(folder)
        (self.folder / "frames").mkdir(parents=True, exist_ok=True)
        self.ledger = ledger if ledger is not None else ShutterLedger(ledger_path(None))
        camera = rig.config.camera
        self.serial = camera.serial
        self.ledger.ensure_body(camera.serial, camera.rated_life, camera.shutter)
        self.run_id = f"calib-{uuid.uuid4().hex}"
        self.ask = ask
        self.frames = 0
        self.files: list[Path] = []
        self.joints: dict[str, float] = {}

    @classmethod
    def open(
        cls,
        rig_path: Path,
        scene_path: Path | None,
        folder: Path,
        *,
        ledger: Path | None = None,
        ask: Callable[[str], None] | None = None,
    ) -> Session:
        """Load the rig file, open its devices and the ledger."""
        rig = Rig.from_toml(rig_path)
        folder = Path(folder)
        devices = open_devices(rig, scene_path, folder / "true")
        try:
            return cls(rig, devices, folder, ledger=ShutterLedger(ledger_path(ledger)), ask=ask)
        except BaseException:
            devices.close()
            raise

    @property
    def simulated(self) -> bool:
        return bool(self.devices.simulated)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def place(self, kind: str, instruction: str, **spec: Any) -> None:
        """Have ``kind`` put in front of the camera: by the simulator, or by the operator."""
        camera = self.devices.camera
        if self.simulated and hasattr(camera, "set_target"):
            camera.set_target(kind, **spec)
        elif self.ask is not None:
            self.ask(instruction)
        else:
            raise CaptureError(f"{instruction} (nobody to ask: run interactively)")

    def light(self, on: bool) -> None:
        self.devices.light.set(on)

    def move(self, goals: Mapping[str, float]) -> dict[str, float]:
        """Move to ``goals`` (joint -> radians), wait until settled; the reported joints."""
        bus, rig = self.devices.bus, self.rig
        before = bus.state()
        q0 = rig.as_array({n: st.position for n, st in before.items()})
        full = {n: float(goals.get(n, before[n].position)) for n in rig.joint_names}
        planned = float(rig.move_time(q0, rig.as_array(full)))
        bus.move(full)
        scale = float(getattr(rig.config.servos, "time_scale", 1.0))
        state = bus.wait_settled(timeout_s=planned / scale * 2.0 + SETTLE_MARGIN_S)
        self.joints = {n: float(st.position) for n, st in state.items()}
        return dict(self.joints)

    def capture(self, name: str, exposure_s: float, iso: int = 100) -> CaptureInfo:
        """One frame, counted in the ledger before the trigger; written as ``frames/<name>.dng``."""
        path = self.folder / "frames" / f"{self.frames:04d}-{name}.dng"
        trigger = self.ledger.trigger(self.serial, self.run_id, self.frames, 0)
        self.frames += 1
        info = self.devices.camera.capture(float(exposure_s), int(iso), path, trigger)
        if trigger.actuation_id is None:
            raise CaptureError(
                f"camera {self.serial}: a frame arrived without its trigger being recorded"
            )
        self.ledger.mark_arrived(trigger.actuation_id, info.path)
        self.files.append(info.path)
        return info

    def meter(
        self, name: str, iso: int, level: float, start_s: float, *, demosaic: bool = False
    ) -> float:
        """An exposure that puts the 99.5th percentile at ``level`` of full scale.

        A few metering frames (counted in the ledger like any other): a
        saturated frame divides the exposure by 8, a black one multiplies it
        by 16, otherwise it scales by ``level / peak``; within 25 % it stops.
        The exposure stays within [1e-5, 30] s.
        """
        from gonio.radiometry import decode

        t = start_s
        for _ in range(6):
            info = self.capture(f"{name}-meter", t, iso)
            image = decode(info.path, check=False, demosaic=demosaic)
            peak = float(np.percentile(image.data, 99.5))
            if np.any(image.saturated_channels):
                t = max(t / 8.0, 1e-5)
                continue
            if peak <= 0.0:
                t = min(t * 16.0, 30.0)
                continue
            ratio = level / peak
            t = min(max(t * ratio, 1e-5), 30.0)
            if 0.8 < ratio < 1.25:
                return t
        return t

    def close(self) -> None:
        """Park, torque off, light off, close the devices and the ledger."""
        with contextlib.suppress(GonioError, OSError):
            park = {}
            for joint in self.rig.joints:
                lo, hi = joint.limits
                park[joint.name] = min(max(0.0, lo), hi)
            self.devices.bus.move(park)
            self.devices.bus.wait_settled(timeout_s=60.0)
        with contextlib.suppress(GonioError, OSError):
            self.devices.bus.torque(False)
        with contextlib.suppress(Exception):
            self.devices.close()
        with contextlib.suppress(Exception):
            self.ledger.close()
