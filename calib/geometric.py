"""Geometric calibration: camera intrinsics and the sample plane's pose from a ChArUco board.

A ChArUco board (opencv-contrib ``cv2.aruco``) lies on the sample holder and
the camera photographs it from several arm positions (:data:`VIEWS`: tilts
from 20 to 50 degrees, the camera arm and the turntable turned, so the
perspective separates focal length from distance).  Each view's corners are
detected, :func:`cv2.calibrateCamera` solves the intrinsics (fx, fy, cx, cy in
photosites of the full sensor, OpenCV's k1, k2, p1, p2 with k3 held at 0:
three radial terms are not separable from a few views of a flat board) and
every view's board pose; the reprojection RMS is OpenCV's, in photosites.

The board
---------
:class:`Board` describes it: ``squares`` x ``squares`` squares of
``square_m``, markers of ``marker_m``, from ``dictionary``, printed on a square
of side :attr:`Board.side_m` (a white margin of ``margin_m`` around the
squares).  It lies centred on the sample, its printed image's x to the
sample's +x and its rows running towards the sample's -y (the image reads
unmirrored from above).  :meth:`Board.to_sample` is that placement; it turns a
board pose into the pose of the *sample frame* in the camera frame
(:class:`gonio.calibration.SamplePose`, at the joints of the first view).  The
simulated camera renders :meth:`Board.image` there (``SimCamera.set_target``).

Decisions
---------
* Images are decoded at full resolution (LibRaw's bilinear demosaic), each
  channel divided by its own 99.5th percentile (white-balanced on the board's
  white: unbalanced channels leave a CFA pattern on every edge that biased
  the principal point by 0.3 %) and averaged to grey, scaled to 8 bits: corner
  positions are then in photosites, OpenCV's convention (centres at integers)
  and the calibration file's.
* A view counts when it has at least :data:`MIN_CORNERS` ChArUco corners;
  fewer than :data:`MIN_VIEWS` counted views is an error that says how many
  were found and what to check.  The board found in no view at all says so.
* The board's margin is whole pixels of its image, and :attr:`Board.side_m`
  follows the rounding (a margin rounded in the image but not in the
  geometry scaled the board by 0.1 % and biased the focal length by as much).
* Passes when the reprojection RMS is below :data:`RMS_LIMIT` photosites.
* One sigma per intrinsic from OpenCV's ``calibrateCameraExtended`` (from
  the corners' scatter: on the simulated 8 mm lens the focal length's error
  was 4 of them, so they understate what corner detection's small
  systematic errors do).  k2 is fitted only where the board's corners reach
  :data:`K2_REACH` of the way to the image's corner: nearer the centre the
  r^4 term is not told apart from k1's r^2 over the board and is then
  extrapolated to the image's edge.  Otherwise it is held at 0 and k1
  carries the radial distortion (said so in the notes).  On the gold
  scene's 20 mm lens the board reaches 0.065 f of the image's 0.12 f: a free
  k2 came out at -5.6 against a true 0.01 with k1 at half its value;
  held, k1 is within 1 % of the truth.

Limits
------
Every view of this rig has the camera's x axis level (parallel to the sample
plane), so a board flat on the holder is always tilted about the image's x
axis: the principal point is then nearly degenerate with the board's pose,
and the more so the narrower the lens (a principal-point shift is a small
camera rotation up to terms in the square of the field angle).  The wedge
views (:data:`WEDGE_VIEWS`, the board propped at :data:`WEDGE_DEG`) tilt it
about the other axis.  With a wide lens (8 mm on the simulated 640 x 480
sensor, 27 degrees across) the intrinsics come out within 0.25 %; with the
gold scene's 20 mm lens (11 degrees) the focal length is within 0.1 % but the
principal point only within about 2 % (6 photosites).

"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.session import Session, provenance, stamp
from gonio.calibration import Calibration, Intrinsics, SamplePose
from gonio.errors import CaptureError
from gonio.radiometry import decode

__all__ = [
    "VIEWS",
    "WEDGE_VIEWS",
    "Board",
    "GeometricResult",
    "Solved",
    "View",
    "calibrate",
    "detect",
    "solve_intrinsics",
]

FloatArray = NDArray[np.float64]

#: Views as (camera_pitch, camera_yaw, sample_yaw) in degrees, the light at the normal.
VIEWS: tuple[tuple[float, float, float], ...] = (
    (20.0, 0.0, 0.0),
    (35.0, 0.0, 0.0),
    (50.0, 0.0, 0.0),
    (35.0, 90.0, 0.0),
    (50.0, 90.0, 30.0),
    (-35.0, 0.0, 0.0),
    (50.0, -90.0, -30.0),
    (25.0, 45.0, 60.0),
    (45.0, -135.0, 15.0),
    (40.0, 135.0, -45.0),
)
#: Views of the board on a wedge (same form): tilts the image's x axis out of the board.
WEDGE_VIEWS: tuple[tuple[float, float, float], ...] = (
    (30.0, 0.0, 0.0),
    (30.0, 0.0, 60.0),
    (30.0, 0.0, 120.0),
    (30.0, 0.0, 170.0),
    (30.0, 0.0, -60.0),
    (30.0, 0.0, -120.0),
)
#: The wedge's angle, degrees.
WEDGE_DEG = 20.0
MIN_CORNERS = 8
MIN_VIEWS = 4
RMS_LIMIT = 0.3
#: k2 is fitted only when the board's corners reach this fraction of the image corner's radius.
K2_REACH = 0.8


@dataclass(frozen=True)
class Board:
    """A ChArUco board on the sample holder (see the module docstring); lengths in metres."""

    squares: int = 8
    square_m: float = 0.009
    marker_m: float = 0.0065
    margin_m: float = 0.004
    dictionary: str = "DICT_4X4_50"
    pixels_per_square: int = 100

    @property
    def margin_px(self) -> int:
        """The margin in pixels of :meth:`image` (whole pixels)."""
        return round(self.margin_m / self.square_m * self.pixels_per_square)

    @property
    def printed_margin_m(self) -> float:
        """The margin as printed (``margin_m`` rounded to whole pixels of the image)."""
        return self.margin_px * self.square_m / self.pixels_per_square

    @property
    def side_m(self) -> float:
        """Side of the printed square, margin included."""
        return self.squares * self.square_m + 2.0 * self.printed_margin_m

    def cv(self) -> Any:
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares, self.squares), self.square_m, self.marker_m, d)

    def image(self) -> NDArray[np.uint8]:
        """The printed board (``CharucoBoard.generateImage``), 0 black .. 255 white."""
        margin = self.margin_px
        side = self.squares * self.pixels_per_square + 2 * margin
        return self.cv().generateImage((side, side), marginSize=margin)  # type: ignore[no-any-return]

    def to_sample(self, rvec: FloatArray, tvec: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The sample frame's pose in the camera frame from the board's (both Rodrigues, m)."""
        import cv2

        r_bc, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
        flip = np.diag([1.0, -1.0, -1.0])  # board x, y (down), z -> sample x, -y, -z
        m = self.printed_margin_m
        offset = np.array([-self.side_m / 2 + m, self.side_m / 2 - m, 0.0])
        r_sc = r_bc @ flip
        t_sc = np.asarray(tvec, dtype=np.float64).reshape(3) - r_sc @ offset
        rv, _ = cv2.Rodrigues(r_sc)
        return rv.reshape(3), t_sc


@dataclass(frozen=True)
class View:
    """One photograph of the board: the joints (radians) and what was detected."""

    joints: dict[str, float]
    file: Path
    corners: FloatArray  # (n, 2) photosites
    ids: NDArray[np.int64]


@dataclass(frozen=True)
class GeometricResult:
    """Intrinsics, the sample pose, the reprojection error and the views used."""

    intrinsics: Intrinsics
    reprojection_rms_px: float
    sample_pose: SamplePose
    views: tuple[View, ...]  # the flat views first, then the wedged ones
    view_poses: tuple[tuple[FloatArray, FloatArray], ...]  # sample frame in camera, per view
    rejected: int
    calibration: Calibration
    passes: bool
    problems: tuple[str, ...] = field(default=())
    sigma: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = field(default=())
    board: Board = field(default_factory=Board)  # the board photographed (its object points)

    def as_dict(self) -> dict[str, Any]:
        i = self.intrinsics
        return {
            "passes": self.passes,
            "problems": list(self.problems),
            "fx": i.fx,
            "fy": i.fy,
            "cx": i.cx,
            "cy": i.cy,
            "distortion": list(i.distortion),
            "width": i.width,
            "height": i.height,
            "sigma": self.sigma,
            "reprojection_rms_px": self.reprojection_rms_px,
            "views_used": len(self.views),
            "views_rejected": self.rejected,
            "corners": int(sum(len(v.ids) for v in self.views)),
            "sample_pose": {
                "rvec": list(self.sample_pose.rvec),
                "tvec_m": list(self.sample_pose.tvec_m),
                "joints_deg": self.sample_pose.joints_deg,
            },
        }


def _grey(path: Path) -> NDArray[np.uint8]:
    image = decode(path, demosaic=True, check=False)
    data = image.data
    white = np.percentile(data, 99.5, axis=(0, 1))  # white-balance on the board's white
    grey = (data / np.where(white > 0.0, white, 1.0)).mean(axis=-1)
    top = float(np.percentile(grey, 99.5))
    if top <= 0.0:
        return np.zeros(grey.shape, dtype=np.uint8)
    return np.clip(grey / top * 255.0, 0.0, 255.0).round().astype(np.uint8)


def detect(board: Board, path: Path) -> tuple[FloatArray, NDArray[np.int64]]:
    """ChArUco corners (n, 2) in photosites and their ids in one RAW file; (0, 2) if none."""
    import cv2

    detector = cv2.aruco.CharucoDetector(board.cv())
    corners, ids, _, _ = detector.detectBoard(_grey(path))
    if corners is None or ids is None:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return corners.reshape(-1, 2).astype(np.float64), ids.reshape(-1).astype(np.int64)


def calibrate(
    session: Session,
    base: Calibration | None = None,
    *,
    board: Board | None = None,
    views: tuple[tuple[float, float, float], ...] = VIEWS,
    wedge_views: tuple[tuple[float, float, float], ...] = WEDGE_VIEWS,
    iso: int = 100,
    albedo: float = 0.9,
) -> GeometricResult:
    """Photograph the board from ``views`` and calibrate (see the module docstring).

    ``base`` is the calibration to update (its light, sensor, dark and flat are
    kept); without one the light reference is a placeholder (E_ref 1, the
    light arm's length) for ``gonio calib radiometric`` to measure.

    Raises
    ------
    CaptureError
        The board was not found, or in fewer than :data:`MIN_VIEWS` views.
    """

    board = board or Board()
    texture = board.image().astype(np.float64) / 255.0
    instruction = (
        f"put the ChArUco board ({board.squares}x{board.squares} squares of "
        f"{board.square_m * 1000:g} mm, {board.dictionary}) centred on the sample holder"
    )
    session.light(True)
    state: dict[str, float | None] = {"exposure": None}

    def series(series_views: tuple[tuple[float, float, float], ...], tilt: float) -> list[View]:
        found: list[View] = []
        for pitch, cam_yaw, sample_yaw in series_views:
            joints = session.move(
                {
                    "sample_yaw": math.radians(sample_yaw),
                    "light_pitch": 0.0,
                    "camera_yaw": math.radians(cam_yaw),
                    "camera_pitch": math.radians(pitch),
                }
            )
            if state["exposure"] is None:
                state["exposure"] = session.meter("board", iso, 0.6, 1e-3, demosaic=True)
            name = f"board-{'wedge-' if tilt else ''}{len(found)}"
            info = session.capture(name, float(state["exposure"]), iso)
            corners, ids = detect(board, info.path)
            if len(ids) >= MIN_CORNERS:
                found.append(View(joints, info.path, corners, ids))
        return found

    session.place(
        "board",
        instruction + ", flat, then press Enter",
        texture=texture,
        size_m=board.side_m,
        albedo=albedo,
    )
    found = series(views, 0.0)
    wedged: list[View] = []
    if wedge_views:
        session.place(
            "board",
            instruction + f", propped on the {WEDGE_DEG:g} degree wedge, then press Enter",
            texture=texture,
            size_m=board.side_m,
            albedo=albedo,
            tilt_deg=WEDGE_DEG,
        )
        wedged = series(wedge_views, WEDGE_DEG)
    session.light(False)
    total = len(views) + len(wedge_views)
    if not found and not wedged:
        raise CaptureError(
            f"the ChArUco board was not found in any of {total} views; is it on the sample "
            f"holder, lit, in focus and the one described ({board.squares}x{board.squares} "
            f"squares, {board.dictionary})?"
        )
    if len(found) + len(wedged) < MIN_VIEWS or not found:
        raise CaptureError(
            f"the ChArUco board was found in only {len(found)} flat and {len(wedged)} wedged of "
            f"{total} views (at least {MIN_VIEWS} with {MIN_CORNERS} corners each are needed, "
            "one of them flat); add views or check that the whole board is in view and evenly lit"
        )
    cv_board = board.cv()
    object_points, image_points = [], []
    for v in [*found, *wedged]:
        obj, img = cv_board.matchImagePoints(
            v.corners.reshape(-1, 1, 2).astype(np.float32), v.ids.reshape(-1, 1).astype(np.int32)
        )
        object_points.append(obj.astype(np.float32))
        image_points.append(img.astype(np.float32))
    width, height = _sensor_size(session, found[0].file)
    solved = solve_intrinsics(object_points, image_points, (width, height))
    intrinsics, rms, rvecs, tvecs = solved.intrinsics, solved.rms, solved.rvecs, solved.tvecs
    flat_poses = zip(rvecs[: len(found)], tvecs[: len(found)], strict=True)
    poses = tuple(board.to_sample(r, t) for r, t in flat_poses)
    r0, t0 = poses[0]
    pose = SamplePose(
        tuple(float(x) for x in r0),  # type: ignore[arg-type]
        tuple(float(x) for x in t0),  # type: ignore[arg-type]
        {k: math.degrees(v) for k, v in found[0].joints.items()},
    )
    problems = []
    notes = [solved.note] if solved.note else []
    if rms >= RMS_LIMIT:
        problems.append(
            f"reprojection RMS {rms:.3f} px is not below {RMS_LIMIT} px: check focus, motion "
            "and that the board is flat"
        )
    if base is None:
        from gonio.calibration import LightReference

        base = Calibration(
            intrinsics=intrinsics,
            light=LightReference((1.0,) * 3, float(session.rig.config.arms.light.distance)),
        )
    source, captures = provenance(
        base.source, base.captures, "geometric", [v.file for v in (*found, *wedged)]
    )
    calibration = base.with_(
        intrinsics=intrinsics,
        sample_pose=pose,
        camera_mount=(0.0, 0.0, 0.0),  # it went with the old intrinsics: calib kinematic
        date=stamp(),
        source=source,
        captures=captures,
    )
    return GeometricResult(
        intrinsics,
        float(rms),
        pose,
        (*found, *wedged),
        poses,
        total - len(found) - len(wedged),
        calibration,
        not problems,
        tuple(problems),
        solved.sigma,
        tuple(notes),
        board,
    )


@dataclass(frozen=True)
class Solved:
    """What :func:`solve_intrinsics` found: the intrinsics, their sigmas, each view's pose."""

    intrinsics: Intrinsics
    rms: float
    sigma: dict[str, float]
    rvecs: tuple[FloatArray, ...]
    tvecs: tuple[FloatArray, ...]
    k2_held: bool
    note: str


def solve_intrinsics(
    object_points: list[Any], image_points: list[Any], size: tuple[int, int]
) -> Solved:
    """``cv2.calibrateCameraExtended`` with k3 held, and k2 too where it is not determined.

    ``size`` is (width, height) in photosites.  See the module docstring's
    decisions for when k2 is held at 0 (:data:`K2_REACH`).
    """
    import cv2

    width, height = size

    def solve(flags: int) -> tuple[Any, ...]:
        return cv2.calibrateCameraExtended(  # type: ignore[no-any-return]
            object_points,
            image_points,
            (width, height),
            None,
            None,
            flags=flags,
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12),
        )

    rms, matrix, dist, rvecs, tvecs, std, *_ = solve(cv2.CALIB_FIX_K3)
    reach = _reach(image_points, matrix)
    corner = math.hypot(
        max(matrix[0, 2], width - 1 - matrix[0, 2]) / matrix[0, 0],
        max(matrix[1, 2], height - 1 - matrix[1, 2]) / matrix[1, 1],
    )
    held = reach < K2_REACH * corner
    note = ""
    if held:
        rms, matrix, dist, rvecs, tvecs, std, *_ = solve(cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K2)
        note = (
            f"k2 held at 0: the board's corners reach {reach:.3f} of the focal length from the "
            f"principal point, the image's corner {corner:.3f}: k2 would be extrapolated "
            f"(it is fitted from {K2_REACH:.0%} of the way out); k1 carries the radial "
            "distortion"
        )
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    sigma = {
        n: float(s)
        for n, s in zip(names, std.reshape(-1), strict=False)
        if not (held and n == "k2")
    }
    d = [float(x) for x in np.asarray(dist).reshape(-1)[:5]]
    d += [0.0] * (5 - len(d))
    intrinsics = Intrinsics(
        width,
        height,
        float(matrix[0, 0]),
        float(matrix[1, 1]),
        float(matrix[0, 2]),
        float(matrix[1, 2]),
        (d[0], d[1], d[2], d[3], d[4]),
    )
    return Solved(
        intrinsics,
        float(rms),
        sigma,
        tuple(np.asarray(r, dtype=np.float64).reshape(3) for r in rvecs),
        tuple(np.asarray(v, dtype=np.float64).reshape(3) for v in tvecs),
        held,
        note,
    )


def _reach(image_points: list[Any], matrix: FloatArray) -> float:
    """The farthest detected corner from the principal point, in units of the focal length."""
    points = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in image_points])
    x = (points[:, 0] - matrix[0, 2]) / matrix[0, 0]
    y = (points[:, 1] - matrix[1, 2]) / matrix[1, 1]
    return float(np.sqrt(np.max(x * x + y * y)))


def _sensor_size(session: Session, path: Path) -> tuple[int, int]:
    """Width and height in photosites of the frames (from the decoded image)."""
    image = decode(path, demosaic=True, check=False)
    h, w = image.shape
    return int(w), int(h)
