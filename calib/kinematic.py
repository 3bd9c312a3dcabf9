"""Kinematic calibration: the joints' zero offsets and the camera's mount from board poses.

The board lies flat on the sample holder (as for :mod:`calib.geometric`,
aligned with the holder's x axis); the camera photographs it at
:data:`VIEWS`.  Each view's board pose (``cv2.solvePnP`` with the
calibration's intrinsics, IPPE then refined) gives the camera's pose in the
sample frame; the zero offsets ``x`` (radians, added to the joint angles the
servos report) and the camera's mount rotation ``m`` (a Rodrigues vector in
the camera frame, :attr:`gonio.calibration.Calibration.camera_mount`) are
the least-squares solution of ``R_kin(q_reported + x) R(m) == R_observed``
and ``c_kin(q_reported + x) == c_observed`` over all views, the residual of
each view being its rotation error (radians) and its optical-centre error
over the arm's length (scipy's ``least_squares``, Jacobian by differences).
One sigma per unknown from the Gauss-Newton covariance scaled by the
residual variance.

Why the mount: the observed poses come from the intrinsics being
calibrated, and a principal point a few photosites off (weakly determined
with a narrow lens: 2.5 and 1.1 photosites on the gold scene's 20 mm lens)
rotates every observed pose by the same small angle.  Fitted as offsets it would
bend the joints; fitted as the mount it is exactly what acquisitions need:
:meth:`gonio.calibration.Calibration.camera_axes` turns the kinematic axes
into the true ones *for those intrinsics*, and the pixel rays come out right.
On the gold scene that took the fitted alpha's bias from +0.066 % back to
the true calibration's.  A camera_pitch offset and a mount rotation about
the camera's x axis turn the camera the same way, but the offset also swings
the optical centre along the arm, which the views see.

What it can and cannot see
--------------------------
* ``camera_pitch`` and ``camera_yaw`` are found.  The camera pose in the
  sample frame depends on ``camera_yaw - sample_yaw`` only, so the turntable's
  zero is the reference (its offset is 0 by definition: the sample's x axis
  *is* where the turntable's zero puts the holder's x axis) and the camera
  yaw's offset is relative to it.
* ``light_pitch`` is not seen by the camera's view of a board; it is reported
  as not measured (``None``).
* Offsets are reported in degrees with the rig-file correction: the
  ``zero_offset_deg`` that would make the file right,
  ``zero_offset_deg - direction * gear_ratio * offset``.
* Passes when every found offset's sigma is below :data:`SIGMA_LIMIT_DEG`
  and the pose residual RMS is below :data:`RESIDUAL_LIMIT_DEG` (rotation).
* The offsets belong in the rig file (the payload says what to write); the
  mount goes into the calibration file, with the intrinsics it was measured
  through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.geometric import MIN_CORNERS, Board, detect
from calib.session import Session, provenance, stamp
from gonio.calibration import Calibration, rotation_matrix
from gonio.errors import CaptureError

__all__ = ["FOUND", "VIEWS", "KinematicResult", "calibrate"]

FloatArray = NDArray[np.float64]

#: (camera_pitch, camera_yaw, sample_yaw) in degrees, the light at the normal.
VIEWS: tuple[tuple[float, float, float], ...] = (
    (20.0, 0.0, 0.0),
    (40.0, 0.0, 0.0),
    (60.0, 0.0, 0.0),
    (-30.0, 0.0, 0.0),
    (-50.0, 0.0, 0.0),
    (30.0, 90.0, 0.0),
    (50.0, -90.0, 0.0),
    (35.0, 45.0, 30.0),
    (45.0, -60.0, -40.0),
)
#: The joints this procedure finds.
FOUND = ("camera_yaw", "camera_pitch")
MIN_VIEWS = 4
SIGMA_LIMIT_DEG = 0.02
RESIDUAL_LIMIT_DEG = 0.1


@dataclass(frozen=True)
class KinematicResult:
    """Zero offsets (degrees, None where not measured), the mount, their sigmas, the residual.

    ``calibration`` is the one given with its ``camera_mount`` measured.
    """

    offsets_deg: dict[str, float | None]
    sigma_deg: dict[str, float | None]
    mount_rvec: tuple[float, float, float]
    mount_sigma_deg: tuple[float, float, float]
    calibration: Calibration
    zero_offset_deg: dict[str, float]
    residual_rms_deg: float
    residual_rms_mm: float
    views: int
    rejected: int
    passes: bool
    problems: tuple[str, ...]
    #: Per view used: its rotation residual (degrees) and optical-centre residual (mm).
    view_residuals: tuple[tuple[float, float], ...] = ()
    #: Per view used: the joints the servos reported (radians).
    view_joints: tuple[dict[str, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "passes": self.passes,
            "problems": list(self.problems),
            "offsets_deg": self.offsets_deg,
            "sigma_deg": self.sigma_deg,
            "camera_mount_rvec": list(self.mount_rvec),
            "camera_mount_deg": [math.degrees(x) for x in self.mount_rvec],
            "camera_mount_sigma_deg": list(self.mount_sigma_deg),
            "rig_zero_offset_deg": self.zero_offset_deg,
            "residual_rms_deg": self.residual_rms_deg,
            "residual_rms_mm": self.residual_rms_mm,
            "views_used": self.views,
            "views_rejected": self.rejected,
        }


def _rotvec(matrix: FloatArray) -> FloatArray:
    import cv2

    r, _ = cv2.Rodrigues(matrix)
    return r.reshape(3)


def calibrate(
    session: Session,
    calibration: Calibration,
    *,
    board: Board | None = None,
    views: tuple[tuple[float, float, float], ...] = VIEWS,
    iso: int = 100,
) -> KinematicResult:
    """Find the zero offsets (see the module docstring).

    Raises
    ------
    CaptureError
        The board was seen in fewer than :data:`MIN_VIEWS` views.
    """
    import cv2
    from scipy.optimize import least_squares

    board = board or Board()
    session.place(
        "board",
        f"put the ChArUco board ({board.squares}x{board.squares} squares of "
        f"{board.square_m * 1000:g} mm) flat and centred on the sample holder, aligned with "
        "its x axis, then press Enter",
        texture=board.image().astype(np.float64) / 255.0,
        size_m=board.side_m,
        albedo=0.9,
    )
    session.light(True)
    k = calibration.intrinsics
    matrix, dist = k.matrix, np.asarray(k.distortion, dtype=np.float64)
    cv_board = board.cv()
    exposure: float | None = None
    observed: list[tuple[dict[str, float], FloatArray, FloatArray]] = []
    files = []
    for pitch, cam_yaw, sample_yaw in views:
        joints = session.move(
            {
                "sample_yaw": math.radians(sample_yaw),
                "light_pitch": 0.0,
                "camera_yaw": math.radians(cam_yaw),
                "camera_pitch": math.radians(pitch),
            }
        )
        if exposure is None:
            exposure = session.meter("kinematic", iso, 0.6, 1e-3, demosaic=True)
        info = session.capture(f"kinematic-{len(files)}", exposure, iso)
        files.append(info.path)
        corners, ids = detect(board, info.path)
        if len(ids) < MIN_CORNERS:
            continue
        obj, img = cv_board.matchImagePoints(
            corners.reshape(-1, 1, 2).astype(np.float32), ids.reshape(-1, 1).astype(np.int32)
        )
        obj, img = obj.astype(np.float64), img.astype(np.float64)
        _, rvec, tvec = cv2.solvePnP(obj, img, matrix, dist, flags=cv2.SOLVEPNP_IPPE)
        _, rvec, tvec = cv2.solvePnP(obj, img, matrix, dist, rvec, tvec, True)
        rv, t_sc = board.to_sample(rvec.reshape(3), tvec.reshape(3))
        r_sc, _ = cv2.Rodrigues(rv)
        observed.append((joints, r_sc.T, -r_sc.T @ t_sc))
    session.light(False)
    if len(observed) < MIN_VIEWS:
        raise CaptureError(
            f"kinematic calibration: the board was found in only {len(observed)} of "
            f"{len(views)} views (at least {MIN_VIEWS} are needed); is it on the sample holder "
            "and lit?"
        )
    rig = session.rig
    distance = float(rig.config.arms.camera.distance)

    n = len(FOUND)

    def residuals(x: FloatArray) -> FloatArray:
        out = []
        mount = rotation_matrix(x[n:])
        for joints, r_obs, c_obs in observed:
            q = dict(joints)
            for name, dx in zip(FOUND, x[:n], strict=True):
                q[name] = q[name] + float(dx)
            r_model, c_model = rig.camera_pose(q)
            out.append(_rotvec((r_model @ mount).T @ r_obs))
            out.append((c_model - c_obs) / distance)
        return np.concatenate(out)

    start = np.zeros(n + 3)
    fit = least_squares(residuals, start, x_scale=1e-2, xtol=1e-12, ftol=1e-12)
    res = fit.fun.reshape(-1, 2, 3)
    dof = max(fit.fun.size - fit.x.size, 1)
    variance = float(fit.fun @ fit.fun) / dof
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac) * variance
        sigma = np.sqrt(np.diag(cov))
    except np.linalg.LinAlgError:
        sigma = np.full(fit.x.size, np.inf)
    mount = tuple(float(v) for v in fit.x[n:])
    mount_sigma = tuple(math.degrees(float(s)) for s in sigma[n:])
    offsets: dict[str, float | None] = {j.name: None for j in rig.config.joints}
    sigmas: dict[str, float | None] = {j.name: None for j in rig.config.joints}
    offsets["sample_yaw"] = 0.0
    sigmas["sample_yaw"] = 0.0
    for name, x, s in zip(FOUND, fit.x[:n], sigma[:n], strict=True):
        offsets[name] = math.degrees(float(x))
        sigmas[name] = math.degrees(float(s))
    corrected = {}
    for j in rig.config.joints:
        off = offsets[j.name]
        current = math.degrees(j.zero_offset)
        corrected[j.name] = current if off is None else current - j.direction * j.gear_ratio * off
    rot_rms = math.degrees(float(np.sqrt(np.mean(np.sum(res[:, 0] ** 2, axis=-1)))))
    pos_rms = float(np.sqrt(np.mean(np.sum(res[:, 1] ** 2, axis=-1)))) * distance * 1e3
    per_view = tuple(
        (math.degrees(float(np.linalg.norm(r))), float(np.linalg.norm(c)) * distance * 1e3)
        for r, c in res
    )
    problems = []
    worst = max([s for s in sigmas.values() if s is not None] + list(mount_sigma))
    if worst >= SIGMA_LIMIT_DEG:
        problems.append(
            f"an offset's or the mount's sigma is {worst:.3f} deg (limit {SIGMA_LIMIT_DEG} deg)"
        )
    if rot_rms >= RESIDUAL_LIMIT_DEG:
        problems.append(
            f"the camera poses miss the rig's kinematics by {rot_rms:.3f} deg RMS (limit "
            f"{RESIDUAL_LIMIT_DEG} deg): arm lengths or axes differ from the rig file"
        )
    source, captures = provenance(calibration.source, calibration.captures, "kinematic", files)
    return KinematicResult(
        offsets,
        sigmas,
        mount,  # type: ignore[arg-type]
        mount_sigma,  # type: ignore[arg-type]
        calibration.with_(camera_mount=mount, date=stamp(), source=source, captures=captures),
        corrected,
        rot_rms,
        pos_rms,
        len(observed),
        len(views) - len(observed),
        not problems,
        tuple(problems),
        per_view,
        tuple(dict(joints) for joints, _, _ in observed),
    )
