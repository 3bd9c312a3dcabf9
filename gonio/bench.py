"""Benchmarks behind ``gonio bench``: figures and ratios, never pass/fail.

``gonio bench brdf`` times every registered model's ``eval`` on N random
direction pairs (both in the upper hemisphere, as a measurement produces them)
against a bare numpy evaluation of the same formula written inline below: no
parameter validation, no masking of back-facing pairs, no guards against
grazing-angle overflow. That inline version is the limit for a vectorised numpy
approach; the ratio model/inline is the models' own overhead (target <= 1.5).

Decisions
---------
* Each timing is the best of ``repeat`` runs (the least disturbed by the other
  process on a shared machine); both sides run on the same arrays in the same
  process, interleaved.
* Before timing, each model's output is checked against its inline twin
  (relative 1e-9): a fast wrong answer is not a benchmark figure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from gonio import brdf
from gonio.geometry import spherical_to_cartesian

__all__ = ["BRDF_CASES", "BenchRow", "bench_brdf", "random_pairs"]

Inline = Callable[[np.ndarray, np.ndarray], np.ndarray]


def random_pairs(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n pairs of directions uniformly distributed over the upper hemisphere."""
    rng = np.random.default_rng(seed)

    def hemi() -> np.ndarray:
        theta = np.arccos(rng.uniform(1e-6, 1.0, n))
        return spherical_to_cartesian(theta, rng.uniform(0.0, 2.0 * math.pi, n))

    return hemi(), hemi()


# --- the same formulas, written inline in plain numpy --------------------------------


def _cos_alpha(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    r = 2.0 * wi[:, 2:3] * np.array([0.0, 0.0, 1.0]) - wi
    return np.maximum(np.sum(r * wo, axis=1), 0.0)


def _half(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    h = wi + wo
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def _schlick(c: np.ndarray, f0: np.ndarray) -> np.ndarray:
    return f0 + (1.0 - f0) * (1.0 - c[:, None]) ** 5


def _inline_lambert(wi, wo):
    rho = np.array([0.2, 0.5, 0.8])
    return np.broadcast_to(rho / np.pi, (len(wi), 3)).copy()


def _inline_phong_original(wi, wo):
    kd, ks, n = np.array([0.05, 0.1, 0.15]), np.array([1.0, 1.0, 1.0]), 50.0
    return kd + ks * (_cos_alpha(wi, wo) ** n / wi[:, 2])[:, None]


def _inline_phong_reciprocal(wi, wo):
    kd, ks, n = np.array([0.05, 0.1, 0.15]), np.array([1.0, 1.0, 1.0]), 50.0
    return kd + ks * (_cos_alpha(wi, wo) ** n)[:, None]


def _inline_phong(wi, wo):
    rd, rs, n = np.array([0.2, 0.3, 0.4]), np.array([0.3, 0.3, 0.3]), 50.0
    return rd / np.pi + rs * (n + 2) / (2 * np.pi) * (_cos_alpha(wi, wo) ** n)[:, None]


def _inline_blinn_phong(wi, wo):
    rd, rs, n = np.array([0.2, 0.3, 0.4]), np.array([0.3, 0.3, 0.3]), 50.0
    norm = (n + 2) * (n + 4) / (8 * np.pi * (2 ** (-n / 2) + n))
    return rd / np.pi + rs * norm * (_half(wi, wo)[:, 2] ** n)[:, None]


def _ggx_parts(wi, wo, alpha):
    h = _half(wi, wo)
    ch = h[:, 2]
    a2 = alpha * alpha
    tan2 = (1 - ch * ch) / (ch * ch)
    d = a2 / (np.pi * ch**4 * (a2 + tan2) ** 2)

    def g1(w):
        c = w[:, 2]
        return 2 / (1 + np.sqrt(1 + a2 * (1 - c * c) / (c * c)))

    g = g1(wi) * g1(wo)
    return d * g / (4 * wi[:, 2] * wo[:, 2]), np.sum(wi * h, axis=1)


def _inline_ggx_schlick(wi, wo):
    lobe, cd = _ggx_parts(wi, wo, 0.2)
    return lobe[:, None] * _schlick(cd, np.array([0.9, 0.6, 0.3]))


def _inline_ggx_conductor(wi, wo):
    lobe, cd = _ggx_parts(wi, wo, 0.2)
    eta = np.array([0.18, 0.42, 1.37])
    k = np.array([3.42, 2.35, 1.77])
    c = cd[:, None]
    n2 = (eta + 1j * k) ** 2
    s2 = 1 - c * c
    ct = np.sqrt(n2 - s2)
    rs = np.abs((c - ct) / (c + ct)) ** 2
    rp = np.abs((n2 * c - ct) / (n2 * c + ct)) ** 2
    return lobe[:, None] * 0.5 * (rs + rp)


def _inline_ggx_dielectric(wi, wo):
    lobe, cd = _ggx_parts(wi, wo, 0.2)
    eta = 1.5
    c = cd
    g = np.sqrt(eta * eta - 1 + c * c)
    f = 0.5 * (g - c) ** 2 / (g + c) ** 2 * (1 + ((c * (g + c) - 1) / (c * (g - c) + 1)) ** 2)
    return (lobe * f)[:, None]


def _beckmann_d(ch, a2):
    tan2 = (1 - ch * ch) / (ch * ch)
    return np.exp(-tan2 / a2) / (np.pi * a2 * ch**4)


def _inline_beckmann(wi, wo):
    alpha = 0.2
    h = _half(wi, wo)
    d = _beckmann_d(h[:, 2], alpha * alpha)

    def g1(w):  # Walter's rational approximation, the model's default
        c = w[:, 2]
        a = c / (alpha * np.sqrt(1 - c * c))
        return np.where(a < 1.6, (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a), 1.0)

    lobe = d * g1(wi) * g1(wo) / (4 * wi[:, 2] * wo[:, 2])
    return lobe[:, None] * _schlick(np.sum(wi * h, axis=1), np.array([0.9, 0.6, 0.3]))


def _inline_cook_torrance(wi, wo):
    m = 0.2
    h = _half(wi, wo)
    ch, ci, co = h[:, 2], wi[:, 2], wo[:, 2]
    vh = np.sum(wo * h, axis=1)
    g = np.minimum(1.0, np.minimum(2 * ch * co / vh, 2 * ch * ci / vh))
    lobe = _beckmann_d(ch, m * m) * g / (4 * ci * co)
    return lobe[:, None] * _schlick(vh, np.array([0.9, 0.6, 0.3]))


def _inline_ward(wi, wo):
    rs, ax, ay = np.array([0.1, 0.2, 0.3]), 0.15, 0.3
    h = wi + wo
    e = -((h[:, 0] / ax) ** 2 + (h[:, 1] / ay) ** 2) / h[:, 2] ** 2
    lobe = np.sum(h * h, axis=1) / (np.pi * ax * ay * h[:, 2] ** 4) * np.exp(e)
    return lobe[:, None] * rs


def _inline_oren_nayar(wi, wo):
    rho, sigma = np.array([0.2, 0.5, 0.8]), 0.5
    s2 = sigma * sigma
    a = 1 - 0.5 * s2 / (s2 + 0.33)
    b = 0.45 * s2 / (s2 + 0.09)
    ti, to = np.arccos(wi[:, 2]), np.arccos(wo[:, 2])
    pi_, po = np.arctan2(wi[:, 1], wi[:, 0]), np.arctan2(wo[:, 1], wo[:, 0])
    al, be = np.maximum(ti, to), np.minimum(ti, to)
    term = a + b * np.maximum(0, np.cos(pi_ - po)) * np.sin(al) * np.tan(be)
    return rho / np.pi * term[:, None]


def _inline_retro(wi, wo):
    rr, n = np.array([0.2, 0.3, 0.4]), 50.0
    d = np.maximum(np.sum(wi * wo, axis=1), 0.0)
    return rr * (n + 2) / (2 * np.pi) * (d**n)[:, None]


@dataclass(frozen=True)
class Case:
    label: str
    name: str
    options: dict[str, str]
    params: dict[str, Any]
    inline: Inline


RGB = [0.9, 0.6, 0.3]
BRDF_CASES: tuple[Case, ...] = (
    Case("lambert", "lambert", {}, {"rho": [0.2, 0.5, 0.8]}, _inline_lambert),
    Case(
        "phong-original",
        "phong-original",
        {},
        {"k_d": [0.05, 0.1, 0.15], "k_s": 1.0, "n": 50.0},
        _inline_phong_original,
    ),
    Case(
        "phong-reciprocal",
        "phong-reciprocal",
        {},
        {"k_d": [0.05, 0.1, 0.15], "k_s": 1.0, "n": 50.0},
        _inline_phong_reciprocal,
    ),
    Case(
        "phong",
        "phong",
        {},
        {"rho_d": [0.2, 0.3, 0.4], "rho_s": 0.3, "n": 50.0},
        _inline_phong,
    ),
    Case(
        "blinn-phong",
        "blinn-phong",
        {},
        {"rho_d": [0.2, 0.3, 0.4], "rho_s": 0.3, "n": 50.0},
        _inline_blinn_phong,
    ),
    Case("beckmann", "beckmann", {}, {"alpha": 0.2, "f0": RGB}, _inline_beckmann),
    Case("ggx", "ggx", {}, {"alpha": 0.2, "f0": RGB}, _inline_ggx_schlick),
    Case(
        "ggx(conductor)",
        "ggx",
        {"fresnel": "conductor"},
        {"alpha": 0.2, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
        _inline_ggx_conductor,
    ),
    Case(
        "ggx(dielectric)",
        "ggx",
        {"fresnel": "dielectric"},
        {"alpha": 0.2, "eta": 1.5},
        _inline_ggx_dielectric,
    ),
    Case("cook-torrance", "cook-torrance", {}, {"m": 0.2, "f0": RGB}, _inline_cook_torrance),
    Case(
        "ward",
        "ward",
        {},
        {"rho_s": [0.1, 0.2, 0.3], "alpha_x": 0.15, "alpha_y": 0.3},
        _inline_ward,
    ),
    Case(
        "oren-nayar",
        "oren-nayar",
        {},
        {"rho": [0.2, 0.5, 0.8], "roughness": 0.5},
        _inline_oren_nayar,
    ),
    Case("retro", "retro", {}, {"rho_r": [0.2, 0.3, 0.4], "n": 50.0}, _inline_retro),
)


@dataclass(frozen=True)
class BenchRow:
    """One model's figures: evaluations per second of gonio and of the inline formula."""

    label: str
    n: int
    model_s: float
    inline_s: float
    max_rel_diff: float

    @property
    def model_rate(self) -> float:
        return self.n / self.model_s

    @property
    def inline_rate(self) -> float:
        return self.n / self.inline_s

    @property
    def ratio(self) -> float:
        """gonio's time over the inline formula's (1.0 = no overhead)."""
        return self.model_s / self.inline_s

    def as_dict(self) -> dict[str, Any]:
        return {
            "model": self.label,
            "n": self.n,
            "model_evals_per_s": self.model_rate,
            "inline_evals_per_s": self.inline_rate,
            "ratio": self.ratio,
            "max_rel_diff": self.max_rel_diff,
        }


def _seconds(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def bench_brdf(
    n: int = 1_000_000,
    repeat: int = 3,
    only: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[BenchRow]:
    """Time every model against its inline formula on ``n`` direction pairs."""
    wi, wo = random_pairs(n)
    rows = []
    for case in BRDF_CASES:
        if only is not None and case.name != only and case.label != only:
            continue
        if progress is not None:
            progress(case.label)
        model = brdf.get(case.name, **case.options)
        with np.errstate(all="ignore"):  # the inline twin has no grazing guards
            ref = case.inline(wi, wo)
        got = model.eval(wi, wo, case.params)
        scale = np.maximum(np.abs(ref), 1e-300)
        ok = np.isfinite(ref)
        diff = float(np.max(np.abs(got - ref)[ok] / scale[ok])) if ok.any() else 0.0
        if diff > 1e-9:
            raise AssertionError(f"{case.label}: gonio and the inline formula differ by {diff:.3g}")
        model_t = inline_t = math.inf
        for _ in range(repeat):  # interleaved, so both sides see the same machine load
            model_t = min(model_t, _seconds(partial(model.eval, wi, wo, case.params)))
            with np.errstate(all="ignore"):
                inline_t = min(inline_t, _seconds(partial(case.inline, wi, wo)))
        rows.append(BenchRow(case.label, n, model_t, inline_t, diff))
    return rows


# --------------------------------------------------------------------------- the planner
#
# ``gonio bench plan`` times planning (reductions, inverse kinematics, ordering,
# via-points) on isotropic grids of about 1e3, 1e4 and 1e5 poses, and judges the
# order of the shipped full plan against its raster order and the Held-Karp
# bound, all in the same run.  Planning times exclude the bound, which is timed
# on its own: it is O(n^2) per iteration and only needed to judge an order.

#: The synthetic grids' phi_o step, degrees (0..354, folded to 0..180 by mirror symmetry).
_BENCH_PHI_STEP = 6.0


@dataclass(frozen=True)
class PlanBenchRow:
    """Planning one synthetic isotropic grid."""

    target: int
    poses: int
    raw: int
    planning_s: float
    ordered_s: float
    raster_s: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "target_poses": self.target,
            "poses": self.poses,
            "raw_pairs": self.raw,
            "planning_s": self.planning_s,
            "ordered_time_s": self.ordered_s,
            "raster_time_s": self.raster_s,
            "ordered_over_raster": self.ordered_s / self.raster_s if self.raster_s else None,
        }


@dataclass(frozen=True)
class PlanBenchFull:
    """The shipped full plan's order against raster order and the lower bound."""

    plan: str
    poses: int
    planning_s: float
    bound_s: float
    ordered_s: float
    raster_s: float
    lower_bound_s: float
    bound_method: str
    via_points: int

    @property
    def over_raster(self) -> float:
        return self.ordered_s / self.raster_s if self.raster_s else math.nan

    @property
    def over_bound(self) -> float:
        return self.ordered_s / self.lower_bound_s if self.lower_bound_s else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "plan": self.plan,
            "poses": self.poses,
            "planning_s": self.planning_s,
            "bound_compute_s": self.bound_s,
            "ordered_time_s": self.ordered_s,
            "raster_time_s": self.raster_s,
            "lower_bound_s": self.lower_bound_s,
            "lower_bound_method": self.bound_method,
            "ordered_over_raster": self.over_raster,
            "ordered_over_bound": self.over_bound,
            "raster_over_bound": self.raster_s / self.lower_bound_s if self.lower_bound_s else None,
            "via_points": self.via_points,
        }


def synthetic_plan(target: int) -> Any:
    """An isotropic, reciprocal, mirror-symmetric grid of about ``target`` poses.

    theta_i and theta_o take ``k`` values over 0..80 degrees and phi_o runs
    0..354 in 6 degree steps, so the classes number about ``k (k + 1) / 2 * 31``;
    ``k`` is chosen for about 10 % more classes than ``target``, as some are
    merged at the poles or unreachable near retroreflection.
    """
    from gonio.config import validate
    from gonio.plan import PlanFile, spec_from_file

    per_pair = 180.0 / _BENCH_PHI_STEP + 1.0
    k = max(2, math.ceil(math.sqrt(2.2 * target / per_pair)))
    theta = {"start_deg": 0.0, "stop_deg": 80.0, "count": k}
    data = {
        "plan": {"name": f"synthetic-{target}"},
        "sampling": {
            "scheme": "grid",
            "axes": [
                {"name": "theta_i", **theta},
                {"name": "theta_o", **theta},
                {"name": "phi_o", "start_deg": 0.0, "stop_deg": 354.0, "step_deg": _BENCH_PHI_STEP},
            ],
        },
        "symmetry": {"isotropic": True, "reciprocal": True, "mirror": True},
    }
    return spec_from_file(validate(f"<synthetic {target}>", data, PlanFile), None)


def bench_plan(
    rig_path: Any,
    plan_path: Any,
    sizes: tuple[int, ...] = (1_000, 10_000, 100_000),
    progress: Callable[[str], None] | None = None,
) -> tuple[list[PlanBenchRow], PlanBenchFull]:
    """Planning time on synthetic grids, and the full plan's order against its bounds."""
    from gonio import tour
    from gonio.plan import build_plan, load_plan
    from gonio.rig import Rig

    rig = Rig.from_toml(rig_path)
    rows = []
    for target in sizes:
        if progress is not None:
            progress(f"planning about {target:,} poses")
        spec = synthetic_plan(target)
        t0 = time.perf_counter()
        plan = build_plan(rig, spec, bound=False)
        elapsed = time.perf_counter() - t0
        rows.append(
            PlanBenchRow(target, plan.poses, plan.raw, elapsed, plan.ordered.time, plan.raster.time)
        )
    if progress is not None:
        progress(f"planning {plan_path}")
    spec = load_plan(plan_path)
    t0 = time.perf_counter()
    plan = build_plan(rig, spec, bound=False)
    planning = time.perf_counter() - t0
    if progress is not None:
        progress("computing the lower bound")
    metric = tour.Metric(rig.motion_ramp, spec.settle)
    x = plan.ordered.joints * rig.motion_scale
    t0 = time.perf_counter()
    bound = tour.lower_bound(x, metric, upper=metric.path(x), iterations=spec.bound_iterations)
    bound_s = time.perf_counter() - t0
    full = PlanBenchFull(
        plan=spec.name,
        poses=plan.poses,
        planning_s=planning,
        bound_s=bound_s,
        ordered_s=plan.ordered.time,
        raster_s=plan.raster.time,
        lower_bound_s=bound.value,
        bound_method=bound.method,
        via_points=sum(len(v) for v in plan.vias),
    )
    return rows, full
