"""Radiometric calibration: dark frames, flat field, linearity and the white reference.

Each procedure takes a :class:`calib.session.Session` (the rig's devices, the
ledger, the frames folder) and returns a frozen result; :func:`calibrate` runs
them in order (dark, flat, white reference, linearity) and returns the updated
:class:`gonio.calibration.Calibration` (its ``light``, ``dark`` and ``flat``)
with the figures.  Units are those of :mod:`gonio.calibration`: *normalised*
linear signal (0 black, 1 full scale) per second of exposure at the reference
ISO, at superpixel resolution.

Procedures and decisions
------------------------
* **Dark** (lens cap on, light off): ``frames`` frames at each (exposure, ISO)
  asked for, averaged; the dark *rate* of each setting is its mean divided by
  ``t iso / iso_reference``, and the stored dark frame is the rate of the
  setting with the most signal (the longest), the least noisy.  Hot pixels:
  superpixel channels whose rate exceeds the median by more than
  :data:`HOT_SIGMA` robust standard deviations (1.4826 MAD, floored at the
  quantisation noise of the mean); the map is written as ``hot-pixels.npy``
  beside the dark frame (the calibration file has no key for it: the dark
  frame already subtracts their excess).
* **Flat field** (a uniform source filling the field, a light box on the
  lens): exposure found automatically (its 99.5th percentile at
  :data:`TARGET_LEVEL` of full scale), ``frames`` frames averaged,
  dark-subtracted, each channel divided by its own mean (unit mean, as the
  calibration file requires).  A saturated flat frame is an error.
* **White reference** (a diffuse target of known reflectance ``albedo`` in the
  sample's place, light on, at the reference pose: light at the normal, the
  camera at :data:`REFERENCE_CAMERA_PITCH_DEG`): frames merged, dark- and
  flat-corrected as an acquisition's, turned into BRDF patches by
  :func:`gonio.radiometry.sample_patches` with a *unit* ``E_ref``, so each
  patch's value is ``albedo E_ref / pi`` with every pixel's own near-field
  distance and cosine already divided out: ``E_ref = pi f / albedo``, averaged
  over the patches; its uncertainty is the patches' standard error.  Any
  saturated pixel on the target is an error that says to shorten the
  exposure.  ``d_ref`` is the light arm's length.  The geometry (pixel rays)
  comes from the base calibration's intrinsics: run ``gonio calib geometric``
  first on a real rig.
* **Linearity**: the white target at a series of exposures spanning
  :data:`LINEARITY_LEVELS` of full scale; the mean of its brightest channel
  against exposure is fitted by a line through the origin over the frames
  below 0.8 of full scale; the largest relative deviation of those frames is
  the figure that passes or fails (:data:`LINEARITY_LIMIT`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.session import Session, provenance
from gonio.calibration import Calibration, LightReference
from gonio.errors import CaptureError
from gonio.radiometry import Exposure, decode, exposure_scale, merge_bracket, sample_patches

__all__ = [
    "DarkResult",
    "FlatResult",
    "LinearityResult",
    "RadiometricResult",
    "WhiteResult",
    "calibrate",
    "dark_frames",
    "flat_field",
    "linearity",
    "white_reference",
]

FloatArray = NDArray[np.float64]

HOT_SIGMA = 8.0
TARGET_LEVEL = 0.5
REFERENCE_CAMERA_PITCH_DEG = 40.0
LINEARITY_LEVELS = (0.05, 0.1, 0.2, 0.4, 0.6, 0.75)
LINEARITY_LIMIT = 0.01
#: The white reference's patches may scatter (relative standard deviation) at most this.
WHITE_SPREAD_LIMIT = 0.02


@dataclass(frozen=True)
class DarkResult:
    """Dark frames.

    Attributes
    ----------
    rate:
        (h, w, C) dark signal, normalised units per second at the reference ISO.
    hot:
        (h, w) True at hot superpixels.
    settings:
        Per (exposure_s, iso): the mean dark rate over the sensor.
    files:
        The frames.
    """

    rate: FloatArray
    hot: NDArray[np.bool_]
    settings: tuple[tuple[float, int, float], ...]
    files: tuple[Path, ...]


@dataclass(frozen=True)
class FlatResult:
    """Flat field: ``flat`` (h, w, C), unit mean per channel; ``rms`` its relative spread."""

    flat: FloatArray
    exposure_s: float
    rms: float
    files: tuple[Path, ...]


@dataclass(frozen=True)
class WhiteResult:
    """White reference: ``e_ref`` per channel (camera units) at ``d_ref_m``, normal incidence.

    ``sigma`` is the standard error of each channel's mean over ``patches``
    patches and ``spread`` their relative standard deviation.
    """

    e_ref: tuple[float, ...]
    sigma: tuple[float, ...]
    spread: tuple[float, ...]
    d_ref_m: float
    exposure_s: float
    patches: int
    joints: dict[str, float]
    files: tuple[Path, ...]


@dataclass(frozen=True)
class LinearityResult:
    """Signal against exposure: a line through the origin, its largest deviation."""

    exposures_s: tuple[float, ...]
    signal: tuple[float, ...]
    slope: float
    max_deviation: float
    linear_up_to: float
    files: tuple[Path, ...]


@dataclass(frozen=True)
class RadiometricResult:
    """All of it, and the calibration it gives."""

    calibration: Calibration
    dark: DarkResult
    flat: FlatResult
    white: WhiteResult
    linearity: LinearityResult | None
    passes: bool
    problems: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        w = self.white
        out: dict[str, Any] = {
            "passes": self.passes,
            "problems": list(self.problems),
            "E_ref": list(w.e_ref),
            "E_ref_sigma": list(w.sigma),
            "E_ref_spread": list(w.spread),
            "d_ref_m": w.d_ref_m,
            "white_exposure_s": w.exposure_s,
            "white_patches": w.patches,
            "flat_rms": self.flat.rms,
            "flat_exposure_s": self.flat.exposure_s,
            "dark_rate": [
                {"exposure_s": t, "iso": iso, "mean_rate": r} for t, iso, r in self.dark.settings
            ],
            "hot_pixels": int(self.dark.hot.sum()),
            "dark": str(self.calibration.dark),
            "flat": str(self.calibration.flat),
        }
        if self.linearity is not None:
            out["linearity_max_deviation"] = self.linearity.max_deviation
            out["linear_up_to"] = self.linearity.linear_up_to
        return out


# --------------------------------------------------------------------------- helpers


def _mean_frames(session: Session, name: str, exposure_s: float, iso: int, n: int) -> Any:
    """Capture ``n`` frames; (mean data (h, w, C), any-saturated (h, w, C), files)."""
    total: FloatArray | None = None
    saturated: NDArray[np.bool_] | None = None
    files = []
    for _ in range(n):
        info = session.capture(name, exposure_s, iso)
        image = decode(info.path, check=False)
        files.append(info.path)
        data = image.data
        total = data.copy() if total is None else total + data
        sat = image.saturated_channels
        saturated = sat.copy() if saturated is None else saturated | sat
    assert total is not None
    assert saturated is not None
    return total / n, saturated, tuple(files)


def _stamp() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


# --------------------------------------------------------------------------- dark


def dark_frames(
    session: Session,
    settings: Sequence[tuple[float, int]] = ((10.0, 100),),
    frames: int = 4,
) -> DarkResult:
    """Dark frames at each (exposure_s, iso), averaged; the hot-pixel map (module docstring)."""
    if not settings:
        raise CaptureError("dark frames: no (exposure, ISO) settings given; give at least one")
    sensor = _sensor(session)
    session.light(False)
    session.place("cap", "put the lens cap on (dark frames), then press Enter")
    rates = []
    files: list[Path] = []
    best: tuple[float, FloatArray] | None = None
    for exposure_s, iso in settings:
        mean, _, got = _mean_frames(
            session, f"dark-{exposure_s:g}s-iso{iso}", exposure_s, iso, frames
        )
        files += got
        a = exposure_scale(exposure_s, iso, sensor)
        rate = mean / a
        rates.append((float(exposure_s), int(iso), float(rate.mean())))
        if best is None or a > best[0]:
            best = (a, rate)
    assert best is not None
    a, rate = best
    image = decode(files[-1], check=False)
    step = image.quantisation_step() / a / math.sqrt(frames * 12.0)
    median = np.median(rate, axis=(0, 1))
    mad = 1.4826 * np.median(np.abs(rate - median), axis=(0, 1))
    sigma = np.maximum(mad, step)
    hot = np.any(rate > median + HOT_SIGMA * sigma, axis=-1)
    return DarkResult(rate, hot, tuple(rates), tuple(files))


def _sensor(session: Session) -> Any:
    base = session.devices.true_calibration
    if base is not None:
        return base.sensor
    from gonio.calibration import SensorModel

    return SensorModel()


# --------------------------------------------------------------------------- flat


def flat_field(
    session: Session,
    dark: FloatArray | None,
    frames: int = 8,
    iso: int = 100,
    radiance: float = 1.0,
) -> FlatResult:
    """The flat field from a uniform source (module docstring); ``radiance``: the simulator's."""
    sensor = _sensor(session)
    session.place(
        "uniform",
        "put the flat-field light box over the lens and switch it on, then press Enter",
        radiance=(float(radiance),),
    )
    t = session.meter("flat", iso, TARGET_LEVEL, 1e-3)
    mean, saturated, files = _mean_frames(session, "flat", t, iso, frames)
    if saturated.any():
        raise CaptureError(
            f"flat field: {int(saturated.any(axis=-1).sum())} pixels saturated at {t:.4g} s; "
            "dim the light box"
        )
    a = exposure_scale(t, iso, sensor)
    rate = mean / a
    if dark is not None:
        rate = rate - dark
    means = rate.mean(axis=(0, 1))
    if not np.all(means > 0):
        raise CaptureError("flat field: no signal in some channel; is the light box on?")
    flat = rate / means
    if not np.all(flat > 0):
        raise CaptureError(
            "flat field: some pixels read no light; the source must fill the whole field"
        )
    return FlatResult(flat, t, float(flat.std()), files)


# --------------------------------------------------------------------------- white


def reference_joints(session: Session) -> dict[str, float]:
    """The white reference's pose: light at the normal, camera tilted, in the light's plane."""
    return {
        "sample_yaw": 0.0,
        "light_pitch": 0.0,
        "camera_yaw": 0.0,
        "camera_pitch": math.radians(REFERENCE_CAMERA_PITCH_DEG),
    }


def _white_frames(
    session: Session, albedo: float, size_m: float
) -> tuple[dict[str, float], Any, Any, Any]:
    session.place(
        "white",
        f"put the white reference (reflectance {albedo:g}, {size_m * 1000:g} mm) in the sample "
        "holder, then press Enter",
        albedo=float(albedo),
        size_m=float(size_m),
    )
    session.light(True)
    joints = session.move(reference_joints(session))
    rotation, centre = session.rig.camera_pose(joints)
    light_pos = session.rig.forward(joints).light_pos
    return joints, rotation, centre, light_pos


def white_reference(
    session: Session,
    base: Calibration,
    dark: FloatArray | None,
    flat: FloatArray | None,
    *,
    albedo: float = 0.99,
    size_m: float = 0.05,
    exposure_s: float | None = None,
    iso: int = 100,
    frames: int = 4,
    grid: int = 6,
) -> WhiteResult:
    """``E_ref`` per channel from a diffuse target of reflectance ``albedo`` (module docstring).

    Raises
    ------
    CaptureError
        The target is saturated (shorten the exposure), or nothing of it is seen.
    """
    if not 0.0 < albedo <= 1.0:
        raise CaptureError(f"white reference: albedo {albedo}; expected a reflectance in (0, 1]")
    joints, rotation, centre, light_pos = _white_frames(session, albedo, size_m)
    d_ref = float(session.rig.config.arms.light.distance)
    unit = base.with_(light=LightReference((1.0,) * len(base.light.e_ref), d_ref))
    if exposure_s is None:
        exposure_s = session.meter("white", iso, TARGET_LEVEL, 1e-3)
    images = []
    for _ in range(frames):
        info = session.capture("white", exposure_s, iso)
        images.append(Exposure(decode(info.path, check=False), info.exposure_s, info.iso))
    files = tuple(e.image.path for e in images)
    saturated = sum(int(e.image.saturated.sum()) for e in images)
    if saturated:
        raise CaptureError(
            f"white reference: {saturated} pixels saturated at {exposure_s:.4g} s (ISO {iso}); "
            "shorten the exposure (or leave it out to have it metered) or dim the light"
        )
    radiance = merge_bracket(images, base.sensor, dark=dark, flat=flat)
    patches = sample_patches(radiance, unit, rotation, centre, light_pos, size_m, (grid, grid))
    values = patches.samples.value
    if len(values) < 4:
        raise CaptureError(
            f"white reference: only {len(values)} patches of the target are in view; "
            "is it in the sample holder and lit?"
        )
    e = np.pi * values / albedo
    mean = e.mean(axis=0)
    spread = e.std(axis=0, ddof=1) / mean
    sigma = e.std(axis=0, ddof=1) / math.sqrt(len(e))
    return WhiteResult(
        tuple(float(x) for x in mean),
        tuple(float(x) for x in sigma),
        tuple(float(x) for x in spread),
        d_ref,
        float(exposure_s),
        len(e),
        joints,
        files,
    )


# --------------------------------------------------------------------------- linearity


def linearity(
    session: Session,
    white: WhiteResult,
    dark: FloatArray | None,
    iso: int = 100,
) -> LinearityResult:
    """Signal against exposure of the white target (left in place by :func:`white_reference`)."""
    sensor = _sensor(session)
    t_half = white.exposure_s / TARGET_LEVEL  # exposure that would put the peak at full scale
    exposures, signal, files = [], [], []
    for level in LINEARITY_LEVELS:
        t = t_half * level
        info = session.capture(f"linearity-{level:g}", t, iso)
        image = decode(info.path, check=False)
        data = image.data
        if dark is not None:
            data = data - dark * exposure_scale(t, iso, sensor)
        brightest = int(np.argmax(data.mean(axis=(0, 1))))
        channel = data[..., brightest]
        lit = channel > 0.5 * np.percentile(channel, 99.5)
        exposures.append(t)
        signal.append(float(channel[lit].mean()) if lit.any() else 0.0)
        files.append(info.path)
    x, y = np.asarray(exposures), np.asarray(signal)
    use = y < 0.8
    if use.sum() < 2:
        raise CaptureError("linearity: fewer than two frames below 0.8 of full scale")
    slope = float((x[use] * y[use]).sum() / (x[use] ** 2).sum())
    deviation = np.abs(y / (slope * x) - 1.0)
    ok = deviation <= LINEARITY_LIMIT
    linear_up_to = float(y[ok].max()) if ok.any() else 0.0
    return LinearityResult(
        tuple(exposures),
        tuple(signal),
        slope,
        float(deviation[use].max()),
        linear_up_to,
        tuple(files),
    )


# --------------------------------------------------------------------------- all of it


def calibrate(
    session: Session,
    base: Calibration,
    out_dir: Path,
    *,
    albedo: float = 0.99,
    size_m: float = 0.05,
    exposure_s: float | None = None,
    dark_settings: Sequence[tuple[float, int]] = ((10.0, 100),),
    frames: int = 4,
    check_linearity: bool = True,
) -> RadiometricResult:
    """Dark, flat, white reference (and linearity); ``base`` updated, references in ``out_dir``.

    The dark frame and flat field are written as ``dark.npy`` and ``flat.npy``
    (and ``hot-pixels.npy``) in ``out_dir``; the calibration returned points at
    them, with ``E_ref`` and ``d_ref`` from the white reference, today's date,
    ``source`` and ``captures`` from :func:`calib.session.provenance`.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dark = dark_frames(session, dark_settings, frames)
    flat = flat_field(session, dark.rate, frames=2 * frames)
    white = white_reference(
        session,
        base,
        dark.rate,
        flat.flat,
        albedo=albedo,
        size_m=size_m,
        exposure_s=exposure_s,
        frames=frames,
    )
    lin = linearity(session, white, dark.rate) if check_linearity else None
    session.light(False)
    dark_path, flat_path = out_dir / "dark.npy", out_dir / "flat.npy"
    np.save(dark_path, dark.rate)
    np.save(flat_path, flat.flat)
    np.save(out_dir / "hot-pixels.npy", dark.hot)
    problems = []
    if max(white.spread) > WHITE_SPREAD_LIMIT:
        problems.append(
            f"the white reference's patches scatter by {max(white.spread):.2%} "
            f"(limit {WHITE_SPREAD_LIMIT:.0%}): is the target uniform, flat and clean?"
        )
    if lin is not None and lin.max_deviation > LINEARITY_LIMIT:
        problems.append(
            f"the sensor deviates from linear by {lin.max_deviation:.2%} below 0.8 of full scale "
            f"(limit {LINEARITY_LIMIT:.0%})"
        )
    files = [*dark.files, *flat.files, *white.files, *(lin.files if lin else ())]
    source, captures = provenance(base.source, base.captures, "radiometric", files)
    calibration = base.with_(
        light=LightReference(white.e_ref, white.d_ref_m),
        dark=dark_path,
        flat=flat_path,
        date=_stamp(),
        source=source,
        captures=captures,
    )
    return RadiometricResult(calibration, dark, flat, white, lin, not problems, tuple(problems))
