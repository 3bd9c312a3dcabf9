"""Writing raw sensor data as a DNG that LibRaw (and so rawpy) reads.

The simulated camera writes its frames through :func:`write_dng`, and so does
``gonio bench raw`` for its test file; radiometry reads them back only through
rawpy, like any camera's RAW files.

Decisions
---------
* pidng does the TIFF/DNG encoding, with one uncompressed tile holding the
  whole image, as pidng writes it.  pidng's 12- and 14-bit packing and its
  lossless-JPEG compression are not used (both are broken): every sensor is
  stored in 16-bit samples (``BitsPerSample = 16``) with its true
  ``WhiteLevel`` (4095 for a 12-bit sensor, 16383 for 14-bit).
* Per-channel black levels are written as a 2x2 ``BlackLevel`` in CFA
  position order (``BlackLevelRepeatDim = [2, 2]``), so a sensor whose red
  and blue blacks differ is represented exactly.
* Monochrome frames are written as ``LinearRaw`` with one sample per pixel and
  no CFA tags.
* The file is written to a temporary name beside its target and renamed, so a
  crash never leaves a truncated DNG.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["CFA_PATTERNS", "write_dng"]

#: CFA layouts by name: the colour (0 R, 1 G, 2 B) of photosites (0,0), (0,1), (1,0), (1,1).
CFA_PATTERNS: dict[str, tuple[int, int, int, int]] = {
    "RGGB": (0, 1, 1, 2),
    "BGGR": (2, 1, 1, 0),
    "GRBG": (1, 0, 2, 1),
    "GBRG": (1, 2, 0, 1),
}

#: Smallest width and height LibRaw accepts (it rejects smaller files as "not RAW").
MIN_SIZE = 22


def _rationals(values: Sequence[float], denominator: int = 10000) -> list[list[int]]:
    out = []
    for v in values:
        f = Fraction(float(v)).limit_denominator(denominator)
        out.append([f.numerator, f.denominator])
    return out


def write_dng(
    path: str | os.PathLike[str],
    data: NDArray[np.uint16],
    *,
    cfa: str | None,
    black_level: Sequence[int],
    white_level: int,
    camera_model: str,
    color_matrix: NDArray[np.float64] | None = None,
    exposure_s: float | None = None,
    iso: int | None = None,
    serial: str | None = None,
) -> Path:
    """Write one frame of raw sensor data as a DNG.

    Parameters
    ----------
    path:
        Where to write (``.dng``); written atomically.
    data:
        (H, W) photosite values, uint16, black level included, at most ``white_level``.
    cfa:
        A key of :data:`CFA_PATTERNS`, or ``None`` for a monochrome sensor.
    black_level:
        Black level per CFA colour (R, G, B) for a CFA sensor, or one value for mono.
    white_level:
        The sensor's saturation value (``2**bits - 1`` for a ``bits``-bit sensor).
    camera_model:
        ``UniqueCameraModel``.
    color_matrix:
        ``ColorMatrix1`` (3x3, XYZ to camera, D65); identity if omitted.
    exposure_s, iso, serial:
        Recorded in the file's tags where given.

    Returns
    -------
    Path
        The file written.
    """
    from pidng.core import RAW2DNG
    from pidng.defs import CalibrationIlluminant, DNGVersion, PhotometricInterpretation
    from pidng.dng import DNGTags, Tag

    data = np.ascontiguousarray(data)
    if data.dtype != np.uint16 or data.ndim != 2:
        raise ValueError(f"raw data must be a 2-D uint16 array, got {data.dtype} {data.shape}")
    height, width = data.shape
    if height < MIN_SIZE or width < MIN_SIZE:
        raise ValueError(
            f"LibRaw reads no raw image smaller than {MIN_SIZE} x {MIN_SIZE} photosites, "
            f"got {width} x {height}"
        )
    if height % 2 or width % 2:
        raise ValueError(f"raw data needs even dimensions for a 2x2 CFA, got {data.shape}")
    if not 0 < white_level <= 65535:
        raise ValueError(f"white level must be in 1..65535, got {white_level}")

    tags = DNGTags()
    tags.set(Tag.ImageWidth, width)
    tags.set(Tag.ImageLength, height)
    tags.set(Tag.TileWidth, width)
    tags.set(Tag.TileLength, height)
    tags.set(Tag.Orientation, 1)
    tags.set(Tag.PlanarConfiguration, 1)
    tags.set(Tag.SamplesPerPixel, 1)
    tags.set(Tag.BitsPerSample, 16)
    tags.set(Tag.WhiteLevel, int(white_level))
    if cfa is None:
        tags.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Linear_Raw)
        tags.set(Tag.BlackLevel, [int(black_level[0])])
    else:
        pattern = CFA_PATTERNS[cfa]
        tags.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
        tags.set(Tag.CFARepeatPatternDim, [2, 2])
        tags.set(Tag.CFAPattern, list(pattern))
        tags.set(Tag.BlackLevelRepeatDim, [2, 2])
        tags.set(Tag.BlackLevel, [int(black_level[c]) for c in pattern])
    matrix = np.eye(3) if color_matrix is None else np.asarray(color_matrix, dtype=np.float64)
    tags.set(Tag.ColorMatrix1, _rationals(matrix.ravel().tolist()))
    tags.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    tags.set(Tag.AsShotNeutral, [[1, 1], [1, 1], [1, 1]])
    tags.set(Tag.DNGVersion, DNGVersion.V1_4)
    tags.set(Tag.DNGBackwardVersion, DNGVersion.V1_2)
    tags.set(Tag.UniqueCameraModel, camera_model)
    tags.set(Tag.Make, "gonio")
    tags.set(Tag.Model, camera_model)
    if exposure_s is not None:
        tags.set(Tag.ExposureTime, _rationals([exposure_s], 1_000_000_000))
    if iso is not None:
        tags.set(Tag.PhotographicSensitivity, [int(iso)])
    if serial is not None:
        tags.set(Tag.CameraSerialNumber, serial)

    target = Path(path)
    writer = RAW2DNG()
    writer.options(tags, path=str(target.parent), compress=False)
    buf = writer.convert(data)  # no filename: returns the bytes
    tmp = target.with_name(f".{target.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(buf)
    os.replace(tmp, target)
    return target
