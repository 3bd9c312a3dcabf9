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
