"""A retroreflective lobe: f_r = rho_r (n+2)/(2 pi) max(0, w_i.w_o)^n.

The lobe points back toward the light (road signs, safety vests, the Moon). Seen
along the normal its albedo is exactly rho_r; off the normal part of the lobe
falls below the horizon, so the albedo is lower.

Gradients: L = max(0, w_i.w_o)^n as exp(n log(w_i.w_o)) from the pair's cached
log, dL/dn = L log(w_i.w_o); d f / d rho_r = (n+2)/(2 pi) L and
d f / dn = rho_r (L + (n+2) dL/dn) / (2 pi).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gonio.brdf.base import Grads, Lobe, Model, Pair, ParamSpec, power_lobe, weighted

__all__ = ["Retro"]

RHO_R = ParamSpec("rho_r", 0.3, 0.0, 1.0, per_channel=True, doc="retroreflective albedo")
N = ParamSpec("n", 20.0, 0.01, 1e6, scale="log", doc="lobe exponent")


class Retro(Model):
    """A Phong-like lobe centred on the incident direction."""

    name = "retro"
    param_spec = (RHO_R, N)

    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        return Lobe("retro", min(1.0, 1.0 / math.sqrt(p["n"])))

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        n = p["n"]
        lobe = np.power(np.clip(pair.dot_io, 0.0, 1.0), n)
        return weighted(lobe, p["rho_r"] * ((n + 2.0) / (2.0 * math.pi)))

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        n = p["n"]
        norm = (n + 2.0) / (2.0 * math.pi)
        lobe, dlobe = power_lobe(pair.log_dot_io, n)
        value = weighted(lobe, p["rho_r"] * norm)
        dlobe *= norm
        dlobe += lobe * (0.5 / math.pi)
        lobe *= norm
        return value, {"rho_r": lobe[None, :], "n": weighted(dlobe, p["rho_r"])}
