"""The geometric calibration (ChArUco) on the simulated rig, where the truth is known."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from support.calib_rig import SCENES, open_session

from calib import geometric, plots
from calib.session import Session
from gonio.calibration import Calibration, Intrinsics, load_calibration, save_calibration
from gonio.errors import CaptureError

#: A board that fills a wide lens's view (10 x 10 squares of 16 mm).
BIG_BOARD = geometric.Board(
    squares=10, square_m=0.016, marker_m=0.012, margin_m=0.006, pixels_per_square=60
)


def wide_scene(folder: Path) -> Path:
    """The gold scene through an 8 mm lens with an off-centre principal point and distortion."""
    text = (SCENES / "gold.toml").read_text()
    text = text.replace(
        "focal_length_mm = 20.0", "focal_length_mm = 8.0\nprincipal_point = [328.0, 232.0]"
    ).replace(
        "distortion = [-0.05, 0.01, 0.0, 0.0, 0.0]", "distortion = [-0.12, 0.03, 0.0, 0.0, 0.0]"
    )
    assert "principal_point" in text
    assert "-0.12" in text
    path = folder / "wide.toml"
    path.write_text(text)
    return path


@dataclass(frozen=True)
class Measured:
    result: geometric.GeometricResult
    truth: Calibration
    true_poses: tuple[tuple[np.ndarray, np.ndarray], ...]


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> Measured:
    folder = tmp_path_factory.mktemp("geometric")
    with open_session(folder, wide_scene(folder)) as s:
        truth = s.devices.true_calibration
        assert truth is not None
        result = geometric.calibrate(s, truth, board=BIG_BOARD)
        poses = []
        for view in result.views[: len(result.view_poses)]:
            rotation, centre = s.rig.camera_pose(view.joints)
            rvec, _ = cv2.Rodrigues(rotation.T)
            poses.append((rvec.reshape(3), -rotation.T @ centre))
        return Measured(result, truth, tuple(poses))


def test_the_intrinsics_are_recovered_within_half_a_percent(measured: Measured) -> None:
    got, true = measured.result.intrinsics, measured.truth.intrinsics
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(got, name) == pytest.approx(getattr(true, name), rel=0.005), name
    assert (got.width, got.height) == (true.width, true.height)
    # the radial term the lens really has, with its sign
    assert got.distortion[0] == pytest.approx(true.distortion[0], abs=0.03)


def test_the_reprojection_error_is_under_three_tenths_of_a_photosite(measured: Measured) -> None:
    assert measured.result.reprojection_rms_px < 0.3
    assert measured.result.passes
    assert measured.result.rejected == 0


def test_the_sample_plane_pose_matches_the_rig(measured: Measured) -> None:
    # against the rig's kinematics at the joints the servos reported (backlash aside)
    for (rvec, tvec), (true_r, true_t) in zip(
        measured.result.view_poses, measured.true_poses, strict=True
    ):
        r_err = cv2.Rodrigues(cv2.Rodrigues(rvec)[0].T @ cv2.Rodrigues(true_r)[0])[0]
        assert math.degrees(float(np.linalg.norm(r_err))) < 0.3
        assert np.linalg.norm(tvec - true_t) < 3e-3


def test_the_geometric_calibration_round_trips_through_its_file(
    measured: Measured, tmp_path: Path
) -> None:
    path = save_calibration(measured.result.calibration, tmp_path / "calib.toml")
    back = load_calibration(path)
    assert back.intrinsics == measured.result.intrinsics
    assert back.sample_pose == measured.result.sample_pose
    assert back.source == "gonio calib geometric"
    assert back.light == measured.truth.light  # the base's other parts are kept


def test_the_figure_shows_every_corner_and_the_residuals_the_rms_comes_from(
    measured: Measured, tmp_path: Path
) -> None:
    result = measured.result
    path = tmp_path / "geometric.png"
    fig = plots.geometric_png(result, path)
    image = cv2.imread(str(path))
    assert image is not None
    assert image.shape == (620, 1400, 3)
    assert path.stat().st_size < 150_000
    corners, bars = fig.axes
    assert corners.get_title().startswith(f"Detected corners of {len(result.views)} views")
    assert len(bars.patches) == len(result.views)  # one bar per view
    # the residuals drawn are the calibration's: their RMS is the one it reports
    views = plots.reprojection(result)
    assert [len(c) for c, _ in views] == [len(v.ids) for v in result.views]
    residuals = np.concatenate([r for _, r in views])
    rms = float(np.sqrt(np.mean(np.sum(residuals**2, axis=-1))))
    assert rms == pytest.approx(result.reprojection_rms_px, rel=0.02)


def test_a_board_that_is_not_there_is_not_found(session: Session) -> None:
    camera = session.devices.camera

    def nothing(kind: str, instruction: str, **spec: object) -> None:
        camera.set_target("cap")  # type: ignore[attr-defined]

    session.place = nothing  # type: ignore[method-assign]
    with pytest.raises(CaptureError, match="not found in any of 3 views; is it on the sample"):
        geometric.calibrate(session, views=geometric.VIEWS[:3], wedge_views=())


def test_too_few_views_say_how_many_are_needed(session: Session) -> None:
    expected = r"found in only 2 flat and 0 wedged of 2 views \(at least 4"
    with pytest.raises(CaptureError, match=expected):
        geometric.calibrate(session, views=geometric.VIEWS[:2], wedge_views=())


def _synthetic_views(
    reach: float, seed: int = 3
) -> tuple[list[np.ndarray], list[np.ndarray], Intrinsics]:
    """A flat grid seen from eight poses by the wide lens, projected by OpenCV, 0.05 px noise.

    ``reach``: how far from the principal point (in focal lengths) the grid's points go.
    """
    truth = Intrinsics(640, 480, 1333.3, 1333.3, 327.0, 233.0, (-0.12, 0.03, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(seed)
    g = np.linspace(-0.2, 0.2, 41)
    grid = np.array([[x, y, 0.0] for y in g for x in g])
    objects, images = [], []
    for k in range(8):
        tilt = np.radians([25.0, 0.0, 0.0]) if k % 2 else np.radians([0.0, 25.0, 0.0])
        rvec = tilt * (1 if k < 4 else -1) + np.radians([0.0, 0.0, 20.0 * k])
        tvec = np.array([0.0, 0.0, 0.6])
        uv, _ = cv2.projectPoints(grid, rvec, tvec, truth.matrix, np.asarray(truth.distortion))
        uv = uv.reshape(-1, 2)
        r = np.hypot((uv[:, 0] - truth.cx) / truth.fx, (uv[:, 1] - truth.cy) / truth.fy)
        keep = (r < reach) & (uv[:, 0] > 0) & (uv[:, 0] < 639) & (uv[:, 1] > 0) & (uv[:, 1] < 479)
        objects.append(grid[keep].astype(np.float32))
        images.append((uv[keep] + rng.normal(0.0, 0.05, uv[keep].shape)).astype(np.float32))
    return objects, images, truth


def test_k2_is_fitted_when_the_board_fills_the_frame() -> None:
    objects, images, truth = _synthetic_views(reach=1.0)
    solved = geometric.solve_intrinsics(objects, images, (640, 480))
    assert not solved.k2_held
    assert solved.note == ""
    k1, k2 = solved.intrinsics.distortion[:2]
    assert abs(k2 - truth.distortion[1]) < 4.0 * solved.sigma["k2"]
    assert abs(k1 - truth.distortion[0]) < 4.0 * solved.sigma["k1"]
    assert solved.rms < 0.1


def test_k2_is_held_at_zero_when_the_board_stays_near_the_centre() -> None:
    objects, images, truth = _synthetic_views(reach=0.08)
    solved = geometric.solve_intrinsics(objects, images, (640, 480))
    assert solved.k2_held
    assert solved.note.startswith("k2 held at 0")
    assert solved.intrinsics.distortion[1] == 0.0
    assert "k2" not in solved.sigma
    # k1 carries the radial term over the board (k2 r^2 is below 3e-4 there)
    assert abs(solved.intrinsics.distortion[0] - truth.distortion[0]) < 4.0 * solved.sigma["k1"]
