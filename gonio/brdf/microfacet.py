"""Microfacet models: Beckmann and GGX (Walter et al. 2007), and Cook-Torrance.

    f_r = D(h) G1(w_i) G1(w_o) F(w_i.h) / (4 cos theta_i cos theta_o)

with h = normalize(w_i + w_o) and alpha the roughness of Walter et al. 2007:

* GGX:      D = alpha^2 / (pi cos^4 theta_h (alpha^2 + tan^2 theta_h)^2),
            G1(v) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_v))   (exact Smith).
* Beckmann: D = exp(-tan^2 theta_h / alpha^2) / (pi alpha^2 cos^4 theta_h),
            G1 by option ``g1``: ``"walter"`` (the default), Walter's rational
            approximation (3.535 a + 2.181 a^2) / (1 + 2.276 a + 2.577 a^2) for
            a < 1.6, else 1; or ``"exact"``, the exact Smith term
            2 / (1 + erf(a) + exp(-a^2) / (a sqrt(pi))); a = 1 / (alpha tan theta_v).
* Cook-Torrance: Beckmann D with roughness ``m``, the original V-cavity
  G = min(1, 2 cos_h cos_o / (w_o.h), 2 cos_h cos_i / (w_o.h)), Schlick F.

Fresnel by option ``fresnel``: ``"schlick"`` (default; parameter f0 per channel),
``"conductor"`` (eta and k per channel, exact unpolarised) or ``"dielectric"``
(one eta, exact).

Decisions
---------
* Beckmann's default G1 is Walter's rational approximation because pbrt and
  Mitsuba both use it: gonio's Beckmann then agrees with them to single
  precision, where the exact term differs by up to 0.6 %. Both keep the albedo
  at or below 1 (tested).
* No tangent and no 1/cos is ever formed. GGX's D is written with the half
  vector's own components, alpha^2 / (pi (alpha^2 cos^2 theta_h + sin^2 theta_h)^2),
  bounded by 1/(pi alpha^2) and accurate at the peak for alpha down to 1e-4.
* The Smith terms are folded with the 1/cos of the denominator:
  G1(v)/cos_v = 2 / (cos_v + sqrt(cos_v^2 + alpha^2 sin_v^2)) for GGX, and
  2 / (cos_v (1 + erf a) + alpha sin_v exp(-a^2) / sqrt(pi)) for Beckmann, both
  finite at grazing (they tend to 2/alpha and 2 sqrt(pi)/alpha) and at the normal.
  The Beckmann argument a is capped at 30, beyond which erf(a) = 1 and
  exp(-a^2) = 0 in double precision.
* Beckmann's D divides by cos^4 theta_h; ``Pair.cos2_h`` is floored at 1e-100,
  where exp(-tan^2/alpha^2) is already 0, so the quotient never overflows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.special import erf

from gonio.brdf import fresnel as fr
from gonio.brdf.base import Lobe, Model, Pair, ParamSpec

__all__ = ["FRESNEL_OPTIONS", "GGX", "Beckmann", "CookTorrance"]

FRESNEL_OPTIONS = ("schlick", "conductor", "dielectric")
G1_OPTIONS = ("walter", "exact")

ALPHA = ParamSpec("alpha", 0.2, 1e-4, 1.0, scale="log", doc="roughness (Walter et al. 2007)")
F0 = ParamSpec("f0", 0.04, 0.0, 1.0, per_channel=True, doc="reflectance at normal incidence")
ETA_C = ParamSpec(
    "eta", 0.2, 0.01, 10.0, scale="log", per_channel=True, doc="real part of the metal's index"
)
K_C = ParamSpec("k", 3.0, 0.0, 20.0, per_channel=True, doc="imaginary part of the metal's index")
ETA_D = ParamSpec("eta", 1.5, 1.0, 4.0, scale="log", doc="dielectric's index over the outside's")
M = ParamSpec("m", 0.2, 1e-4, 1.0, scale="log", doc="RMS slope of the facets (Beckmann)")

_SQRT_PI = math.sqrt(math.pi)


def fresnel_params(fresnel: str) -> tuple[ParamSpec, ...]:
    return {"schlick": (F0,), "conductor": (ETA_C, K_C), "dielectric": (ETA_D,)}[fresnel]


def fresnel_term(fresnel: str, cos_d: np.ndarray, p: Mapping[str, Any]) -> np.ndarray:
    """F(w_i.h), channel-major (C, N), from (N,) cosines and (C,) parameters."""
    c = cos_d[None, :]
    if fresnel == "schlick":
        return fr.schlick(c, p["f0"][:, None])
    if fresnel == "conductor":
        return fr.conductor(c, p["eta"][:, None], p["k"][:, None])
    return fr.dielectric(c, p["eta"])


def ggx_d(pair: Pair, a2: float) -> np.ndarray:
    """GGX normal distribution D(h), 1/sr."""
    t = a2 * pair.cos2_h + pair.sin2_h
    return a2 / (math.pi * t * t)


def beckmann_d(pair: Pair, a2: float) -> np.ndarray:
    """Beckmann normal distribution D(h), 1/sr."""
    c2 = pair.cos2_h  # >= 1e-100, so c2^2 is still a normal double
    return np.exp(-pair.sin2_h / (a2 * c2)) / (math.pi * a2 * c2 * c2)


def ggx_g1_over_cos(c: np.ndarray, s2: np.ndarray, a2: float) -> np.ndarray:
    """G1(v) / cos theta_v for GGX, exact Smith."""
    return 2.0 / (c + np.sqrt(c * c + a2 * s2))


def beckmann_g1_over_cos(c: np.ndarray, s2: np.ndarray, alpha: float, exact: bool) -> np.ndarray:
    """G1(v) / cos theta_v for Beckmann, exact Smith or Walter's rational approximation."""
    den = np.maximum(alpha * np.sqrt(s2), c / 30.0)  # alpha tan(theta) * cos, a <= 30
    a = c / den
    if exact:
        return 2.0 / (c * (1.0 + erf(a)) + den * np.exp(-a * a) / _SQRT_PI)
    rational = (3.535 + 2.181 * a) / (den * (1.0 + (2.276 + 2.577 * a) * a))
    return np.where(a < 1.6, rational, 1.0 / c)


class _Microfacet(Model):
    distribution = ""

    def __init__(self, fresnel: str = "schlick", g1: str = "walter") -> None:
        options = {"fresnel": fresnel}
        if self.distribution == "beckmann":
            options["g1"] = g1
        super().__init__(**options)
        self.fresnel = fresnel
        self.exact_g1 = g1 == "exact"
        self.param_spec = (ALPHA, *fresnel_params(fresnel))

    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        return Lobe("mirror", min(1.0, 2.0 * p["alpha"]), half_vector=True)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        alpha = p["alpha"]
        a2 = alpha * alpha
        if self.distribution == "ggx":
            d = ggx_d(pair, a2)
            g = ggx_g1_over_cos(pair.ci, pair.sin2_i, a2)
            g *= ggx_g1_over_cos(pair.co, pair.sin2_o, a2)
        else:
            d = beckmann_d(pair, a2)
            g = beckmann_g1_over_cos(pair.ci, pair.sin2_i, alpha, self.exact_g1)
            g *= beckmann_g1_over_cos(pair.co, pair.sin2_o, alpha, self.exact_g1)
        d *= g
        d *= 0.25
        f = fresnel_term(self.fresnel, pair.cos_d, p)
        if f.shape[0] != c:  # a shared eta (dielectric) gives one row for every channel
            f = np.repeat(f, c, axis=0)
        f *= d
        return f


class GGX(_Microfacet):
    """Trowbridge-Reitz (GGX) microfacet BRDF with exact Smith shadowing."""

    name = "ggx"
    distribution = "ggx"


class Beckmann(_Microfacet):
    """Beckmann microfacet BRDF with Smith shadowing."""

    name = "beckmann"
    distribution = "beckmann"


class CookTorrance(Model):
    """Cook-Torrance 1982: Beckmann D (roughness m), V-cavity G, Schlick F."""

    name = "cook-torrance"
    param_spec = (M, F0)

    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        return Lobe("mirror", min(1.0, 2.0 * p["m"]), half_vector=True)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        m = p["m"]
        d = beckmann_d(pair, m * m)
        ci, co, ch, vh = pair.ci, pair.co, pair.cos_h, pair.cos_d
        # G / (cos_i cos_o) = min(1/(ci co), 2 ch/(vh ci), 2 ch/(vh co)), no 0/0.
        two_ch_vh = 2.0 * ch / vh
        g = np.minimum(1.0 / (ci * co), two_ch_vh / np.maximum(ci, co))
        d *= g
        d *= 0.25
        f = fr.schlick(vh[None, :], p["f0"][:, None])
        f *= d
        return f
