"""What the simulated rig photographs: the sample, the light, the camera and its sensor.

A scene TOML (``configs/scenes/``) is loaded into a frozen :class:`Scene`.  The
sample's BRDF is the ground truth a fit must recover; the light, lens and
sensor are what turn it into photosite values.  :func:`true_calibration` states
the calibration this scene *really* has, named so: acquisitions on the
simulated rig use it until the procedures of ``calib/`` measure one.

Units and model
---------------
* The light is a point source of radiant intensity ``I`` per channel (W/sr),
  either given per channel or computed from an illuminant spectrum (a
  colour-science name such as ``"D65"``) through the camera's channel
  sensitivities (:func:`channel_sensitivities`: Gaussians of
  :data:`SENSITIVITY_SIGMA_NM` about ``camera.sensitivity_nm``).  Irradiance
  at a point of the sample: ``I cos theta_i / d^2``.  The scene keeps the
  spectrum's shape (``"E"``, equal energy, for per-channel intensities) and
  the sensitivities, so a spectral target (a colour chart) reflects per
  channel what :func:`channel_albedo` says.
* Radiance leaving the sample towards the camera: ``L = f_r(w_i, w_o) E`` plus
  the scene's stray radiance (uniform, a fixed fraction of the light's
  intensity over the square of its arm length: light scattered by the room).
* Photoelectrons per second at a photosite:
  ``responsivity * L * vignetting(r) * (1 + prnu_map)`` where ``responsivity``
  (electrons per second per W m^-2 sr^-1, per channel) lumps aperture, pixel
  area, transmission and quantum efficiency; vignetting is the natural
  ``cos^4`` falloff raised to ``vignetting`` (0 = none, 1 = cos^4) of the
  pixel's field angle; PRNU is a fixed seeded pattern of relative
  standard deviation ``prnu``.
* Dark current (electrons per second; a seeded ``hot_pixels`` fraction of
  photosites has ``hot_dark_e_s`` instead: :func:`sim.render.dark_current`),
  shot noise (Poisson), read noise
  (electrons, Gaussian), full well (electrons, clipped), conversion gain
  ``gain_e_per_dn`` at ISO 100 (electrons per DN, divided by ISO/100), black
  level per channel (plus ``bias_dn``, an offset the DNG's BlackLevel leaves
  out, as a camera whose metadata misstates it), quantisation to integers and
  clipping at the white level.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from gonio import brdf
from gonio.calibration import Calibration, Intrinsics, LightReference, SensorModel
from gonio.config import ConfigModel, config_error, load_toml, validate
from gonio.errors import ConfigError, ModelError
from gonio.radiometry import colour_science

__all__ = [
    "CameraSpec",
    "Scene",
    "SensorSpec",
    "channel_albedo",
    "channel_sensitivities",
    "illuminant_spectrum",
    "load_scene",
    "true_calibration",
]

CFA = Literal["RGGB", "BGGR", "GRBG", "GBRG", "mono"]


class _SceneInfo(ConfigModel):
    name: str = Field(min_length=1, description="a non-empty string naming the scene")
    description: str = Field("", description="a string")


class _BrdfFile(ConfigModel):
    model_config = ConfigModel.model_config | {"extra": "allow"}
    model: str = Field(min_length=1, description="a gonio.brdf model name such as 'lambert+ggx'")
    params: dict[str, float | list[float]] = Field(
        description="a [sample.brdf.params] table: parameter -> number or per-channel list"
    )


class _SampleFile(ConfigModel):
    size_mm: float = Field(gt=0.0, le=500.0, description="a number in (0, 500], the square's side")
    brdf: _BrdfFile = Field(description="a [sample.brdf] table with model, options and params")


class _LightFile(ConfigModel):
    intensity: list[float] | None = Field(
        None, min_length=1, description="radiant intensity per channel in W/sr, numbers > 0"
    )
    spectrum: str | None = Field(
        None, description="a colour-science illuminant name such as 'D65' or 'A'"
    )
    power_w_sr: float = Field(
        1.0, gt=0.0, description="a number > 0: the spectrum's total intensity, W/sr"
    )


class _CameraFile(ConfigModel):
    model: str = Field("gonio SimCam", min_length=1, description="a string, UniqueCameraModel")
    serial: str = Field("SIM-0001", min_length=1, description="a string")
    width: int = Field(ge=22, le=20000, description="an even integer 22..20000, photosites")
    height: int = Field(ge=22, le=20000, description="an even integer 22..20000, photosites")
    pixel_pitch_um: float = Field(gt=0.0, le=50.0, description="a number in (0, 50], micrometres")
    focal_length_mm: float = Field(gt=0.0, le=2000.0, description="a number in (0, 2000], mm")
    principal_point: list[float] | None = Field(
        None, min_length=2, max_length=2, description="[cx, cy] in photosites (default: centre)"
    )
    distortion: list[float] = Field(
        [0.0] * 5, min_length=5, max_length=5, description="[k1, k2, p1, p2, k3] (OpenCV)"
    )
    cfa: CFA = Field("RGGB", description="'RGGB', 'BGGR', 'GRBG', 'GBRG' or 'mono'")
    sensitivity_nm: list[float] = Field(
        [600.0, 540.0, 460.0],
        min_length=1,
        max_length=3,
        description="peak wavelength per channel in nm (for a light spectrum)",
    )

    @field_validator("width", "height")
    @classmethod
    def _even(cls, v: int) -> int:
        if v % 2:
            raise config_error(f"{v} is odd; expected an even number of photosites", got=v)
        return v


class _SensorFile(ConfigModel):
    bits: Literal[12, 14, 16] = Field(14, description="12, 14 or 16")
    black_level: list[int] = Field(
        [512], min_length=1, max_length=3, description="DN per channel (R, G, B) or one for all"
    )
    white_level: int | None = Field(None, gt=0, description="DN (default 2^bits - 1)")
    gain_e_per_dn: float = Field(1.0, gt=0.0, description="electrons per DN at ISO 100, > 0")
    full_well_e: float = Field(30000.0, gt=0.0, description="electrons, > 0")
    read_noise_e: float = Field(3.0, ge=0.0, description="electrons, >= 0")
    dark_current_e_s: float = Field(0.5, ge=0.0, description="electrons per second, >= 0")
    hot_pixels: float = Field(
        0.0, ge=0.0, le=0.01, description="a number in [0, 0.01]: the fraction of hot photosites"
    )
    hot_dark_e_s: float = Field(
        500.0, gt=0.0, description="a number > 0: a hot photosite's dark current, electrons/s"
    )
    bias_dn: float = Field(
        0.0,
        ge=-100.0,
        le=100.0,
        description="a number in [-100, 100]: DN added that the files' BlackLevel leaves out",
    )
    prnu: float = Field(0.005, ge=0.0, le=0.2, description="relative, 0..0.2")
    vignetting: float = Field(1.0, ge=0.0, le=4.0, description="cos^4 exponent scale, 0..4")
    responsivity: list[float] = Field(
        [2.0e6],
        min_length=1,
        max_length=3,
        description="electrons per second per W m^-2 sr^-1, per channel or one for all",
    )
    stray_light: float = Field(0.0, ge=0.0, le=0.1, description="fraction, 0..0.1")
    seed: int = Field(0, ge=0, description="an integer >= 0, seeds PRNU and noise")


class _ErrorsFile(ConfigModel):
    zero_offset_deg: dict[str, float] = Field(
        default_factory=dict,
        description="joint name -> degrees: how far each joint's true zero is from the rig file's",
    )


class _SceneFile(ConfigModel):
    scene: _SceneInfo = Field(description="a [scene] table with name")
    sample: _SampleFile = Field(description="a [sample] table")
    light: _LightFile = Field(description="a [light] table with intensity or spectrum")
    camera: _CameraFile = Field(description="a [camera] table")
    sensor: _SensorFile = Field(default_factory=_SensorFile, description="a [sensor] table")  # type: ignore[arg-type]
    errors: _ErrorsFile = Field(default_factory=_ErrorsFile, description="an [errors] table")  # type: ignore[arg-type]


@dataclass(frozen=True)
class CameraSpec:
    """The simulated camera's geometry (photosites of the full sensor)."""

    model: str
    serial: str
    width: int
    height: int
    pixel_pitch_m: float
    focal_length_m: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]
    cfa: str | None  # None for a monochrome sensor

    @property
    def focal_pixels(self) -> float:
        """Focal length in photosites."""
        return self.focal_length_m / self.pixel_pitch_m

    @property
    def channels(self) -> int:
        return 1 if self.cfa is None else 3


@dataclass(frozen=True)
class SensorSpec:
    """The simulated sensor's electronics (see the module docstring)."""

    bits: int
    black_level: tuple[int, ...]  # per channel (R, G, B), or one for mono
    white_level: int
    gain_e_per_dn: float
    full_well_e: float
    read_noise_e: float
    dark_current_e_s: float
    prnu: float
    vignetting: float
    responsivity: tuple[float, ...]
    stray_light: float
    seed: int
    hot_pixels: float = 0.0
    hot_dark_e_s: float = 500.0
    bias_dn: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A whole scene, validated; units SI.

    Attributes
    ----------
    name, description:
        From ``[scene]``.
    sample_size_m:
        Side of the square sample, metres.
    model:
        The sample's BRDF (``gonio.brdf`` model, built with the file's options).
    params:
        Its parameters, as ``Model.eval`` takes them.
    intensity:
        The light's radiant intensity per channel, W/sr.
    camera, sensor:
        Lens and sensor.
    source:
        The file it came from.
    zero_offset_errors:
        Joint name -> radians (``[errors] zero_offset_deg``): the rig's true
        joint angle is the one its servos' pulses give through the rig file,
        plus this (a zero offset the rig file has wrong, for ``calib/kinematic``
        to find).  Empty: the rig file is right.
    light_spectrum:
        The light's spectral shape: the colour-science illuminant of
        ``light.spectrum``, or ``"E"`` (equal energy) when the file gives
        per-channel intensities.  Only a spectral target (a colour chart)
        needs it: :func:`channel_albedo`.
    sensitivity_nm:
        Each channel's sensitivity peak, nm (``camera.sensitivity_nm``;
        :data:`MONO_PEAK_NM` for a monochrome sensor), the curves of
        :func:`channel_sensitivities`.
    """

    name: str
    description: str
    sample_size_m: float
    model: brdf.Model
    model_name: str
    options: dict[str, Any]
    params: dict[str, float | tuple[float, ...]]
    intensity: tuple[float, ...]
    camera: CameraSpec
    sensor: SensorSpec
    source: Path
    zero_offset_errors: dict[str, float] = field(default_factory=dict)
    light_spectrum: str = "E"
    sensitivity_nm: tuple[float, ...] = (600.0, 540.0, 460.0)

    @property
    def channels(self) -> int:
        return self.camera.channels


#: The wavelengths of the simulated camera's spectral model, nm (colour-science's 5 nm grid).
WAVELENGTHS_NM = np.arange(380.0, 781.0, 5.0)
#: Standard deviation of each channel's Gaussian spectral sensitivity, nm.
SENSITIVITY_SIGMA_NM = 30.0
#: The peak of a monochrome sensor's sensitivity, nm.
MONO_PEAK_NM = 550.0


def channel_sensitivities(peaks_nm: tuple[float, ...] | list[float]) -> np.ndarray:
    """(C, W) relative spectral sensitivity of each channel at :data:`WAVELENGTHS_NM`.

    A Gaussian of standard deviation :data:`SENSITIVITY_SIGMA_NM` about each
    peak (nm), 1 at the peak.
    """
    peaks = np.asarray(peaks_nm, dtype=np.float64)[:, None]
    return np.exp(-0.5 * ((WAVELENGTHS_NM[None, :] - peaks) / SENSITIVITY_SIGMA_NM) ** 2)


def illuminant_spectrum(name: str, path: Path | None = None) -> np.ndarray:
    """(W,) colour-science's illuminant ``name`` at :data:`WAVELENGTHS_NM`, relative units.

    Raises
    ------
    ConfigError
        An unknown illuminant (naming ``path``, the scene file, when given).
    """
    colour = colour_science()
    try:
        sd = colour.SDS_ILLUMINANTS[name]
    except KeyError:
        known = ", ".join(sorted(k for k in colour.SDS_ILLUMINANTS if len(k) <= 4)[:12])
        where = f"{path}: light.spectrum: " if path is not None else ""
        raise ConfigError(f"{where}unknown illuminant {name!r}; accepted e.g. {known}") from None
    shape = colour.SpectralShape(WAVELENGTHS_NM[0], WAVELENGTHS_NM[-1], 5)
    return np.asarray(sd.copy().align(shape).values, dtype=np.float64)


def _spectrum_intensity(name: str, power: float, peaks: list[float], path: Path) -> list[float]:
    """Per-channel intensity: an illuminant spectrum through the channel sensitivities.

    Scaled so that an equal-energy spectrum of ``power`` W/sr gives each channel about that.
    """
    wl = WAVELENGTHS_NM
    values = illuminant_spectrum(name, path)
    values = values / np.trapezoid(values, wl)  # unit total power
    sens = channel_sensitivities(peaks)
    weighted = np.trapezoid(values[None, :] * sens, wl, axis=-1) / np.trapezoid(sens, wl, axis=-1)
    return [float(power * w * 400.0) for w in weighted]


def channel_albedo(
    scene: Scene, reflectance: np.ndarray, wavelengths_nm: np.ndarray | None = None
) -> np.ndarray:
    """(..., C) what a diffuser of spectral reflectance factor ``reflectance`` reflects per channel.

    ``integral S(l) rho(l) s_c(l) dl / integral S(l) s_c(l) dl`` with ``S`` the
    scene's light spectrum (:attr:`Scene.light_spectrum`) and ``s_c`` the
    channel sensitivities (:func:`channel_sensitivities`): a white of
    reflectance 1 gives 1 in every channel.  ``reflectance`` (..., W) is
    sampled at ``wavelengths_nm`` (default :data:`WAVELENGTHS_NM`; others are
    interpolated linearly, 0 outside their range).
    """
    rho = np.asarray(reflectance, dtype=np.float64)
    if wavelengths_nm is not None:
        wl = np.asarray(wavelengths_nm, dtype=np.float64)
        if wl.shape != rho.shape[-1:]:
            raise ValueError(
                f"reflectance has {rho.shape[-1]} wavelengths, wavelengths_nm {wl.shape}"
            )
        if not np.array_equal(wl, WAVELENGTHS_NM):
            flat = rho.reshape(-1, wl.size)
            rho = np.stack(
                [np.interp(WAVELENGTHS_NM, wl, r, left=0.0, right=0.0) for r in flat]
            ).reshape((*rho.shape[:-1], WAVELENGTHS_NM.size))
    elif rho.shape[-1] != WAVELENGTHS_NM.size:
        raise ValueError(f"reflectance must have {WAVELENGTHS_NM.size} wavelengths (380-780 nm)")
    weight = illuminant_spectrum(scene.light_spectrum)[None, :] * channel_sensitivities(
        scene.sensitivity_nm
    )  # (C, W)
    return np.trapezoid(rho[..., None, :] * weight, WAVELENGTHS_NM, axis=-1) / np.trapezoid(
        weight, WAVELENGTHS_NM, axis=-1
    )


def _per_channel(values: list[float] | list[int], n: int, path: Path, key: str) -> tuple[Any, ...]:
    if len(values) == 1:
        return tuple(values) * n
    if len(values) != n:
        raise ConfigError(f"{path}: {key}: expected 1 or {n} values for this camera (got {values})")
    return tuple(values)


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Load and validate a scene file.

    Raises
    ------
    ConfigError
        One line naming the file, the key and what is accepted; an unknown BRDF
        model, option or parameter is reported the same way.
    """
    path = Path(path)
    f = validate(path, load_toml(path), _SceneFile)
    cfa = None if f.camera.cfa == "mono" else f.camera.cfa
    n = 1 if cfa is None else 3
    options = {k: v for k, v in (f.sample.brdf.model_extra or {}).items()}
    try:
        model = brdf.get(f.sample.brdf.model, **options)
        params = {
            k: (tuple(v) if isinstance(v, list) else v) for k, v in f.sample.brdf.params.items()
        }
        probe = np.array([[0.0, 0.0, 1.0]])
        value = model.eval(probe, probe, params)
    except (ModelError, ValueError, TypeError) as exc:
        raise ConfigError(f"{path}: sample.brdf: {exc}") from None
    if value.shape[1] not in (1, n):
        raise ConfigError(
            f"{path}: sample.brdf.params: per-channel lists must have {n} values for this camera"
        )
    peaks: tuple[float, ...] = (
        _per_channel(f.camera.sensitivity_nm, 3, path, "camera.sensitivity_nm")
        if n == 3
        else (MONO_PEAK_NM,)
    )
    spectrum = "E"
    if f.light.intensity is not None:
        if any(not (v > 0 and math.isfinite(v)) for v in f.light.intensity):
            raise ConfigError(f"{path}: light.intensity: expected numbers > 0 (W/sr)")
        intensity = _per_channel(f.light.intensity, n, path, "light.intensity")
    elif f.light.spectrum is not None:
        spectrum = f.light.spectrum
        intensity = tuple(
            _spectrum_intensity(f.light.spectrum, f.light.power_w_sr, list(peaks), path)
        )
    else:
        raise ConfigError(f"{path}: light: expected 'intensity' (W/sr per channel) or 'spectrum'")
    bits = f.sensor.bits
    white = f.sensor.white_level if f.sensor.white_level is not None else 2**bits - 1
    if white > 2**bits - 1:
        raise ConfigError(
            f"{path}: sensor.white_level: expected at most {2**bits - 1} for {bits} bits"
        )
    black = _per_channel(f.sensor.black_level, n, path, "sensor.black_level")
    if max(black) >= white:
        raise ConfigError(f"{path}: sensor.black_level: expected below the white level {white}")
    cx, cy = f.camera.principal_point or ((f.camera.width - 1) / 2, (f.camera.height - 1) / 2)
    camera = CameraSpec(
        f.camera.model,
        f.camera.serial,
        f.camera.width,
        f.camera.height,
        f.camera.pixel_pitch_um * 1e-6,
        f.camera.focal_length_mm * 1e-3,
        float(cx),
        float(cy),
        tuple(f.camera.distortion),  # type: ignore[arg-type]
        cfa,
    )
    sensor = SensorSpec(
        bits,
        black,
        white,
        f.sensor.gain_e_per_dn,
        f.sensor.full_well_e,
        f.sensor.read_noise_e,
        f.sensor.dark_current_e_s,
        f.sensor.prnu,
        f.sensor.vignetting,
        _per_channel(f.sensor.responsivity, n, path, "sensor.responsivity"),
        f.sensor.stray_light,
        f.sensor.seed,
        f.sensor.hot_pixels,
        f.sensor.hot_dark_e_s,
        f.sensor.bias_dn,
    )
    return Scene(
        name=f.scene.name,
        description=f.scene.description,
        sample_size_m=f.sample.size_mm * 1e-3,
        model=model,
        model_name=f.sample.brdf.model,
        options=options,
        params=params,
        intensity=intensity,
        camera=camera,
        sensor=sensor,
        source=path,
        zero_offset_errors={k: math.radians(v) for k, v in f.errors.zero_offset_deg.items()},
        light_spectrum=spectrum,
        sensitivity_nm=tuple(float(p) for p in peaks),
    )


def intrinsics(scene: Scene) -> Intrinsics:
    """The scene camera's true intrinsics."""
    c = scene.camera
    return Intrinsics(c.width, c.height, c.focal_pixels, c.focal_pixels, c.cx, c.cy, c.distortion)


def true_calibration(
    scene: Scene, light_distance_m: float, directory: str | os.PathLike[str]
) -> Calibration:
    """The calibration this scene really has (named so: nothing measured it).

    ``E_ref`` is in the camera units of :mod:`gonio.calibration`: at the
    reference distance (the light arm's length) and normal incidence, the
    normalised signal per second at ISO 100 that a BRDF of 1/sr would give,
    after flat-fielding.  The flat field (vignetting times PRNU, at superpixel
    resolution, unit mean), the dark frame (dark current in normalised
    units per second at ISO 100) and the hot-pixel map (superpixels with a
    hot photosite) are written into ``directory`` as ``true-flat.npy``,
    ``true-dark.npy`` and ``true-hot-pixels.npy``.
    """
    from sim.render import Region, channel_map, dark_current, flat_field

    s, c = scene.sensor, scene.camera
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    full_scale = np.array([s.white_level - b for b in s.black_level], dtype=np.float64)
    photosites = flat_field(scene)
    mean = float(photosites.mean())
    relative = photosites / mean
    dark_e = dark_current(scene)
    hot_sites = dark_e > s.dark_current_e_s
    if c.cfa is None:
        flat = relative
        dark = dark_e / (s.gain_e_per_dn * full_scale[0])
        hot = hot_sites
    else:
        colours = channel_map(scene, Region(0, c.height, 0, c.width))
        h, w = c.height // 2, c.width // 2
        flat, dark = np.zeros((h, w, 3)), np.zeros((h, w, 3))
        count = np.zeros((h, w, 3))
        hot = np.zeros((h, w), dtype=np.bool_)
        for di in (0, 1):
            for dj in (0, 1):
                ch = colours[di, dj]
                flat[..., ch] += relative[di::2, dj::2]
                dark[..., ch] += dark_e[di::2, dj::2] / (s.gain_e_per_dn * full_scale[ch])
                count[..., ch] += 1
                hot |= hot_sites[di::2, dj::2]
        flat /= count
        dark /= count
    flat_path, dark_path = directory / "true-flat.npy", directory / "true-dark.npy"
    hot_path = directory / "true-hot-pixels.npy"
    np.save(flat_path, flat)
    np.save(dark_path, dark)
    np.save(hot_path, hot)
    e_ref = tuple(
        float(r * i / light_distance_m**2 * mean / (s.gain_e_per_dn * fs))
        for r, i, fs in zip(s.responsivity, scene.intensity, full_scale, strict=True)
    )
    gain_e = s.gain_e_per_dn * float(np.mean(full_scale))
    return Calibration(
        intrinsics=intrinsics(scene),
        light=LightReference(e_ref, light_distance_m),
        sensor=SensorModel(iso_reference=100, gain_e=gain_e, read_noise_e=s.read_noise_e),
        dark=dark_path,
        flat=flat_path,
        hot_pixels=hot_path,
        source="true (simulator)",
        date="",
        captures=(),
    )
