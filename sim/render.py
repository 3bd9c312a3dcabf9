"""Rendering the sample's region of interest from its analytic BRDF.

:func:`render` gives the photoelectron rate of every photosite in the region of
interest for a camera pose and a light position (both in the sample frame): each
photosite's ray meets the sample plane at its own point (the lens model of
:mod:`gonio.optics`), that point sees its own ``w_i`` and ``w_o`` (near field),
and the light falls off with the square of its own distance.  A CFA photosite is
rendered in its own channel only, so the BRDF is evaluated once per photosite;
only the terms of the scene's model are evaluated.  The cost grows with the
region of interest, not with the sensor: the region is the sample's image
(its projected edges, a few photosites of margin), and the fixed-pattern
noise (PRNU) is a counter-based hash of the photosite index, so it can be
drawn for any region without generating the whole frame.

Decisions
---------
* Photosite centres are at integer pixel coordinates (OpenCV's convention);
  photosite (row i, column j) has colour ``CFA[i % 2][j % 2]``.
* The region of interest starts on even rows and columns, so its CFA phase is
  the sensor's.
* Off the sample (or where a ray misses the plane) only stray light reaches the
  sensor; it is added everywhere, uniformly.
* Calibration targets: :func:`render_texture` renders a diffuse texture (a
  ChArUco board) on the sample plane, supersampled; :func:`render_uniform` a
  uniform source filling the field (a flat-field light box).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gonio import optics
from gonio.dng import CFA_PATTERNS
from sim.scene import Scene, intrinsics

__all__ = [
    "Region",
    "channel_map",
    "flat_field",
    "region_of_interest",
    "render",
    "render_texture",
    "render_uniform",
]


@dataclass(frozen=True)
class Region:
    """Rows ``top:bottom`` and columns ``left:right`` of the sensor (even starts)."""

    top: int
    bottom: int
    left: int
    right: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.bottom - self.top, self.right - self.left)

    @property
    def size(self) -> int:
        h, w = self.shape
        return max(h, 0) * max(w, 0)


def channel_map(scene: Scene, region: Region) -> NDArray[np.int64]:
    """The colour (0 R, 1 G, 2 B; 0 for mono) of each photosite of ``region``."""
    rows = np.arange(region.top, region.bottom)[:, None] % 2
    cols = np.arange(region.left, region.right)[None, :] % 2
    if scene.camera.cfa is None:
        return np.zeros(region.shape, dtype=np.int64)
    pattern = np.array(CFA_PATTERNS[scene.camera.cfa], dtype=np.int64).reshape(2, 2)
    return pattern[rows, cols]


def _hash_normal(seed: int, index: NDArray[np.uint64]) -> NDArray[np.float64]:
    """A standard normal per index, from a splitmix64 hash (reproducible, any subset)."""
    with np.errstate(over="ignore"):
        z = index * np.uint64(2) + np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)

        def mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
            x = x + np.uint64(0x9E3779B97F4A7C15)
            x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            return x ^ (x >> np.uint64(31))

        a = mix(z)
        b = mix(z + np.uint64(1))
    u1 = ((a >> np.uint64(11)).astype(np.float64) + 0.5) / 2.0**53
    u2 = (b >> np.uint64(11)).astype(np.float64) / 2.0**53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def flat_field(scene: Scene, region: Region | None = None) -> NDArray[np.float64]:
    """Relative response of each photosite: vignetting times (1 + PRNU); whole sensor by default."""
    c, s = scene.camera, scene.sensor
    if region is None:
        region = Region(0, c.height, 0, c.width)
    v, u = np.mgrid[region.top : region.bottom, region.left : region.right].astype(np.float64)
    r2 = ((u - c.cx) ** 2 + (v - c.cy) ** 2) / c.focal_pixels**2
    vignette = (1.0 + r2) ** (-2.0 * s.vignetting)  # cos^4 of the field angle, to the power
    index = (v.astype(np.uint64) * np.uint64(c.width) + u.astype(np.uint64)).astype(np.uint64)
    prnu = s.prnu * _hash_normal(s.seed, index) if s.prnu > 0 else 0.0
    return vignette * (1.0 + prnu)


def dark_current(scene: Scene) -> NDArray[np.float64]:
    """Dark current of each photosite of the whole sensor, electrons per second.

    ``dark_current_e_s`` everywhere but at the scene's hot photosites (a seeded
    ``hot_pixels`` fraction of them, the same for every frame), which have
    ``hot_dark_e_s``.
    """
    c, s = scene.camera, scene.sensor
    rate = np.full((c.height, c.width), s.dark_current_e_s)
    if s.hot_pixels > 0.0:
        hot = np.random.default_rng([s.seed, 0x407]).random((c.height, c.width)) < s.hot_pixels
        rate[hot] = s.hot_dark_e_s
    return rate


def region_of_interest(
    scene: Scene, rotation: NDArray[np.float64], centre: NDArray[np.float64], margin: int = 2
) -> Region:
    """The sensor region that sees the sample (its edges projected, plus a margin)."""
    u0, u1, v0, v1 = optics.square_roi(
        intrinsics(scene), rotation, centre, scene.sample_size_m / 2.0, margin
    )
    return Region(v0, v1, u0, u1)


def render(
    scene: Scene,
    rotation: NDArray[np.float64],
    centre: NDArray[np.float64],
    light_pos: NDArray[np.float64],
    region: Region | None = None,
    light_level: float = 1.0,
) -> tuple[Region, NDArray[np.float64]]:
    """Photoelectrons per second of every photosite in the region of interest.

    Parameters
    ----------
    scene:
        What is photographed.
    rotation, centre:
        The camera's pose in the sample frame: columns of ``rotation`` are the
        camera's x, y, z axes; ``centre`` its optical centre, metres.
    light_pos:
        The light's position in the sample frame, metres.
    region:
        Where to render (default :func:`region_of_interest`).
    light_level:
        The light's output relative to the scene's intensity (0 = off).

    Returns
    -------
    (Region, ndarray)
        The region and its (h, w) electron rates, dark current not included.
    """
    if region is None:
        region = region_of_interest(scene, rotation, centre)
    h, w = region.shape
    if h <= 0 or w <= 0:
        return region, np.zeros((max(h, 0), max(w, 0)))
    s = scene.sensor
    intensity = np.asarray(scene.intensity, dtype=np.float64) * light_level
    resp = np.asarray(s.responsivity, dtype=np.float64)
    v, u = np.mgrid[region.top : region.bottom, region.left : region.right].astype(np.float64)
    points, valid = optics.plane_points(intrinsics(scene), rotation, centre, u, v)
    half = scene.sample_size_m / 2.0
    on_sample = valid & (np.abs(points[..., 0]) <= half) & (np.abs(points[..., 1]) <= half)
    channel = channel_map(scene, region)
    radiance = np.zeros((h, w))
    p = points[on_sample]
    to_light = light_pos - p
    d2 = np.einsum("ij,ij->i", to_light, to_light)
    wi = to_light / np.sqrt(d2)[:, None]
    to_camera = centre - p
    wo = to_camera / np.linalg.norm(to_camera, axis=-1)[:, None]
    cos_i = np.clip(wi[:, 2], 0.0, 1.0)
    ch = channel[on_sample]
    values = np.empty(len(p))
    for c in np.unique(ch):
        sel = ch == c
        params = {k: (val[c] if isinstance(val, tuple) else val) for k, val in scene.params.items()}
        f = scene.model.eval(wi[sel], wo[sel], params)[:, 0]
        values[sel] = f * intensity[c] * cos_i[sel] / d2[sel]
    radiance[on_sample] = values
    d_light = float(np.linalg.norm(light_pos))
    stray = s.stray_light * intensity[channel] / d_light**2
    rate = (radiance + stray) * resp[channel] * flat_field(scene, region)
    return region, rate


def render_texture(
    scene: Scene,
    rotation: NDArray[np.float64],
    centre: NDArray[np.float64],
    light_pos: NDArray[np.float64],
    texture: NDArray[np.float64],
    size_m: float,
    albedo: float = 0.9,
    light_level: float = 1.0,
    supersample: int = 3,
) -> tuple[Region, NDArray[np.float64]]:
    """Photoelectrons per second of a diffuse texture (a calibration board) on the sample plane.

    ``texture`` (rows, cols) in [0, 1], or (rows, cols, C) with one plane per
    channel (a colour chart), covers the square ``|x|, |y| <= size_m / 2``
    of the sample plane, row 0 at +y and column 0 at -x (so it reads unmirrored
    from above); its reflectance is Lambertian, ``albedo * texture / pi`` (each
    photosite reads its own channel's plane), sampled
    bilinearly at ``supersample`` x ``supersample`` points per photosite (a
    photosite integrates over its area: edges are anti-aliased as a lens and a
    sensor make them).  Off the texture the plane reflects nothing; stray light,
    vignetting and PRNU are as in :func:`render`.
    """
    s = scene.sensor
    half = size_m / 2.0
    u0, u1, v0, v1 = optics.square_roi(intrinsics(scene), rotation, centre, half, 2)
    region = Region(v0, v1, u0, u1)
    h, w = region.shape
    if h <= 0 or w <= 0:
        return region, np.zeros((max(h, 0), max(w, 0)))
    intensity = np.asarray(scene.intensity, dtype=np.float64) * light_level
    resp = np.asarray(s.responsivity, dtype=np.float64)
    channel = channel_map(scene, region)
    tex = np.asarray(texture, dtype=np.float64)
    rows, cols = tex.shape[:2]
    if tex.ndim == 3 and tex.shape[2] != scene.channels:
        raise ValueError(
            f"a texture with {tex.shape[2]} channel planes for a camera of {scene.channels}"
        )
    planes = channel if tex.ndim == 3 else ...  # a per-channel texture: each photosite its own
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    v, u = np.mgrid[region.top : region.bottom, region.left : region.right].astype(np.float64)
    total = np.zeros((h, w))
    for dv in offsets:
        for du in offsets:
            points, valid = optics.plane_points(intrinsics(scene), rotation, centre, u + du, v + dv)
            x, y = points[..., 0], points[..., 1]
            inside = valid & (np.abs(x) <= half) & (np.abs(y) <= half)
            fx = np.clip((x + half) / size_m * cols - 0.5, 0.0, cols - 1.0)
            fy = np.clip((half - y) / size_m * rows - 0.5, 0.0, rows - 1.0)
            j0 = np.minimum(np.floor(fx).astype(np.int64), cols - 2)
            i0 = np.minimum(np.floor(fy).astype(np.int64), rows - 2)
            ax, ay = fx - j0, fy - i0
            t = (
                tex[i0, j0, planes] * (1 - ax) * (1 - ay)
                + tex[i0, j0 + 1, planes] * ax * (1 - ay)
                + tex[i0 + 1, j0, planes] * (1 - ax) * ay
                + tex[i0 + 1, j0 + 1, planes] * ax * ay
            )
            to_light = light_pos - points
            d2 = np.einsum("...j,...j->...", to_light, to_light)
            cos_i = np.clip(to_light[..., 2] / np.sqrt(d2), 0.0, 1.0)
            value = albedo * t / np.pi * intensity[channel] * cos_i / d2
            total += np.where(inside, value, 0.0)
    radiance = total / supersample**2
    d_light = float(np.linalg.norm(light_pos))
    stray = s.stray_light * intensity[channel] / d_light**2
    return region, (radiance + stray) * resp[channel] * flat_field(scene, region)


def render_uniform(scene: Scene, radiance: tuple[float, ...]) -> tuple[Region, NDArray[np.float64]]:
    """Photoelectrons per second of a uniform source filling the field (a flat-field target).

    ``radiance`` per channel in W m^-2 sr^-1 (one value for all channels, or one
    per channel); the light and the arms play no part (a light box on the lens).
    """
    c, s = scene.camera, scene.sensor
    region = Region(0, c.height, 0, c.width)
    channel = channel_map(scene, region)
    lum = np.broadcast_to(np.asarray(radiance, dtype=np.float64), (scene.channels,))
    resp = np.asarray(s.responsivity, dtype=np.float64)
    return region, lum[channel] * resp[channel] * flat_field(scene, region)
