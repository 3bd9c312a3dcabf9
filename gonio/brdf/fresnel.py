"""Fresnel reflectance: Schlick's approximation, exact dielectric, exact conductor.

Each function is elementwise and broadcasts like a numpy ufunc: ``cos`` is the
cosine of the angle between the incident direction and the surface (or
microfacet) normal, the index arguments broadcast against it, and the result is
the unpolarised reflectance F in [0, 1]. The models call them with ``cos`` of
shape (1, N) and per-channel parameters of shape (C, 1).

Decisions
---------
* ``eta`` is the index of the far side over the near side (PHYSICS.md section 2).
* Dielectric: Walter et al. 2007, eq. 22, rewritten with g - c = (eta^2 - 1)/(g + c)
  so that F -> 0 smoothly as eta -> 1 instead of cancelling; F = 1 at and beyond
  the critical angle (eta < 1), continuous there.
* Conductor: the exact unpolarised formula for a complex index eta + i k with the
  outside medium of index 1 (as in pbrt-v3 and Mitsuba); at k = 0 it equals the
  dielectric formula. A square root of a quantity that is non-negative in exact
  arithmetic is clamped at 0 against rounding.
* ``cos`` outside [0, 1] is clamped: a microfacet model only asks for w.h in (0, 1].
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["conductor", "dielectric", "schlick", "schlick_f0"]


def _cos(cos: Any) -> np.ndarray:
    return np.clip(np.asarray(cos, dtype=np.float64), 0.0, 1.0)


def schlick_f0(eta: Any) -> np.ndarray:
    """Normal-incidence reflectance ((eta - 1) / (eta + 1))^2 of a dielectric."""
    eta = np.asarray(eta, dtype=np.float64)
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def schlick(cos: Any, f0: Any) -> np.ndarray:
    """Schlick's approximation F0 + (1 - F0) (1 - cos)^5."""
    m = 1.0 - _cos(cos)
    m2 = m * m
    m5 = m2 * m2 * m
    f0 = np.asarray(f0, dtype=np.float64)
    return f0 + (1.0 - f0) * m5


def dielectric(cos: Any, eta: Any) -> np.ndarray:
    """Exact unpolarised Fresnel reflectance of a dielectric interface.

    Parameters
    ----------
    cos:
        Cosine of the incidence angle.
    eta:
        Far-side over near-side index (> 0); eta < 1 allows total internal
        reflection, F = 1 at and past the critical angle asin(eta).
    """
    c = _cos(cos)
    eta = np.asarray(eta, dtype=np.float64)
    e2m1 = (eta - 1.0) * (eta + 1.0)  # eta^2 - 1 without cancellation near eta = 1
    g2 = e2m1 + c * c
    # At and past the critical angle (only possible for eta < 1) everything reflects.
    tir = (g2 <= 0.0) & (eta < 1.0)
    g = np.sqrt(np.maximum(g2, 0.0))
    # g + c = 0 only at cos = 0 with eta = 1 (no interface): then g - c = 0 and F = 0.
    gpc = np.where(tir, 1.0, np.maximum(g + c, 1e-300))
    gmc = e2m1 / gpc  # = g - c, stable as eta -> 1
    a = c * gpc - 1.0
    b = c * gmc + 1.0
    r = gmc / gpc
    q = a / b
    f = 0.5 * r * r * (1.0 + q * q)
    return np.where(tir, 1.0, np.minimum(f, 1.0))


def conductor(cos: Any, eta: Any, k: Any) -> np.ndarray:
    """Exact unpolarised Fresnel reflectance of a conductor with index eta + i k.

    The near side has index 1 (air).
    """
    c = _cos(cos)
    eta = np.asarray(eta, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    c2 = c * c
    s2 = 1.0 - c2
    eta2, k2 = eta * eta, k * k
    t0 = eta2 - k2 - s2
    a2b2 = np.sqrt(t0 * t0 + 4.0 * eta2 * k2)
    a = np.sqrt(np.maximum(0.5 * (a2b2 + t0), 0.0))
    t1 = a2b2 + c2
    t2 = 2.0 * c * a
    # t1 + t2 = 0 only at cos = 0 with eta = 1, k = 0 (no interface at all): F = 0.
    rs = (t1 - t2) / np.maximum(t1 + t2, 1e-300)
    t3 = c2 * a2b2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return np.clip(0.5 * (rp + rs), 0.0, 1.0)
