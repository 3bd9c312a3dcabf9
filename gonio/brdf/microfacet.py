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
* Gradients (``_value_grad``) go through logarithmic derivatives with respect to
  log alpha, each bounded where D itself spans 40 orders of magnitude:
  GGX d log D = 2 (sin^2 - a^2 cos^2) / (a^2 cos^2 + sin^2) (theta_h, in [-2, 2]),
  GGX d log(G1/cos) = -a^2 sin^2 / (r (cos + r)), r = sqrt(cos^2 + a^2 sin^2);
  Beckmann d log D = 2 tan^2 theta_h / a^2 - 2; Walter's rational G1
  d log G1 = -1 - 2.181 b / (3.535 + 2.181 b) + (2.276 b + 5.154 b^2) / (1 + 2.276 b
  + 2.577 b^2) for b < 1.6, else 0 (b the G1 argument); the exact Smith G1
  d log G1 = -alpha tan exp(-b^2) / (sqrt(pi) Q), Q its denominator (two terms
  of dQ cancel exactly). Then d f / d alpha = f d log f / d log alpha / alpha.
  Schlick's d f / d f0 = D G (1 - (1 - cos theta_d)^5) / (4 cos_i cos_o). The
  exact conductor and dielectric Fresnel parameters are differentiated by a
  central difference of the Fresnel term alone (elementwise and cheap; see
  ``_fresnel_grads``), the rest of the model analytically.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.special import erf

from gonio.brdf import fresnel as fr
from gonio.brdf.base import Grads, Lobe, Model, Pair, ParamSpec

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


def ggx_parts(pair: Pair, a2: float) -> tuple[np.ndarray, np.ndarray]:
    """(D G1 G1 / (4 cos_i cos_o), its derivative in log alpha / lobe) for GGX."""
    t = a2 * pair.cos2_h + pair.sin2_h
    lobe = a2 / (math.pi * t * t)
    dlog = pair.sin2_h - a2 * pair.cos2_h
    dlog *= 2.0
    dlog /= t
    for cos, cos2, sin2 in ((pair.ci, pair.ci2, pair.sin2_i), (pair.co, pair.co2, pair.sin2_o)):
        a2s2 = a2 * sin2
        r = np.sqrt(cos2 + a2s2)
        cr = cos + r
        lobe *= 2.0 / cr
        dlog -= a2s2 / (r * cr)
    lobe *= 0.25
    return lobe, dlog


def _beckmann_g1_dlog(
    c: np.ndarray, s2: np.ndarray, alpha: float, exact: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(G1 / cos, d log(G1/cos) / d log alpha) for Beckmann."""
    den = np.maximum(alpha * np.sqrt(s2), c / 30.0)
    b = c / den
    if exact:
        e = den * np.exp(-b * b) / _SQRT_PI
        q = c * (1.0 + erf(b)) + e
        return 2.0 / q, -e / q
    g = 1.0 / c
    dlog = np.zeros_like(c)
    small = b < 1.6  # Walter's rational form holds here; G1 = 1 (g = 1/cos) beyond
    if small.any():
        bs, ds = b[small], den[small]
        bb = bs * bs
        poly = 1.0 + 2.276 * bs + 2.577 * bb
        num = 3.535 + 2.181 * bs
        g[small] = num / (ds * poly)
        dlog[small] = (2.276 * bs + 5.154 * bb) / poly - 2.181 * bs / num - 1.0
    return g, dlog


def beckmann_parts(pair: Pair, alpha: float, exact: bool) -> tuple[np.ndarray, np.ndarray]:
    """(D G1 G1 / (4 cos_i cos_o), its derivative in log alpha / lobe) for Beckmann."""
    a2 = alpha * alpha
    c2 = pair.cos2_h
    q = pair.sin2_h / (a2 * c2)
    # exp(-q) is 0 below 1e-307 (q > 708); masking it skips numpy's slow underflow path.
    lobe = np.zeros_like(q)
    np.exp(-q, out=lobe, where=q < 708.0)
    lobe /= (math.pi * a2) * (c2 * c2)
    dlog = 2.0 * q - 2.0
    for cos, sin2 in ((pair.ci, pair.sin2_i), (pair.co, pair.sin2_o)):
        g, dg = _beckmann_g1_dlog(cos, sin2, alpha, exact)
        lobe *= g
        dlog += dg
    lobe *= 0.25
    return lobe, dlog


def _fresnel_grads(fresnel: str, cos_d: np.ndarray, p: Mapping[str, Any]) -> Grads:
    """d F / d (eta, k) of the exact Fresnel terms, by central differences of F alone.

    The step is h = 1e-6 max(|x|, 1e-3), clipped into the parameter's bounds;
    F is smooth in its parameters away from the dielectric's critical angle
    (eta < 1 only), where the result is the mean of the one-sided slopes.
    """
    specs = {s.name: s for s in fresnel_params(fresnel)}
    grads: Grads = {}
    for name, spec in specs.items():
        x = np.asarray(p[name], dtype=np.float64)
        h = 1e-6 * np.maximum(np.abs(x), 1e-3)
        hi = np.minimum(x + h, spec.upper)
        lo = np.maximum(x - h, spec.lower)
        up, down = dict(p), dict(p)
        up[name] = hi if spec.per_channel else float(hi)
        down[name] = lo if spec.per_channel else float(lo)
        step = hi - lo
        diff = fresnel_term(fresnel, cos_d, up) - fresnel_term(fresnel, cos_d, down)
        grads[name] = diff / (step[:, None] if spec.per_channel else float(step))
    return grads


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

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        alpha = p["alpha"]
        if self.distribution == "ggx":
            lobe, dlog = ggx_parts(pair, alpha * alpha)
        else:
            lobe, dlog = beckmann_parts(pair, alpha, self.exact_g1)
        grads: Grads = {}
        if self.fresnel == "schlick":
            m5 = pair.schlick_m5
            one_m5 = 1.0 - m5
            f = np.multiply.outer(p["f0"], one_m5)
            f += m5
            grads["f0"] = (lobe * one_m5)[None, :]
        else:
            f = fresnel_term(self.fresnel, pair.cos_d, p)
            for name, g in _fresnel_grads(self.fresnel, pair.cos_d, p).items():
                g *= lobe
                grads[name] = g
            if f.shape[0] != c:
                f = np.repeat(f, c, axis=0)
        f *= lobe
        dlog /= alpha
        grads["alpha"] = f * dlog
        return f, grads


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

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        m = p["m"]
        m2 = m * m
        ci, co, c2 = pair.ci, pair.co, pair.cos2_h
        q = pair.sin2_h / (m2 * c2)
        d = np.exp(-q) / (math.pi * m2 * c2 * c2)
        two_ch_vh = 2.0 * pair.cos_h / pair.cos_d
        d *= np.minimum(1.0 / (ci * co), two_ch_vh / np.maximum(ci, co))
        d *= 0.25
        m5 = pair.schlick_m5
        one_m5 = 1.0 - m5
        f = np.multiply.outer(p["f0"], one_m5)
        f += m5
        f *= d
        dlog = 2.0 * q - 2.0  # d log D / d log m; the V-cavity G does not depend on m
        dlog /= m
        return f, {"m": f * dlog, "f0": (d * one_m5)[None, :]}
