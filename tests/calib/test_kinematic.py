"""The kinematic calibration on a simulated rig whose zero offsets are wrong by a few degrees."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from support.calib_rig import SCENES, open_session

from calib import kinematic, plots
from calib.session import Session
from gonio.errors import CaptureError, ConfigError
from sim.scene import load_scene

ERRORS = {"camera_pitch": 2.0, "camera_yaw": -3.0}


def scene_with_offset_errors(folder: Path, errors: str) -> Path:
    text = (SCENES / "gold.toml").read_text()
    text = text.replace("[sensor]", f"[errors]\nzero_offset_deg = {errors}\n\n[sensor]")
    path = folder / "gold-offsets.toml"
    path.write_text(text)
    return path


def test_zero_offsets_of_a_few_degrees_are_found_within_five_hundredths(tmp_path: Path) -> None:
    scene = scene_with_offset_errors(tmp_path, "{ camera_pitch = 2.0, camera_yaw = -3.0 }")
    with open_session(tmp_path, scene) as s:
        truth = s.devices.true_calibration
        assert truth is not None
        result = kinematic.calibrate(s, truth)
    for name, error in ERRORS.items():
        found = result.offsets_deg[name]
        assert found is not None
        assert found == pytest.approx(error, abs=0.05), name
        assert result.zero_offset_deg[name] == pytest.approx(-error, abs=0.05)
    assert result.offsets_deg["light_pitch"] is None  # the board cannot see the light arm
    assert result.residual_rms_deg < 0.05
    assert result.passes
    # each view's residual, and its figure: one bar per view for rotation and for position
    per_view = np.array(result.view_residuals)
    assert per_view.shape == (result.views, 2)
    assert len(result.view_joints) == result.views
    assert np.sqrt(np.mean(per_view[:, 0] ** 2)) == pytest.approx(result.residual_rms_deg)
    assert np.sqrt(np.mean(per_view[:, 1] ** 2)) == pytest.approx(result.residual_rms_mm)
    fig = plots.kinematic_png(result, tmp_path / "kinematic.png")
    image = cv2.imread(str(tmp_path / "kinematic.png"))
    assert image is not None
    assert image.shape == (560, 1300, 3)
    rotation, position = fig.axes
    assert [b.get_height() for b in rotation.patches] == pytest.approx(per_view[:, 0])
    assert [b.get_height() for b in position.patches] == pytest.approx(per_view[:, 1])


def test_a_rig_with_right_zeros_finds_no_offset(session: Session) -> None:
    truth = session.devices.true_calibration
    assert truth is not None
    result = kinematic.calibrate(session, truth, views=kinematic.VIEWS[:5])
    assert abs(result.offsets_deg["camera_pitch"] or 0.0) < 0.05
    assert abs(result.offsets_deg["camera_yaw"] or 0.0) < 0.05
    assert np.degrees(np.abs(result.mount_rvec)).max() < 0.01


def test_the_mount_takes_out_what_a_principal_point_off_does_to_the_rays(
    session: Session,
) -> None:
    """Intrinsics whose principal point is 4 photosites right and 3 up of the truth tilt every
    ray by 4/f about the camera's y axis and 3/f about its x: the mount found is that tilt,
    and the joints' offsets stay zero."""
    truth = session.devices.true_calibration
    assert truth is not None
    k = truth.intrinsics
    shifted = truth.with_(intrinsics=replace(k, cx=k.cx + 4.0, cy=k.cy - 3.0))
    result = kinematic.calibrate(session, shifted, views=kinematic.VIEWS[:5])
    mount_deg = np.degrees(result.mount_rvec)
    assert mount_deg[0] == pytest.approx(np.degrees(3.0 / k.fy), abs=0.01)
    assert mount_deg[1] == pytest.approx(np.degrees(4.0 / k.fx), abs=0.01)
    assert abs(mount_deg[2]) < 0.01
    assert abs(result.offsets_deg["camera_pitch"] or 0.0) < 0.05
    assert abs(result.offsets_deg["camera_yaw"] or 0.0) < 0.05
    assert result.calibration.camera_mount == result.mount_rvec


def test_too_few_views_of_the_board_is_a_clear_error(session: Session) -> None:
    truth = session.devices.true_calibration
    assert truth is not None
    with pytest.raises(CaptureError, match=r"found in only 3 of 3 views \(at least 4"):
        kinematic.calibrate(session, truth, views=kinematic.VIEWS[:3])


def test_an_offset_error_on_an_unknown_joint_is_refused(tmp_path: Path) -> None:
    scene = scene_with_offset_errors(tmp_path, "{ elbow = 1.0 }")
    assert load_scene(scene).zero_offset_errors  # the scene reads it; the rig refuses it
    with pytest.raises(ConfigError, match=r"errors.zero_offset_deg: unknown joints \['elbow'\]"):
        open_session(tmp_path, scene)
