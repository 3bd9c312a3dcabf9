"""RAW -> linear image -> HDR radiance -> BRDF samples.

Every camera's RAW files (the simulated camera's DNGs as much as a lab body's
NEF or CR2) go through this module, and only through LibRaw (rawpy): radiometry
never sees how an image was made.

The stages
----------
1. :func:`decode` reads one RAW file into a :class:`LinearImage`: black
   subtracted per colour and divided by (white - black), so 0 is black and 1 is
   full scale.  By default each 2x2 CFA cell becomes one superpixel (R, the
   mean of the two greens, B), with no interpolation; ``demosaic=True`` gives a
   full-resolution image through LibRaw's linear (bilinear) demosaic.
2. :func:`merge_bracket` turns one or more exposures of a pose into a
   :class:`Radiance`: exposure-normalised, dark-subtracted and flat-divided
   *camera units* (normalised signal per second of exposure at the reference
   ISO, see :mod:`gonio.calibration`), merged with inverse-variance weights,
   with a one-sigma uncertainty per pixel.  :func:`radiance_from_captures`
   then leaves out the calibration's hot pixels (:func:`mask_pixels`).
3. :func:`patch_samples` divides the sample square into a grid of patches and
   turns each patch into one BRDF sample, f = L / E_i, with its own near-field
   directions.  :func:`sample_patches` does the geometry for a camera pose.
4. :func:`convert_colour` takes camera RGB radiance to CIE XYZ or linear
   sRGB through colour-science with the calibration's matrix, after white
   balance (each channel divided by its ``E_ref``); :func:`brdf_colour` does
   the same for BRDF values, which are white-balanced already.  BRDF samples
   stay in camera channels (E_ref is measured in them); colour is for images
   and reports.

Decisions
---------
* **Normalisation.**  rawpy's per-channel black levels are indexed by colour
  (``raw.raw_color``), not by CFA position; each photosite gets the black of
  its own colour.  The green superpixel value is ``(mean(G1, G2) - bG) / (white
  - bG)`` with ``bG`` the mean of the two greens' blacks, which is exactly
  the mean of the two greens' black-subtracted values; ``black_level`` reports
  (bR, bG, bB).  An odd last row or column of photosites is dropped.
* **Saturation.**  A photosite is saturated at or above ``black + saturation
  * (white - black)`` of its colour (default :data:`SATURATION` = 0.99): real
  sensors clip a little below their nominal white level and turn non-linear
  just before it.  A superpixel channel is saturated if any of its photosites
  is (``saturated_channels``); ``saturated`` is true where any channel is.
  The demosaiced image marks a pixel's channel saturated where any photosite
  of that colour in its 3x3 neighbourhood (what bilinear interpolation reads)
  is.
* **Bad input is a CaptureError naming the file**: a missing file, anything
  LibRaw cannot open or unpack (garbage, truncation, unsupported formats such
  as X-Trans or three-plane linear DNGs), a white level not above black, and,
  unless ``check=False``, an image with every photosite saturated or one that
  is *all dark*: no photosite of any colour rises :data:`DARK_LEVEL` (1/256 of
  full scale) above its black.  A frame of a bracket may legitimately be all
  dark or all saturated, so :func:`radiance_from_captures` decodes with
  ``check=False`` and fails only when every frame is.  (LibRaw itself prints
  one line to stderr for a truncated file; that is not a traceback.)
* **Noise model.**  For a frame at ISO ``iso`` the variance of a normalised
  photosite value ``s`` is ``SensorModel.variance(s, iso)`` (shot noise
  ``s / g`` plus read noise) plus the quantisation variance ``q^2 / 12`` with
  ``q = 1 / (white - black)``; a value averaged from ``n`` photosites (the
  superpixel green: n = 2) has 1/n of it.  Demosaiced values are treated as
  single photosites (their interpolation noise correlations are ignored).
* **HDR merge.**  Each unsaturated frame k gives an estimate ``L_k = (s_k / a_k
  - dark) / flat`` with ``a_k = t_k iso_k / iso_reference`` (seconds);
  saturated photosites are excluded and the rest are combined with weights
  ``1 / var(L_k)``.  The variances are evaluated at the signal the current
  estimate *predicts* in each frame, not at the observed one (weights from the
  observed signal favour frames whose noise happened to be low: -0.07 sigma in
  the tests' bracket of three like frames): one pass from the observed
  signals, then ``iterations`` (default 1) from the prediction; a second
  changes the estimate by about 1e-4 sigma.  sigma = ``1 / sqrt(sum of
  weights)``; it covers shot, read and quantisation noise, not the
  calibration's own uncertainty (E_ref, dark, flat).  A frame is dropped only
  where it is observed saturated, so a pixel within a few sigma of the
  threshold in its longest usable frame keeps that frame only when its noise
  came out low: it is biased low by a fraction of its sigma.
* **Saturated in every frame** (no unsaturated frame in some channel): the
  pixel is reported, never invented: ``valid`` False, value 0 and sigma 0 in
  that channel, and ``Radiance.saturated`` True.  Nothing here is ever NaN.
* **Patches.**  A pixel joins the patch its centre falls in when its whole
  footprint lies on the sample (its ray, and those of its eight neighbours,
  meet the plane inside the sample square: a superpixel straddling the edge
  averages sample and background, which biased the simulator's edge patches
  by up to 4 %), every channel is valid, and the light and the camera are
  above the plane.  Its directions are its own (the light and camera are
  near): ``w_i``, ``w_o`` from its centre's point to the light and the
  camera.  Each channel's f = L / E_i uses ``E_i = E_ref (d_ref / d)^2 cos
  theta_i`` at that channel's own photosites when the radiance carries its CFA
  layout (red and blue sit half a photosite either side of the centre, where
  E_i differs by ~0.1 %; the two greens' E_i are averaged, so a green value
  is the irradiance-weighted mean of its two photosites' f); without a CFA
  (mono, demosaiced, colour-converted) E_i is taken at the centre.  Red and
  blue f are then resampled from their photosites to the centre (linear
  interpolation a quarter superpixel along each axis, from the channel's own
  plane), since a sample carries the centres' directions: without it a glossy
  lobe's gradient biases R and B by ~1e-3, more than a large patch's noise
  (the simulated rig's end-to-end test sees it).  A patch's
  value is the mean of its pixels' f, its directions the normalised means of
  theirs, and its sigma ``sqrt(sum sigma_f^2) / n``: the noise of that mean.
  The spread of f within the patch is *not* in sigma (it is the BRDF varying
  across the pixels' directions, not noise).  Patches with no such pixel are
  left out and counted in ``Patches.empty``.
* **Row bands and threads.**  The per-photosite arithmetic of :func:`decode`
  and the per-pixel arithmetic of :func:`merge_bracket` run over bands of rows
  (so their temporaries stay in cache and out of the page-fault path) in a
  small pool of worker threads (numpy releases the GIL), joined before the
  call returns: it keeps decode near the time LibRaw takes to read the file
  (``gonio bench raw``).  ``workers=1`` runs everything in the caller's
  thread.  No thread outlives the call, so the acquisition loop stays
  synchronous.
* colour-science is imported only when colour is converted (it is slow to
  import and monochrome scenes never need it), with its "Matplotlib not
  installed" notice silenced.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import rawpy
from numpy.typing import ArrayLike, NDArray

from gonio import optics
from gonio.calibration import Calibration, SensorModel
from gonio.errors import CaptureError, ConfigError, DataError
from gonio.samples import BRDFSamples

__all__ = [
    "DARK_LEVEL",
    "SATURATION",
    "Capture",
    "Exposure",
    "LinearImage",
    "Patches",
    "Radiance",
    "brdf_colour",
    "colour_matrix",
    "colour_science",
    "convert_colour",
    "decode",
    "divide_flat",
    "exposure_scale",
    "load_hot_pixels",
    "load_references",
    "mask_pixels",
    "merge_bracket",
    "normalise_exposure",
    "patch_samples",
    "radiance_from_captures",
    "sample_patches",
    "subtract_dark",
    "worker_count",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: Fraction of a colour's range (black to white) at and above which a photosite is saturated.
SATURATION = 0.99
#: An image is all dark when no photosite rises this fraction of full scale above its black.
DARK_LEVEL = 1.0 / 256.0

_CFA_NAMES = ("RGGB", "BGGR", "GRBG", "GBRG")
_RGB = ("r", "g", "b")
_MONO = ("f",)
_BAND_ROWS = 64  # superpixel rows per work item of decode
_MERGE_BAND_ROWS = 16  # rows per work item of the HDR merge (its temporaries stay small)
_MAX_WORKERS = 4


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------- decode


@dataclass(frozen=True, eq=False)
class LinearImage:
    """One RAW frame as linear, black-subtracted values (0 = black, 1 = full scale).

    Attributes
    ----------
    path:
        The file it was decoded from.
    rgb:
        (h, w, 3) float64 in R, G, B order whatever the CFA: (H/2, W/2, 3) for
        superpixels, (H, W, 3) demosaiced; None for a monochrome sensor.
    mono:
        (H, W) float64 for a monochrome sensor, else None.
    saturated:
        (h, w) True where any photosite behind the value is saturated.
    saturated_channels:
        (h, w, C) the same per channel.
    black_level:
        Black level used per channel (R, G, B), or (v,) for mono, in DN.
    white_level:
        White level used, DN.
    cfa:
        CFA layout by position (0,0), (0,1), (1,0), (1,1), e.g. ``"RGGB"``; None for mono.
    saturation:
        The saturation threshold used, as a fraction of each colour's range.
    binning:
        Photosites per value along each axis: 2 for superpixels, 1 otherwise.
    photosites:
        Photosites averaged into each value, per channel (the green superpixel: 2).
    all_dark, all_saturated:
        Whether no photosite rises :data:`DARK_LEVEL` above black, and whether
        every photosite is saturated.
    """

    path: Path
    rgb: FloatArray | None
    mono: FloatArray | None
    saturated: BoolArray
    saturated_channels: BoolArray
    black_level: tuple[float, ...]
    white_level: int
    cfa: str | None
    saturation: float
    binning: int
    photosites: tuple[int, ...]
    all_dark: bool
    all_saturated: bool

    @property
    def data(self) -> FloatArray:
        """(h, w, C) values: ``rgb``, or ``mono[..., None]``."""
        if self.rgb is not None:
            return self.rgb
        assert self.mono is not None
        return self.mono[..., None]

    @property
    def channels(self) -> tuple[str, ...]:
        """``("r", "g", "b")`` or, for mono, ``("f",)``."""
        return _RGB if self.rgb is not None else _MONO

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w): rows and columns of values."""
        return self.saturated.shape  # type: ignore[return-value]

    def quantisation_step(self) -> FloatArray:
        """(C,) one DN in normalised units, per channel: ``1 / (white - black)``."""
        return 1.0 / (self.white_level - np.asarray(self.black_level, dtype=np.float64))

    def pixel_coordinates(self) -> tuple[FloatArray, FloatArray]:
        """(u, v) of each value's centre in photosites of the sensor, each (h, w)."""
        h, w = self.shape
        if self.binning == 2:
            return optics.superpixel_centres(2 * h, 2 * w)
        return optics.pixel_centres(h, w)


def _reason(exc: BaseException) -> str:
    text = exc.args[0] if exc.args else type(exc).__name__
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return " ".join(str(text).split()) or type(exc).__name__


def decode(
    path: str | os.PathLike[str],
    *,
    demosaic: bool = False,
    saturation: float = SATURATION,
    check: bool = True,
    workers: int | None = None,
) -> LinearImage:
    """Decode a RAW file that LibRaw reads into a :class:`LinearImage`.

    Parameters
    ----------
    path:
        The RAW file (DNG, NEF, CR2, ARW, ...).
    demosaic:
        False (default): 2x2 superpixels, no interpolation.  True: full
        resolution through rawpy's postprocess (linear demosaic, gamma (1, 1),
        no auto brightness, 16-bit output, raw colour space, unit white
        balance, no maximum adjustment, and no LibRaw scaling: the black-
        subtracted DN are divided here exactly as for superpixels).
        Monochrome images are full resolution either way.
    saturation:
        Saturation threshold as a fraction of each colour's range (0.5 to 1).
    check:
        Refuse an image that is all saturated or all dark.
    workers:
        Threads for the arithmetic (default: up to 4, one per CPU).

    Raises
    ------
    CaptureError
        The file is missing or unreadable, LibRaw rejects it, its layout is
        unsupported, or (with ``check``) it is all saturated or all dark; one
        line naming the file.
    """
    path = Path(path)
    if not 0.5 <= saturation <= 1.0:
        raise ValueError(f"saturation must be a fraction in [0.5, 1], got {saturation}")
    if not path.is_file():
        raise CaptureError(f"{path}: no such RAW file")
    try:
        with rawpy.imread(str(path)) as raw:
            image = _decode_open(raw, path, demosaic, saturation, worker_count(workers))
    except (rawpy.LibRawError, rawpy.NotSupportedError) as exc:
        raise CaptureError(f"{path}: LibRaw cannot read this RAW file ({_reason(exc)})") from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read the RAW file ({exc.strerror or exc})") from None
    if check and image.all_saturated:
        raise CaptureError(
            f"{path}: every photosite is saturated (at or above {saturation:.3g} of full scale); "
            "shorten the exposure or dim the light"
        )
    if check and image.all_dark:
        raise CaptureError(
            f"{path}: the image is all dark (no photosite {DARK_LEVEL:.3g} of full scale above "
            "black); is the light on and the lens uncovered?"
        )
    return image


def worker_count(workers: int | None = None) -> int:
    """Threads decode uses: ``workers``, or by default one per CPU, at most 4."""
    if workers is None:
        return max(1, min(_MAX_WORKERS, os.cpu_count() or 1))
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    return workers


def _run_bands(
    n_rows: int, work: Callable[[int, int], None], workers: int, band_rows: int = _BAND_ROWS
) -> None:
    """Call ``work(r0, r1)`` over row bands covering ``0:n_rows``, in ``workers`` threads."""
    bands = [(r, min(r + band_rows, n_rows)) for r in range(0, n_rows, band_rows)]
    if workers == 1 or len(bands) == 1:
        for r0, r1 in bands:
            work(r0, r1)
        return
    with ThreadPoolExecutor(max_workers=min(workers, len(bands))) as pool:
        for future in [pool.submit(work, r0, r1) for r0, r1 in bands]:
            future.result()


def _decode_open(
    raw: Any, path: Path, demosaic: bool, saturation: float, workers: int
) -> LinearImage:
    if raw.raw_type != rawpy.RawType.Flat:
        raise CaptureError(
            f"{path}: not a single-plane sensor mosaic (LibRaw raw type {raw.raw_type.name}); "
            "accepted: Bayer (RGGB, BGGR, GRBG, GBRG) or monochrome RAW files"
        )
    data = raw.raw_image_visible
    white = int(raw.white_level)
    blacks = [float(b) for b in raw.black_level_per_channel]
    if raw.num_colors == 1:
        return _decode_mono(path, data, white, blacks[0], saturation)
    sizes = raw.sizes
    indices = [raw.raw_color(sizes.top_margin + i, sizes.left_margin + j) for i, j in _POSITIONS]
    desc = raw.color_desc.decode("ascii", "replace")
    letters = "".join(desc[k] if 0 <= k < len(desc) else "?" for k in indices)
    if letters not in _CFA_NAMES:
        raise CaptureError(
            f"{path}: unsupported colour filter layout {letters!r} (LibRaw colours {desc!r}); "
            f"accepted: {', '.join(_CFA_NAMES)} or monochrome"
        )
    height, width = data.shape
    if height < 2 or width < 2:
        raise CaptureError(f"{path}: image of {width} x {height} photosites has no 2x2 cell")
    position_black = [blacks[k] for k in indices]
    if white <= max(position_black):
        raise CaptureError(
            f"{path}: white level {white} is not above the black levels {position_black}"
        )
    if demosaic:
        return _decode_demosaic(raw, path, data, letters, position_black, white, saturation)
    return _decode_superpixels(path, data, letters, position_black, white, saturation, workers)


_POSITIONS = ((0, 0), (0, 1), (1, 0), (1, 1))


def _thresholds(black: float, white: int, saturation: float) -> tuple[int, int]:
    """(saturation threshold, lowest DN counted as lit) of a colour, in DN."""
    sat = math.ceil(black + saturation * (white - black) - 1e-9)
    lit = math.floor(black + DARK_LEVEL * (white - black)) + 1
    return sat, lit


def _dark_and_saturated(
    data: np.ndarray,
    planes: Sequence[np.ndarray],
    blacks: Sequence[float],
    white: int,
    saturation: float,
) -> tuple[bool, bool]:
    """(all dark, all saturated) of photosite planes of ``data``, from minima and maxima.

    The whole array's extremes settle almost every image; the planes' own are
    read only when those leave it open (thresholds differ between colours).
    """
    limits = [_thresholds(b, white, saturation) for b in blacks]
    all_saturated = int(data.min()) >= min(s for s, _ in limits) and all(
        int(p.min()) >= s for p, (s, _) in zip(planes, limits, strict=True)
    )
    all_dark = int(data.max()) < max(lit for _, lit in limits) and all(
        int(p.max()) < lit for p, (_, lit) in zip(planes, limits, strict=True)
    )
    return all_dark, all_saturated


def _decode_mono(
    path: Path, data: np.ndarray, white: int, black: float, saturation: float
) -> LinearImage:
    if white <= black:
        raise CaptureError(f"{path}: white level {white} is not above the black level {black}")
    sat_dn, _ = _thresholds(black, white, saturation)
    mono = (data - black) * (1.0 / (white - black))
    saturated = data >= sat_dn
    all_dark, all_saturated = _dark_and_saturated(data, [data], [black], white, saturation)
    return LinearImage(
        path=path,
        rgb=None,
        mono=_readonly(mono),
        saturated=_readonly(saturated),
        saturated_channels=_readonly(saturated[..., None]),
        black_level=(black,),
        white_level=white,
        cfa=None,
        saturation=saturation,
        binning=1,
        photosites=(1,),
        all_dark=all_dark,
        all_saturated=all_saturated,
    )


def _decode_superpixels(
    path: Path,
    data: np.ndarray,
    cfa: str,
    position_black: Sequence[float],
    white: int,
    saturation: float,
    workers: int,
) -> LinearImage:
    h, w = data.shape[0] // 2, data.shape[1] // 2
    planes = [data[i : 2 * h : 2, j : 2 * w : 2] for i, j in _POSITIONS]
    red = cfa.index("R")
    blue = cfa.index("B")
    g1, g2 = (k for k, c in enumerate(cfa) if c == "G")
    b_r, b_b = position_black[red], position_black[blue]
    b_g = 0.5 * (position_black[g1] + position_black[g2])
    thr = [_thresholds(b, white, saturation)[0] for b in position_black]
    inv = [1.0 / (white - b_r), 1.0 / (white - b_g), 1.0 / (white - b_b)]

    values = np.empty((3, h, w), dtype=np.float64)  # planar; rgb is a (h, w, 3) view
    sat = np.empty((3, h, w), dtype=np.bool_)
    any_sat = np.empty((h, w), dtype=np.bool_)

    def work(r0: int, r1: int) -> None:
        for c, k, black in ((0, red, b_r), (2, blue, b_b)):
            out = values[c, r0:r1]
            np.copyto(out, planes[k][r0:r1], casting="safe")
            out -= black
            out *= inv[c]
            np.greater_equal(planes[k][r0:r1], thr[k], out=sat[c, r0:r1])
        out = values[1, r0:r1]
        np.copyto(out, planes[g1][r0:r1], casting="safe")
        out += planes[g2][r0:r1]
        out -= 2.0 * b_g
        out *= 0.5 * inv[1]
        if thr[g1] == thr[g2]:
            np.greater_equal(
                np.maximum(planes[g1][r0:r1], planes[g2][r0:r1]), thr[g1], out=sat[1, r0:r1]
            )
        else:
            np.greater_equal(planes[g1][r0:r1], thr[g1], out=sat[1, r0:r1])
            sat[1, r0:r1] |= planes[g2][r0:r1] >= thr[g2]
        np.logical_or(sat[0, r0:r1], sat[1, r0:r1], out=any_sat[r0:r1])
        any_sat[r0:r1] |= sat[2, r0:r1]

    _run_bands(h, work, workers)
    all_dark, all_saturated = _dark_and_saturated(data, planes, position_black, white, saturation)
    return LinearImage(
        path=path,
        rgb=_readonly(np.moveaxis(values, 0, -1)),
        mono=None,
        saturated=_readonly(any_sat),
        saturated_channels=_readonly(np.moveaxis(sat, 0, -1)),
        black_level=(b_r, b_g, b_b),
        white_level=white,
        cfa=cfa,
        saturation=saturation,
        binning=2,
        photosites=(1, 2, 1),
        all_dark=all_dark,
        all_saturated=all_saturated,
    )


def _dilate3(mask: BoolArray) -> BoolArray:
    """True where any pixel of the 3x3 neighbourhood is (edges: the neighbours that exist)."""
    padded = np.pad(mask, 1)
    rows = padded[:-2] | padded[1:-1] | padded[2:]
    return rows[:, :-2] | rows[:, 1:-1] | rows[:, 2:]


def _decode_demosaic(
    raw: Any,
    path: Path,
    data: np.ndarray,
    cfa: str,
    position_black: Sequence[float],
    white: int,
    saturation: float,
) -> LinearImage:
    rgb16 = raw.postprocess(
        demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR,
        gamma=(1, 1),
        no_auto_bright=True,
        output_bps=16,
        output_color=rawpy.ColorSpace.raw,
        user_wb=[1.0, 1.0, 1.0, 1.0],
        adjust_maximum_thr=0.0,
        no_auto_scale=True,
        user_flip=0,
    )
    if rgb16.shape[:2] != data.shape or rgb16.shape[2] != 3:
        raise CaptureError(
            f"{path}: LibRaw's demosaic gave {rgb16.shape}, not the sensor's {data.shape} x 3"
        )
    colour_of = {c: [k for k, letter in enumerate(cfa) if letter == c] for c in "RGB"}
    blacks = [float(np.mean([position_black[k] for k in colour_of[c]])) for c in "RGB"]
    rgb = rgb16 * (1.0 / (white - np.asarray(blacks)))
    height, width = data.shape
    position = np.zeros((height, width), dtype=np.int8)
    for k, (i, j) in enumerate(_POSITIONS):
        position[i::2, j::2] = k
    thr = np.array([_thresholds(b, white, saturation)[0] for b in position_black])
    photosite_sat = data >= thr[position]
    sat = np.stack(
        [_dilate3(photosite_sat & np.isin(position, colour_of[c])) for c in "RGB"], axis=-1
    )
    h2, w2 = height // 2 * 2, width // 2 * 2
    planes = [data[i:h2:2, j:w2:2] for i, j in _POSITIONS]
    all_dark, all_saturated = _dark_and_saturated(data, planes, position_black, white, saturation)
    return LinearImage(
        path=path,
        rgb=_readonly(rgb),
        mono=None,
        saturated=_readonly(sat.any(axis=-1)),
        saturated_channels=_readonly(sat),
        black_level=(blacks[0], blacks[1], blacks[2]),
        white_level=white,
        cfa=cfa,
        saturation=saturation,
        binning=1,
        photosites=(1, 1, 1),
        all_dark=all_dark,
        all_saturated=all_saturated,
    )


# --------------------------------------------------------------------------- exposure, dark, flat


def exposure_scale(exposure_s: float, iso: float, sensor: SensorModel) -> float:
    """``exposure_s * iso / iso_reference``: seconds of exposure at the reference ISO.

    Raises
    ------
    DataError
        A non-positive or non-finite exposure or ISO.
    """
    if not (math.isfinite(exposure_s) and exposure_s > 0.0):
        raise DataError(f"exposure time must be a finite number of seconds > 0, got {exposure_s}")
    if not (math.isfinite(iso) and iso > 0.0):
        raise DataError(f"ISO must be a finite number > 0, got {iso}")
    return exposure_s * iso / sensor.iso_reference


def normalise_exposure(
    signal: ArrayLike, exposure_s: float, iso: float, sensor: SensorModel
) -> FloatArray:
    """Normalised signal per second of exposure at the reference ISO (camera units).

    Parameters
    ----------
    signal:
        Normalised linear signal (0 black, 1 full scale).
    exposure_s:
        Exposure time, seconds.
    iso:
        ISO of the frame.
    sensor:
        The calibration's sensor model (its ``iso_reference``).
    """
    return np.asarray(signal, dtype=np.float64) / exposure_scale(exposure_s, iso, sensor)


def subtract_dark(rate: ArrayLike, dark: ArrayLike | None) -> FloatArray:
    """Subtract a dark frame (normalised units per second at the reference ISO)."""
    rate = np.asarray(rate, dtype=np.float64)
    return rate if dark is None else rate - _per_channel(np.asarray(dark, np.float64), rate.ndim)


def divide_flat(rate: ArrayLike, flat: ArrayLike | None) -> FloatArray:
    """Divide by a flat field (unit mean, > 0 everywhere)."""
    rate = np.asarray(rate, dtype=np.float64)
    if flat is None:
        return rate
    f = np.asarray(flat, np.float64)
    if not np.all(f > 0.0):
        raise DataError("the flat field must be > 0 everywhere")
    return rate / _per_channel(f, rate.ndim)


def _per_channel(reference: FloatArray, ndim: int) -> FloatArray:
    """A (h, w) reference broadcast against (h, w, C) data."""
    return reference[..., None] if reference.ndim == 2 and ndim == 3 else reference


def load_references(
    calibration: Calibration, shape: tuple[int, int], channels: int
) -> tuple[FloatArray | None, FloatArray | None]:
    """The calibration's dark frame and flat field, checked against an image.

    Parameters
    ----------
    calibration:
        Its ``dark`` and ``flat`` paths (``.npy``), either may be None.
    shape:
        (h, w) of the images they will correct (superpixels).
    channels:
        C of those images.

    Returns
    -------
    dark, flat : ndarray or None
        (h, w) or (h, w, C); dark in normalised units per second at the
        reference ISO, flat with unit mean.

    Raises
    ------
    ConfigError
        A file is unreadable, of the wrong shape, not finite, or (flat) not > 0.
    """
    out: list[FloatArray | None] = []
    for name, file in (("dark", calibration.dark), ("flat", calibration.flat)):
        if file is None:
            out.append(None)
            continue
        try:
            array = np.load(file, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{file}: cannot read the calibration's {name} ({exc})") from None
        accepted = f"shape {shape} or {(*shape, channels)} of finite numbers"
        if array.shape not in (shape, (*shape, channels)) or array.dtype.kind not in "fiu":
            raise ConfigError(
                f"{file}: calibration {name} has shape {array.shape}; accepted: {accepted}"
            )
        array = array.astype(np.float64)
        if not np.all(np.isfinite(array)) or (name == "flat" and not np.all(array > 0.0)):
            raise ConfigError(
                f"{file}: calibration {name} must be finite{' and > 0' if name == 'flat' else ''}"
            )
        out.append(array)
    return out[0], out[1]


# --------------------------------------------------------------------------- HDR merge


@dataclass(frozen=True)
class Exposure:
    """One decoded frame of a bracket, with the exposure it was taken at.

    Attributes
    ----------
    image:
        The decoded frame.
    exposure_s:
        Exposure time actually used, seconds.
    iso:
        ISO actually used.
    """

    image: LinearImage
    exposure_s: float
    iso: float


@dataclass(frozen=True, eq=False)
class Radiance:
    """Linear radiance in camera units, with its uncertainty.

    Attributes
    ----------
    value:
        (h, w, C) normalised signal per second of exposure at the reference
        ISO, dark-subtracted and flat-divided; 0 where not ``valid``.
    sigma:
        (h, w, C) one-sigma uncertainty, same units; 0 where not ``valid``.
    valid:
        (h, w, C) True where at least one frame was unsaturated in that channel.
    frames:
        (h, w, C) number of frames merged into each value.
    channels:
        Channel names: ``("r", "g", "b")``, ``("f",)`` for mono, or a colour space's.
    binning:
        Photosites per value along each axis (2: superpixels).
    files:
        The RAW files it came from.
    cfa:
        For camera-RGB superpixels, the CFA layout they came from: each
        channel then sits at its own photosites of the 2x2 cell (which
        :func:`patch_samples` uses for the irradiance).  None: every channel
        at the value's centre.
    """

    value: FloatArray
    sigma: FloatArray
    valid: BoolArray
    frames: NDArray[np.uint8]
    channels: tuple[str, ...]
    binning: int = 2
    files: tuple[Path, ...] = ()
    cfa: str | None = None

    def __post_init__(self) -> None:
        shape = self.value.shape
        if len(shape) != 3 or shape[2] != len(self.channels):
            raise DataError(
                f"Radiance.value must be (h, w, {len(self.channels)}) for channels "
                f"{self.channels}, got {shape}"
            )
        for name in ("sigma", "valid", "frames"):
            if getattr(self, name).shape != shape:
                raise DataError(
                    f"Radiance.{name} has shape {getattr(self, name).shape}, not {shape}"
                )
        if self.cfa is not None and (
            self.cfa not in _CFA_NAMES or self.binning != 2 or self.channels != _RGB
        ):
            raise DataError(
                f"Radiance.cfa {self.cfa!r} needs camera RGB superpixels (binning 2) and one of "
                f"{', '.join(_CFA_NAMES)}"
            )

    @property
    def saturated(self) -> BoolArray:
        """(h, w) True where some channel was saturated in every frame."""
        return ~np.all(self.valid, axis=-1)

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w)."""
        return self.value.shape[:2]  # type: ignore[return-value]

    def window(self, rows: slice, cols: slice) -> Radiance:
        """The values of rows ``rows`` and columns ``cols`` (in values, not photosites)."""
        return Radiance(
            self.value[rows, cols],
            self.sigma[rows, cols],
            self.valid[rows, cols],
            self.frames[rows, cols],
            self.channels,
            self.binning,
            self.files,
            self.cfa,
        )


def merge_bracket(
    frames: Sequence[Exposure],
    sensor: SensorModel,
    *,
    dark: ArrayLike | None = None,
    flat: ArrayLike | None = None,
    iterations: int = 1,
    workers: int | None = None,
) -> Radiance:
    """Merge a bracket of exposures into one radiance image with inverse-variance weights.

    Parameters
    ----------
    frames:
        One or more (at most 255) exposures of the same scene, decoded the same way.
    sensor:
        The calibration's noise model and reference ISO.
    dark:
        (h, w) or (h, w, C) dark signal, normalised units per second at the
        reference ISO; None for none.
    flat:
        (h, w) or (h, w, C) flat field (unit mean, > 0); None for none.
    iterations:
        Passes with variances from the predicted signal after the first (>= 0;
        a second changes the estimate by about 1e-4 sigma).
    workers:
        Threads over row bands (default as :func:`worker_count`).

    Returns
    -------
    Radiance
        See the module docstring for the weights and for pixels saturated in every frame.

    Raises
    ------
    CaptureError
        No frames, frames of different sizes or layouts, or every pixel
        saturated in every frame.
    DataError
        A bad exposure, ISO, dark or flat.
    """
    if not frames:
        raise CaptureError("an HDR merge needs at least one frame (got none)")
    if len(frames) > 255:
        raise CaptureError(f"an HDR merge takes at most 255 frames (got {len(frames)})")
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    first = frames[0].image
    files = tuple(f.image.path for f in frames)
    for f in frames[1:]:
        im = f.image
        if im.shape != first.shape or im.channels != first.channels or im.binning != first.binning:
            raise CaptureError(
                f"{im.path}: {im.shape} {im.channels} does not match the bracket's first frame "
                f"{first.path}: {first.shape} {first.channels}"
            )
    shape = (*first.shape, len(first.channels))
    dark_a = _reference("dark", dark, shape)
    flat_a = _reference("flat", flat, shape)
    if flat_a is not None and not np.all(flat_a > 0.0):
        raise DataError("the flat field must be > 0 everywhere")
    scales = [exposure_scale(f.exposure_s, f.iso, sensor) for f in frames]
    order = [int(k) for k in np.argsort(scales)[::-1]]  # longest first

    # Channel-planar (C, h, w) views: each band below is a few contiguous rows per channel.
    def planar(a: np.ndarray) -> np.ndarray:
        return np.moveaxis(a, -1, 0)

    data = [planar(f.image.data) for f in frames]
    unsaturated = [planar(~f.image.saturated_channels) for f in frames]
    dark_p = None if dark_a is None else planar(dark_a)
    flat_p = None if flat_a is None else planar(flat_a)
    n_channels, h, w = len(first.channels), shape[0], shape[1]
    column = (n_channels, 1, 1)
    # variance added to the sensor model's: rounding to DN; and the photosites averaged
    rounding = [(f.image.quantisation_step() ** 2 / 12.0).reshape(column) for f in frames]
    averaged = [np.asarray(f.image.photosites, np.float64).reshape(column) for f in frames]

    value = np.empty((n_channels, h, w))
    sigma = np.empty((n_channels, h, w))
    valid = np.empty((n_channels, h, w), dtype=np.bool_)
    count = np.empty((n_channels, h, w), dtype=np.uint8)

    def work(r0: int, r1: int) -> None:
        rows = np.s_[:, r0:r1]
        dark_b = None if dark_p is None else dark_p[rows]
        flat_b = None if flat_p is None else flat_p[rows]
        estimate: FloatArray | None = None
        for _ in range(iterations + 1):
            num = np.zeros((n_channels, r1 - r0, w))
            den = np.zeros_like(num)
            used = np.zeros(num.shape, dtype=np.uint8)
            for k in order:
                a, iso = scales[k], float(frames[k].iso)
                observed, use = data[k][rows], unsaturated[k][rows]
                gain = a if flat_b is None else a * flat_b  # d(signal) / d(radiance)
                if estimate is None:
                    predicted = observed
                else:
                    predicted = gain * estimate if dark_b is None else gain * estimate + a * dark_b
                variance = (sensor.variance(predicted, iso) + rounding[k]) / averaged[k]
                weight = gain * gain / variance
                weight *= use
                rate = observed / a
                if dark_b is not None:
                    rate -= dark_b
                if flat_b is not None:
                    rate /= flat_b
                rate *= weight
                num += rate
                den += weight
                used += use
            ok = den > 0.0
            estimate = np.divide(num, den, out=np.zeros_like(num), where=ok)
        value[rows] = estimate
        np.divide(1.0, np.sqrt(den), out=sigma[rows], where=ok)
        sigma[rows][~ok] = 0.0
        valid[rows] = ok
        count[rows] = used

    _run_bands(h, work, worker_count(workers), band_rows=_MERGE_BAND_ROWS)
    if not valid.any():
        raise CaptureError(
            f"every pixel is saturated in every frame of the bracket "
            f"({', '.join(str(p) for p in files)}); add a shorter exposure"
        )
    return Radiance(
        value=_readonly(np.moveaxis(value, 0, -1)),
        sigma=_readonly(np.moveaxis(sigma, 0, -1)),
        valid=_readonly(np.moveaxis(valid, 0, -1)),
        frames=_readonly(np.moveaxis(count, 0, -1)),
        channels=first.channels,
        binning=first.binning,
        files=files,
        cfa=first.cfa if first.binning == 2 else None,
    )


def _reference(name: str, data: ArrayLike | None, shape: tuple[int, ...]) -> FloatArray | None:
    if data is None:
        return None
    array = np.asarray(data, dtype=np.float64)
    array = _per_channel(array, len(shape))
    try:
        array = np.broadcast_to(array, shape)
    except ValueError:
        raise DataError(
            f"the {name} has shape {np.shape(data)}; accepted: {shape[:2]} or {shape}"
        ) from None
    if not np.all(np.isfinite(array)):
        raise DataError(f"the {name} must be finite everywhere")
    return array


class Capture(Protocol):
    """What :func:`radiance_from_captures` needs of a capture (``devices.CaptureInfo`` fits)."""

    @property
    def path(self) -> Path: ...
    @property
    def exposure_s(self) -> float: ...
    @property
    def iso(self) -> int: ...


def radiance_from_captures(
    captures: Sequence[Capture],
    calibration: Calibration,
    *,
    demosaic: bool = False,
    saturation: float = SATURATION,
) -> Radiance:
    """Decode one pose's frames and merge them (dark, flat, hot pixels from the calibration).

    Raises
    ------
    CaptureError
        A file does not decode, or every frame is all saturated, or every frame is all dark.
    ConfigError
        The calibration's dark or flat cannot be used.
    """
    if not captures:
        raise CaptureError("no captures to merge (got none)")
    frames = [
        Exposure(decode(c.path, demosaic=demosaic, saturation=saturation, check=False), *_ei(c))
        for c in captures
    ]
    names = ", ".join(str(f.image.path) for f in frames)
    if all(f.image.all_saturated for f in frames):
        raise CaptureError(f"{names}: every frame is saturated; add a shorter exposure")
    if all(f.image.all_dark for f in frames):
        raise CaptureError(f"{names}: every frame is all dark; is the light on?")
    first = frames[0].image
    dark, flat = (None, None)
    if calibration.dark is not None or calibration.flat is not None:
        dark, flat = load_references(calibration, first.shape, len(first.channels))
    radiance = merge_bracket(frames, calibration.sensor, dark=dark, flat=flat)
    if calibration.hot_pixels is None:
        return radiance
    return mask_pixels(radiance, load_hot_pixels(calibration, first.shape, len(first.channels)))


def load_hot_pixels(calibration: Calibration, shape: tuple[int, int], channels: int) -> BoolArray:
    """The calibration's hot-pixel map, (h, w, C), checked against an image of ``shape``.

    Raises
    ------
    ConfigError
        The file is unreadable, not boolean, or of another shape than (h, w) or (h, w, C).
    """
    file = calibration.hot_pixels
    if file is None:
        return np.zeros((*shape, channels), dtype=np.bool_)
    try:
        array = np.load(file, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{file}: cannot read the calibration's hot-pixel map ({exc})") from None
    if array.shape not in (shape, (*shape, channels)) or array.dtype != np.bool_:
        raise ConfigError(
            f"{file}: calibration hot-pixel map is {array.dtype} of shape {array.shape}; "
            f"accepted: booleans of shape {shape} or {(*shape, channels)}"
        )
    if array.ndim == 2:
        array = np.repeat(array[..., None], channels, axis=-1)
    return array


def mask_pixels(radiance: Radiance, bad: ArrayLike) -> Radiance:
    """``radiance`` with the values where ``bad`` is True left out (not valid, 0)."""
    drop = np.broadcast_to(np.asarray(bad, dtype=np.bool_), radiance.valid.shape)
    keep = radiance.valid & ~drop
    return Radiance(
        _readonly(np.where(keep, radiance.value, 0.0)),
        _readonly(np.where(keep, radiance.sigma, 0.0)),
        _readonly(keep),
        _readonly(np.where(keep, radiance.frames, 0).astype(np.uint8)),
        radiance.channels,
        radiance.binning,
        radiance.files,
        radiance.cfa,
    )


def _ei(capture: Capture) -> tuple[float, float]:
    return float(capture.exposure_s), float(capture.iso)


# --------------------------------------------------------------------------- colour

ColourSpace = Literal["xyz", "srgb"]
_SPACE_CHANNELS: dict[str, tuple[str, ...]] = {
    "xyz": ("X", "Y", "Z"),
    "srgb": ("srgb_r", "srgb_g", "srgb_b"),
}


def colour_science() -> Any:
    """The ``colour`` package (colour-science), imported on first use (it is slow to import)
    without its note that plotting needs matplotlib."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message='"Matplotlib" related API features')
        import colour
    return colour


def colour_matrix(calibration: Calibration, space: ColourSpace = "xyz") -> FloatArray:
    """The 3x3 matrix from white-balanced camera RGB to ``space``.

    ``space`` is "xyz" (CIE XYZ under D65, a perfect white diffuser at Y = 1)
    or "srgb" (linear sRGB, D65).  White-balanced camera RGB is each channel
    divided by that channel's white reference: a BRDF value times pi for a
    diffuser (see :class:`gonio.calibration.Calibration`).  Camera RGB to
    XYZ is the calibration's ``camera_to_xyz``; XYZ to linear sRGB is
    colour-science's, with no chromatic adaptation (both are D65).
    """
    m = np.asarray(calibration.camera_to_xyz, dtype=np.float64)
    if space == "xyz":
        return m
    if space == "srgb":
        colour = colour_science()
        # colour converts row vectors: the XYZ of each camera primary -> its sRGB
        return np.asarray(
            colour.XYZ_to_RGB(m.T, "sRGB", apply_cctf_encoding=False), dtype=np.float64
        ).T
    raise ValueError(f"unknown colour space {space!r}; accepted: xyz, srgb")


def convert_colour(
    radiance: Radiance, calibration: Calibration, space: ColourSpace = "xyz"
) -> Radiance:
    """Camera RGB radiance in CIE XYZ or linear sRGB, sigma propagated (channels independent).

    Each camera channel is first divided by the calibration's ``E_ref`` of
    that channel: ``radiance / E_ref`` is the white-balanced signal (1/sr),
    the radiance relative to the irradiance ``E_ref`` (at ``d_ref``, normal
    incidence).  The result is in those same BRDF-like units: relative to a
    perfect white diffuser's reflectance under ``E_ref``, so a perfect white
    diffuser lit by ``E_ref`` (radiance ``E_ref / pi`` in every channel)
    gives ``camera_to_xyz @ (1, 1, 1) / pi``, the D65 white point over pi
    for a matrix that keeps white.

    A pixel is valid in the result only where all three camera channels were.

    Raises
    ------
    DataError
        The radiance is not camera RGB (e.g. monochrome), or E_ref is not three channels.
    """
    if radiance.channels != _RGB:
        raise DataError(
            f"colour conversion needs camera RGB channels ('r', 'g', 'b'), got {radiance.channels}"
        )
    e_ref = np.asarray(calibration.light.e_ref, dtype=np.float64)
    if e_ref.shape != (3,):
        raise DataError(f"colour conversion needs E_ref per camera channel (got {e_ref.size})")
    m = colour_matrix(calibration, space)
    colour = colour_science()
    valid = np.broadcast_to(np.all(radiance.valid, axis=-1, keepdims=True), radiance.valid.shape)
    balanced = radiance.value / e_ref
    balanced_sigma = radiance.sigma / e_ref
    value = np.where(valid, colour.algebra.vecmul(m, balanced), 0.0)
    variance = colour.algebra.vecmul(m * m, balanced_sigma * balanced_sigma)
    sigma = np.where(valid, np.sqrt(np.maximum(variance, 0.0)), 0.0)
    frames = np.where(valid, radiance.frames.min(axis=-1, keepdims=True), 0).astype(np.uint8)
    return Radiance(
        _readonly(value),
        _readonly(sigma),
        _readonly(np.array(valid)),
        _readonly(frames),
        _SPACE_CHANNELS[space],
        radiance.binning,
        radiance.files,
    )


def brdf_colour(
    value: ArrayLike, calibration: Calibration, space: ColourSpace = "xyz"
) -> FloatArray:
    """(N, 3) BRDF values in camera channels (1/sr) -> the same BRDFs in XYZ or linear sRGB.

    A BRDF value is white-balanced already (each channel's radiance over that
    channel's irradiance), so this is the calibration's matrix alone: a
    perfect white diffuser (1/pi in every channel) gives the D65 white point
    over pi.  The samples' sigma (channels independent) converts as
    ``sqrt(sigma**2 @ (M**2).T)`` with ``M = colour_matrix(calibration, space)``.

    Raises
    ------
    DataError
        ``value`` is not (N, 3).
    """
    f = np.asarray(value, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise DataError(f"BRDF colour needs (N, 3) camera RGB values, got shape {f.shape}")
    return f @ colour_matrix(calibration, space).T


# --------------------------------------------------------------------------- patches


@dataclass(frozen=True, eq=False)
class Patches:
    """The BRDF samples of one pose, one per non-empty patch.

    Attributes
    ----------
    samples:
        N samples (value in 1/sr, sigma the noise of each patch mean).
    index:
        (N, 2) the (ix, iy) of each sample's patch; ix along the sample's x.
    pixels:
        (N,) number of pixels averaged into each sample.
    empty:
        Patches left out because no valid pixel fell in them.
    grid:
        (nx, ny).
    """

    samples: BRDFSamples
    index: IntArray
    pixels: IntArray
    empty: int
    grid: tuple[int, int]


def _no_patches(nx: int, ny: int, channels: tuple[str, ...]) -> Patches:
    c = len(channels)
    samples = BRDFSamples(
        wi=np.zeros((0, 3)),
        wo=np.zeros((0, 3)),
        value=np.zeros((0, c)),
        sigma=np.zeros((0, c)),
        channels=channels,
    )
    none = _readonly(np.zeros(0, dtype=np.int64))
    return Patches(samples, _readonly(np.zeros((0, 2), np.int64)), none, nx * ny, (nx, ny))


def _irradiance(
    calibration: Calibration,
    light: FloatArray,
    p: FloatArray,
    d: FloatArray,
    cos_i: FloatArray,
    cfa: str | None,
    points: FloatArray,
    use: BoolArray,
) -> FloatArray:
    """(M, C) E_i of the used pixels: at each channel's own photosites for a CFA.

    A photosite at cell position (di, dj) lies ((di - 1/2) / 2, (dj - 1/2) / 2)
    superpixels from the centre; its point on the plane is found to first order
    from the centres' grid (the mapping's curvature over a quarter superpixel
    is below 1e-7 relative).  A green value averages its two photosites' E_i.
    """
    if cfa is None or min(points.shape[:2]) < 2:
        return calibration.light.irradiance(d, cos_i)
    along_i = np.gradient(points, axis=0)[use]
    along_j = np.gradient(points, axis=1)[use]
    out = np.empty((p.shape[0], 3))
    for c, colour in enumerate("RGB"):
        cells = [k for k, letter in enumerate(cfa) if letter == colour]
        total = np.zeros(p.shape[0])
        for k in cells:
            di, dj = _POSITIONS[k]
            q = p + (0.5 * di - 0.25) * along_i + (0.5 * dj - 0.25) * along_j
            to_light = light - q
            dq = np.sqrt(np.sum(to_light * to_light, axis=-1))
            total += calibration.light.irradiance(dq, to_light[:, 2] / dq)[:, c]
        out[:, c] = total / len(cells)
    return out


def _centre_channels(f: FloatArray, use: BoolArray, cfa: str) -> FloatArray:
    """Each channel's f moved from its photosites to the superpixel centre.

    A colour with one photosite per cell (R and B of a Bayer CFA) is measured
    a quarter superpixel off the centre along both axes; the greens' two
    photosites are symmetric about it.  Left alone, that offset biases a
    patch's R and B by the BRDF's gradient times half a photosite (about 1e-3
    relative on a glossy lobe, more than the noise of a large patch), because
    the sample's directions are the centres'.  The channel is moved by linear
    interpolation along each axis in turn from its own plane, towards the
    neighbour on the centre's side (bilinear, weights 9/16, 3/16, 3/16, 1/16,
    where those neighbours are used pixels), or by linear extrapolation from
    the neighbour on the other side at the edge of the used region.  Each
    pixel still enters a patch mean with total weight one away from the
    region's edge, so the patch sigma (from the unshifted noise) stays right.
    """
    h, w = use.shape
    plane = np.zeros((h, w, f.shape[1]))
    plane[use] = f
    for c, colour in enumerate("RGB"):
        cells = [k for k, letter in enumerate(cfa) if letter == colour]
        if len(cells) != 1:
            continue
        di, dj = _POSITIONS[cells[0]]
        channel = plane[..., c]
        for axis, step in ((0, 1 if di == 0 else -1), (1, 1 if dj == 0 else -1)):
            channel = _shift_quarter(channel, use, axis, step)
        plane[..., c] = channel
    return plane[use]


def _shift_quarter(values: FloatArray, use: BoolArray, axis: int, step: int) -> FloatArray:
    """``values`` linearly interpolated a quarter cell towards ``step`` (+1, -1) on ``axis``."""
    v = np.moveaxis(values, axis, 0)
    u = np.moveaxis(use, axis, 0)
    ahead = np.zeros_like(u)
    behind = np.zeros_like(u)
    if step > 0:
        ahead[:-1] = u[:-1] & u[1:]
        behind[1:] = u[1:] & u[:-1]
        towards = np.zeros_like(v)
        towards[:-1] = v[1:] - v[:-1]
        away = np.zeros_like(v)
        away[1:] = v[1:] - v[:-1]
    else:
        ahead[1:] = u[1:] & u[:-1]
        behind[:-1] = u[:-1] & u[1:]
        towards = np.zeros_like(v)
        towards[1:] = v[:-1] - v[1:]
        away = np.zeros_like(v)
        away[:-1] = v[:-1] - v[1:]
    out = np.where(ahead, v + 0.25 * towards, np.where(behind, v + 0.25 * away, v))
    return np.moveaxis(out, 0, axis)


def _erode3(mask: BoolArray) -> BoolArray:
    """True where the whole 3x3 neighbourhood is (beyond the array's edge counts as True)."""
    padded = np.pad(mask, 1, constant_values=True)
    rows = padded[:-2] & padded[1:-1] & padded[2:]
    return rows[:, :-2] & rows[:, 1:-1] & rows[:, 2:]


def _unit_rows(v: FloatArray) -> FloatArray:
    n = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return v / np.where(n > 0.0, n, 1.0)


def patch_samples(
    radiance: Radiance,
    points: optics.PlanePoints,
    light_position: ArrayLike,
    camera_position: ArrayLike,
    calibration: Calibration,
    sample_size_m: float,
    grid: tuple[int, int],
    *,
    pose: int = 0,
) -> Patches:
    """BRDF samples of the patches of the sample square, from a radiance image.

    Parameters
    ----------
    radiance:
        (h, w, C) radiance in camera units (channels as the calibration's E_ref).
    points:
        Where each value's ray meets the sample plane: (h, w, 3) points in the
        sample frame (metres) and (h, w) validity, from :func:`gonio.optics.plane_points`.
    light_position, camera_position:
        (3,) the light and the camera centre in the sample frame, metres.
    calibration:
        Its light reference (E_ref per channel at d_ref).
    sample_size_m:
        s, side of the sample square [-s/2, s/2]^2, metres.
    grid:
        (nx, ny) patches along the sample's x and y.
    pose:
        Pose index written into the samples.

    Returns
    -------
    Patches
        See the module docstring for what a patch's value and sigma are.

    Raises
    ------
    DataError
        Shapes that do not match, or a channel count that is not E_ref's.
    """
    nx, ny = (int(g) for g in grid)
    if nx < 1 or ny < 1:
        raise DataError(f"the patch grid must be at least 1 x 1, got {grid}")
    if not (math.isfinite(sample_size_m) and sample_size_m > 0.0):
        raise DataError(f"the sample size must be a number of metres > 0, got {sample_size_m}")
    e_ref = np.asarray(calibration.light.e_ref, dtype=np.float64)
    n_channels = len(radiance.channels)
    if e_ref.shape != (n_channels,):
        raise DataError(
            f"the calibration's light.e_ref has {e_ref.size} channels; the radiance has "
            f"{n_channels} ({', '.join(radiance.channels)})"
        )
    pts, ok = np.asarray(points.points, np.float64), np.asarray(points.valid, bool)
    if pts.shape != (*radiance.shape, 3) or ok.shape != radiance.shape:
        raise DataError(
            f"plane points {pts.shape} / {ok.shape} do not match the radiance image "
            f"{radiance.shape}: expected {(*radiance.shape, 3)} / {radiance.shape}"
        )
    light = np.asarray(light_position, np.float64).reshape(3)
    camera = np.asarray(camera_position, np.float64).reshape(3)
    half = 0.5 * sample_size_m
    if light[2] <= 0.0 or camera[2] <= 0.0:  # the light or camera at or below the plane
        return _no_patches(nx, ny, radiance.channels)

    on_sample = ok & (np.abs(pts[..., 0]) <= half) & (np.abs(pts[..., 1]) <= half)
    use = _erode3(on_sample) & np.all(radiance.valid, axis=-1)
    p = pts[use]
    to_light = light - p  # z > 0 everywhere: the light is above the plane
    d = np.sqrt(np.sum(to_light * to_light, axis=-1))
    to_camera = camera - p
    wi = to_light / d[:, None]
    wo = to_camera / np.sqrt(np.sum(to_camera * to_camera, axis=-1))[:, None]
    irradiance = _irradiance(calibration, light, p, d, wi[:, 2], radiance.cfa, pts, use)
    f = radiance.value[use] / irradiance
    sf = radiance.sigma[use] / irradiance
    if radiance.cfa is not None and min(radiance.shape) >= 2:
        f = _centre_channels(f, use, radiance.cfa)

    ix = np.minimum(((p[:, 0] + half) * (nx / sample_size_m)).astype(np.int64), nx - 1)
    iy = np.minimum(((p[:, 1] + half) * (ny / sample_size_m)).astype(np.int64), ny - 1)
    cell = iy * nx + ix
    n_cells = nx * ny
    counts = np.bincount(cell, minlength=n_cells)

    def sums(columns: FloatArray) -> FloatArray:
        return np.stack(
            [
                np.bincount(cell, weights=columns[:, k], minlength=n_cells)
                for k in range(columns.shape[1])
            ],
            axis=-1,
        )

    filled = np.flatnonzero(counts)
    n = counts[filled].astype(np.float64)[:, None]
    value = sums(f)[filled] / n
    sigma = np.sqrt(sums(sf * sf)[filled]) / n
    samples = BRDFSamples(
        wi=_unit_rows(sums(wi)[filled]),
        wo=_unit_rows(sums(wo)[filled]),
        value=value,
        sigma=sigma,
        pose=np.full(filled.size, pose, dtype=np.int64),
        channels=radiance.channels,
    )
    index = np.stack([filled % nx, filled // nx], axis=-1).astype(np.int64)
    return Patches(
        samples=samples,
        index=_readonly(index),
        pixels=_readonly(counts[filled].astype(np.int64)),
        empty=int(n_cells - filled.size),
        grid=(nx, ny),
    )


def sample_patches(
    radiance: Radiance,
    calibration: Calibration,
    camera_rotation: ArrayLike,
    camera_position: ArrayLike,
    light_position: ArrayLike,
    sample_size_m: float,
    grid: tuple[int, int],
    *,
    pose: int = 0,
) -> Patches:
    """:func:`patch_samples` for a camera pose: only the pixels that can see the sample.

    Parameters
    ----------
    radiance:
        The full radiance image of the pose.
    calibration:
        Its intrinsics (photosites of the full sensor) and light reference.
    camera_rotation, camera_position:
        The camera pose in the sample frame (see :mod:`gonio.optics`), metres.
    light_position:
        (3,) the light in the sample frame, metres.
    sample_size_m, grid, pose:
        As in :func:`patch_samples`.
    """
    intrinsics = calibration.intrinsics
    u0, u1, v0, v1 = optics.square_roi(  # margin: the ring of neighbours around the square
        intrinsics, camera_rotation, camera_position, 0.5 * sample_size_m, margin_px=4
    )
    b = radiance.binning
    rows = slice(v0 // b, min(-(-v1 // b), radiance.shape[0]))
    cols = slice(u0 // b, min(-(-u1 // b), radiance.shape[1]))
    window = radiance.window(rows, cols)
    i, j = np.mgrid[rows, cols].astype(np.float64)
    if b == 2:
        u, v = 2.0 * j + 0.5, 2.0 * i + 0.5
    else:
        u, v = j, i
    points = optics.plane_points(intrinsics, camera_rotation, camera_position, u, v)
    return patch_samples(
        window,
        points,
        light_position,
        camera_position,
        calibration,
        sample_size_m,
        grid,
        pose=pose,
    )
