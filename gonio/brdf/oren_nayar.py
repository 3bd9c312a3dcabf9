"""The qualitative Oren & Nayar (1994) model of a rough diffuse surface.

    f_r = rho/pi (A + B max(0, cos(phi_i - phi_o)) sin(a) tan(b)),
    a = max(theta_i, theta_o), b = min(theta_i, theta_o),
    A = 1 - 0.5 s^2 / (s^2 + 0.33), B = 0.45 s^2 / (s^2 + 0.09), s = roughness (rad).

It brightens toward retroreflection. Its normalisation is approximate: the
maximum directional albedo is measured by the tests and stated in the README.

Decisions
---------
* No angles are formed: cos(phi_i - phi_o) sin(a) tan(b) equals
  (t_i . t_o) / max(cos theta_i, cos theta_o), with t the tangential (x, y) parts
  of the directions. This is exact, has no 0/0 at the normal (where the azimuth
  is undefined and the term is 0), and is what pbrt's guard against
  sin theta < 1e-4 approximates.
* Gradients: d A / d s = -0.33 s / (s^2 + 0.33)^2 and d B / d s =
  0.081 s / (s^2 + 0.09)^2 (from A and B above), d f / d rho = f / rho.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gonio.brdf.base import Grads, Model, Pair, ParamSpec, weighted

__all__ = ["OrenNayar"]

RHO = ParamSpec("rho", 0.5, 0.0, 1.0, per_channel=True, doc="albedo of the facets")
ROUGHNESS = ParamSpec(
    "roughness", 0.3, 0.0, math.pi / 2, unit="rad", doc="std. dev. of the facet slope angle"
)


class OrenNayar(Model):
    """Qualitative Oren-Nayar: diffuse with a broad back-scattering term."""

    name = "oren-nayar"
    param_spec = (RHO, ROUGHNESS)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        s2 = p["roughness"] ** 2
        a = 1.0 - 0.5 * s2 / (s2 + 0.33)
        b = 0.45 * s2 / (s2 + 0.09)
        term = np.maximum(pair.tangential_dot, 0.0)
        term /= np.maximum(pair.ci, pair.co)
        term *= b
        term += a
        return weighted(term, p["rho"] / math.pi)

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        s = p["roughness"]
        s2 = s * s
        a = 1.0 - 0.5 * s2 / (s2 + 0.33)
        b = 0.45 * s2 / (s2 + 0.09)
        da = -0.33 * s / (s2 + 0.33) ** 2
        db = 0.081 * s / (s2 + 0.09) ** 2
        t = np.maximum(pair.tangential_dot, 0.0)
        t /= np.maximum(pair.ci, pair.co)
        term = b * t
        term += a
        term /= math.pi
        value = weighted(term, p["rho"])
        t *= db / math.pi
        t += da / math.pi
        return value, {"rho": term[None, :], "roughness": weighted(t, p["rho"])}
