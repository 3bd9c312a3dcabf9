"""The device interfaces: values they return, and structural conformance."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path

import pytest

from gonio.devices import Camera, CaptureInfo, JointState, Light, ServoBus


def test_joint_state_is_a_frozen_value_that_knows_when_a_servo_is_healthy():
    ok = JointState(position=0.25, moving=False)
    assert ok.healthy
    assert not JointState(position=0.25, moving=True, hardware_error=0b100).healthy
    with pytest.raises(dataclasses.FrozenInstanceError):
        ok.position = 1.0  # type: ignore[misc]


def test_capture_info_records_what_the_camera_actually_did(tmp_path: Path):
    info = CaptureInfo(
        tmp_path / "f.dng", exposure_s=1 / 125, iso=100, shutter="mechanical", fired=True
    )
    assert info.exposure_s == pytest.approx(0.008)
    assert dataclasses.is_dataclass(info)


class _Bus:
    def move(self, goals: Mapping[str, float]) -> None: ...
    def state(self) -> Mapping[str, JointState]:
        return {}

    def wait_settled(self, timeout_s: float) -> Mapping[str, JointState]:
        return {}

    def torque(self, on: bool) -> None: ...
    def close(self) -> None: ...


class _Camera:
    serial = "X1"
    shutter = "electronic"

    def capture(
        self, exposure_s: float, iso: int, path: Path, on_trigger: Callable[[], None]
    ) -> CaptureInfo:
        on_trigger()
        return CaptureInfo(path, exposure_s, iso, "electronic", True)


class _Light:
    def set(self, on: bool, level: float = 1.0) -> None: ...


def test_any_object_with_the_right_methods_is_a_device():
    assert isinstance(_Bus(), ServoBus)
    assert isinstance(_Camera(), Camera)
    assert isinstance(_Light(), Light)
    assert not isinstance(_Light(), ServoBus)
    assert not isinstance(object(), Camera)
