"""The model interface every analytic BRDF implements, and sums of models.

A :class:`Model` maps pairs of directions to BRDF values:
``model.eval(wi, wo, params) -> (N, C)`` with f_r in 1/sr, no cosine factor,
and exactly 0 wherever cos theta_i <= 0 or cos theta_o <= 0. ``params`` maps a
parameter name to a float or to a per-channel sequence; C is the common length
of the per-channel values (1 when all are scalars).

Decisions
---------
* Directions are taken as given (unit vectors in the sample frame, +z the
  normal). They are not renormalised: that would cost several passes over the
  data on every call, and every producer in gonio already makes unit vectors.
  They are checked to be finite by one BLAS dot product per array (a NaN or an
  infinity anywhere makes w.w non-finite, at a tenth of the cost of
  ``isfinite``): a NaN direction is a bug upstream, and it gets a ModelError
  rather than a NaN or a silent 0 in return.
* Invalid pairs (either direction at or below the horizon) are replaced by the
  normal before any formula runs and masked to 0 at the end, so no formula ever
  sees a degenerate configuration (wi = -wo, a zero half vector) and no
  floating-point exception is raised for them.
* The z component (the cosine) of a valid direction is floored at
  ``COS_FLOOR`` = 1e-100 on entry. Only directions within 1e-100 rad of the
  horizon change, by less than 1e-100 rad, and every later square, product and
  quotient of cosines then stays inside the range of a double: a grazing mirror
  pair with cos theta = 1e-300 still has its half vector on the normal instead of
  an underflowed 0/0.
* Internally every model computes channel-major, shape (C, N), and ``eval``
  returns the transpose: an (N, C) view in Fortran order. Broadcasting a (C,)
  weight over an (N,) lobe is about five times faster that way round than into
  a C-ordered (N, C) array, and a column ``value[:, c]`` is contiguous.
* :class:`Pair` computes the shared geometry (cosines, half vector, mirror
  angle) lazily and once, so a sum of models pays for it once.
* Parameters are validated on every call (a handful of scalars): unknown names,
  missing names, wrong per-channel lengths, non-finite values and values outside
  a parameter's bounds are :class:`~gonio.errors.ModelError`.
* Gradients: ``model.eval_grad(wi, wo, params) -> (value, grads)`` gives, for
  every parameter present in ``params``, ``grads[name][:, c]`` = d f_c / d p_c,
  where p_c is the parameter's value in channel c (a shared parameter has one
  value for all channels). A per-channel parameter's value in channel c changes
  only channel c, so this (N, C) array is the whole Jacobian block. Each model
  writes its derivatives next to its formula (``_value_grad``), mostly as
  logarithmic derivatives, which stay bounded where the value itself is huge
  (a mirror lobe) or underflows (far from it). A model without them falls back
  to :meth:`Model._fd_grad`, a documented central difference.
* A fitter evaluates the same pairs hundreds of times, so :meth:`Model.eval_resolved`
  and :meth:`Model.eval_grad_resolved` take a :class:`Pair` and parameters
  already resolved, and return channel-major arrays; ``Pair`` also caches the
  logarithms the power lobes need (``exp(n log c)`` with the log computed once
  is several times faster than ``c ** n`` for the sharp lobes a fit explores).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np

from gonio.errors import ModelError

__all__ = [
    "COS_FLOOR",
    "LOG_ZERO",
    "Grads",
    "Lobe",
    "Model",
    "Pair",
    "ParamSpec",
    "Params",
    "Sum",
    "power_lobe",
]

COS_FLOOR = 1e-100

Scale = Literal["linear", "log"]
ParamValue = float | Sequence[float] | np.ndarray
Params = Mapping[str, ParamValue]
#: Parameter name -> d f / d p, channel-major, shape (C, N) or (1, N) (the same for all channels).
Grads = dict[str, np.ndarray]

#: exp(v) for v at or below this is taken as 0 (it is below 1e-307).
_EXP_MIN = -708.0
#: Stands for log(0): finite, so 0 * LOG_ZERO is 0 rather than NaN, and n * LOG_ZERO
#: stays finite (about -1e298 at the smallest exponent) and far below _EXP_MIN.
LOG_ZERO = -1e300


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a model.

    Attributes
    ----------
    name:
        The key in ``params``.
    default:
        A sensible starting value (a fit's default start, a demo's value).
    lower, upper:
        Closed bounds; ``eval`` rejects values outside them.
    scale:
        ``"log"`` for roughnesses, exponents and indices (an optimiser should
        see their logarithm), ``"linear"`` otherwise.
    per_channel:
        True when the parameter may take one value per colour channel.
    optional:
        True when the parameter may be left out (``ward``'s ``alpha_y``).
    unit:
        The physical unit, ``""`` when dimensionless.
    doc:
        One line saying what the parameter is.
    """

    name: str
    default: float
    lower: float
    upper: float
    scale: Scale = "linear"
    per_channel: bool = False
    optional: bool = False
    unit: str = ""
    doc: str = ""

    def renamed(self, name: str) -> ParamSpec:
        return dataclasses.replace(self, name=name)


@dataclass(frozen=True)
class Lobe:
    """Where a model concentrates its reflection, for quadrature.

    ``centre`` is ``"normal"`` (a broad, diffuse-like model), ``"mirror"`` (a lobe
    around the mirror direction of w_o) or ``"retro"`` (a lobe around w_o itself);
    ``width`` is the lobe's angular half-width in radians (at most 1).
    ``half_vector`` marks a lobe defined through the half vector (microfacet,
    Ward, Blinn-Phong): mapped to w_i it is narrower across the plane of
    incidence by cos theta_d, which at grazing views is a large factor.
    """

    centre: Literal["normal", "mirror", "retro"]
    width: float
    half_vector: bool = False


def _as_directions(w: Any, name: str) -> np.ndarray:
    arr = np.asarray(w, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ModelError(f"{name} must have shape (N, 3) or (3,), got {np.shape(w)}")
    return arr


def _check_finite(w: np.ndarray, name: str) -> np.ndarray:
    flat = np.ascontiguousarray(w).reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):  # overflow means "absurd": caught below
        norm2 = float(flat @ flat)
    if math.isfinite(norm2):
        return w
    bad = ~np.isfinite(w).all(axis=1) | (np.abs(w) > 2.0).any(axis=1)
    row = int(np.flatnonzero(bad)[0])
    raise ModelError(
        f"{name}[{row}] = {w[row].tolist()} is not a unit vector; expected unit vectors"
    )


class Pair:
    """The geometry of N direction pairs, computed lazily and shared by models.

    Invalid rows (either cosine <= 0) are replaced by the normal on entry;
    :attr:`valid` keeps the original mask.
    """

    def __init__(self, wi: Any, wo: Any) -> None:
        wi = _check_finite(_as_directions(wi, "wi"), "wi")
        wo = _check_finite(_as_directions(wo, "wo"), "wo")
        if wi.shape != wo.shape:
            if wi.shape[0] == 1:
                wi = np.broadcast_to(wi, wo.shape)
            elif wo.shape[0] == 1:
                wo = np.broadcast_to(wo, wi.shape)
            else:
                raise ModelError(
                    f"wi and wo must have the same length, got {len(wi)} and {len(wo)}"
                )
        n = wi.shape[0]
        # The common case (every pair valid, no cosine below the floor) is decided
        # from two minima, without building a mask or copying.
        zi = wi[:, 2].min() if n else 1.0
        zo = wo[:, 2].min() if n else 1.0
        self.all_valid = bool(zi > 0.0 and zo > 0.0)
        if self.all_valid:
            self.valid = np.ones(n, dtype=bool)
        else:
            self.valid = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
            normal = np.array([0.0, 0.0, 1.0])
            wi = np.where(self.valid[:, None], wi, normal)
            wo = np.where(self.valid[:, None], wo, normal)
        if min(zi, zo) < COS_FLOOR:
            wi, wo = np.array(wi), np.array(wo)  # writable copies
            for w in (wi, wo):
                valid_z = w[:, 2] > 0.0
                w[valid_z, 2] = np.maximum(w[valid_z, 2], COS_FLOOR)
        self.wi = wi
        self.wo = wo
        self.n = n

    # cosines -----------------------------------------------------------------
    @property
    def ci(self) -> np.ndarray:
        """cos theta_i, at least COS_FLOOR."""
        return self.wi[:, 2]

    @property
    def co(self) -> np.ndarray:
        """cos theta_o, at least COS_FLOOR."""
        return self.wo[:, 2]

    @cached_property
    def sin2_i(self) -> np.ndarray:
        """sin^2 theta_i from the tangential components (accurate near the normal)."""
        x, y = self.wi[:, 0], self.wi[:, 1]
        return x * x + y * y

    @cached_property
    def sin2_o(self) -> np.ndarray:
        x, y = self.wo[:, 0], self.wo[:, 1]
        return x * x + y * y

    @cached_property
    def tangential_dot(self) -> np.ndarray:
        """Dot product of the tangential (x, y) parts of w_i and w_o."""
        a, b = self.wi, self.wo
        return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]

    @property
    def dot_io(self) -> np.ndarray:
        """w_i . w_o."""
        return self.tangential_dot + self.ci * self.co

    @property
    def cos_alpha(self) -> np.ndarray:
        """cos of the angle between w_o and the mirror direction of w_i, in [0, 1].

        The mirror of w_i is (-x_i, -y_i, z_i), so w_o . mirror = cos_i cos_o - t_i . t_o.
        """
        return np.clip(self.ci * self.co - self.tangential_dot, 0.0, 1.0)

    # half vector -------------------------------------------------------------
    @cached_property
    def h(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(hx, hy, hz, h.h) of the unnormalised half vector h = w_i + w_o.

        h.h > 0 and hz > 0 for every row: both directions are in the upper
        hemisphere (invalid rows were replaced by the normal).
        """
        s = self.wi + self.wo
        hx, hy, hz = s[:, 0], s[:, 1], s[:, 2]
        return hx, hy, hz, hx * hx + hy * hy + hz * hz

    @cached_property
    def cos2_h(self) -> np.ndarray:
        """cos^2 theta_h of the normalised half vector, floored at COS_FLOOR."""
        _, _, hz, hh = self.h
        return np.maximum(hz * hz / hh, COS_FLOOR)

    @cached_property
    def sin2_h(self) -> np.ndarray:
        """sin^2 theta_h from the tangential components (no 1 - cos^2 cancellation)."""
        hx, hy, _, hh = self.h
        return (hx * hx + hy * hy) / hh

    @cached_property
    def cos_h(self) -> np.ndarray:
        return np.sqrt(self.cos2_h)

    @cached_property
    def cos_d(self) -> np.ndarray:
        """w_i . h = w_o . h = |w_i + w_o| / 2 for unit w_i, w_o, in [COS_FLOOR, 1]."""
        return np.clip(0.5 * np.sqrt(self.h[3]), COS_FLOOR, 1.0)

    # cached for fitters (computed once per set of pairs) ----------------------
    @cached_property
    def log_cos_alpha(self) -> np.ndarray:
        """log cos alpha (see :attr:`cos_alpha`), :data:`LOG_ZERO` where cos alpha = 0."""
        return _log_or_zero(self.cos_alpha)

    @cached_property
    def log_dot_io(self) -> np.ndarray:
        """log max(0, w_i . w_o), :data:`LOG_ZERO` where w_i . w_o <= 0."""
        return _log_or_zero(np.clip(self.dot_io, 0.0, 1.0))

    @cached_property
    def log_cos2_h(self) -> np.ndarray:
        """log cos^2 theta_h (finite: cos^2 theta_h >= COS_FLOOR)."""
        return np.log(self.cos2_h)

    @cached_property
    def ci2(self) -> np.ndarray:
        """cos^2 theta_i."""
        return self.ci * self.ci

    @cached_property
    def co2(self) -> np.ndarray:
        """cos^2 theta_o."""
        return self.co * self.co

    @cached_property
    def schlick_m5(self) -> np.ndarray:
        """(1 - cos theta_d)^5, Schlick's angular factor."""
        m = 1.0 - self.cos_d
        m2 = m * m
        return m2 * m2 * m


def _log_or_zero(x: np.ndarray) -> np.ndarray:
    out = np.full(x.shape, LOG_ZERO)
    np.log(x, out=out, where=x > 0.0)
    return out


def power_lobe(log_base: np.ndarray, n: float) -> tuple[np.ndarray, np.ndarray]:
    """base^n and its derivative d(base^n)/dn = base^n log(base), from log(base).

    ``log_base`` holds :data:`LOG_ZERO` where base = 0; the result is exactly 0
    wherever n log(base) <= -708 (base^n < 1e-307), with no underflow raised.
    """
    v = n * log_base
    lobe = np.zeros_like(v)
    np.exp(v, out=lobe, where=v > _EXP_MIN)
    return lobe, lobe * log_base


class Model:
    """An analytic BRDF. Subclasses set the class attributes and ``_eval``.

    Attributes
    ----------
    name:
        The registry name (``"ggx"``).
    options:
        The options it was built with (``{"fresnel": "conductor"}``).
    param_spec:
        Its parameters, in a fixed order.
    reciprocal:
        Whether f(w_i, w_o) = f(w_o, w_i) for every parameter value.
    """

    name: str = ""
    reciprocal: bool = True
    param_spec: tuple[ParamSpec, ...] = ()

    def __init__(self, **options: str) -> None:
        self.options: dict[str, str] = dict(options)

    # public interface --------------------------------------------------------
    def eval(self, wi: Any, wo: Any, params: Params) -> np.ndarray:
        """Evaluate f_r (1/sr, no cosine) for N pairs of directions.

        Parameters
        ----------
        wi, wo:
            Unit vectors toward the light and the viewer, sample frame, shape
            ``(N, 3)`` or ``(3,)``.
        params:
            Parameter name -> float or per-channel sequence.

        Returns
        -------
        ndarray, shape (N, C), float64
            0 wherever cos theta_i <= 0 or cos theta_o <= 0.
        """
        p, c = self.resolve(params)
        return self._masked(Pair(wi, wo), p, c).T

    def eval_grad(
        self, wi: Any, wo: Any, params: Params
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """f_r and its derivative with respect to every parameter given.

        Parameters
        ----------
        wi, wo, params:
            As for :meth:`eval`.

        Returns
        -------
        value : ndarray, shape (N, C)
            f_r in 1/sr, as :meth:`eval` gives it (to rounding).
        grads : dict of str to ndarray, shape (N, C)
            For each parameter in ``params``: ``grads[name][:, c]`` is
            d f_c / d p_c, in (1/sr) per unit of the parameter, where p_c is the
            parameter's value in channel c (the one shared value for a shared
            parameter). 0 wherever f is masked to 0. Read-only arrays.
        """
        p, c = self.resolve(params)
        value, grads = self.eval_grad_resolved(Pair(wi, wo), p, c)
        shape = (c, value.shape[1])
        return value.T, {k: np.broadcast_to(g, shape).T for k, g in grads.items()}

    def eval_resolved(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        """f_r channel-major, shape (C, N), for a :class:`Pair` and resolved parameters.

        The fast path for code that evaluates the same pairs many times (a
        fitter): ``p, c = model.resolve(params)`` once per parameter vector, the
        ``Pair`` once per data set.
        """
        return self._masked(pair, p, c)

    def eval_grad_resolved(
        self, pair: Pair, p: Mapping[str, Any], c: int
    ) -> tuple[np.ndarray, Grads]:
        """(value (C, N), grads) as :meth:`eval_grad` computes them, channel-major.

        Each gradient has shape (C, N), or (1, N) when it is the same for every
        channel; both are exactly 0 for masked pairs. Arrays may be read-only.
        """
        value, grads = self._value_grad(pair, p, c)
        if not pair.all_valid:
            value = value * pair.valid
            grads = {k: g * pair.valid for k, g in grads.items()}
        return value, grads

    def defaults(self) -> dict[str, float]:
        """Every non-optional parameter at its default value."""
        return {s.name: s.default for s in self.param_spec if not s.optional}

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.param_spec)

    def is_isotropic(self, params: Params) -> bool:
        """True when f is unchanged by rotating both directions about the normal."""
        return True

    def lobe(self, p: Mapping[str, Any]) -> Lobe:
        """Where the resolved parameters ``p`` put the model's reflection (quadrature hint)."""
        return Lobe("normal", 1.0)

    @property
    def label(self) -> str:
        """Name with options, e.g. ``ggx(fresnel=conductor)``."""
        if not self.options:
            return self.name
        opts = ", ".join(f"{k}={v}" for k, v in sorted(self.options.items()))
        return f"{self.name}({opts})"

    def __repr__(self) -> str:
        return f"<BRDF model {self.label}>"

    # parameter handling ------------------------------------------------------
    def resolve(self, params: Params, channels: int | None = None) -> tuple[dict[str, Any], int]:
        """Validate ``params``; return per-channel values as (C,) arrays, shared as floats.

        ``channels`` forces C (a sum broadcasts its terms to a common C).
        """
        if not isinstance(params, Mapping):
            raise ModelError(f"{self.label}: params must be a mapping of name -> value")
        specs = {s.name: s for s in self.param_spec}
        unknown = [k for k in params if k not in specs]
        if unknown:
            raise ModelError(
                f"{self.label}: unknown parameter {unknown[0]!r}; accepted: {', '.join(specs)}"
            )
        missing = [s.name for s in self.param_spec if not s.optional and s.name not in params]
        if missing:
            raise ModelError(
                f"{self.label}: missing parameter {missing[0]!r}; required: "
                + ", ".join(s.name for s in self.param_spec if not s.optional)
            )
        values: dict[str, Any] = {}
        lengths: dict[str, int] = {}
        for name, raw in params.items():
            spec = specs[name]
            try:
                arr = None if isinstance(raw, str) else np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError):
                arr = None
            if arr is None or arr.ndim > 1:
                raise ModelError(f"{self.label}: parameter {name!r} must be a number or a list")
            if arr.ndim == 1:
                if not spec.per_channel:
                    raise ModelError(
                        f"{self.label}: parameter {name!r} is shared by all channels; "
                        f"give one number, not {arr.size}"
                    )
                if arr.size == 0:
                    raise ModelError(f"{self.label}: parameter {name!r} is an empty list")
                lengths[name] = arr.size
            if not np.all(np.isfinite(arr)):
                raise ModelError(f"{self.label}: parameter {name!r} must be finite, got {raw!r}")
            if np.any(arr < spec.lower) or np.any(arr > spec.upper):
                raise ModelError(
                    f"{self.label}: parameter {name!r} = {raw!r} is outside its bounds "
                    f"[{spec.lower:g}, {spec.upper:g}]"
                )
            values[name] = arr
        distinct = set(lengths.values())
        if len(distinct) > 1:
            desc = ", ".join(f"{k} has {v}" for k, v in lengths.items())
            raise ModelError(f"{self.label}: per-channel parameters disagree in length ({desc})")
        c = distinct.pop() if distinct else 1
        if channels is not None:
            if c not in (1, channels):
                raise ModelError(
                    f"{self.label}: per-channel parameters have {c} channels, expected {channels}"
                )
            c = channels
        p: dict[str, Any] = {}
        for name, arr in values.items():
            if specs[name].per_channel:
                p[name] = np.broadcast_to(arr, (c,)) if arr.ndim == 0 else arr
            else:
                p[name] = float(arr)
        return p, c

    # implementation hooks ----------------------------------------------------
    def _masked(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        """f_r channel-major, shape (C, N), exactly 0 for invalid pairs."""
        out = self._eval(pair, p, c)
        if not pair.all_valid:
            out *= pair.valid
        return out

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        """f_r for every pair (invalid ones hold harmless values), channel-major (C, N)."""
        raise NotImplementedError

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        """(f_r (C, N), d f_r / d p for every parameter in ``p``); unmasked.

        Models override this with their analytic derivatives; the default is
        :meth:`_fd_grad`.
        """
        return self._eval(pair, p, c), self._fd_grad(pair, p, c)

    def _fd_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> Grads:
        """Central finite differences, the fallback for a model without derivatives.

        Each parameter x is stepped by h = 6e-6 max(|x|, 1e-3) (the cube root
        of the double epsilon, relative, with a floor for values near 0) to
        x + h and x - h, each clipped into the parameter's bounds, and
        (f(x+) - f(x-)) / (x+ - x-) is returned. All channels of a per-channel
        parameter are stepped at once (each changes only its own channel), so
        the cost is two evaluations per parameter name. Accurate to about 1e-10
        relative where f is smooth; at a kink (a clamp, a max) it is the mean
        of the one-sided slopes.
        """
        specs = {s.name: s for s in self.param_spec}
        grads: Grads = {}
        for name, x in p.items():
            spec = specs[name]
            x_arr = np.asarray(x, dtype=np.float64)
            h = 6e-6 * np.maximum(np.abs(x_arr), 1e-3)
            hi = np.minimum(x_arr + h, spec.upper)
            lo = np.maximum(x_arr - h, spec.lower)
            up = dict(p)
            down = dict(p)
            up[name] = hi if spec.per_channel else float(hi)
            down[name] = lo if spec.per_channel else float(lo)
            diff = self._eval(pair, up, c) - self._eval(pair, down, c)
            step = hi - lo
            grads[name] = diff / (step[:, None] if spec.per_channel else float(step))
        return grads


def weighted(lobe: np.ndarray, weight: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
    """offset + weight * lobe, channel-major (C, N), from (C,) weights and an (N,) lobe."""
    out = np.multiply.outer(weight, lobe)
    if offset is not None:
        out += offset[:, None]
    return out


def lobe_plus_diffuse(kd: np.ndarray, ks: np.ndarray, lobe: np.ndarray) -> np.ndarray:
    """kd + ks * lobe as an (N, C) array, from (C,) weights and an (N,) lobe."""
    out = np.multiply.outer(lobe, ks)
    out += kd
    return out


def scaled(weight: np.ndarray, lobe: np.ndarray) -> np.ndarray:
    """weight * lobe as an (N, C) array, from (C,) weights and an (N,) lobe."""
    return np.multiply.outer(lobe, weight)


class Sum(Model):
    """A sum of models: ``get("lambert+ggx")``.

    Parameters keep their own names; where two terms share a name, the later
    term's parameter is prefixed with its model's name (``retro.n``).
    """

    def __init__(self, terms: Sequence[Model]) -> None:
        super().__init__()
        self.terms = tuple(terms)
        self.name = "+".join(t.name for t in self.terms)
        self.options = {k: v for t in self.terms for k, v in t.options.items()}
        self.reciprocal = all(t.reciprocal for t in self.terms)
        specs: list[ParamSpec] = []
        self._routes: list[dict[str, str]] = []  # per term: global name -> local name
        taken: set[str] = set()
        for term in self.terms:
            route: dict[str, str] = {}
            for spec in term.param_spec:
                name = spec.name
                if name in taken:
                    name = f"{term.name}.{spec.name}"
                if name in taken:
                    raise ModelError(
                        f"{self.name}: parameter {spec.name!r} of {term.name!r} is ambiguous; "
                        "a sum may repeat a model at most twice"
                    )
                taken.add(name)
                route[name] = spec.name
                specs.append(spec.renamed(name))
            self._routes.append(route)
        self.param_spec = tuple(specs)

    @property
    def label(self) -> str:
        return "+".join(t.label for t in self.terms)

    def split(self, params: Params) -> list[tuple[Model, dict[str, Any]]]:
        """Each term with its own parameters under their local names."""
        return [
            (term, {local: params[g] for g, local in route.items() if g in params})
            for term, route in zip(self.terms, self._routes, strict=True)
        ]

    def resolve(self, params: Params, channels: int | None = None) -> tuple[dict[str, Any], int]:
        # Validate under the sum's own names first, so errors name them; this also
        # fixes the common channel count C that every term is broadcast to.
        _, c = super().resolve(params, channels)
        resolved = [term.resolve(local, c)[0] for term, local in self.split(params)]
        return {"__terms__": resolved}, c

    def _eval(self, pair: Pair, p: Mapping[str, Any], c: int) -> np.ndarray:
        parts = zip(self.terms, p["__terms__"], strict=True)
        term, tp = next(parts)
        out = term._eval(pair, tp, c)
        for term, tp in parts:
            out += term._eval(pair, tp, c)
        return out

    def _value_grad(self, pair: Pair, p: Mapping[str, Any], c: int) -> tuple[np.ndarray, Grads]:
        out: np.ndarray | None = None
        grads: Grads = {}
        for term, tp, route in zip(self.terms, p["__terms__"], self._routes, strict=True):
            value, term_grads = term._value_grad(pair, tp, c)
            if out is None:
                out = np.array(value, copy=True) if value.shape[0] == c else np.repeat(value, c, 0)
            else:
                out += value
            local_to_global = {local: g for g, local in route.items()}
            for local, g in term_grads.items():
                grads[local_to_global[local]] = g
        assert out is not None  # a sum has at least one term
        return out, grads

    def is_isotropic(self, params: Params) -> bool:
        return all(t.is_isotropic(local) for t, local in self.split(params))
