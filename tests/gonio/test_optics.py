"""Specification of gonio.optics: the pinhole-plus-distortion camera shared by sim and radiometry.

The reference is OpenCV's own ``cv2.projectPoints`` (a different implementation
of the same model): points projected by OpenCV must be recovered by gonio's ray
casting, and gonio's projection must agree with OpenCV's.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from gonio import optics
from gonio.calibration import Intrinsics
from gonio.errors import ConfigError

# A 24 MP sensor behind a realistic lens (barrel distortion, slight decentring).
LENS = Intrinsics(6000, 4000, 5200.0, 5195.0, 3010.5, 1992.25, (-0.12, 0.05, 1e-3, -5e-4, -0.01))
# A strongly distorted wide lens, where OpenCV's default undistortion is visibly off.
WIDE = Intrinsics(6000, 4000, 2600.0, 2600.0, 2999.5, 1999.5, (-0.3, 0.1, 2e-3, -1e-3, -0.01))
PINHOLE = Intrinsics(640, 480, 800.0, 800.0, 319.5, 239.5)


def opencv_project(intr: Intrinsics, r: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(r.T)
    tvec = -r.T @ t
    uv, _ = cv2.projectPoints(
        pts.reshape(-1, 1, 3).astype(np.float64), rvec, tvec, intr.matrix, np.array(intr.distortion)
    )
    return uv.reshape(-1, 2)


def pose_looking_at_origin(theta_deg: float, phi_deg: float, distance: float):
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    t = distance * np.array(
        [math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)]
    )
    up = np.array([0.0, 1.0, 0.0]) if theta_deg < 1e-9 else np.array([0.0, 0.0, 1.0])
    return optics.look_at(t, (0.0, 0.0, 0.0), up), t


def test_projection_agrees_with_opencv_project_points():
    rng = np.random.default_rng(1)
    r, t = pose_looking_at_origin(35.0, 20.0, 0.8)
    pts = np.column_stack([rng.uniform(-0.1, 0.1, (500, 2)), rng.uniform(-0.02, 0.02, 500)])
    uv, in_front = optics.project(LENS, r, t, pts)
    assert in_front.all()
    np.testing.assert_allclose(uv, opencv_project(LENS, r, t, pts), rtol=0, atol=1e-8)


@pytest.mark.parametrize("intr", [LENS, WIDE, PINHOLE], ids=["lens", "wide", "pinhole"])
def test_plane_points_recover_points_that_opencv_projected(intr):
    rng = np.random.default_rng(2)
    r, t = pose_looking_at_origin(40.0, -60.0, 0.7)
    pts = np.column_stack([rng.uniform(-0.08, 0.08, (2000, 2)), np.zeros(2000)])
    uv = opencv_project(intr, r, t, pts)
    with np.errstate(all="raise"):
        hit = optics.plane_points(intr, r, t, uv[:, 0], uv[:, 1])
    assert hit.valid.all()
    np.testing.assert_allclose(hit.points, pts, rtol=0, atol=1e-9)


@pytest.mark.parametrize("intr", [LENS, WIDE], ids=["lens", "wide"])
def test_rays_through_the_frame_corners_reproject_onto_their_pixels(intr):
    w, h = intr.width - 1.0, intr.height - 1.0
    u = np.array([0.0, w, 0.0, w, 0.5 * w, 0.0, w])
    v = np.array([0.0, 0.0, h, h, 0.0, 0.5 * h, 0.5 * h])
    with np.errstate(all="raise"):
        rays = optics.pixel_rays(intr, u, v)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, rtol=0, atol=1e-15)
    back = opencv_project(intr, np.eye(3), np.zeros(3), rays)
    np.testing.assert_allclose(back, np.column_stack([u, v]), rtol=0, atol=1e-6)


def test_plane_points_recover_the_frame_corners_seen_on_the_plane():
    # The camera looks straight down: every corner pixel sees the plane; casting the
    # corner rays and projecting the points back through OpenCV closes the loop.
    r = optics.look_at((0.0, 0.0, 0.5), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    t = np.array([0.0, 0.0, 0.5])
    u = np.array([0.0, 5999.0, 0.0, 5999.0])
    v = np.array([0.0, 0.0, 3999.0, 3999.0])
    hit = optics.plane_points(WIDE, r, t, u, v)
    assert hit.valid.all()
    np.testing.assert_allclose(hit.points[:, 2], 0.0, atol=0)
    back = opencv_project(WIDE, r, t, hit.points)
    np.testing.assert_allclose(back, np.column_stack([u, v]), rtol=0, atol=1e-6)


def test_grazing_views_give_finite_points_or_none_never_nan():
    # 89.9 degrees from the normal, 1 m away: the upper half of the frame sees the sky.
    r, t = pose_looking_at_origin(89.9, 0.0, 1.0)
    u, v = optics.superpixel_centres(PINHOLE.height, PINHOLE.width)
    with np.errstate(all="raise"):
        hit = optics.plane_points(PINHOLE, r, t, u, v)
    assert np.all(np.isfinite(hit.points))
    assert hit.valid.any()
    assert not hit.valid.all()
    assert not hit.valid[0].any()  # the top row looks above the horizon
    assert np.all(hit.points[~hit.valid] == 0.0)
    # every valid point really is on the ray of its pixel: it projects back onto it
    uv, in_front = optics.project(PINHOLE, r, t, hit.points[hit.valid])
    assert in_front.all()
    np.testing.assert_allclose(uv, np.column_stack([u[hit.valid], v[hit.valid]]), atol=1e-6)
    assert np.abs(hit.points[hit.valid]).max() <= optics.MAX_RANGE_M


def test_a_ray_parallel_to_the_plane_or_a_camera_on_the_plane_meets_nothing():
    # Camera 0.1 m up, looking horizontally along +x: the principal point's ray is parallel.
    r = optics.look_at((0.0, 0.0, 0.1), (1.0, 0.0, 0.1), (0.0, 0.0, 1.0))
    t = np.array([0.0, 0.0, 0.1])
    with np.errstate(all="raise"):
        hit = optics.plane_points(
            PINHOLE, r, t, np.array([319.5, 319.5, 319.5]), [239.5, 0.0, 479.0]
        )
    assert hit.valid.tolist() == [False, False, True]  # parallel, upwards, downwards
    np.testing.assert_allclose(hit.points[2, 2], 0.0)
    assert hit.points[2, 0] > 0.0
    on_plane = optics.plane_points(PINHOLE, r, np.array([0.0, 0.0, 0.0]), [319.5], [479.0])
    assert not on_plane.valid.any()
    assert np.all(on_plane.points == 0.0)


def test_points_behind_the_camera_are_flagged_not_projected():
    r, t = pose_looking_at_origin(30.0, 0.0, 1.0)
    behind = t + (t - 0.0) * 0.5  # further out along the line from the target
    with np.errstate(all="raise"):
        uv, in_front = optics.project(LENS, r, t, np.stack([behind, t, np.zeros(3)]))
    assert in_front.tolist() == [False, False, True]
    assert np.all(uv[:2] == 0.0)


def test_superpixel_centres_sit_between_the_four_photosites():
    u, v = optics.superpixel_centres(6, 9)  # an odd last column is not a superpixel
    assert u.shape == v.shape == (3, 4)
    assert u[0].tolist() == [0.5, 2.5, 4.5, 6.5]
    assert v[:, 0].tolist() == [0.5, 2.5, 4.5]
    pu, pv = optics.pixel_centres(2, 3)
    assert pu.tolist() == [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]
    assert pv.tolist() == [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]


def test_look_at_points_the_optical_axis_at_the_target_with_up_upwards():
    position = np.array([0.3, -0.2, 0.6])
    r = optics.look_at(position, (0.01, 0.02, 0.0))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    assert np.linalg.det(r) == pytest.approx(1.0)
    axis = np.array([0.01, 0.02, 0.0]) - position
    np.testing.assert_allclose(r[:, 2], axis / np.linalg.norm(axis), atol=1e-15)
    # a point above the target appears higher in the image (smaller v) than one below
    uv, _ = optics.project(
        PINHOLE, r, position, np.array([[0.01, 0.02, 0.05], [0.01, 0.02, -0.05]])
    )
    assert uv[0, 1] < uv[1, 1]
    with pytest.raises(ValueError, match="looks along"):
        optics.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


def test_distortion_that_folds_over_inside_the_frame_is_a_config_error():
    folded = Intrinsics(6000, 4000, 2600.0, 2600.0, 2999.5, 1999.5, (-2.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"cannot be inverted at pixel \(0, 0\)"):
        optics.pixel_rays(folded, np.array([2999.5, 0.0]), np.array([1999.5, 0.0]))


def test_the_square_roi_holds_every_pixel_that_sees_the_square():
    r, t = pose_looking_at_origin(50.0, 30.0, 0.6)
    u0, u1, v0, v1 = optics.square_roi(WIDE, r, t, 0.05)
    assert all(x % 2 == 0 for x in (u0, u1, v0, v1))
    assert 0 <= u0 < u1 <= WIDE.width
    assert 0 <= v0 < v1 <= WIDE.height
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, (5000, 2)), np.zeros(5000)])
    uv = opencv_project(WIDE, r, t, pts)
    assert np.all((uv[:, 0] >= u0) & (uv[:, 0] < u1 - 1) & (uv[:, 1] >= v0) & (uv[:, 1] < v1 - 1))
    # and it is not the whole sensor: the square is small in the frame
    assert (u1 - u0) * (v1 - v0) < 0.25 * WIDE.width * WIDE.height
