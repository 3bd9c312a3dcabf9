"""The ideal diffuse reflector: f_r = rho / pi; d f_r / d rho = 1 / pi."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from gonio.brdf.base import Grads, Model, Pair, ParamSpec

__all__ = ["Lambert"]

RHO = ParamSpec("rho", 0.5, 0.0, 1.0, per_channel=True, doc="diffuse albedo")


class Lambert(Model):
    """f_r = rho / pi; its albedo is rho for every view direction."""

    name = "lambert"
    param_spec = (RHO,)

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        out = np.empty((c, pair.n))
        out[:] = (p["rho"] / np.pi)[:, None]
        return out

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        return self._eval(pair, p, c), {"rho": np.broadcast_to(1.0 / np.pi, (1, pair.n))}
