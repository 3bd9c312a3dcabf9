"""The instrument's calibration: one value, one TOML file.

Radiometry reads a :class:`Calibration`; the procedures in ``calib/`` measure
one; on the simulated rig ``sim.scene.true_calibration(scene)`` writes the
scene's *true* one (named so) until those procedures replace it.  Every run
stores the calibration it used.

What it holds, and the units
----------------------------
* ``intrinsics``: the camera matrix (fx, fy, cx, cy in photosites of the full
  sensor) and OpenCV's distortion (k1, k2, p1, p2, k3), with the sensor size.
* ``sample_pose``: the sample frame's pose in the camera frame at a reference
  joint configuration (rotation as a Rodrigues vector, translation in metres),
  with those joint angles.  Only needed where geometry is taken from images
  rather than from the rig's kinematics.
* ``light``: the reference irradiance ``E_ref`` per channel at distance
  ``d_ref`` (metres) at normal incidence, in *camera units*: the normalised
  linear signal per second of exposure at the reference ISO that a surface of
  BRDF 1/sr would return per unit solid angle.  A perfect white diffuser
  (albedo rho) reads ``rho E_ref / pi`` in those units, which is how the white
  reference measures it.  Radiometry then turns a normalised radiance ``L`` into
  a BRDF value ``L / E_i`` with ``E_i = E_ref (d_ref / d)^2 cos theta_i``.
* ``sensor``: the reference ISO for exposure normalisation
  (``signal / (t * iso / iso_reference)``), the conversion gain at that ISO in
  electrons per normalised unit (full scale = 1; at ISO ``iso`` it is
  ``gain_e * iso_reference / iso``) and the read noise in electrons: the noise
  model that weights HDR merges.
* ``dark`` and ``flat``: optional paths (relative to the calibration file) to
  a dark frame (normalised units per second) and a flat field (unit mean),
  ``.npy`` arrays at superpixel resolution.
* ``camera_mount``: the camera's small rotation on its arm (a Rodrigues
  vector, radians, in the camera frame): the camera's true axes are
  ``R_kin @ R(camera_mount)``, ``R_kin`` the axes the rig's kinematics give
  (:meth:`gonio.rig.Rig.camera_pose`).  ``calib/kinematic`` measures it with
  the intrinsics it goes with: a principal point measured a few photosites
  off (it is weakly determined with a narrow lens) tilts every pixel ray by
  the same small angle, and the mount rotation measured through those
  intrinsics takes that tilt back out.  :meth:`Calibration.camera_axes`
  applies it.
* ``hot_pixels``: optional path to a boolean ``.npy`` map at superpixel
  resolution ((h, w), or (h, w, C) per channel), True where the dark frames
  found a hot pixel: radiometry leaves those values out (the dark frame
  subtracts a hot pixel's mean excess but not its extra noise, nor the
  random telegraph jumps many of them make).
* ``camera_to_xyz``: 3x3 matrix from *white-balanced* camera RGB to CIE XYZ.
  White-balanced camera RGB is each channel divided by that channel's white
  reference: a radiance divided by ``E_ref``, which for a BRDF value is the
  value itself (its channels are already over their own irradiance), so a
  diffuser's white-balanced RGB is its per-channel reflectance factor, BRDF
  times pi.  The matrix maps that to the XYZ of the material under D65,
  relative to a perfect white diffuser (Y = 1): one matrix turns BRDF samples
  into XYZ BRDFs (:func:`gonio.radiometry.brdf_colour`), and it does not go
  stale when the light's intensity (``E_ref``) is remeasured.  Measured from
  a colour chart by ``gonio calib radiometric``; identity (and unused) for a
  monochrome camera.
* ``date``, ``source`` (``"true (simulator)"`` or the procedure that measured
  it) and ``captures``: what it came from.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from gonio.config import ConfigModel, load_toml, validate
from gonio.errors import ConfigError

__all__ = [
    "Calibration",
    "Intrinsics",
    "LightReference",
    "SamplePose",
    "SensorModel",
    "load_calibration",
    "rotation_matrix",
    "save_calibration",
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera with OpenCV distortion, in photosites of the full sensor."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SamplePose:
    """The sample frame in the camera frame, at the joint angles it was measured at."""

    rvec: tuple[float, float, float]
    tvec_m: tuple[float, float, float]
    joints_deg: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class LightReference:
    """Reference irradiance per channel (camera units) at ``d_ref_m`` metres, normal incidence."""

    e_ref: tuple[float, ...]
    d_ref_m: float

    def irradiance(self, distance_m: np.ndarray, cos_theta_i: np.ndarray) -> np.ndarray:
        """``E_ref (d_ref / d)^2 cos theta_i``, (N, C) for N distances and cosines."""
        d = np.asarray(distance_m, dtype=np.float64)
        c = np.clip(np.asarray(cos_theta_i, dtype=np.float64), 0.0, 1.0)
        scale = (self.d_ref_m / d) ** 2 * c
        return scale[:, None] * np.asarray(self.e_ref, dtype=np.float64)[None, :]


@dataclass(frozen=True)
class SensorModel:
    """Exposure normalisation and the noise model of the sensor.

    Attributes
    ----------
    iso_reference:
        The ISO at which normalised signal = linear signal / exposure time.
    gain_e:
        Electrons per normalised unit (full scale 1) at the reference ISO.
    read_noise_e:
        Read noise in electrons (taken as the same at every ISO).
    """

    iso_reference: int = 100
    gain_e: float = 10000.0
    read_noise_e: float = 3.0

    def gain_at(self, iso: float) -> float:
        """Electrons per normalised unit at ``iso``."""
        return self.gain_e * self.iso_reference / iso

    def variance(self, signal: np.ndarray, iso: float) -> np.ndarray:
        """Variance of a normalised linear signal (not yet divided by exposure) at ``iso``.

        ``signal / g + (read_noise_e / g)^2`` with ``g`` = :meth:`gain_at` ``(iso)``:
        shot noise (negative signals count as zero) plus read noise.
        """
        g = self.gain_at(iso)
        shot = np.maximum(np.asarray(signal, dtype=np.float64), 0.0) / g
        return shot + (self.read_noise_e / g) ** 2


@dataclass(frozen=True)
class Calibration:
    """Everything radiometry needs to know about the instrument (see the module docstring)."""

    intrinsics: Intrinsics
    light: LightReference
    sensor: SensorModel = field(default_factory=SensorModel)
    camera_to_xyz: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0),
    )
    sample_pose: SamplePose | None = None
    camera_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dark: Path | None = None
    flat: Path | None = None
    hot_pixels: Path | None = None
    date: str = ""
    source: str = ""
    captures: tuple[str, ...] = ()

    def camera_axes(self, rotation: np.ndarray) -> np.ndarray:
        """The camera's true axes (columns, sample frame) from the kinematics' ``rotation``."""
        return np.asarray(rotation, dtype=np.float64) @ rotation_matrix(self.camera_mount)

    def with_(self, **changes: Any) -> Calibration:
        """A copy with some fields replaced (procedures update their own part)."""
        return replace(self, **changes)


def rotation_matrix(rvec: Sequence[float]) -> np.ndarray:
    """The 3x3 rotation of a Rodrigues vector (axis times angle, radians), as OpenCV's."""
    r = np.asarray(rvec, dtype=np.float64)
    angle = float(np.linalg.norm(r))
    k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if angle < 1e-8:  # second order: exact to rounding for the mount's small angles
        return np.eye(3) + k + 0.5 * (k @ k)
    k /= angle
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


# --------------------------------------------------------------------------- the file


class _IntrinsicsFile(ConfigModel):
    width: int = Field(gt=0, description="an integer > 0, photosites")
    height: int = Field(gt=0, description="an integer > 0, photosites")
    fx: float = Field(gt=0.0, description="a number > 0, focal length in photosites")
    fy: float = Field(gt=0.0, description="a number > 0, focal length in photosites")
    cx: float = Field(description="a number, principal point x in photosites")
    cy: float = Field(description="a number, principal point y in photosites")
    distortion: list[float] = Field(
        [0.0] * 5, min_length=5, max_length=5, description="[k1, k2, p1, p2, k3] (OpenCV)"
    )


class _PoseFile(ConfigModel):
    rvec: list[float] = Field(min_length=3, max_length=3, description="a Rodrigues vector")
    tvec_m: list[float] = Field(min_length=3, max_length=3, description="[x, y, z] in metres")
    joints_deg: dict[str, float] = Field(default_factory=dict, description="joint -> degrees")


class _LightFile(ConfigModel):
    e_ref: list[float] = Field(min_length=1, description="one number > 0 per channel, camera units")
    d_ref_m: float = Field(gt=0.0, description="a number > 0, metres")


class _SensorFile(ConfigModel):
    iso_reference: int = Field(100, gt=0, description="an integer > 0")
    gain_e: float = Field(10000.0, gt=0.0, description="a number > 0, electrons per full scale")
    read_noise_e: float = Field(3.0, ge=0.0, description="a number >= 0, electrons")


class _CalibrationFile(ConfigModel):
    date: str = Field("", description="an ISO 8601 date")
    source: str = Field("", description="what produced this calibration")
    captures: list[str] = Field(default_factory=list, description="a list of capture names")
    intrinsics: _IntrinsicsFile = Field(description="an [intrinsics] table")
    light: _LightFile = Field(description="a [light] table with e_ref and d_ref_m")
    sensor: _SensorFile = Field(default_factory=_SensorFile, description="a [sensor] table")  # type: ignore[arg-type]
    camera_to_xyz: list[list[float]] = Field(
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        min_length=3,
        max_length=3,
        description="a 3x3 matrix, rows of three numbers",
    )
    sample_pose: _PoseFile | None = Field(None, description="a [sample_pose] table")
    camera_mount: list[float] = Field(
        [0.0, 0.0, 0.0],
        min_length=3,
        max_length=3,
        description="a Rodrigues vector [x, y, z] in radians, the camera's rotation on its arm",
    )
    dark: str | None = Field(None, description="a path to a .npy dark frame")
    flat: str | None = Field(None, description="a path to a .npy flat field")
    hot_pixels: str | None = Field(None, description="a path to a .npy boolean hot-pixel map")


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read a calibration TOML file.

    Raises
    ------
    ConfigError
        Unreadable, not TOML, or not a calibration (one line: file, key, what is accepted).
    """
    path = Path(path)
    f = validate(path, load_toml(path), _CalibrationFile)
    for row in f.camera_to_xyz:
        if len(row) != 3:
            raise ConfigError(f"{path}: camera_to_xyz: expected 3 rows of 3 numbers (got {row})")
    if any(not (v > 0 and math.isfinite(v)) for v in f.light.e_ref):
        raise ConfigError(f"{path}: light.e_ref: expected numbers > 0 (got {f.light.e_ref})")
    base = path.parent
    return Calibration(
        intrinsics=Intrinsics(
            f.intrinsics.width,
            f.intrinsics.height,
            f.intrinsics.fx,
            f.intrinsics.fy,
            f.intrinsics.cx,
            f.intrinsics.cy,
            tuple(f.intrinsics.distortion),  # type: ignore[arg-type]
        ),
        light=LightReference(tuple(f.light.e_ref), f.light.d_ref_m),
        sensor=SensorModel(f.sensor.iso_reference, f.sensor.gain_e, f.sensor.read_noise_e),
        camera_to_xyz=tuple(tuple(r) for r in f.camera_to_xyz),  # type: ignore[misc]
        camera_mount=tuple(f.camera_mount),  # type: ignore[arg-type]
        sample_pose=None
        if f.sample_pose is None
        else SamplePose(
            tuple(f.sample_pose.rvec),  # type: ignore[arg-type]
            tuple(f.sample_pose.tvec_m),  # type: ignore[arg-type]
            dict(f.sample_pose.joints_deg),
        ),
        dark=None if f.dark is None else base / f.dark,
        flat=None if f.flat is None else base / f.flat,
        hot_pixels=None if f.hot_pixels is None else base / f.hot_pixels,
        date=f.date,
        source=f.source,
        captures=tuple(f.captures),
    )


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write a non-finite number ({v}) to a calibration file")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, Sequence):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(name: str, items: dict[str, Any]) -> list[str]:
    lines = [f"[{name}]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in items.items() if v is not None]
    return [*lines, ""]


def save_calibration(calibration: Calibration, path: str | os.PathLike[str]) -> Path:
    """Write ``calibration`` as TOML (atomically: a temporary file, then a rename)."""
    path = Path(path)
    c = calibration
    top = {
        "date": c.date,
        "source": c.source,
        "captures": list(c.captures),
        "camera_to_xyz": [list(map(float, r)) for r in c.camera_to_xyz],
        "camera_mount": [float(x) for x in c.camera_mount],
    }
    if c.dark is not None:
        top["dark"] = os.path.relpath(c.dark, path.parent)
    if c.flat is not None:
        top["flat"] = os.path.relpath(c.flat, path.parent)
    if c.hot_pixels is not None:
        top["hot_pixels"] = os.path.relpath(c.hot_pixels, path.parent)
    lines = ["# gonio calibration", *[f"{k} = {_toml_value(v)}" for k, v in top.items()], ""]
    i = c.intrinsics
    lines += _table(
        "intrinsics",
        {
            "width": i.width,
            "height": i.height,
            "fx": float(i.fx),
            "fy": float(i.fy),
            "cx": float(i.cx),
            "cy": float(i.cy),
            "distortion": [float(d) for d in i.distortion],
        },
    )
    lines += _table(
        "light", {"e_ref": [float(e) for e in c.light.e_ref], "d_ref_m": c.light.d_ref_m}
    )
    s = c.sensor
    lines += _table(
        "sensor",
        {
            "iso_reference": s.iso_reference,
            "gain_e": float(s.gain_e),
            "read_noise_e": float(s.read_noise_e),
        },
    )
    if c.sample_pose is not None:
        p = c.sample_pose
        lines += _table(
            "sample_pose",
            {"rvec": [float(x) for x in p.rvec], "tvec_m": [float(x) for x in p.tvec_m]},
        )
        if p.joints_deg:
            lines += _table(
                "sample_pose.joints_deg", {k: float(v) for k, v in p.joints_deg.items()}
            )
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines), encoding="utf-8")
    os.replace(tmp, path)
    return path
