"""Directional albedo by a quadrature that resolves sharp lobes.

    a(w_o) = integral over the upper hemisphere of f_r(w_i, w_o) cos theta_i dw_i

Decisions
---------
* A uniform grid misses a lobe narrower than its spacing (a Phong n = 1e4 lobe is
  0.01 rad wide), and Monte Carlo converges too slowly to check energy
  conservation to 1e-4. Instead the integral is a tensor product of composite
  Gauss-Legendre rules in (theta_i, phi_i) whose intervals are graded
  geometrically (ratio 2) around the model's lobe centre (from ``Model.lobe``):
  the finest intervals are a quarter of the lobe width, the coarsest reach the
  domain's ends, so both the peak and the broad remainder are integrated with
  smooth, well-resolved pieces. The horizon theta = pi/2 is an interval end,
  never cut through. Half-vector lobes are graded in azimuth by their width
  across the plane of incidence, which shrinks with cos theta_o: at a grazing
  view a GGX lobe of alpha 1e-4 is 2e-6 rad wide there.
* A sum of models is integrated term by term, each around its own lobe (a
  mirror lobe and a retro lobe sit pi apart in azimuth).
* ``n_samples`` is the approximate number of model evaluations per view
  direction; the nodes per interval follow from it (at least 4, at most 48).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from gonio.brdf.base import Model, Pair, Params, Sum
from gonio.errors import ModelError
from gonio.geometry import cartesian_to_spherical, spherical_to_cartesian

__all__ = ["DEFAULT_SAMPLES", "albedo"]

DEFAULT_SAMPLES = 1 << 16


def albedo(model: Model, params: Params, wo: Any, n_samples: int = DEFAULT_SAMPLES) -> np.ndarray:
    """Directional albedo of ``model`` seen from ``wo``.

    Parameters
    ----------
    model:
        A model from :func:`gonio.brdf.get`.
    params:
        Its parameters, as for ``Model.eval``.
    wo:
        View direction (3,) in the sample frame, or (M, 3) for several.
    n_samples:
        Approximate number of BRDF evaluations per view direction.

    Returns
    -------
    ndarray
        (C,) albedo per channel (dimensionless), or (M, C) for M view directions;
        0 for a view at or below the horizon.
    """
    w = np.asarray(wo, dtype=np.float64)
    if w.ndim == 2 and w.shape[1] == 3:
        return np.stack([albedo(model, params, row, n_samples) for row in w])
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ModelError(f"wo must be a finite direction of shape (3,) or (M, 3), got {w!r}")
    length = math.sqrt(float(w @ w))
    if length == 0.0:
        raise ModelError("wo must not be the zero vector")
    w = w / length
    if int(n_samples) < 64:
        raise ModelError(f"n_samples must be at least 64, got {n_samples}")
    _, c = model.resolve(params)
    if isinstance(model, Sum):
        total = np.zeros(c)
        for term, local in model.split(params):
            total += _single(term, local, w, int(n_samples), c)
        return total
    return _single(model, params, w, int(n_samples), c)


def _single(model: Model, params: Params, wo: np.ndarray, n_samples: int, c: int) -> np.ndarray:
    if wo[2] <= 0.0:
        return np.zeros(c)
    p, _ = model.resolve(params, c)
    lobe = model.lobe(p)
    theta_o, phi_o = (float(a) for a in cartesian_to_spherical(wo))
    if lobe.centre == "normal":
        tc, pc = 0.0, 0.0
    elif lobe.centre == "mirror":
        tc, pc = theta_o, phi_o + math.pi
    else:
        tc, pc = theta_o, phi_o
    width = min(1.0, lobe.width)
    # theta_o is an interval end too: models switch branches there (Oren-Nayar).
    t_breaks = np.union1d(_graded(tc, width, 0.0, 0.5 * math.pi), [theta_o])
    across = width * max(wo[2], 1e-12) if lobe.half_vector else width
    p_width = min(1.0, across / max(math.sin(tc), across))
    p_breaks = _graded(pc, p_width, pc - math.pi, pc + math.pi)
    intervals = (len(t_breaks) - 1) * (len(p_breaks) - 1)
    m = int(np.clip(math.sqrt(n_samples / intervals), 4, 48))
    theta, wt = _composite(t_breaks, m)
    phi, wp = _composite(p_breaks, m)
    wi = spherical_to_cartesian(theta[:, None], phi[None, :]).reshape(-1, 3)
    f = model._masked(Pair(wi, wo[None, :]), p, c)
    weights = np.multiply.outer(wt * np.cos(theta) * np.sin(theta), wp).ravel()
    return f @ weights


def _graded(centre: float, width: float, lo: float, hi: float) -> np.ndarray:
    """Interval ends on [lo, hi], refined geometrically toward ``centre``."""
    span = hi - lo
    k = np.arange(-2, math.ceil(math.log2(span / width)) + 1)
    steps = width * np.exp2(k)
    points = np.concatenate(([lo, hi, centre], centre - steps, centre + steps))
    points = points[(points >= lo) & (points <= hi)]
    return np.unique(points)


@lru_cache(maxsize=64)
def _gauss_legendre(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(m)


def _composite(breaks: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of m-point Gauss-Legendre on every interval of ``breaks``."""
    x, w = _gauss_legendre(m)
    a, b = breaks[:-1, None], breaks[1:, None]
    half = 0.5 * (b - a)
    nodes = (a + b) * 0.5 + half * x[None, :]
    weights = half * w[None, :]
    return nodes.ravel(), weights.ravel()
