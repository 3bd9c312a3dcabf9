"""The one small factory that turns a rig file's device tables into devices.

``gonio`` never imports ``drivers/`` or ``sim/`` (an import contract checks
it); this module loads them by name, at run time, from the ``kind`` of each
device table.  ``[servos] kind = "dynamixel"`` opens the real driver on the
configured port; ``kind = "sim"`` starts the servo emulator on a pty and opens
the *same* real driver on it, so every simulated run exercises the driver.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from gonio.config import RigConfig
from gonio.devices import JointState, ServoBus
from gonio.servo_table import joint_to_pulses

__all__ = ["SimulatedServoBus", "open_servo_bus"]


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
    emulator = emulator_cls(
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
