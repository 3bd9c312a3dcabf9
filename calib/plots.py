"""One PNG per calibration procedure: what a lab would rather look at than read.

:func:`radiometric_png`, :func:`geometric_png` and :func:`kinematic_png` each
take their procedure's result and write one figure of a few panels;
:mod:`calib.commands` writes them beside the calibration file
(``CALIB.toml.files/radiometric.png`` and so on), after the file.

Decisions
---------
* Drawn as :mod:`gonio.report` draws: a :class:`matplotlib.figure.Figure`
  on the Agg canvas, never through ``pyplot`` (no global state, no GUI
  backend), 100 dpi, constrained layout.  matplotlib is imported inside the
  functions: importing :mod:`calib` stays fast.
* Each function returns the figure it drew (its axes say which panels there
  are: the tests count on it).
* The flat field is shown block-averaged to at most :data:`FLAT_PIXELS`
  across (a real sensor's millions of superpixels would only add noise and
  bytes), its colour scale from the 0.5th to the 99.5th percentile.
* The geometric residuals are recomputed here, not kept by the calibration:
  each view's board pose by ``cv2.solvePnP`` (IPPE, then refined) with the
  calibrated intrinsics, which is the pose ``cv2.calibrateCamera`` converged
  to for those intrinsics; their RMS over all corners is printed beside the
  calibration's own, so a difference would show.
* Written with a palette of 256 colours (Pillow's median cut, no
  dithering): a figure of a noisy flat field and antialiased text was 280 kB
  as matplotlib writes it, 95 kB so, and looks the same.
* Colours on the chart panel are sRGB (D65, clipped to the gamut) of the
  chart's reference XYZ and of ``camera_to_xyz @ measured``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from calib.geometric import GeometricResult
    from calib.kinematic import KinematicResult
    from calib.radiometric import RadiometricResult

__all__ = ["FLAT_PIXELS", "geometric_png", "kinematic_png", "radiometric_png", "reprojection"]

_DPI = 100
#: The flat field is block-averaged to at most this many superpixels along its longer side.
FLAT_PIXELS = 160
_FAIL = "#c0392b"


def _figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path | str) -> Path:
    """``fig`` as a PNG of at most 256 colours (module docstring) at ``path``."""
    import io

    from PIL import Image, PngImagePlugin

    from gonio import __version__

    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=_DPI)
    buffer.seek(0)
    with Image.open(buffer) as image:
        palette = image.convert("RGB").quantize(
            256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"gonio {__version__}")
    palette.save(path, format="PNG", optimize=True, pnginfo=info)
    return path


def _verdict(passes: bool) -> str:
    return "PASSES" if passes else "DOES NOT PASS"


# --------------------------------------------------------------------------- radiometric


def radiometric_png(result: RadiometricResult, path: Path | str) -> Figure:
    """The radiometric calibration's figure (linearity, flat, dark, chart), written to ``path``.

    Panels: the linearity series (signal against exposure with the line
    through the origin) and its relative deviation in percent with the limit
    and the fit range; the flat field (green, or the mono channel) with a
    colour bar and the hot superpixels marked; the dark rate's histogram (log
    counts) with the hot threshold; for a colour camera, the chart's 24
    patches, each half reference and half measured, with its CIE 2000
    difference.  Returns the figure.
    """
    from calib import radiometric as rm

    lin = result.linearity is not None
    if result.colour is not None and lin:
        fig = _figure(14.0, 9.4)
        axes = fig.subplot_mosaic(
            [["lin", "dev", "flat"], ["dark", "chart", "chart"]], height_ratios=[1.0, 1.25]
        )
    elif result.colour is not None:
        fig = _figure(14.0, 8.0)
        axes = fig.subplot_mosaic([["flat", "chart"], ["dark", "chart"]], width_ratios=[1.0, 1.5])
    elif lin:
        fig = _figure(12.0, 8.4)
        axes = fig.subplot_mosaic([["lin", "dev"], ["flat", "dark"]])
    else:
        fig = _figure(12.0, 4.6)
        axes = fig.subplot_mosaic([["flat", "dark"]])
    e = ", ".join(f"{x:.5g}" for x in result.white.e_ref)
    fig.suptitle(
        f"Radiometric calibration: E_ref = {e} (camera units, d_ref {result.white.d_ref_m:g} m)"
        f": {_verdict(result.passes)}",
        fontsize=13,
    )
    if result.linearity is not None:
        _linearity(
            axes["lin"], axes["dev"], result.linearity, rm.LINEARITY_LIMIT, rm.LINEARITY_FIT_RANGE
        )
    _flat(fig, axes["flat"], result)
    _dark(axes["dark"], result, rm.HOT_SIGMA)
    if result.colour is not None:
        _chart(axes["chart"], result.colour, rm.COLOUR_DELTA_E_LIMIT)
    _save(fig, path)
    return fig


def _linearity(ax: Axes, dev: Axes, lin: Any, limit: float, fit_range: float) -> None:
    t = np.asarray(lin.exposures_s, dtype=np.float64)
    y = np.asarray(lin.signal, dtype=np.float64)
    fitted = np.asarray(lin.fitted, dtype=bool) if lin.fitted else y < fit_range
    d = np.asarray(lin.deviation, dtype=np.float64) if lin.deviation else y / (lin.slope * t) - 1
    scale, unit = (1e3, "ms") if t.max() < 1.0 else (1.0, "s")
    line_t = np.linspace(0.0, 1.05 * t.max(), 50)
    ax.plot(line_t * scale, lin.slope * line_t, "-", color="0.3", lw=1, label="fitted line")
    ax.plot(t[fitted] * scale, y[fitted], "o", color="C0", label="frames fitted")
    if (~fitted).any():
        ax.plot(
            t[~fitted] * scale, y[~fitted], "o", mfc="none", color="C0", label="frames not fitted"
        )
    ax.axhline(fit_range, ls="--", color="0.5", lw=1)
    ax.text(
        0.02, fit_range, f" fit range: below {fit_range:g} of full scale", va="bottom",
        color="0.35", fontsize=9, transform=ax.get_yaxis_transform(),
    )  # fmt: skip
    ax.set_xlim(0.0, line_t[-1] * scale)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel(f"exposure ({unit})")
    ax.set_ylabel("mean signal (fraction of full scale)")
    ax.set_title(f"Linearity: white target, brightest channel\nslope {lin.slope:.4g} per s")
    ax.legend(fontsize=9, loc="lower right")
    ax.grid(alpha=0.3)

    dev.axvspan(0.0, fit_range, color="0.92", lw=0, label="fit range")
    for sign in (1.0, -1.0):
        dev.axhline(
            100.0 * sign * limit, ls="--", color=_FAIL, lw=1,
            label=f"limit \u00b1{100 * limit:g} %" if sign > 0 else None,
        )  # fmt: skip
    dev.axhline(0.0, color="0.3", lw=0.8)
    dev.plot(y[fitted], 100.0 * d[fitted], "o", color="C0")
    if (~fitted).any():
        dev.plot(y[~fitted], 100.0 * d[~fitted], "o", mfc="none", color="C0")
    reach = max(2.0 * limit, 1.2 * float(np.nanmax(np.abs(d)))) * 100.0
    dev.set_ylim(-reach, reach)
    dev.set_xlim(0.0, 1.0)
    dev.set_xlabel("mean signal (fraction of full scale)")
    dev.set_ylabel("deviation from the line (%)")
    dev.set_title(
        f"Deviation from linear: largest {100 * lin.max_deviation:.3g} % in the fit range\n"
        f"within the limit up to {lin.linear_up_to:.2f} of full scale"
    )
    dev.legend(fontsize=9, loc="lower left")
    dev.grid(alpha=0.3)


def _block_mean(image: np.ndarray, most: int) -> tuple[np.ndarray, int]:
    k = max(1, math.ceil(max(image.shape) / most))
    h, w = (image.shape[0] // k) * k, (image.shape[1] // k) * k
    if k == 1:
        return image, 1
    return image[:h, :w].reshape(h // k, k, w // k, k).mean(axis=(1, 3)), k


def _flat(fig: Figure, ax: Axes, result: RadiometricResult) -> None:
    flat = np.asarray(result.flat.flat, dtype=np.float64)
    channel = 1 if flat.shape[-1] == 3 else 0
    name, unit = ("green", "superpixel") if flat.shape[-1] == 3 else ("mono", "pixel")
    h, w = flat.shape[:2]
    shown, k = _block_mean(flat[..., channel], FLAT_PIXELS)
    finite = shown[np.isfinite(shown)]
    lo, hi = (float(v) for v in np.percentile(finite, (0.5, 99.5))) if finite.size else (0.0, 1.0)
    if not hi > lo:
        lo, hi = lo - 0.01, hi + 0.01
    image = ax.imshow(
        shown, cmap="viridis", vmin=lo, vmax=hi, extent=(0, w, h, 0), interpolation="nearest"
    )
    bar = fig.colorbar(image, ax=ax, shrink=0.85)
    bar.set_label("relative response (unit mean)")
    hot = np.argwhere(result.dark.hot)
    if len(hot):
        ax.plot(
            hot[:, 1] + 0.5, hot[:, 0] + 0.5, "x", color=_FAIL, ms=4, mew=1,
            label=f"hot superpixels ({len(hot)})",
        )  # fmt: skip
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel(f"{unit} column")
    ax.set_ylabel(f"{unit} row")
    means = f"{k} x {k} {unit} means, " if k > 1 else ""
    ax.set_title(f"Flat field ({name}): rms {result.flat.rms:.3%}\n({means}dark subtracted)")


def _dark(ax: Axes, result: RadiometricResult, sigmas: float) -> None:
    rate = np.asarray(result.dark.rate, dtype=np.float64)
    rate = rate.reshape(rate.shape[0], rate.shape[1], -1)
    channels = rate.shape[-1]
    names, colours = (("r", "g", "b"), ("C3", "C2", "C0")) if channels == 3 else (("",), ("C0",))
    threshold = np.asarray(result.dark.threshold, dtype=np.float64)
    values = rate[np.isfinite(rate)]
    if values.size == 0:
        raise ValueError("the dark rate has no finite value to draw")
    # a power of ten for the axis, in the label (an offset text would sit on it)
    top = max(float(np.abs(values).max()), *np.abs(threshold), 1e-300)
    power = math.floor(math.log10(top))
    unit = 10.0**power
    edges = _lattice_bins(
        [rate[..., c][np.isfinite(rate[..., c])] / unit for c in range(channels)], 100
    )
    for c in range(channels):
        v = rate[..., c]
        counts, _ = np.histogram(v[np.isfinite(v)] / unit, bins=edges)
        label = f"channel {names[c]}" if names[c] else "superpixels"
        ax.stairs(
            np.where(counts > 0, counts, np.nan), edges, color=colours[c], label=label, lw=1.2
        )
    for c, value in enumerate(threshold):
        ax.axvline(
            value / unit, ls="--", lw=1.2, color=colours[c % len(colours)],
            label=f"hot threshold ({sigmas:g} robust \u03c3), per channel" if c == 0 else None,
        )  # fmt: skip
    ax.set_yscale("log")
    ax.set_ylim(0.5, ax.get_ylim()[1] * 30.0)  # room for the legend above the counts
    scale = f"10$^{{{power}}}$ " if power else ""
    ax.set_xlabel(f"dark rate ({scale}of full scale per s, at the reference ISO)")
    ax.set_ylabel("superpixels")
    settings = ", ".join(f"{t:g} s ISO {iso}" for t, iso, _ in result.dark.settings)
    ax.set_title(
        f"Dark rate ({settings})\n{int(result.dark.hot.sum())} hot superpixels over the threshold"
    )
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)


def _quantum(values: np.ndarray) -> float:
    """The smallest step between ``values`` (0 when there is no step)."""
    u = np.unique(values)
    if u.size < 2:
        return 0.0
    steps = np.diff(u)
    return float(steps[steps > 1e-9 * (u[-1] - u[0])].min())


def _lattice_bins(channels: list[np.ndarray], most: int) -> np.ndarray:
    """About ``most`` bin edges over all ``channels``, each bin a whole number of their quanta.

    Dark rates are means of integer counts (a green superpixel averages two
    photosites: half the step of red's and blue's): bins that are not whole
    numbers of the coarsest step would comb the histogram.  The edges sit a
    quarter of the finest step off every lattice point.
    """
    every = np.concatenate(channels)
    lo, hi = float(every.min()), float(every.max())
    if not hi > lo:
        return np.array([lo - 0.5, hi + 0.5])
    quanta = [(_quantum(c), c) for c in channels]
    positive = [(q, c) for q, c in quanta if q > 0.0]
    if not positive:
        return np.linspace(lo, hi, most + 1)
    coarse, anchor_channel = max(positive, key=lambda qc: qc[0])
    fine = min(q for q, _ in positive)
    width = max(1, math.ceil((hi - lo) / most / coarse)) * coarse
    start = float(anchor_channel.min()) - 0.5 * coarse + 0.25 * fine
    start -= math.ceil((start - lo) / width) * width if start > lo else 0.0
    n = math.ceil((hi - start) / width) + 1
    return start + width * np.arange(n + 1)


def _srgb(xyz: np.ndarray) -> np.ndarray:
    from gonio.radiometry import colour_science

    colour = colour_science()
    return np.clip(np.asarray(colour.XYZ_to_sRGB(xyz), dtype=np.float64), 0.0, 1.0)


def _chart(ax: Axes, c: Any, limit: float) -> None:
    from matplotlib.patches import Rectangle

    from calib.radiometric import ChartLayout

    rows, columns = ChartLayout.ROWS, ChartLayout.COLUMNS
    reference = _srgb(np.asarray(c.reference_xyz))
    measured = _srgb(np.asarray(c.measured) @ np.asarray(c.camera_to_xyz).T)
    ax.set_facecolor("0.12")
    side, gap = 0.9, 0.05
    for k in range(len(c.names)):
        r, col = divmod(k, columns)
        x0, y0 = col + gap, r + gap
        ax.add_patch(Rectangle((x0, y0), side / 2, side, color=reference[k], lw=0))
        ax.add_patch(Rectangle((x0 + side / 2, y0), side / 2, side, color=measured[k], lw=0))
        light = float(c.reference_xyz[k][1]) > 0.2
        ink = "black" if light else "white"
        ax.text(
            col + 0.5, r + 0.5, f"{c.delta_e[k]:.2f}", ha="center", va="center", fontsize=12,
            color=ink, fontweight="bold" if c.delta_e[k] > limit else "normal",
        )  # fmt: skip
        name = c.names[k].split(" (")[0]  # "white 9.5 (.05 D)": the density is too long
        ax.text(col + 0.5, r + 0.82, name, ha="center", va="center", fontsize=8, color=ink)
    ax.set_xlim(0, columns)
    ax.set_ylim(rows, 0)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(
        "Colour chart (sRGB): each patch's reference (left half) and measured (right half)\n"
        "measured: camera_to_xyz @ the white-balanced camera RGB\n"
        f"CIE 2000 difference on each: mean {c.delta_e_mean:.2f}, max {c.delta_e_max:.2f} "
        f"(limit: mean {limit:g})"
    )


# --------------------------------------------------------------------------- geometric


def reprojection(result: GeometricResult) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per view: the detected corners (n, 2) and their residuals (n, 2), detected - reprojected.

    Photosites.  Each view's board pose is ``cv2.solvePnP``'s (IPPE, then
    refined) with the calibrated intrinsics (module docstring).
    """
    import cv2

    k = result.intrinsics
    matrix, dist = k.matrix, np.asarray(k.distortion, dtype=np.float64)
    board = result.board.cv()
    out = []
    for view in result.views:
        obj, img = board.matchImagePoints(
            view.corners.reshape(-1, 1, 2).astype(np.float32),
            view.ids.reshape(-1, 1).astype(np.int32),
        )
        obj, img = obj.astype(np.float64).reshape(-1, 3), img.astype(np.float64).reshape(-1, 2)
        ok, rvec, tvec = cv2.solvePnP(obj, img, matrix, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise ValueError(f"no board pose for the view {view.file.name}")
        _, rvec, tvec = cv2.solvePnP(obj, img, matrix, dist, rvec, tvec, True)
        projected, _ = cv2.projectPoints(obj, rvec, tvec, matrix, dist)
        out.append((img, img - projected.reshape(-1, 2)))
    return out


def _nice(x: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest below ``x`` (> 0)."""
    p = 10.0 ** math.floor(math.log10(x))
    return max(m * p for m in (1.0, 2.0, 5.0) if m * p <= x)


def geometric_png(result: GeometricResult, path: Path | str) -> Figure:
    """The geometric calibration's figure, written to ``path``; returns it.

    Left: every view's detected corners on the sensor (its outline drawn),
    coloured by view, with the reprojection residuals as arrows magnified by
    the factor printed.  Right: each view's reprojection RMS against
    :data:`calib.geometric.RMS_LIMIT`, in the same colours.
    """
    from matplotlib.patches import Rectangle

    from calib.geometric import RMS_LIMIT

    k = result.intrinsics
    views = reprojection(result)
    flat = len(result.view_poses)
    labels = [f"F{i + 1}" if i < flat else f"W{i - flat + 1}" for i in range(len(views))]
    colours = [_view_colour(i, len(views)) for i in range(len(views))]
    rms = [float(np.sqrt(np.mean(np.sum(r**2, axis=-1)))) for _, r in views]
    every = np.concatenate([r for _, r in views]) if views else np.zeros((0, 2))
    overall = float(np.sqrt(np.mean(np.sum(every**2, axis=-1)))) if len(every) else math.nan

    fig = _figure(14.0, 6.2)
    ax, bars = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.45, 1.0]})
    fig.suptitle(
        f"Geometric calibration: fx {k.fx:.1f}, fy {k.fy:.1f}, cx {k.cx:.1f}, cy {k.cy:.1f} "
        f"photosites; reprojection RMS {result.reprojection_rms_px:.3f} px: "
        f"{_verdict(result.passes)}",
        fontsize=13,
    )
    ax.add_patch(Rectangle((-0.5, -0.5), k.width, k.height, fill=False, color="0.2", lw=1.5))
    lengths = np.hypot(every[:, 0], every[:, 1]) if len(every) else np.zeros(0)
    typical = float(np.percentile(lengths, 95)) if len(lengths) else 0.0
    gain = _nice(0.04 * k.width / typical) if typical > 0 else 1.0
    for (corners, residual), colour in zip(views, colours, strict=True):
        ax.plot(corners[:, 0], corners[:, 1], ".", color=colour, ms=3)
        ax.quiver(
            corners[:, 0], corners[:, 1], residual[:, 0], residual[:, 1], color=colour,
            angles="xy", scale_units="xy", scale=1.0 / gain, width=0.0025,
        )  # fmt: skip
    if typical > 0:
        key = _nice(typical)
        x0, y0 = 0.03 * k.width, 0.97 * k.height
        ax.annotate(
            "", (x0 + key * gain, y0), (x0, y0),
            arrowprops={"arrowstyle": "->", "color": "0.1", "lw": 1.2},
        )  # fmt: skip
        ax.text(x0, y0 - 0.015 * k.height, f"{key:g} px", fontsize=9, va="bottom")
    pad = 0.03 * max(k.width, k.height)
    ax.set_xlim(-0.5 - pad, k.width - 0.5 + pad)
    ax.set_ylim(k.height - 0.5 + pad, -0.5 - pad)
    ax.set_aspect("equal")
    ax.set_xlabel("u (photosites)")
    ax.set_ylabel("v (photosites)")
    ax.set_title(
        f"Detected corners of {len(views)} views on the {k.width} x {k.height} sensor\n"
        f"residuals (detected - reprojected) drawn \u00d7{gain:g}"
    )

    x = np.arange(len(views))
    bars.bar(x, rms, color=colours)
    bars.axhline(RMS_LIMIT, ls="--", color=_FAIL, lw=1.2, label=f"limit {RMS_LIMIT:g} px")
    bars.axhline(
        result.reprojection_rms_px, ls=":", color="0.2", lw=1.2,
        label=f"calibration RMS {result.reprojection_rms_px:.3f} px "
        f"(recomputed {overall:.3f})",
    )  # fmt: skip
    bars.set_xticks(x, labels)
    bars.set_ylim(0.0, 1.15 * max([RMS_LIMIT, *rms]))
    bars.set_xlabel("view (F: flat on the holder, W: on the wedge)")
    bars.set_ylabel("reprojection RMS (photosites)")
    bars.set_title(f"Reprojection RMS per view ({len(every)} corners)")
    bars.legend(fontsize=9, loc="upper left")
    bars.grid(axis="y", alpha=0.3)
    _save(fig, path)
    return fig


def _view_colour(i: int, n: int) -> Any:
    from matplotlib import colormaps

    return colormaps["tab20" if n > 10 else "tab10"](i % (20 if n > 10 else 10))


# --------------------------------------------------------------------------- kinematic


def kinematic_png(result: KinematicResult, path: Path | str) -> Figure:
    """The kinematic calibration's figure, written to ``path``; returns it.

    Each view's rotation residual (degrees) against
    :data:`calib.kinematic.RESIDUAL_LIMIT_DEG` (the limit is on their RMS,
    drawn too) and its optical-centre residual (mm), after the fit; the views
    are labelled by the joints the servos reported.
    """
    from calib.kinematic import FOUND, RESIDUAL_LIMIT_DEG

    residuals = np.asarray(result.view_residuals, dtype=np.float64).reshape(-1, 2)
    labels = [_joints_label(j) for j in result.view_joints]
    if len(labels) != len(residuals):
        labels = [str(i + 1) for i in range(len(residuals))]
    fig = _figure(13.0, 5.6)
    rot, pos = fig.subplots(1, 2)
    found = ", ".join(
        f"{name} {result.offsets_deg[name]:+.3f}\u00b0"
        for name in FOUND
        if result.offsets_deg.get(name) is not None
    )
    fig.suptitle(
        f"Kinematic calibration: zero offsets {found}: {_verdict(result.passes)}", fontsize=13
    )
    x = np.arange(len(residuals))
    rot.bar(x, residuals[:, 0], color="C0")
    rot.axhline(
        RESIDUAL_LIMIT_DEG, ls="--", color=_FAIL, lw=1.2,
        label=f"limit on the RMS {RESIDUAL_LIMIT_DEG:g}\u00b0",
    )  # fmt: skip
    rot.axhline(
        result.residual_rms_deg, ls=":", color="0.2", lw=1.2,
        label=f"RMS {result.residual_rms_deg:.4f}\u00b0",
    )  # fmt: skip
    top = max([RESIDUAL_LIMIT_DEG, *residuals[:, 0]]) if len(residuals) else RESIDUAL_LIMIT_DEG
    rot.set_ylim(0.0, 1.15 * top)
    rot.set_ylabel("rotation residual (degrees)")
    rot.set_title(f"Camera rotation: observed vs kinematics, {len(residuals)} views")
    pos.bar(x, residuals[:, 1], color="C1")
    pos.axhline(
        result.residual_rms_mm, ls=":", color="0.2", lw=1.2,
        label=f"RMS {result.residual_rms_mm:.3f} mm",
    )  # fmt: skip
    pos.set_ylabel("optical-centre residual (mm)")
    pos.set_title("Camera position: observed vs kinematics")
    for ax in (rot, pos):
        ax.set_xticks(x, labels, fontsize=9)
        ax.set_xlabel("view: camera pitch / camera yaw / sample yaw (degrees)")
        ax.legend(fontsize=9, loc="upper left")
        ax.grid(axis="y", alpha=0.3)
    if len(residuals):
        pos.set_ylim(0.0, 1.25 * max(float(residuals[:, 1].max()), result.residual_rms_mm, 1e-6))
    _save(fig, path)
    return fig


def _joints_label(joints: dict[str, float]) -> str:
    names = ("camera_pitch", "camera_yaw", "sample_yaw")
    return "\n".join(f"{math.degrees(joints.get(n, math.nan)):.0f}" for n in names)
