"""The camera model that both the simulated camera and radiometry use.

A pinhole camera with OpenCV's lens distortion (k1, k2, p1, p2, k3), posed in
the sample frame.  The simulator renders through these functions and
radiometry casts its pixels' rays back through them, so the two sides agree on
where every pixel looks by construction; the tests check both against OpenCV's
own ``projectPoints``.

Conventions
-----------
* Pixel coordinates are OpenCV's: photosite centres at integer (u, v), u to the
  right, v down, in photosites of the full sensor (LibRaw's visible area).
* The camera frame is OpenCV's: x right, y down, z forward (the optical axis).
* A camera pose is ``(R, t)``: ``R`` (3, 3) has the camera's x, y and z axes,
  expressed in the sample frame, as its *columns*; ``t`` (3,) is the camera
  centre in the sample frame, in metres.  A sample-frame point ``X`` has camera
  coordinates ``R.T @ (X - t)``.  (OpenCV's ``rvec, tvec`` are
  ``Rodrigues(R.T), -R.T @ t``.)
* Lengths in metres; everything is vectorised over leading axes.

Decisions
---------
* Undistortion starts from ``cv2.undistortPoints`` and refines with Newton's
  method on OpenCV's forward model (analytic 2x2 Jacobian) until the
  re-distorted point matches the pixel to 1e-12 in normalised coordinates
  (about 1e-8 photosite).  OpenCV's default five fixed-point iterations alone
  leave errors of 1.6 photosites in the corners of a wide lens with k1 = -0.3
  (two Newton steps remove them); OpenCV iterated to convergence takes about
  2.5 times as long as this.  A pixel where the lens model folds
  over (Newton does not converge) is a :class:`~gonio.errors.ConfigError`:
  the distortion coefficients are not a lens over that part of the frame.
* :func:`project` is written out in numpy from the same forward model (it
  needs no OpenCV call and returns an explicit in-front mask); the tests check
  it against ``cv2.projectPoints``.  A point not in front of the camera (at
  most 1e-12 of its distance ahead of the camera plane) has ``in_front``
  False and pixel (0, 0), never NaN or inf.
* :func:`plane_points` intersects rays with the sample plane z = 0.  A ray
  parallel to the plane, pointing away from it, or meeting it farther than
  :data:`MAX_RANGE_M` away is invalid: its point is (0, 0, 0) and ``valid``
  is False, never NaN or inf.
* The camera parameters are taken structurally (:class:`CameraIntrinsics`):
  :class:`gonio.calibration.Intrinsics` fits, and so does any object with
  the same attributes, so this module imports nothing of gonio but its errors.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gonio.errors import ConfigError

__all__ = [
    "MAX_RANGE_M",
    "CameraIntrinsics",
    "PlanePoints",
    "Projection",
    "distort",
    "look_at",
    "pixel_centres",
    "pixel_rays",
    "plane_points",
    "project",
    "square_roi",
    "superpixel_centres",
    "undistort",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Farthest a ray may meet the sample plane and still count as meeting it, metres.
MAX_RANGE_M = 1e6

_NEWTON_TOL = 1e-12  # normalised image coordinates (fx ~ 1e4: 1e-8 photosite)
_NEWTON_MAX_ITER = 20
_IN_FRONT = 1e-12  # z_c / |X_c| below this is not in front of the camera


class CameraIntrinsics(Protocol):
    """What the optics need of a camera (e.g. :class:`gonio.calibration.Intrinsics`).

    Attributes
    ----------
    width, height:
        Sensor size in photosites.
    fx, fy:
        Focal lengths in photosites.
    cx, cy:
        Principal point in photosites (OpenCV convention).
    distortion:
        OpenCV's (k1, k2, p1, p2, k3), dimensionless.
    """

    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def distortion(self) -> tuple[float, float, float, float, float]: ...


class Projection(NamedTuple):
    """Pixel coordinates of points and whether each is in front of the camera.

    Attributes
    ----------
    uv:
        (..., 2) pixel coordinates (u, v) in photosites; (0, 0) where not in front.
    in_front:
        (...) True where the point is ahead of the camera plane.
    """

    uv: FloatArray
    in_front: BoolArray


class PlanePoints(NamedTuple):
    """Where pixels' rays meet the sample plane z = 0.

    Attributes
    ----------
    points:
        (..., 3) points in the sample frame, metres (z = 0); (0, 0, 0) where invalid.
    valid:
        (...) True where the ray meets the plane ahead of the camera.
    """

    points: FloatArray
    valid: BoolArray


def _coefficients(intrinsics: CameraIntrinsics) -> tuple[float, float, float, float, float]:
    k1, k2, p1, p2, k3 = (float(c) for c in intrinsics.distortion)
    return k1, k2, p1, p2, k3


def _has_distortion(intrinsics: CameraIntrinsics) -> bool:
    return any(float(c) != 0.0 for c in intrinsics.distortion)


def _pose(r: ArrayLike, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
    rot = np.asarray(r, dtype=np.float64)
    centre = np.asarray(t, dtype=np.float64)
    if rot.shape != (3, 3) or centre.shape != (3,):
        raise ValueError(
            f"a camera pose is R (3, 3) and t (3,), got {rot.shape} and {centre.shape}"
        )
    if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(centre))):
        raise ValueError("the camera pose must be finite")
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0.0:
        raise ValueError("R must be a rotation: orthonormal columns, determinant +1")
    return rot, centre


def distort(
    intrinsics: CameraIntrinsics, x: ArrayLike, y: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Pixel coordinates of ideal (undistorted) normalised image coordinates.

    Parameters
    ----------
    intrinsics:
        The camera.
    x, y:
        Normalised coordinates ``X_c / Z_c``, ``Y_c / Z_c`` (dimensionless), broadcastable.

    Returns
    -------
    u, v : ndarray
        Pixel coordinates in photosites, through OpenCV's distortion model.
    """
    xd, yd = _distort_normalised(intrinsics, np.asarray(x, np.float64), np.asarray(y, np.float64))
    return intrinsics.fx * xd + intrinsics.cx, intrinsics.fy * yd + intrinsics.cy


def _distort_normalised(
    intrinsics: CameraIntrinsics, x: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray]:
    k1, k2, p1, p2, k3 = _coefficients(intrinsics)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy = x * y
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
    return xd, yd


def undistort(
    intrinsics: CameraIntrinsics, u: ArrayLike, v: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Ideal normalised image coordinates of pixels: the inverse of :func:`distort`.

    Parameters
    ----------
    intrinsics:
        The camera.
    u, v:
        Pixel coordinates in photosites, broadcastable.

    Returns
    -------
    x, y : ndarray
        Normalised coordinates (dimensionless) that :func:`distort` maps to
        (u, v) to within 1e-12.

    Raises
    ------
    ConfigError
        The distortion model cannot be inverted at some pixel (it folds over there).
    """
    u_arr, v_arr = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
    shape = u_arr.shape
    xd = ((u_arr - intrinsics.cx) / intrinsics.fx).ravel()
    yd = ((v_arr - intrinsics.cy) / intrinsics.fy).ravel()
    if not _has_distortion(intrinsics) or xd.size == 0:
        return xd.reshape(shape), yd.reshape(shape)
    if not (np.all(np.isfinite(xd)) and np.all(np.isfinite(yd))):
        raise ValueError("pixel coordinates must be finite")
    # OpenCV's five fixed-point iterations give the starting point.
    uv = np.stack([u_arr.ravel(), v_arr.ravel()], axis=-1).reshape(-1, 1, 2)
    camera = np.array(
        [[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy], [0.0, 0.0, 1.0]]
    )
    start = cv2.undistortPoints(uv, camera, np.asarray(_coefficients(intrinsics))).reshape(-1, 2)
    x = start[:, 0].copy()
    y = start[:, 1].copy()
    start_ok = np.isfinite(x) & np.isfinite(y) & (np.abs(x) < 1e6) & (np.abs(y) < 1e6)
    x[~start_ok] = xd[~start_ok]
    y[~start_ok] = yd[~start_ok]
    k1, k2, p1, p2, k3 = _coefficients(intrinsics)
    tol = _NEWTON_TOL * np.maximum(1.0, np.maximum(np.abs(xd), np.abs(yd)))
    todo = np.arange(x.size)
    failed = np.zeros(0, dtype=np.intp)
    for iteration in range(_NEWTON_MAX_ITER + 1):
        xs, ys = x[todo], y[todo]
        fx_, fy_ = _distort_normalised(intrinsics, xs, ys)
        rx, ry = fx_ - xd[todo], fy_ - yd[todo]
        left = np.maximum(np.abs(rx), np.abs(ry)) > tol[todo]
        todo, xs, ys, rx, ry = todo[left], xs[left], ys[left], rx[left], ry[left]
        if todo.size == 0 or iteration == _NEWTON_MAX_ITER:
            break
        r2 = xs * xs + ys * ys
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)  # 2 d(radial)/d(r^2)
        a = radial + d_radial * xs * xs + 2.0 * p1 * ys + 6.0 * p2 * xs
        b = d_radial * xs * ys + 2.0 * p1 * xs + 2.0 * p2 * ys  # both off-diagonal terms
        d = radial + d_radial * ys * ys + 6.0 * p1 * ys + 2.0 * p2 * xs
        det = a * d - b * b
        ok = np.abs(det) > 1e-12
        det = np.where(ok, det, 1.0)
        xs = xs - (d * rx - b * ry) / det
        ys = ys - (a * ry - b * rx) / det
        ok &= (np.abs(xs) < 1e6) & (np.abs(ys) < 1e6)
        x[todo], y[todo] = np.where(ok, xs, 0.0), np.where(ok, ys, 0.0)
        failed = np.concatenate([failed, todo[~ok]])
        todo = todo[ok]
    bad = np.concatenate([failed, todo])
    if bad.size:
        i = int(bad.min())
        raise ConfigError(
            f"lens distortion {tuple(intrinsics.distortion)} cannot be inverted at pixel "
            f"({u_arr.ravel()[i]:g}, {v_arr.ravel()[i]:g}) ({bad.size} pixels in all): the model "
            "folds over there; accepted: coefficients that map the frame one-to-one"
        )
    return x.reshape(shape), y.reshape(shape)


def pixel_rays(intrinsics: CameraIntrinsics, u: ArrayLike, v: ArrayLike) -> FloatArray:
    """Unit rays through pixels, in the camera frame.

    Parameters
    ----------
    intrinsics:
        The camera.
    u, v:
        Pixel coordinates in photosites (centres at integers), broadcastable.

    Returns
    -------
    ndarray, shape (..., 3)
        Unit vectors (x right, y down, z forward), undistorted through the lens model.

    Raises
    ------
    ConfigError
        The distortion cannot be inverted at some pixel.
    """
    x, y = undistort(intrinsics, u, v)
    inv = 1.0 / np.sqrt(1.0 + x * x + y * y)  # |x|, |y| < 1e6: no overflow
    return np.stack([x * inv, y * inv, inv], axis=-1)


def project(
    intrinsics: CameraIntrinsics, r: ArrayLike, t: ArrayLike, points: ArrayLike
) -> Projection:
    """Pixel coordinates of sample-frame points (OpenCV's ``projectPoints``).

    Parameters
    ----------
    intrinsics:
        The camera.
    r, t:
        The camera pose: R (3, 3) with the camera axes as columns, t (3,) the
        camera centre in metres (see the module docstring).
    points:
        (..., 3) points in the sample frame, metres.

    Returns
    -------
    Projection
        ``uv`` (..., 2) in photosites and ``in_front`` (...); uv is (0, 0) where not in front.
    """
    rot, centre = _pose(r, t)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 0 or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
    cam = (pts - centre) @ rot
    z = cam[..., 2]
    length = np.sqrt(np.sum(cam * cam, axis=-1))
    in_front = z > _IN_FRONT * length
    safe_z = np.where(in_front, z, 1.0)
    x = np.where(in_front, cam[..., 0] / safe_z, 0.0)
    y = np.where(in_front, cam[..., 1] / safe_z, 0.0)
    u, v = distort(intrinsics, x, y)
    uv = np.stack([u, v], axis=-1)
    uv[~in_front] = 0.0
    return Projection(uv, in_front)


def plane_points(
    intrinsics: CameraIntrinsics, r: ArrayLike, t: ArrayLike, u: ArrayLike, v: ArrayLike
) -> PlanePoints:
    """Where the rays of pixels (u, v) meet the sample plane z = 0.

    Parameters
    ----------
    intrinsics:
        The camera.
    r, t:
        The camera pose (see the module docstring), t in metres.
    u, v:
        Pixel coordinates in photosites, broadcastable.

    Returns
    -------
    PlanePoints
        ``points`` (..., 3) in the sample frame, metres, and ``valid`` (...);
        rays parallel to the plane, pointing away from it or meeting it
        farther than :data:`MAX_RANGE_M` are invalid, with point (0, 0, 0).
    """
    rot, centre = _pose(r, t)
    rays = pixel_rays(intrinsics, u, v) @ rot.T  # sample-frame unit directions
    dz = rays[..., 2]
    tz = centre[2]
    valid = (dz * tz < 0.0) & (np.abs(tz) <= MAX_RANGE_M * np.abs(dz))
    s = np.where(valid, -tz / np.where(valid, dz, 1.0), 0.0)
    points = centre + s[..., None] * rays
    points[..., 2] = 0.0
    points[~valid] = 0.0
    return PlanePoints(points, valid)


def pixel_centres(height: int, width: int) -> tuple[FloatArray, FloatArray]:
    """(u, v) of every photosite centre of a height x width image.

    Returns
    -------
    u, v : ndarray, shape (height, width)
        ``u[i, j] = j``, ``v[i, j] = i``, photosites.
    """
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return u, v


def superpixel_centres(height: int, width: int) -> tuple[FloatArray, FloatArray]:
    """(u, v) of the centres of the 2x2 superpixels of a height x width sensor.

    Parameters
    ----------
    height, width:
        Sensor size in photosites (an odd last row or column is not part of a superpixel).

    Returns
    -------
    u, v : ndarray, shape (height // 2, width // 2)
        ``u[i, j] = 2 j + 0.5``, ``v[i, j] = 2 i + 0.5``, photosites.
    """
    v, u = np.mgrid[0 : height // 2, 0 : width // 2].astype(np.float64)
    return 2.0 * u + 0.5, 2.0 * v + 0.5


def look_at(
    position: ArrayLike, target: ArrayLike = (0.0, 0.0, 0.0), up: ArrayLike = (0.0, 0.0, 1.0)
) -> FloatArray:
    """The rotation R of a camera at ``position`` looking at ``target``.

    The optical axis (camera z) points at the target and the image's "up"
    (camera -y) is as close to ``up`` as it can be.

    Parameters
    ----------
    position, target:
        (3,) points in the sample frame, metres.
    up:
        (3,) the direction that should appear upwards in the image.

    Returns
    -------
    ndarray, shape (3, 3)
        R with the camera's x, y, z axes as columns.

    Raises
    ------
    ValueError
        The camera sits on the target, or looks along ``up``.
    """
    z = np.asarray(target, np.float64) - np.asarray(position, np.float64)
    up_v = np.asarray(up, np.float64)
    zn = np.linalg.norm(z)
    if not zn > 0.0:
        raise ValueError("look_at: the camera sits on its target")
    z = z / zn
    down = -(up_v - np.dot(up_v, z) * z)
    dn = np.linalg.norm(down)
    if not dn > 1e-9 * max(np.linalg.norm(up_v), 1e-300):
        raise ValueError("look_at: the camera looks along 'up'; give another up direction")
    y = down / dn
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def square_roi(
    intrinsics: CameraIntrinsics,
    r: ArrayLike,
    t: ArrayLike,
    half_size_m: float,
    margin_px: int = 2,
) -> tuple[int, int, int, int]:
    """The photosites that can see the square [-a, a]^2 of the sample plane.

    Projects 64 points along each edge of the square (a lens bows straight
    edges) and returns their bounding box, widened by ``margin_px`` and
    rounded out to even photosites (whole superpixels), clipped to the sensor.
    If part of the square is behind the camera, the whole sensor is returned.

    Parameters
    ----------
    intrinsics, r, t:
        The camera and its pose (t in metres).
    half_size_m:
        a, half the side of the square, metres.
    margin_px:
        Extra photosites on every side.

    Returns
    -------
    u0, u1, v0, v1 : int
        Columns ``u0:u1`` and rows ``v0:v1`` (even numbers), possibly empty.
    """
    s = np.linspace(-half_size_m, half_size_m, 64)
    a = np.full_like(s, half_size_m)
    edges = np.concatenate(
        [np.stack([s, -a], -1), np.stack([s, a], -1), np.stack([-a, s], -1), np.stack([a, s], -1)]
    )
    pts = np.concatenate([edges, np.zeros((edges.shape[0], 1))], axis=1)
    uv, in_front = project(intrinsics, r, t, pts)
    width, height = int(intrinsics.width), int(intrinsics.height)
    if not np.all(in_front):
        return 0, width - width % 2, 0, height - height % 2
    lo = uv.min(axis=0) - margin_px
    hi = uv.max(axis=0) + margin_px
    u0, u1 = _even_span(float(lo[0]), float(hi[0]), width)
    v0, v1 = _even_span(float(lo[1]), float(hi[1]), height)
    return u0, u1, v0, v1


def _even_span(lo: float, hi: float, limit: int) -> tuple[int, int]:
    """Photosites ``a:b`` covering the centres lo..hi, a and b even, inside 0..limit."""
    limit -= limit % 2
    a = int(min(max(math.floor(lo), 0), limit))
    b = int(min(max(math.ceil(hi) + 1, 0), limit))
    a -= a % 2
    b = min(b + b % 2, limit)
    return a, max(a, b)
