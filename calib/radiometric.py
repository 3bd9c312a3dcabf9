"""Radiometric calibration: dark frames, flat field, white reference, linearity and colour.

Each procedure takes a :class:`calib.session.Session` (the rig's devices, the
ledger, the frames folder) and returns a frozen result; :func:`calibrate` runs
them in order (dark, flat, white reference, linearity, colour chart) and
returns the updated :class:`gonio.calibration.Calibration` (its ``light``,
``dark``, ``flat`` and ``camera_to_xyz``) with the figures.  Units are those
of :mod:`gonio.calibration`: *normalised* linear signal (0 black, 1 full
scale) per second of exposure at the reference ISO, at superpixel resolution.

Procedures and decisions
------------------------
* **Dark** (lens cap on, light off): ``frames`` frames at each (exposure, ISO)
  asked for, averaged; the dark *rate* of each setting is its mean divided by
  ``t iso / iso_reference``, and the stored dark frame is the rate of the
  setting with the most signal (the longest), the least noisy.  Every other
  setting's mean is checked against that rate (``DarkResult.excess``): dark
  current scales with exposure, an offset does not, and a setting that
  strays by more than :data:`DARK_EXCESS_LIMIT` of full scale fails the
  calibration (a black level the RAW files misstate; give a short setting
  such as the plans' 1 ms with ``--dark`` to see it).  Hot pixels:
  superpixel channels whose rate exceeds the median by more than
  :data:`HOT_SIGMA` robust standard deviations (1.4826 MAD, floored at the
  quantisation noise of the mean); the map is written as ``hot-pixels.npy``
  beside the dark frame and named by the calibration's ``hot_pixels``, so
  radiometry leaves those superpixels out.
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
  over the patches; its uncertainty is the patches' standard error.  Only the
  target's central part is used (:data:`WHITE_EDGE` of its side left out
  along each edge): with the intrinsics measured on the gold scene's 20 mm
  lens the image of the target sits about a millimetre off, which put the
  holder's dark edge into the outer patches and biased ``E_ref`` by -0.25 %
  (-0.006 % with the margin).  Any saturated pixel on the target is an error
  that says to shorten the exposure.  ``d_ref`` is the light arm's length.
  The geometry (pixel rays) comes from the base calibration's intrinsics and
  camera mount: run ``gonio calib geometric`` and ``kinematic`` first on a
  real rig.
* **Linearity**: the white target at a series of exposures spanning
  :data:`LINEARITY_LEVELS` of full scale; the mean of its brightest channel
  against exposure is fitted by a line through the origin over the frames
  below :data:`LINEARITY_FIT_RANGE` of full scale; the largest relative deviation of those frames is
  the figure that passes or fails (:data:`LINEARITY_LIMIT`).
* **Colour** (colour cameras only; a monochrome one skips it and keeps its
  identity ``camera_to_xyz``, unused): a colour chart (:data:`CHART`, the
  ColorChecker's 24 patches with colour-science's spectral data, laid out as
  :class:`ChartLayout` says: 30 x 20 mm by default) in the sample holder at
  the white reference's pose and exposure (so its white patch reads below
  the white target's level: never saturated), ``frames`` frames merged,
  dark- and flat-corrected.  It is located from the image (the shift of
  its patch-and-black pattern on the sample plane, through the base
  intrinsics and the rig's camera pose, that gives the most contrast: a
  geometry error or a chart placed a little off centre is found, up to half
  a pitch), each patch's central 4 x 4 cells of :data:`CHART_CELLS` per
  pitch (the central 40 % of the pitch, half the patch's side: a pixel
  there, with the neighbour that brings its red or blue to the superpixel
  centre, stays a millimetre off the black on the default chart, where a
  tenth of a millimetre of location error with the central 60 % biased the
  red of some rows by 1 %) are turned into BRDF values by
  :func:`gonio.radiometry.sample_patches` with the measured ``E_ref``, and
  pi times that is the patch's *white-balanced* camera RGB (its reflectance
  factor per camera channel: a white of reflectance 1 would read 1, 1, 1).
  The 3x3 matrix is the least-squares fit of those 24 to the chart's XYZ
  under D65 (CIE 1931 2 degree observer, white diffuser Y = 1):
  colour-science's ``matrix_colour_correction`` (Cheung 2004, 3 terms: a
  plain linear fit, unweighted; the patches' noise, 0.1-1 %, is far below
  the fit's residual, which comes from a camera whose sensitivities are not
  a linear mix of the colour-matching functions).  Figures: the CIE 2000
  colour difference of each patch (Lab under D65), mean and max; it passes
  when the mean is at most :data:`COLOUR_DELTA_E_LIMIT`.  A chart saturated,
  too dark, not found (too little contrast between the patches and the black
  between them: the white target or nothing in the holder) or the wrong way
  up (its neutral row not darkening from white to black) is an error that
  says what to do; a patch whose central cells differ by more than
  :data:`CHART_SPREAD_LIMIT` (a chart rotated, of another size, or not flat)
  fails the calibration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from calib.session import Session, provenance, stamp
from gonio import optics
from gonio.calibration import Calibration, LightReference
from gonio.errors import CaptureError
from gonio.radiometry import (
    Exposure,
    Radiance,
    colour_science,
    decode,
    exposure_scale,
    merge_bracket,
    sample_patches,
)

__all__ = [
    "ChartLayout",
    "ColourResult",
    "DarkResult",
    "FlatResult",
    "LinearityResult",
    "RadiometricResult",
    "WhiteResult",
    "calibrate",
    "chart_spectra",
    "chart_xyz",
    "colour_chart",
    "dark_frames",
    "delta_e_2000",
    "flat_field",
    "linearity",
    "white_reference",
]

FloatArray = NDArray[np.float64]

HOT_SIGMA = 8.0
TARGET_LEVEL = 0.5
REFERENCE_CAMERA_PITCH_DEG = 40.0
#: Fractions of full scale: a dark setting whose mean strays further from the dark rate fails.
DARK_EXCESS_LIMIT = 1e-4
#: Fraction of the white reference's side left out along each edge.
WHITE_EDGE = 0.1
LINEARITY_LEVELS = (0.05, 0.1, 0.2, 0.4, 0.6, 0.75)
LINEARITY_LIMIT = 0.01
#: The linearity line is fitted to (and judged on) the frames below this fraction of full scale.
LINEARITY_FIT_RANGE = 0.8
#: The white reference's patches may scatter (relative standard deviation) at most this.
WHITE_SPREAD_LIMIT = 0.02
#: The colour chart: colour-science's spectral data of the ColorChecker, 24 patches.
CHART = "ColorChecker N Ohta"
#: Cells per pitch the chart is cut into; a patch is the mean of its central 4 x 4.
CHART_CELLS = 10
#: A cell is in its patch's centre when its centre lies within this many pitches of the patch's.
CHART_CENTRAL = 0.2
#: The chart's neutral row (white 9.5 to black 2), indices in the chart's order.
CHART_NEUTRALS = slice(18, 24)
#: Each neutral patch must read below this fraction of the one before (they step by 0.33-0.65).
CHART_NEUTRAL_STEP = 0.8
#: The chart is found when its patches stand out from the black by at least this (relative).
CHART_CONTRAST_MIN = 0.5
#: Below this fraction of full scale (the 99.9th percentile of a frame) the chart is too dark.
CHART_MIN_LEVEL = 0.02
#: A patch's central cells may differ from its mean by at most this (relative).
CHART_SPREAD_LIMIT = 0.1
#: The mean CIE 2000 colour difference over the chart that passes (a lab's usual figure: 3).
COLOUR_DELTA_E_LIMIT = 3.0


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
    threshold:
        Per channel, the rate above which a superpixel is hot (normalised units per second).
    excess:
        Per setting, its mean dark signal minus what ``rate`` predicts for it,
        in fractions of full scale: 0 within the noise when the dark signal is
        dark current alone; a constant for every setting when the camera's
        black level is off (see :data:`DARK_EXCESS_LIMIT`).
    """

    rate: FloatArray
    hot: NDArray[np.bool_]
    settings: tuple[tuple[float, int, float], ...]
    files: tuple[Path, ...]
    threshold: tuple[float, ...] = ()
    excess: tuple[float, ...] = ()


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
    """Signal against exposure: a line through the origin, its largest deviation.

    ``signal`` is each frame's mean of the white target's brightest channel
    (normalised, dark-subtracted), ``slope`` the line's (per second);
    ``deviation`` each frame's signed relative deviation from it and ``fitted``
    whether the frame is below :data:`LINEARITY_FIT_RANGE` (fitted and judged).
    """

    exposures_s: tuple[float, ...]
    signal: tuple[float, ...]
    slope: float
    max_deviation: float
    linear_up_to: float
    files: tuple[Path, ...]
    deviation: tuple[float, ...] = ()
    fitted: tuple[bool, ...] = ()


@dataclass(frozen=True)
class ColourResult:
    """The colour chart: ``camera_to_xyz`` and how well it maps the chart.

    Attributes
    ----------
    camera_to_xyz:
        3x3, white-balanced camera RGB to CIE XYZ (D65, white diffuser Y = 1).
    names:
        The 24 patches, in the chart's order.
    measured, sigma:
        (24, 3) each patch's white-balanced camera RGB (reflectance factor per
        channel) and its noise.
    reference_xyz:
        (24, 3) the chart's XYZ under D65.
    delta_e:
        (24,) CIE 2000 colour difference of ``camera_to_xyz @ measured`` from the reference.
    spread:
        (24,) the largest relative deviation of a patch's central cells from its mean.
    offset_m:
        Where the chart was found: its centre's (x, y) on the sample plane, metres.
    contrast:
        How much its patches stand out from the black between them (relative).
    """

    camera_to_xyz: tuple[tuple[float, float, float], ...]
    names: tuple[str, ...]
    measured: FloatArray
    sigma: FloatArray
    reference_xyz: FloatArray
    delta_e: FloatArray
    spread: FloatArray
    offset_m: tuple[float, float]
    contrast: float
    exposure_s: float
    joints: dict[str, float]
    files: tuple[Path, ...]

    @property
    def delta_e_mean(self) -> float:
        return float(np.mean(self.delta_e))

    @property
    def delta_e_max(self) -> float:
        return float(np.max(self.delta_e))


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
    colour: ColourResult | None = None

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
                {"exposure_s": t, "iso": iso, "mean_rate": r, "excess": e}
                for (t, iso, r), e in zip(self.dark.settings, self.dark.excess, strict=True)
            ],
            "hot_pixels": int(self.dark.hot.sum()),
            "dark": str(self.calibration.dark),
            "flat": str(self.calibration.flat),
        }
        if self.linearity is not None:
            out["linearity_max_deviation"] = self.linearity.max_deviation
            out["linear_up_to"] = self.linearity.linear_up_to
        c = self.colour
        if c is None:
            out.update(
                colour_stage="skipped: a monochrome camera (camera_to_xyz not measured, not used)",
                camera_to_xyz=None,
                colour_delta_e_mean=None,
                colour_delta_e_max=None,
            )
        else:
            out.update(
                colour_stage=f"{CHART}, {len(c.names)} patches",
                camera_to_xyz=[list(row) for row in c.camera_to_xyz],
                colour_delta_e_mean=c.delta_e_mean,
                colour_delta_e_max=c.delta_e_max,
                colour_delta_e={n: float(d) for n, d in zip(c.names, c.delta_e, strict=True)},
                colour_delta_e_limit=COLOUR_DELTA_E_LIMIT,
                chart_offset_mm=[1000.0 * v for v in c.offset_m],
                chart_exposure_s=c.exposure_s,
            )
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
    signals = []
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
        signals.append((a, float(mean.mean())))
        if best is None or a > best[0]:
            best = (a, rate)
    assert best is not None
    a, rate = best
    excess = tuple(signal - scale * float(rate.mean()) for scale, signal in signals)
    image = decode(files[-1], check=False)
    step = image.quantisation_step() / a / math.sqrt(frames * 12.0)
    median = np.median(rate, axis=(0, 1))
    mad = 1.4826 * np.median(np.abs(rate - median), axis=(0, 1))
    sigma = np.maximum(mad, step)
    threshold = median + HOT_SIGMA * sigma
    hot = np.any(rate > threshold, axis=-1)
    return DarkResult(
        rate,
        hot,
        tuple(rates),
        tuple(files),
        tuple(float(v) for v in np.atleast_1d(threshold)),
        excess,
    )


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
    session: Session, base: Calibration, albedo: float, size_m: float
) -> tuple[dict[str, float], Any, Any, Any]:
    session.place(
        "white",
        f"put the white reference (reflectance {albedo:g}, {size_m * 1000:g} mm) in the sample "
        "holder, then press Enter",
        albedo=float(albedo),
        size_m=float(size_m),
    )
    return _at_reference(session, base)


def _at_reference(session: Session, base: Calibration) -> tuple[dict[str, float], Any, Any, Any]:
    """Light on, arms at :func:`reference_joints`: the joints, the camera pose, the light.

    The camera's axes are the kinematics' turned by ``base``'s camera mount.
    """
    session.light(True)
    joints = session.move(reference_joints(session))
    rotation, centre = session.rig.camera_pose(joints)
    light_pos = session.rig.forward(joints).light_pos
    return joints, base.camera_axes(rotation), centre, light_pos


def _target_frames(
    session: Session, name: str, what: str, exposure_s: float, iso: int, frames: int
) -> list[Exposure]:
    """``frames`` frames of a target, decoded; any saturated pixel is an error saying so."""
    images = []
    for _ in range(frames):
        info = session.capture(name, exposure_s, iso)
        images.append(Exposure(decode(info.path, check=False), info.exposure_s, info.iso))
    saturated = sum(int(e.image.saturated.sum()) for e in images)
    if saturated:
        raise CaptureError(
            f"{what}: {saturated} pixels saturated at {exposure_s:.4g} s (ISO {iso}); "
            "shorten the exposure (or leave it out to have it metered) or dim the light"
        )
    return images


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
    joints, rotation, centre, light_pos = _white_frames(session, base, albedo, size_m)
    d_ref = float(session.rig.config.arms.light.distance)
    unit = base.with_(light=LightReference((1.0,) * len(base.light.e_ref), d_ref))
    if exposure_s is None:
        exposure_s = session.meter("white", iso, TARGET_LEVEL, 1e-3)
    images = _target_frames(session, "white", "white reference", exposure_s, iso, frames)
    files = tuple(e.image.path for e in images)
    radiance = merge_bracket(images, base.sensor, dark=dark, flat=flat)
    # only the target's central part: a geometry error of up to WHITE_EDGE of its side
    # (the intrinsics' principal point, say) cannot bring the holder into an edge patch
    inner = size_m * (1.0 - 2.0 * WHITE_EDGE)
    patches = sample_patches(radiance, unit, rotation, centre, light_pos, inner, (grid, grid))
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
    use = y < LINEARITY_FIT_RANGE
    if use.sum() < 2:
        raise CaptureError(
            f"linearity: fewer than two frames below {LINEARITY_FIT_RANGE:g} of full scale"
        )
    slope = float((x[use] * y[use]).sum() / (x[use] ** 2).sum())
    signed = y / (slope * x) - 1.0
    deviation = np.abs(signed)
    ok = deviation <= LINEARITY_LIMIT
    linear_up_to = float(y[ok].max()) if ok.any() else 0.0
    return LinearityResult(
        tuple(exposures),
        tuple(signal),
        slope,
        float(deviation[use].max()),
        linear_up_to,
        tuple(files),
        tuple(float(v) for v in signed),
        tuple(bool(u) for u in use),
    )


# --------------------------------------------------------------------------- colour


@dataclass(frozen=True)
class ChartLayout:
    """Where a colour chart's patches lie on the sample plane (the simulator is given it).

    :attr:`ROWS` x :attr:`COLUMNS` square patches in the ColorChecker's order
    at one pitch (``width_m / COLUMNS``), each ``patch_fraction`` of the pitch
    across, black between them and half a gap round the edge: a chart
    ``width_m`` x ``ROWS`` pitches (the default 30 x 20 mm, 4 mm patches at
    5 mm pitch, fits the shipped scenes' 30 mm holders; a Classic chart's
    proportions differ, its order and spectra do not).  It lies face up,
    centred on the sample, reading the right way up from the camera at the
    reference pose (on the +x side): columns along +y (the camera's right),
    rows along +x (row 0 farthest from the camera), so the dark-skin patch
    (1) is at the far left and the white (19) at the near left.
    """

    width_m: float = 0.03
    patch_fraction: float = 0.8

    ROWS: ClassVar[int] = 4
    COLUMNS: ClassVar[int] = 6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.width_m) and self.width_m > 0.0):
            raise ValueError(f"chart width {self.width_m} m; expected a size > 0")
        if not 2.0 * CHART_CENTRAL < self.patch_fraction < 1.0:
            raise ValueError(
                f"chart patch fraction {self.patch_fraction}; expected a fraction in "
                f"({2 * CHART_CENTRAL:g}, 1): the averaged centre must lie on the patch"
            )

    @property
    def pitch_m(self) -> float:
        return self.width_m / self.COLUMNS

    @property
    def patch_m(self) -> float:
        return self.patch_fraction * self.pitch_m

    @property
    def height_m(self) -> float:
        return self.ROWS * self.pitch_m

    def centres(self) -> FloatArray:
        """(24, 2) each patch's centre (x, y) on the sample plane, metres, in the chart's order."""
        r, c = np.divmod(np.arange(self.ROWS * self.COLUMNS), self.COLUMNS)
        x = (r - (self.ROWS - 1) / 2.0) * self.pitch_m
        y = (c - (self.COLUMNS - 1) / 2.0) * self.pitch_m
        return np.stack([x, y], axis=-1)

    def describe(self) -> str:
        mm = 1000.0
        return (
            f"{self.width_m * mm:g} x {self.height_m * mm:g} mm, {self.ROWS} rows of "
            f"{self.COLUMNS} patches {self.patch_m * mm:.3g} mm across at "
            f"{self.pitch_m * mm:.3g} mm pitch on black"
        )


def chart_spectra() -> tuple[tuple[str, ...], FloatArray, FloatArray]:
    """The chart's patch names, wavelengths (W,) nm and spectral reflectance factors (24, W).

    colour-science's ``SDS_COLOURCHECKERS[CHART]`` on its 5 nm grid, 380-780 nm.
    """
    colour = colour_science()
    sds = colour.SDS_COLOURCHECKERS[CHART]
    shape = colour.SpectralShape(380, 780, 5)
    aligned = [sd.copy().align(shape) for sd in sds.values()]
    wavelengths = np.asarray(aligned[0].wavelengths, dtype=np.float64)
    return tuple(sds), wavelengths, np.array([sd.values for sd in aligned], dtype=np.float64)


def chart_xyz() -> FloatArray:
    """(24, 3) the chart's CIE XYZ under D65 (CIE 1931 2 degree observer), white diffuser Y = 1.

    ``colour.sd_to_XYZ`` by plain integration over the data's 380-780 nm at 5 nm, / 100.
    """
    colour = colour_science()
    shape = colour.SpectralShape(380, 780, 5)  # the chart data's: nothing is extrapolated
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    sds = [sd.copy().align(shape) for sd in colour.SDS_COLOURCHECKERS[CHART].values()]
    xyz = [colour.sd_to_XYZ(sd, cmfs, d65, method="Integration") for sd in sds]
    return np.array(xyz, dtype=np.float64) / 100.0


def delta_e_2000(xyz: FloatArray, reference: FloatArray) -> FloatArray:
    """(N,) CIE 2000 colour difference of XYZ (white Y = 1) from ``reference``, Lab under D65."""
    colour = colour_science()
    white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    lab, lab_ref = colour.XYZ_to_Lab(xyz, white), colour.XYZ_to_Lab(reference, white)
    return np.asarray(colour.delta_E(lab_ref, lab, method="CIE 2000"), dtype=np.float64)


def _window(
    radiance: Radiance, base: Calibration, rotation: FloatArray, centre: FloatArray, half: float
) -> tuple[Radiance, FloatArray, NDArray[np.bool_]]:
    """The radiance values that see the square ``|x|, |y| <= half``, their plane points (x, y)."""
    u0, u1, v0, v1 = optics.square_roi(base.intrinsics, rotation, centre, half, margin_px=4)
    b = radiance.binning
    rows = slice(v0 // b, min(-(-v1 // b), radiance.shape[0]))
    cols = slice(u0 // b, min(-(-u1 // b), radiance.shape[1]))
    i, j = np.mgrid[rows, cols].astype(np.float64)
    u, v = (2.0 * j + 0.5, 2.0 * i + 0.5) if b == 2 else (j, i)
    points = optics.plane_points(base.intrinsics, rotation, centre, u, v)
    return radiance.window(rows, cols), np.asarray(points.points)[..., :2], points.valid


def _locate(
    radiance: Radiance,
    base: Calibration,
    rotation: FloatArray,
    centre: FloatArray,
    layout: ChartLayout,
) -> tuple[FloatArray, float]:
    """Where the chart lies (its centre's (x, y) on the sample plane, metres), and its contrast.

    The white-balanced brightness of every pixel on the chart's area against
    the chart's pattern (1 on a patch, 0 on the black) shifted by up to half
    a pitch each way: the shift that makes ``(mean on patches - mean on the
    black) / mean on patches`` largest, searched on a grid of a tenth of a
    pitch and then of a hundredth around the best.
    """
    p = layout.pitch_m
    half = 0.5 * max(layout.width_m, layout.height_m) + p
    window, xy, valid = _window(radiance, base, rotation, centre, half)
    e_ref = np.asarray(base.light.e_ref, dtype=np.float64)
    use = valid & np.all(window.valid, axis=-1)
    brightness = (window.value[use] / e_ref).mean(axis=-1)
    xy = xy[use]
    if brightness.size == 0:
        return np.zeros(2), 0.0

    def contrast(dx: float, dy: float) -> float:
        r = (xy[:, 0] - dx) / p + layout.ROWS / 2.0
        c = (xy[:, 1] - dy) / p + layout.COLUMNS / 2.0
        on_chart = (r >= 0) & (r < layout.ROWS) & (c >= 0) & (c < layout.COLUMNS)
        inner = 0.5 * layout.patch_fraction
        on_patch = on_chart & (np.abs(r % 1.0 - 0.5) < inner) & (np.abs(c % 1.0 - 0.5) < inner)
        black = on_chart & ~on_patch
        if not on_patch.any() or not black.any():
            return 0.0
        bright = float(brightness[on_patch].mean())
        return (bright - float(brightness[black].mean())) / bright if bright > 0.0 else 0.0

    best = (0.0, 0.0)
    for step, reach in ((0.1 * p, 0.5 * p), (0.01 * p, 0.1 * p)):
        n = round(reach / step)
        offsets = [
            (best[0] + i * step, best[1] + j * step)
            for i in range(-n, n + 1)
            for j in range(-n, n + 1)
        ]
        best = max(offsets, key=lambda o: (contrast(*o), -math.hypot(*o)))
    return np.array(best), contrast(*best)


def _chart_patches(
    radiance: Radiance,
    base: Calibration,
    rotation: FloatArray,
    centre: FloatArray,
    light_pos: FloatArray,
    layout: ChartLayout,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each patch's white-balanced reflectance factor (24, 3), its sigma, its cells' spread (24,).

    :func:`gonio.radiometry.sample_patches` over the square of side
    ``COLUMNS`` pitches (the chart centred at the origin of the frame given),
    cut into cells of a :data:`CHART_CELLS`-th of the pitch; a patch's value is
    the pixel-weighted mean of the cells within :data:`CHART_CENTRAL` pitches of
    its centre, times pi.  ``spread`` is the largest relative deviation of
    the mean of one quadrant of those cells from the patch's (in the channel
    where it is largest): a chart rotated, misplaced or of another size puts
    a gradient across it.
    """
    side = layout.COLUMNS * layout.pitch_m
    cells = layout.COLUMNS * CHART_CELLS
    patches = sample_patches(radiance, base, rotation, centre, light_pos, side, (cells, cells))
    value, sigma = patches.samples.value, patches.samples.sigma
    n = patches.pixels.astype(np.float64)
    # each cell's centre on the plane, in pitches from the square's corner
    cell_xy = (patches.index + 0.5) / CHART_CELLS - layout.COLUMNS / 2.0
    out = np.zeros((layout.ROWS * layout.COLUMNS, 3))
    out_sigma = np.zeros_like(out)
    spread = np.zeros(len(out))
    for k, (x, y) in enumerate(layout.centres() / layout.pitch_m):
        near = np.all(np.abs(cell_xy - (x, y)) < CHART_CENTRAL, axis=-1)
        if not near.any():
            spread[k] = math.inf
            continue
        w = n[near][:, None]
        mean = (value[near] * w).sum(axis=0) / w.sum()
        out[k] = np.pi * mean
        out_sigma[k] = np.pi * np.sqrt(((sigma[near] * w) ** 2).sum(axis=0)) / w.sum()
        quadrant = np.sum((cell_xy[near] > (x, y)) * (1, 2), axis=-1)
        for q in np.unique(quadrant):
            wq = w[quadrant == q]
            part = (value[near][quadrant == q] * wq).sum(axis=0) / wq.sum()
            deviation = np.abs(part - mean) / np.maximum(np.abs(mean), 1e-12)
            spread[k] = max(spread[k], float(deviation.max()))
    return out, out_sigma, spread


def colour_chart(
    session: Session,
    base: Calibration,
    dark: FloatArray | None,
    flat: FloatArray | None,
    *,
    layout: ChartLayout | None = None,
    exposure_s: float | None = None,
    iso: int = 100,
    frames: int = 4,
) -> ColourResult:
    """``camera_to_xyz`` from a colour chart at the reference pose (module docstring).

    ``base`` gives the geometry and the white balance: its ``E_ref`` must be
    the light's as it is now (the white reference's, measured just before).

    Raises
    ------
    CaptureError
        A monochrome camera; the chart saturated (shorten the exposure), too
        dark, not found where it should be, or the wrong way round.
    """
    layout = layout or ChartLayout()
    e_ref = np.asarray(base.light.e_ref, dtype=np.float64)
    if e_ref.shape != (3,):
        raise CaptureError(
            f"colour chart: a camera with {e_ref.size} channel(s) has no colour to calibrate"
        )
    names, wavelengths, reflectance = chart_spectra()
    session.place(
        "chart",
        f"put the colour chart ({CHART} order, {layout.describe()}) face up in the sample "
        "holder, centred, the right way up as the camera sees it (dark skin at its far left, "
        "white at its near left), then press Enter",
        centres_m=layout.centres(),
        patch_m=layout.patch_m,
        reflectance=reflectance,
        wavelengths_nm=wavelengths,
    )
    joints, rotation, centre, light_pos = _at_reference(session, base)
    if exposure_s is None:
        exposure_s = session.meter("chart", iso, TARGET_LEVEL, 1e-3)
    images = _target_frames(session, "chart", "colour chart", exposure_s, iso, frames)
    files = tuple(e.image.path for e in images)
    peak = max(float(np.percentile(e.image.data, 99.9)) for e in images)
    if peak < CHART_MIN_LEVEL:
        raise CaptureError(
            f"colour chart: the frame reads at most {peak:.3g} of full scale at "
            f"{exposure_s:.4g} s (ISO {iso}): too dark; is the light on, the lens cap off and "
            "the chart in the holder? Lengthen the exposure (or leave it out to have it metered)"
        )
    radiance = merge_bracket(images, base.sensor, dark=dark, flat=flat)
    offset, contrast = _locate(radiance, base, rotation, centre, layout)
    if contrast < CHART_CONTRAST_MIN:
        raise CaptureError(
            f"colour chart: no chart found in the holder (its patches stand out from the black "
            f"between them by {contrast:.0%}, expected over {CHART_CONTRAST_MIN:.0%}); put the "
            f"chart ({layout.describe()}) centred in the holder"
        )
    shift = np.array([offset[0], offset[1], 0.0])
    measured, sigma, spread = _chart_patches(
        radiance, base, rotation, centre - shift, light_pos - shift, layout
    )
    neutral = measured[CHART_NEUTRALS, 1]
    if not np.all(neutral[1:] < CHART_NEUTRAL_STEP * neutral[:-1]):
        raise CaptureError(
            "colour chart: its neutral row does not darken from white to black "
            f"(green {', '.join(f'{v:.3f}' for v in neutral)}); is it the right way up as the "
            "camera sees it (dark skin at its far left, white at its near left)?"
        )
    reference = chart_xyz()
    colour = colour_science()
    matrix = np.asarray(
        colour.characterisation.matrix_colour_correction(
            measured, reference, method="Cheung 2004", terms=3
        ),
        dtype=np.float64,
    )
    delta_e = delta_e_2000(measured @ matrix.T, reference)
    return ColourResult(
        camera_to_xyz=tuple(tuple(float(v) for v in row) for row in matrix),  # type: ignore[misc]
        names=names,
        measured=measured,
        sigma=sigma,
        reference_xyz=reference,
        delta_e=delta_e,
        spread=spread,
        offset_m=(float(offset[0]), float(offset[1])),
        contrast=contrast,
        exposure_s=float(exposure_s),
        joints=joints,
        files=files,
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
    check_colour: bool = True,
    chart: ChartLayout | None = None,
) -> RadiometricResult:
    """Dark, flat, white, linearity and colour; ``base`` updated, references in ``out_dir``.

    The dark frame and flat field are written as ``dark.npy`` and ``flat.npy``
    (and ``hot-pixels.npy``) in ``out_dir``; the calibration returned points at
    them, with ``E_ref`` and ``d_ref`` from the white reference,
    ``camera_to_xyz`` from the colour chart (``chart``, at the white
    reference's exposure; a monochrome camera, or ``check_colour`` False,
    skips it and keeps ``base``'s), today's date, ``source`` and ``captures``
    from :func:`calib.session.provenance`.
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
    light = LightReference(white.e_ref, white.d_ref_m)
    colour = None
    if check_colour and len(white.e_ref) == 3:
        colour = colour_chart(
            session,
            base.with_(light=light),
            dark.rate,
            flat.flat,
            layout=chart,
            exposure_s=white.exposure_s,
            frames=frames,
        )
    session.light(False)
    dark_path, flat_path = out_dir / "dark.npy", out_dir / "flat.npy"
    np.save(dark_path, dark.rate)
    np.save(flat_path, flat.flat)
    hot_path = out_dir / "hot-pixels.npy"
    np.save(hot_path, dark.hot)
    problems = []
    for (t, iso, _), extra in zip(dark.settings, dark.excess, strict=True):
        if abs(extra) > DARK_EXCESS_LIMIT:
            problems.append(
                f"the dark frames at {t:g} s ISO {iso} read {extra:+.2e} of full scale off what "
                f"the longest dark frames' rate predicts (limit {DARK_EXCESS_LIMIT:g}): the "
                "camera's black level is off (its RAW files' BlackLevel does not remove the "
                "whole offset) or the sensor glows; low BRDF values would be biased by it"
            )
    if max(white.spread) > WHITE_SPREAD_LIMIT:
        problems.append(
            f"the white reference's patches scatter by {max(white.spread):.2%} "
            f"(limit {WHITE_SPREAD_LIMIT:.0%}): is the target uniform, flat and clean?"
        )
    if lin is not None and lin.max_deviation > LINEARITY_LIMIT:
        problems.append(
            f"the sensor deviates from linear by {lin.max_deviation:.2%} below "
            f"{LINEARITY_FIT_RANGE:g} of full scale "
            f"(limit {LINEARITY_LIMIT:.0%})"
        )
    if colour is not None and colour.delta_e_mean > COLOUR_DELTA_E_LIMIT:
        problems.append(
            f"camera_to_xyz maps the chart with a mean CIE 2000 difference of "
            f"{colour.delta_e_mean:.2f} (limit {COLOUR_DELTA_E_LIMIT:g}; worst "
            f"{colour.names[int(np.argmax(colour.delta_e))]}, {colour.delta_e_max:.2f}): is the "
            "chart clean, unfaded and evenly lit?"
        )
    if colour is not None and float(colour.spread.max()) > CHART_SPREAD_LIMIT:
        worst = int(np.argmax(colour.spread))
        problems.append(
            f"the chart's patch {colour.names[worst]} is not uniform (its centre varies by "
            f"{colour.spread[worst]:.1%}, limit {CHART_SPREAD_LIMIT:.0%}): is the chart the size "
            "asked for, flat, and square to the holder?"
        )
    files = [
        *dark.files,
        *flat.files,
        *white.files,
        *(lin.files if lin else ()),
        *(colour.files if colour else ()),
    ]
    source, captures = provenance(base.source, base.captures, "radiometric", files)
    calibration = base.with_(
        light=light,
        camera_to_xyz=colour.camera_to_xyz if colour is not None else base.camera_to_xyz,
        dark=dark_path,
        flat=flat_path,
        hot_pixels=hot_path,
        date=stamp(),
        source=source,
        captures=captures,
    )
    return RadiometricResult(
        calibration, dark, flat, white, lin, not problems, tuple(problems), colour
    )
