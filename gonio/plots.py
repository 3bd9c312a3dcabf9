"""Pictures people would rather look at than read: BRDF lobes as PNG files.

Decisions
---------
* Drawn with OpenCV (already a dependency for calibration) rather than adding
  matplotlib: a lobe plot is polylines and labels.
* A lobe is shown in the plane of incidence as reflected radiance per unit
  irradiance, f_r cos theta_o, against the signed view angle (negative on the
  light's side), on a polar plot whose radius is normalised per panel (the
  peak value is printed), so a near-mirror and a matte sample are both legible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gonio.brdf import Model
from gonio.errors import DataError
from gonio.geometry import spherical_to_cartesian

__all__ = ["LobeCurve", "plane_of_incidence", "write_lobes_png"]


@dataclass(frozen=True)
class LobeCurve:
    """One material's lobe in the plane of incidence.

    Attributes
    ----------
    title:
        Label of the panel.
    theta_i:
        Incidence angle, rad (the light is on the negative side).
    theta_o:
        (M,) signed view angles in (-pi/2, pi/2), rad; positive is the mirror side.
    radiance:
        (M,) f_r cos theta_o, averaged over channels, 1/sr.
    """

    title: str
    theta_i: float
    theta_o: np.ndarray
    radiance: np.ndarray


def plane_of_incidence(
    model: Model, params: Any, theta_i: float, title: str = "", n: int = 721
) -> LobeCurve:
    """f_r cos theta_o over the plane of incidence, light at ``theta_i`` (rad)."""
    theta_o = np.linspace(-0.5 * math.pi, 0.5 * math.pi, n)[1:-1]
    wi = spherical_to_cartesian(theta_i, math.pi)  # the light on the -x side
    wo = spherical_to_cartesian(np.abs(theta_o), np.where(theta_o < 0, math.pi, 0.0))
    f = model.eval(wi, wo, params).mean(axis=1)
    return LobeCurve(title, theta_i, theta_o, f * np.cos(theta_o))


def write_lobes_png(lobes: Sequence[LobeCurve], path: str | Path, columns: int = 4) -> Path:
    """Draw one polar panel per lobe into a PNG at ``path``; returns the path."""
    import cv2  # imported here: only the plotting commands pay for it

    panel_w, panel_h = 320, 210
    rows = math.ceil(len(lobes) / columns)
    image = np.full((rows * panel_h, columns * panel_w, 3), 255, np.uint8)
    for k, lobe in enumerate(lobes):
        x0, y0 = (k % columns) * panel_w, (k // columns) * panel_h
        cx, cy, radius = x0 + panel_w // 2, y0 + panel_h - 25, 140
        grey, blue, orange = (200, 200, 200), (180, 90, 20), (20, 120, 240)
        cv2.line(image, (cx - radius - 5, cy), (cx + radius + 5, cy), (0, 0, 0), 2)
        cv2.ellipse(image, (cx, cy), (radius, radius), 0, 180, 360, grey, 1, cv2.LINE_AA)
        peak = float(np.max(lobe.radiance)) if lobe.radiance.size else 0.0
        r = lobe.radiance / peak if peak > 0 else np.zeros_like(lobe.radiance)
        px = cx + radius * r * np.sin(lobe.theta_o)
        py = cy - radius * r * np.cos(lobe.theta_o)
        points = np.stack([px, py], axis=1).round().astype(np.int32)
        cv2.polylines(image, [points], False, blue, 2, cv2.LINE_AA)
        lx = cx - int(radius * math.sin(lobe.theta_i))
        ly = cy - int(radius * math.cos(lobe.theta_i))
        cv2.arrowedLine(image, (lx, ly), (cx, cy), orange, 2, cv2.LINE_AA, tipLength=0.06)
        font = cv2.FONT_HERSHEY_SIMPLEX
        cv2.putText(image, lobe.title, (x0 + 8, y0 + 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        label = f"peak {peak:.3g} /sr"
        cv2.putText(image, label, (x0 + 8, y0 + 40), font, 0.42, (90, 90, 90), 1, cv2.LINE_AA)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    if not cv2.imwrite(str(tmp), image):
        raise DataError(f"{path}: cannot write the plot (is the folder there and writable?)")
    tmp.replace(path)
    return path
