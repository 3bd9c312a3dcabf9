"""The Phong family: the notes' worked example from empirical to plausible.

alpha is the angle between w_o and the mirror direction of w_i, computed as
cos alpha = cos_i cos_o - t_i.t_o (t the tangential parts, since the mirror of
w_i is (-x_i, -y_i, z_i)) and clamped to [0, 1] (the lobe is 0 beyond 90 degrees
from the mirror direction).

=================== ======================================================= ==============
name                f_r                                                     reciprocal
=================== ======================================================= ==============
phong-original      k_d + k_s cos^n(alpha) / cos theta_i                    no
phong-reciprocal    k_d + k_s cos^n(alpha)                                  yes (albedo
                                                                            can exceed 1)
phong               rho_d/pi + rho_s (n+2)/(2 pi) cos^n(alpha)              yes
blinn-phong         rho_d/pi + rho_s (n+2)(n+4)/(8 pi (2^(-n/2)+n)) cos^n   yes
                    (theta_h)
=================== ======================================================= ==============

Decisions
---------
* cos^n is ``np.power`` on [0, 1], exact for any n >= 0: results below the
  smallest double underflow to 0, the true value of a sharp lobe far from its peak.
* Blinn-Phong's normalisation (n+2)(n+4)/(8 pi (2^(-n/2)+n)) is the published
  approximation; 2^(-n/2) is taken in Python floats, so it underflows to 0 for
  huge n without a floating-point exception.
* The exponent n is bounded to [0.01, 1e6]: a log-scaled parameter needs a
  positive lower bound, and 1e6 is far sharper than any measured material.
* Gradients (``_value_grad``): the lobe L = c^n is computed as exp(n log c)
  from the pair's cached log c (:func:`~gonio.brdf.base.power_lobe`), and
  dL/dn = L log c, which is 0 wherever L underflows. The linear weights'
  derivatives are the lobes themselves; Blinn-Phong's normalisation N(n)
  enters through d log N / dn = 1/(n+2) + 1/(n+4) - (1 - 2^(-n/2) ln2 / 2) / (2^(-n/2) + n).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gonio.brdf.base import Grads, Lobe, Model, Pair, ParamSpec, power_lobe, weighted

__all__ = ["BlinnPhong", "Phong", "PhongOriginal", "PhongReciprocal"]

N = ParamSpec("n", 20.0, 0.01, 1e6, scale="log", doc="lobe exponent")
KD = ParamSpec("k_d", 0.1, 0.0, 1.0, per_channel=True, unit="1/sr", doc="diffuse constant")
KS = ParamSpec("k_s", 1.0, 0.0, 1e7, per_channel=True, unit="1/sr", doc="specular constant")
RHO_D = ParamSpec("rho_d", 0.3, 0.0, 1.0, per_channel=True, doc="diffuse albedo")
RHO_S = ParamSpec("rho_s", 0.3, 0.0, 1.0, per_channel=True, doc="specular albedo at normal view")

_INV_PI = 1.0 / math.pi


def _const(value: float, n: int) -> np.ndarray:
    """A (1, n) read-only array of one value: a gradient that is the same everywhere."""
    return np.broadcast_to(value, (1, n))


def _row(x: np.ndarray) -> np.ndarray:
    """An (N,) lobe as a (1, N) gradient shared by every channel."""
    return x[None, :]


class _PhongLobe(Model):
    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        return Lobe("mirror", min(1.0, 1.0 / math.sqrt(p["n"])))


class PhongOriginal(_PhongLobe):
    """f_r = k_d + k_s cos^n(alpha) / cos theta_i: the original model, not reciprocal."""

    name = "phong-original"
    reciprocal = False
    param_spec = (KD, KS, N)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        lobe = np.power(pair.cos_alpha, p["n"])
        lobe /= pair.ci
        return weighted(lobe, p["k_s"], p["k_d"])

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        lobe, dlobe = power_lobe(pair.log_cos_alpha, p["n"])
        lobe /= pair.ci
        dlobe /= pair.ci
        value = weighted(lobe, p["k_s"], p["k_d"])
        grads = {"k_d": _const(1.0, pair.n), "k_s": _row(lobe), "n": weighted(dlobe, p["k_s"])}
        return value, grads


class PhongReciprocal(_PhongLobe):
    """f_r = k_d + k_s cos^n(alpha): reciprocal, but not energy conserving."""

    name = "phong-reciprocal"
    param_spec = (KD, KS, N)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        return weighted(np.power(pair.cos_alpha, p["n"]), p["k_s"], p["k_d"])

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        lobe, dlobe = power_lobe(pair.log_cos_alpha, p["n"])
        value = weighted(lobe, p["k_s"], p["k_d"])
        grads = {"k_d": _const(1.0, pair.n), "k_s": _row(lobe), "n": weighted(dlobe, p["k_s"])}
        return value, grads


class Phong(_PhongLobe):
    """f_r = rho_d/pi + rho_s (n+2)/(2 pi) cos^n(alpha): the notes' corrected form."""

    name = "phong"
    param_spec = (RHO_D, RHO_S, N)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        n = p["n"]
        norm = (n + 2.0) / (2.0 * math.pi)
        return weighted(np.power(pair.cos_alpha, n), p["rho_s"] * norm, p["rho_d"] / math.pi)

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        n = p["n"]
        norm = (n + 2.0) / (2.0 * math.pi)
        lobe, dlobe = power_lobe(pair.log_cos_alpha, n)
        value = weighted(lobe, p["rho_s"] * norm, p["rho_d"] * _INV_PI)
        # d/dn [(n+2)/(2 pi) L] = L / (2 pi) + (n+2)/(2 pi) dL/dn
        dlobe *= norm
        dlobe += lobe * (0.5 * _INV_PI)
        lobe *= norm
        grads = {
            "rho_d": _const(_INV_PI, pair.n),
            "rho_s": _row(lobe),
            "n": weighted(dlobe, p["rho_s"]),
        }
        return value, grads


class BlinnPhong(Model):
    """f_r = rho_d/pi + rho_s (n+2)(n+4)/(8 pi (2^(-n/2) + n)) cos^n(theta_h)."""

    name = "blinn-phong"
    param_spec = (RHO_D, RHO_S, N)

    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        return Lobe("mirror", min(1.0, 2.0 / math.sqrt(p["n"])), half_vector=True)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        n = p["n"]
        norm = (n + 2.0) * (n + 4.0) / (8.0 * math.pi * (2.0 ** (-n / 2.0) + n))
        # cos^n(theta_h) = (cos^2 theta_h)^(n/2): no square root needed.
        lobe = np.power(pair.cos2_h, 0.5 * n)
        return weighted(lobe, p["rho_s"] * norm, p["rho_d"] / math.pi)

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        n = p["n"]
        two_n = 2.0 ** (-n / 2.0)
        norm = (n + 2.0) * (n + 4.0) / (8.0 * math.pi * (two_n + n))
        dlog_norm = (
            1.0 / (n + 2.0) + 1.0 / (n + 4.0) - (1.0 - 0.5 * math.log(2.0) * two_n) / (two_n + n)
        )
        lobe, dlobe = power_lobe(pair.log_cos2_h, 0.5 * n)  # dlobe = dL / d(n/2)
        value = weighted(lobe, p["rho_s"] * norm, p["rho_d"] * _INV_PI)
        # d/dn [N L] = N (L dlogN/dn + dL/dn), dL/dn = dL/d(n/2) / 2
        dlobe *= 0.5 * norm
        dlobe += lobe * (norm * dlog_norm)
        lobe *= norm
        grads = {
            "rho_d": _const(_INV_PI, pair.n),
            "rho_s": _row(lobe),
            "n": weighted(dlobe, p["rho_s"]),
        }
        return value, grads
