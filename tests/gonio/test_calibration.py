"""The Calibration value and its TOML file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from gonio.calibration import (
    Calibration,
    Intrinsics,
    LightReference,
    SamplePose,
    SensorModel,
    load_calibration,
    rotation_matrix,
    save_calibration,
)
from gonio.errors import ConfigError


def example(tmp_path: Path) -> Calibration:
    return Calibration(
        intrinsics=Intrinsics(
            640, 480, 1200.5, 1201.25, 319.5, 240.25, (-0.1, 0.01, 1e-4, -2e-4, 0.0)
        ),
        light=LightReference((0.8, 1.0, 0.7), 0.5),
        sensor=SensorModel(100, 12500.0, 2.5),
        camera_to_xyz=((0.4, 0.35, 0.18), (0.21, 0.72, 0.07), (0.02, 0.12, 0.95)),
        sample_pose=SamplePose((0.1, -0.2, 0.3), (0.0, 0.01, 0.6), {"camera_pitch": 30.0}),
        dark=tmp_path / "dark.npy",
        flat=tmp_path / "sub" / "flat.npy",
        hot_pixels=tmp_path / "hot-pixels.npy",
        camera_mount=(1e-4, -5e-4, 2e-5),
        date="2026-12-12",
        source="true (simulator)",
        captures=("white-000.dng", "white-001.dng"),
    )


def test_a_calibration_survives_its_file_exactly(tmp_path: Path) -> None:
    original = example(tmp_path)
    path = save_calibration(original, tmp_path / "calib.toml")
    assert load_calibration(path) == original


def test_irradiance_falls_with_distance_squared_and_cosine() -> None:
    light = LightReference((2.0, 1.0), 0.5)
    e = light.irradiance(np.array([0.5, 1.0, 1.0]), np.array([1.0, 1.0, 0.5]))
    assert e.tolist() == [[2.0, 1.0], [0.5, 0.25], [0.25, 0.125]]
    assert light.irradiance(np.array([1.0]), np.array([-0.2])).tolist() == [[0.0, 0.0]]


def test_noise_variance_is_shot_plus_read_and_scales_with_iso() -> None:
    sensor = SensorModel(100, 10000.0, 4.0)
    # ISO 100: 10000 e- per full scale; ISO 400: 2500
    assert sensor.variance(np.array([0.5]), 100).item() == pytest.approx(0.5 / 1e4 + (4 / 1e4) ** 2)
    assert sensor.variance(np.array([0.5]), 400).item() == pytest.approx(
        0.5 / 2500 + (4 / 2500) ** 2
    )
    assert sensor.variance(np.array([-0.1]), 100).item() == pytest.approx((4 / 1e4) ** 2)


def test_a_bad_calibration_file_is_one_line_naming_the_key(tmp_path: Path) -> None:
    path = save_calibration(example(tmp_path), tmp_path / "calib.toml")
    text = path.read_text().replace("d_ref_m = 0.5", "d_ref_m = -1.0")
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_calibration(path)
    assert str(err.value).startswith(f"{path}: light.d_ref_m:")
    assert "\n" not in str(err.value)
    path.write_text(
        text.replace("d_ref_m = -1.0", "d_ref_m = 0.5").replace("e_ref = [0.8", "e_ref = [0.0")
    )
    with pytest.raises(ConfigError, match=r"light\.e_ref: expected numbers > 0"):
        load_calibration(path)


def test_the_camera_mount_turns_the_kinematic_axes_by_its_rotation(tmp_path: Path) -> None:
    """A mount of angle a about the camera's y axis turns its optical axis (z) towards its x."""
    a = 1e-3
    axes = example(tmp_path).with_(camera_mount=(0.0, a, 0.0)).camera_axes(np.eye(3))
    assert axes[:, 2] == pytest.approx([np.sin(a), 0.0, np.cos(a)], abs=1e-15)
    assert axes.T @ axes == pytest.approx(np.eye(3), abs=1e-15)
    assert example(tmp_path).with_(camera_mount=(0.0, 0.0, 0.0)).camera_axes(
        np.eye(3)
    ) == pytest.approx(np.eye(3), abs=0.0)


def test_rotation_matrix_is_rodrigues_for_large_and_tiny_angles() -> None:
    for rvec in ((0.3, -0.2, 0.1), (2.5, 0.1, -1.0), (1e-9, -3e-9, 2e-9), (0.0, 0.0, 0.0)):
        expected, _ = cv2.Rodrigues(np.array(rvec, dtype=np.float64))
        assert rotation_matrix(rvec) == pytest.approx(expected, abs=1e-15)
