"""The one small factory that turns a rig file's device tables into devices.

``gonio`` never imports ``drivers/`` or ``sim/`` (an import contract checks
it); this module loads them by name, at run time, from the ``kind`` of each
device table.  ``[servos] kind = "dynamixel"`` opens the real driver on the
configured port; ``kind = "sim"`` starts the servo emulator on a pty and opens
the *same* real driver on it, so every simulated run exercises the driver.  The
light does the same: ``[light] kind = "serial"`` opens
``drivers.serial_light.SerialLight`` on the configured port, ``kind = "sim"``
starts ``sim.light.LightControllerEmulator`` on a pty and opens the same
driver on it; the simulated camera reads the emulator's true output.

``[camera] kind = "gphoto2"`` opens ``drivers.gphoto2.Gphoto2Camera`` on the
attached body (the ``gonio[camera]`` extra), with servos and light of either
kind: a real camera photographs the real sample, so such a rig has no scene and
no true calibration (``Devices.simulated`` is False).  The simulated camera, on
the other hand, renders from the servo emulator and the light emulator, so it
needs ``[servos] kind = "sim"`` and ``[light] kind = "sim"``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gonio.calibration import Calibration
from gonio.config import RigConfig
from gonio.devices import Camera, JointState, Light, ServoBus
from gonio.errors import ConfigError
from gonio.servo_table import joint_to_pulses

__all__ = [
    "Devices",
    "SimulatedLight",
    "SimulatedServoBus",
    "open_devices",
    "open_light",
    "open_servo_bus",
]


class SimulatedServoBus:
    """The real driver on an emulator's pty; closing it stops the emulator too.

    Attributes
    ----------
    driver:
        The :class:`drivers.dynamixel.DynamixelBus` talking to the emulator.
    emulator:
        The :class:`sim.servo_emulator.ServoBusEmulator` (its true servo
        state is what the simulated camera renders from).
    """

    def __init__(self, driver: Any, emulator: Any) -> None:
        self.driver = driver
        self.emulator = emulator

    def move(self, goals: Mapping[str, float]) -> None:
        self.driver.move(goals)

    def state(self) -> Mapping[str, JointState]:
        return self.driver.state()  # type: ignore[no-any-return]

    def wait_settled(self, timeout_s: float) -> Mapping[str, JointState]:
        return self.driver.wait_settled(timeout_s)  # type: ignore[no-any-return]

    def torque(self, on: bool) -> None:
        self.driver.torque(on)

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            self.emulator.close()

    def __enter__(self) -> SimulatedServoBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_servo_bus(rig: RigConfig) -> ServoBus:
    """Connect to (or, for ``kind = "sim"``, start and connect to) the rig's servos.

    A simulated rig's servos start with every joint at zero (clamped into its
    limits).

    Raises
    ------
    CommError, ConfigError, ServoHardwareError
        From connecting and configuring the servos.
    """
    driver_cls = importlib.import_module("drivers.dynamixel").DynamixelBus
    servos = rig.servos
    if servos.kind == "dynamixel":
        return driver_cls.from_rig(rig)  # type: ignore[no-any-return]
    emulator_cls = importlib.import_module("sim.servo_emulator").ServoBusEmulator
    positions = {}
    for joint in rig.joints:
        rest = min(max(0.0, joint.limits[0]), joint.limits[1])
        pulses = joint_to_pulses(
            rest,
            gear_ratio=joint.gear_ratio,
            direction=joint.direction,
            zero_offset=joint.zero_offset,
        )
        positions[joint.servo_id] = float(pulses)
    faults_mod = importlib.import_module("sim.faults")
    faults = faults_mod.FaultInjector(
        [faults_mod.Fault(**f.model_dump()) for f in servos.faults], servos.seed
    )
    emulator = emulator_cls(
        faults=faults,
        ids=[joint.servo_id for joint in rig.joints],
        model=servos.model,
        time_scale=servos.time_scale,
        baudrate=servos.baudrate,
        positions=positions,
        backlash_pulses=servos.backlash_pulses,
        settle_noise_pulses=servos.settle_noise_pulses,
        settle_s=servos.settle_s,
        seed=servos.seed,
    )
    try:
        driver = driver_cls.from_rig(rig, port=emulator.port)
    except BaseException:
        emulator.close()
        raise
    return SimulatedServoBus(driver, emulator)


class SimulatedLight:
    """The real light driver on an emulator's pty; closing it stops the emulator too.

    Attributes
    ----------
    driver:
        The :class:`drivers.serial_light.SerialLight` talking to the emulator.
    emulator:
        The :class:`sim.light.LightControllerEmulator` (its true output is
        what the simulated camera renders with).
    """

    def __init__(self, driver: Any, emulator: Any) -> None:
        self.driver = driver
        self.emulator = emulator

    def set(self, on: bool, level: float = 1.0) -> None:
        self.driver.set(on, level)

    @property
    def output(self) -> float:
        """The light's true output in [0, 1], read from the emulator."""
        return float(self.emulator.output)

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            self.emulator.close()

    def __enter__(self) -> SimulatedLight:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_light(rig: RigConfig) -> Light:
    """Connect to (or, for ``kind = "sim"``, start and connect to) the rig's light controller.

    Raises
    ------
    CommError
        The port cannot be opened, or the controller does not answer as a gonio
        light controller.
    """
    driver_cls = importlib.import_module("drivers.serial_light").SerialLight
    light = rig.light
    if light.kind == "serial":
        return driver_cls.from_rig(rig)  # type: ignore[no-any-return]
    faults_mod = importlib.import_module("sim.faults")
    faults = faults_mod.FaultInjector(
        [faults_mod.Fault(**f.model_dump()) for f in light.faults], light.seed
    )
    emulator = importlib.import_module("sim.light").LightControllerEmulator(
        faults=faults, time_scale=light.time_scale, seed=light.seed
    )
    try:
        driver = driver_cls.from_rig(rig, port=emulator.port)
    except BaseException:
        emulator.close()
        raise
    return SimulatedLight(driver, emulator)


@dataclass
class Devices:
    """The rig's devices, opened together; :meth:`close` leaves them safe.

    Attributes
    ----------
    bus, camera, light:
        The servo bus, the camera and the light.
    simulated:
        True when they are the simulated rig's.
    scene:
        The simulated scene (``sim.scene.Scene``), or None on real hardware.
    true_calibration:
        For a simulated rig, the scene's true calibration (named so); else None.
    """

    bus: ServoBus
    camera: Camera
    light: Light
    simulated: bool
    scene: Any = None
    true_calibration: Calibration | None = None

    def close(self) -> None:
        """Light off, then close the light, the bus (and its emulators) and the camera."""
        try:
            self.light.set(False)
        finally:
            try:
                close = getattr(self.light, "close", None)
                if close is not None:
                    close()
            finally:
                try:
                    self.bus.close()
                finally:
                    close_camera = getattr(self.camera, "close", None)
                    if close_camera is not None:
                        close_camera()


def open_devices(rig: Any, scene: Path | None = None, workdir: Path | None = None) -> Devices:
    """Open the servo bus, camera and light of a :class:`gonio.rig.Rig`.

    A rig whose devices are of ``kind = "sim"`` starts the servo emulator and
    the light-controller emulator (each behind its real driver) and the
    simulated camera (which photographs ``scene``), so it needs no other process.
    ``workdir`` receives a simulated scene's true calibration references (flat
    and dark frames).

    A rig with ``[camera] kind = "gphoto2"`` opens the tethered camera, then
    the servos and the light (each real or simulated, as the rig file says); it
    takes no scene.

    Raises
    ------
    ConfigError
        A simulated camera without a scene or with a real light or servos, a
        scene given for a real camera, or a missing optional package.
    CommError, CaptureError
        From connecting to the devices.
    """
    config: RigConfig = rig.config
    if config.arms is None:
        raise ConfigError(f"{config.source}: arms: the rig needs an [arms] table")
    if config.camera.kind == "gphoto2":
        if scene is not None:
            raise ConfigError(
                f"--scene {scene}: a scene is what the simulated camera photographs; "
                f"{config.source} has [camera] kind = 'gphoto2', which photographs the real "
                "sample (leave --scene out)"
            )
        return _open_real_camera_rig(config)
    if config.light.kind != "sim":
        raise ConfigError(
            f"{config.source}: light kind {config.light.kind!r}: the simulated camera renders "
            "with the simulated light; use [light] kind = 'sim' (a serial light needs a real "
            "camera)"
        )
    if scene is None:
        raise ConfigError(
            f"{config.source}: the simulated camera needs a scene: pass --scene "
            "(configs/scenes/*.toml)"
        )
    scene_mod = importlib.import_module("sim.scene")
    loaded = scene_mod.load_scene(scene)
    if loaded.camera.serial != config.camera.serial:
        loaded = _with_serial(loaded, config.camera.serial)
    bus = open_servo_bus(config)
    light: Any = None
    try:
        emulator = bus.emulator if isinstance(bus, SimulatedServoBus) else None
        if emulator is None:
            raise ConfigError(
                f"{config.source}: the simulated camera renders from the servo emulator; "
                "it needs [servos] kind = 'sim'"
            )
        light = open_light(config)
        faults_mod = importlib.import_module("sim.faults")
        camera_faults = faults_mod.FaultInjector(
            [faults_mod.Fault(**f.model_dump()) for f in config.camera.faults],  # type: ignore[union-attr]
            loaded.sensor.seed,
        )
        camera = importlib.import_module("sim.camera").SimCamera(
            loaded, rig, emulator, light.emulator, faults=camera_faults
        )
        calibration = scene_mod.true_calibration(
            loaded, config.arms.light.distance, workdir or Path(".")
        )
    except BaseException:
        try:
            if light is not None:
                light.close()
        finally:
            bus.close()
        raise
    return Devices(bus, camera, light, True, loaded, calibration)


def _open_real_camera_rig(config: RigConfig) -> Devices:
    """The tethered camera first (the likeliest to be missing), then the servos and the light."""
    camera = importlib.import_module("drivers.gphoto2").Gphoto2Camera.from_rig(config)
    bus: Any = None
    try:
        bus = open_servo_bus(config)
        light = open_light(config)
    except BaseException:
        try:
            if bus is not None:
                bus.close()
        finally:
            camera.close()
        raise
    return Devices(bus, camera, light, False, None, None)


def _with_serial(scene: Any, serial: str) -> Any:
    """The scene with the rig file's camera serial (the ledger is keyed on the rig's)."""
    import dataclasses

    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, serial=serial))
