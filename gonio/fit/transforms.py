"""Which scalars a fit varies, and the maps that show them to the optimiser well scaled.

A model's parameters become a flat vector theta of *free scalars* (a
:class:`Layout`): one entry per shared parameter, one per channel for a
per-channel parameter fitted to C > 1 channels. The optimiser never sees theta;
it sees u, one unbounded number per scalar, through an elementwise map chosen
by the parameter's ``scale``:

=========== ================================================ ===========================
scale       p(u)                                             near the bounds
=========== ================================================ ===========================
``log``     exp(ln lo + (ln hi - ln lo) s(u))                relative steps; smooth stop
``linear``  lo + (hi - lo) s(u)                              log-like: s(u) ~ e^u
=========== ================================================ ===========================

with s the logistic function 1 / (1 + e^-u).

Decisions
---------
* Roughnesses, exponents and indices (``scale="log"``) are optimised in
  ln p: a step in u is a relative change, the same for alpha = 0.005 as for
  alpha = 0.5, and Phong's n = 1e4 is as easy to move as n = 10. The logistic
  on top squashes ln p smoothly into its bounds instead of clipping it, so the
  problem is unconstrained (every nlopt method, and an affine whitening of u,
  can be used) and its gradient is continuous.
* Reflectances and the other linear parameters use the bounded logistic map.
  Near 0 it behaves like a log map (s(u) ~ e^u), so a very dark channel
  (rho = 1e-3) is fitted to the same relative precision as a bright one.
* A parameter on its bound is the limit u -> +-inf. A start exactly on a bound
  is moved 1e-4 of the (log) range inside, where the map's slope is not ~0
  (any other start keeps its value); results are clipped into the bounds so
  rounding never leaves them.
* Every bound in gonio's models is finite; a parameter without two finite
  bounds (and, for ``log``, a positive lower one) cannot be fitted and is a
  ModelError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import expit

from gonio.brdf.base import Model, ParamSpec
from gonio.errors import ModelError

__all__ = ["Free", "Layout"]

#: A start on a bound is moved this fraction of the (log) range inside.
START_MARGIN = 1e-4


@dataclass(frozen=True)
class Free:
    """One free scalar of a fit.

    Attributes
    ----------
    name:
        The model parameter it belongs to.
    channel:
        The channel index for a per-channel parameter fitted per channel, else None.
    label:
        ``name`` or ``name[channel name]``.
    spec:
        The parameter's specification (bounds, scale).
    """

    name: str
    channel: int | None
    label: str
    spec: ParamSpec


class Layout:
    """The free scalars of a fit, their order, and the maps between p, theta and u.

    Parameters
    ----------
    model:
        The model being fitted.
    channels:
        The samples' channel names (C of them).
    start:
        Starting values by parameter name (float or per-channel sequence);
        parameters it leaves out start at their defaults. An optional parameter
        (``ward``'s ``alpha_y``) is fitted only when it is named here.
    fixed:
        Parameters held at the given values, not fitted.
    """

    def __init__(
        self,
        model: Model,
        channels: Sequence[str],
        start: Mapping[str, Any] | None = None,
        fixed: Mapping[str, Any] | None = None,
    ) -> None:
        self.model = model
        self.channels = tuple(channels)
        c = len(self.channels)
        start = dict(start or {})
        fixed = dict(fixed or {})
        specs = {s.name: s for s in model.param_spec}
        for source, given in (("start", start), ("fixed", fixed)):
            for name in given:
                if name not in specs:
                    raise ModelError(
                        f"{model.label}: {source} names unknown parameter {name!r}; "
                        f"accepted: {', '.join(specs)}"
                    )
        both = sorted(set(start) & set(fixed))
        if both:
            raise ModelError(f"{model.label}: parameter {both[0]!r} is both fixed and a start")
        self.fixed = fixed
        frees: list[Free] = []
        values: list[float] = []
        for spec in model.param_spec:
            if spec.name in fixed or (spec.optional and spec.name not in start):
                continue
            _check_fittable(model, spec)
            raw = start.get(spec.name, spec.default)
            arr = np.asarray(raw, dtype=np.float64)
            if spec.per_channel and c > 1:
                arr = np.broadcast_to(arr, (c,)) if arr.ndim == 0 else arr
                if arr.shape != (c,):
                    raise ModelError(
                        f"{model.label}: start for {spec.name!r} has {arr.size} values; "
                        f"the samples have {c} channels"
                    )
                for k, ch in enumerate(self.channels):
                    frees.append(Free(spec.name, k, f"{spec.name}[{ch}]", spec))
                    values.append(float(arr[k]))
            else:
                if arr.ndim != 0:
                    if arr.size != 1:
                        raise ModelError(
                            f"{model.label}: start for {spec.name!r} must be one number"
                        )
                    arr = arr.reshape(())
                frees.append(Free(spec.name, None, spec.name, spec))
                values.append(float(arr))
        if not frees:
            raise ModelError(f"{model.label}: every parameter is fixed; nothing to fit")
        self.frees = tuple(frees)
        self.labels = tuple(f.label for f in frees)
        self.names = tuple(dict.fromkeys(f.name for f in frees))
        lo = np.array([f.spec.lower for f in frees])
        hi = np.array([f.spec.upper for f in frees])
        self._log = np.array([f.spec.scale == "log" for f in frees])
        self._lo = lo
        self._hi = hi
        self._a = np.where(self._log, np.log(np.where(self._log, lo, 1.0)), lo)
        self._span = np.where(self._log, np.log(np.where(self._log, hi, 1.0)) - self._a, hi - lo)
        theta0 = np.array(values)
        # Validates the start against the model's bounds, with the model's own message.
        model.resolve(self.params(theta0))
        self.theta0 = theta0

    # -------------------------------------------------------------- sizes
    def __len__(self) -> int:
        return len(self.frees)

    @property
    def n_per_channel(self) -> int:
        """Free parameter names acting on one channel: shared + per-channel names."""
        return len(self.names)

    # -------------------------------------------------------------- theta <-> params
    def params(self, theta: np.ndarray) -> dict[str, Any]:
        """Model parameters (fixed ones included) from a theta vector."""
        out: dict[str, Any] = dict(self.fixed)
        per: dict[str, list[float]] = {}
        for f, x in zip(self.frees, theta.tolist(), strict=True):
            if f.channel is None:
                out[f.name] = x
            else:
                per.setdefault(f.name, []).append(x)
        out.update(per)
        return out

    def vector(self, params: Mapping[str, Any]) -> np.ndarray:
        """The theta vector of ``params`` (a per-channel value may be one shared number)."""
        theta = np.empty(len(self.frees))
        for k, f in enumerate(self.frees):
            arr = np.asarray(params[f.name], dtype=np.float64)
            theta[k] = float(arr) if arr.ndim == 0 else float(arr[f.channel or 0])
        return theta

    # -------------------------------------------------------------- theta <-> u
    def to_theta(self, u: np.ndarray) -> np.ndarray:
        """theta = p(u) elementwise (see the module docstring), clipped into the bounds."""
        v = self._a + self._span * expit(u)
        theta = np.where(self._log, np.exp(np.where(self._log, v, 0.0)), v)
        return np.clip(theta, self._lo, self._hi)

    def dtheta_du(self, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """d theta / d u elementwise."""
        s = expit(u)
        slope = self._span * s * expit(-u)
        return np.where(self._log, theta * slope, slope)

    def to_u(self, theta: np.ndarray, margin: float = START_MARGIN) -> np.ndarray:
        """u with p(u) = theta; a theta exactly on a bound is moved ``margin`` inside first.

        Other values keep their place (to within 1e-15 of the range), however
        close to a bound: k_s = 2 in [0, 1e7] is a fine start.
        """
        theta = np.clip(np.asarray(theta, dtype=np.float64), self._lo, self._hi)
        v = np.where(self._log, np.log(np.where(self._log, theta, 1.0)), theta)
        q = (v - self._a) / self._span
        q = np.where(q <= 0.0, margin, np.where(q >= 1.0, 1.0 - margin, q))
        q = np.clip(q, 1e-15, 1.0 - 1e-15)
        return np.log(q) - np.log1p(-q)


def _check_fittable(model: Model, spec: ParamSpec) -> None:
    lo, hi = spec.lower, spec.upper
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ModelError(
            f"{model.label}: parameter {spec.name!r} needs two finite bounds to be fitted "
            f"(has [{lo:g}, {hi:g}])"
        )
    if spec.scale == "log" and lo <= 0.0:
        raise ModelError(
            f"{model.label}: log-scaled parameter {spec.name!r} needs a positive lower bound"
        )
