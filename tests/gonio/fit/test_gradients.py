"""Every model's analytic gradient against central finite differences of ``Model.eval``.

The reference is computed here from the public ``eval`` (the code path that
does not share the gradients' formulas): a central difference with a step of
1e-6 relative, which is accurate to about 1e-9 of the function's scale.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gonio import brdf
from gonio.brdf.base import Model
from gonio.brdf.lambert import Lambert

# (model name, options, params): every family, every Fresnel form, sums, and the extremes.
GRADIENT_CASES = [
    ("lambert", {}, {"rho": [0.2, 0.5, 0.8]}),
    ("phong-original", {}, {"k_d": [0.05, 0.1], "k_s": 2.0, "n": 30.0}),
    ("phong-reciprocal", {}, {"k_d": 0.1, "k_s": [2.0, 3.0], "n": 30.0}),
    ("phong", {}, {"rho_d": [0.2, 0.3], "rho_s": 0.4, "n": 30.0}),
    ("phong", {}, {"rho_d": 0.1, "rho_s": [0.5, 0.6], "n": 1e4}),
    ("blinn-phong", {}, {"rho_d": [0.2, 0.3], "rho_s": 0.4, "n": 30.0}),
    ("blinn-phong", {}, {"rho_d": 0.1, "rho_s": 0.5, "n": 1e4}),
    ("blinn-phong", {}, {"rho_d": 0.1, "rho_s": 0.5, "n": 0.05}),
    ("ggx", {}, {"alpha": 0.3, "f0": [0.9, 0.6, 0.3]}),
    ("ggx", {}, {"alpha": 0.005, "f0": [0.95, 0.5]}),
    ("ggx", {"fresnel": "conductor"}, {"alpha": 0.2, "eta": [0.18, 1.37], "k": [3.42, 1.77]}),
    ("ggx", {"fresnel": "dielectric"}, {"alpha": 0.3, "eta": 1.5}),
    ("beckmann", {}, {"alpha": 0.3, "f0": [0.9, 0.6, 0.3]}),
    ("beckmann", {}, {"alpha": 0.005, "f0": 0.9}),
    ("beckmann", {"g1": "exact"}, {"alpha": 0.3, "f0": 0.5}),
    ("beckmann", {"g1": "exact"}, {"alpha": 0.005, "f0": 0.5}),
    ("beckmann", {"fresnel": "dielectric"}, {"alpha": 0.3, "eta": 1.5}),
    ("cook-torrance", {}, {"m": 0.3, "f0": [0.9, 0.3]}),
    ("ward", {}, {"rho_s": [0.1, 0.3], "alpha_x": 0.2}),
    ("ward", {}, {"rho_s": 0.3, "alpha_x": 0.1, "alpha_y": 0.4}),
    ("oren-nayar", {}, {"rho": [0.2, 0.8], "roughness": 0.5}),
    ("retro", {}, {"rho_r": [0.2, 0.4], "n": 30.0}),
    ("retro", {}, {"rho_r": 0.3, "n": 1e4}),
    ("lambert+ggx", {}, {"rho": [0.1, 0.3], "alpha": 0.2, "f0": 0.04}),
    ("ggx+beckmann", {}, {"alpha": 0.05, "f0": 0.5, "beckmann.alpha": 0.4, "beckmann.f0": 0.1}),
    ("lambert+retro", {}, {"rho": 0.3, "rho_r": [0.4, 0.5], "n": 50.0}),
]


def case_id(case):
    name, options, params = case
    opts = ",".join(f"{v}" for v in options.values())
    extreme = [f"{k}={v:g}" for k, v in params.items() if k in ("alpha", "n") and v in (0.005, 1e4)]
    return "-".join([name, *([opts] if opts else []), *extreme])


def pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random pairs, a third of them at grazing angles, some exactly on the mirror direction."""

    def dirs(lo: float, hi: float, k: int) -> np.ndarray:
        t = rng.uniform(lo, hi, k)
        p = rng.uniform(0.0, 2.0 * math.pi, k)
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=1)

    k = n // 3
    wi = np.vstack([dirs(0.0, 1.4, n - k), dirs(1.5, math.pi / 2 - 1e-6, k)])
    wo = np.vstack([dirs(0.0, 1.4, n - k), dirs(1.5, math.pi / 2 - 1e-6, k)])
    mirror = slice(0, n // 10)
    wo[mirror] = wi[mirror] * np.array([-1.0, -1.0, 1.0])  # on the specular peak
    near = slice(n // 10, n // 5)
    wo[near] = wi[near] * np.array([-1.0, -1.0, 1.0]) + rng.normal(0, 0.01, (n // 5 - n // 10, 3))
    wo[near, 2] = np.abs(wo[near, 2])
    wo[near] /= np.linalg.norm(wo[near], axis=1, keepdims=True)
    return wi, wo


def central_difference(model: Model, wi, wo, params: dict, name: str) -> np.ndarray:
    x = np.asarray(params[name], dtype=np.float64)
    h = 1e-6 * np.maximum(np.abs(x), 1e-3)
    up, down = dict(params), dict(params)
    up[name] = (x + h).tolist()
    down[name] = (x - h).tolist()
    diff = model.eval(wi, wo, up) - model.eval(wi, wo, down)
    return diff / (2.0 * h)


@pytest.mark.parametrize("case", GRADIENT_CASES, ids=case_id)
def test_analytic_gradient_matches_central_differences(case):
    name, options, params = case
    model = brdf.get(name, **options)
    wi, wo = pairs(np.random.default_rng(11), 1500)
    value, grads = model.eval_grad(wi, wo, params)
    np.testing.assert_allclose(value, model.eval(wi, wo, params), rtol=1e-9, atol=1e-300)
    assert set(grads) == set(params)
    for pname in params:
        fd = central_difference(model, wi, wo, params, pname)
        g = grads[pname]
        assert g.shape == value.shape
        assert np.all(np.isfinite(g))
        x = np.max(np.abs(np.asarray(params[pname], dtype=np.float64)))
        scale = np.max(np.abs(value), axis=0) / max(x, 1e-3)  # per channel, 1/sr per unit
        bad = np.abs(g - fd) > 1e-6 * (np.abs(fd) + scale)
        assert not bad.any(), (
            f"{pname}: {int(bad.sum())} of {bad.size} differ; first analytic "
            f"{g[bad][0]!r} vs finite difference {fd[bad][0]!r}"
        )


def test_gradient_is_zero_below_the_horizon_like_the_value():
    model = brdf.get("lambert+ggx")
    wi = np.array([[0.6, 0.0, 0.8], [0.6, 0.0, -0.8], [0.0, 0.6, 0.8]])
    wo = np.array([[-0.6, 0.0, 0.8], [-0.6, 0.0, 0.8], [0.0, 0.6, -0.8]])
    value, grads = model.eval_grad(wi, wo, {"rho": 0.3, "alpha": 0.2, "f0": 0.5})
    assert value[0, 0] > 0.0
    for g in grads.values():
        assert g[0, 0] != 0.0
        assert np.all(g[1:] == 0.0)


def test_a_per_channel_gradient_acts_on_its_own_channel_only():
    # d f_c / d f0_c: changing f0 of channel 0 must not move channel 1 (checked by eval).
    model = brdf.get("ggx")
    wi, wo = pairs(np.random.default_rng(3), 200)
    p = {"alpha": 0.2, "f0": [0.3, 0.7]}
    _, grads = model.eval_grad(wi, wo, p)
    bumped = model.eval(wi, wo, {"alpha": 0.2, "f0": [0.3 + 1e-6, 0.7]})
    base = model.eval(wi, wo, p)
    np.testing.assert_array_equal(bumped[:, 1], base[:, 1])
    np.testing.assert_allclose((bumped[:, 0] - base[:, 0]) / 1e-6, grads["f0"][:, 0], rtol=1e-6)


def test_grazing_mirror_pairs_keep_finite_gradients_at_the_sharpest_lobes():
    # 1e-7 rad from the horizon, exactly on the mirror direction, alpha at its lower bound.
    t = math.pi / 2 - 1e-7
    wi = np.array([[math.sin(t), 0.0, math.cos(t)]])
    wo = wi * np.array([-1.0, -1.0, 1.0])
    for name, params in (
        ("ggx", {"alpha": 1e-4, "f0": 0.9}),
        ("beckmann", {"alpha": 1e-4, "f0": 0.9}),
        ("phong", {"rho_d": 0.1, "rho_s": 0.5, "n": 1e6}),
        ("blinn-phong", {"rho_d": 0.1, "rho_s": 0.5, "n": 1e6}),
    ):
        value, grads = brdf.get(name).eval_grad(wi, wo, params)
        assert np.all(np.isfinite(value)), name
        for pname, g in grads.items():
            assert np.all(np.isfinite(g)), (name, pname)


class _NoAnalyticGradient(Lambert):
    """Lambert without its analytic derivative: the base class's finite difference applies."""

    name = "lambert-fd"

    def _value_grad(self, pair, p, c):
        return Model._value_grad(self, pair, p, c)


def test_a_model_without_analytic_gradient_falls_back_to_central_differences():
    wi, wo = pairs(np.random.default_rng(5), 50)
    value, grads = _NoAnalyticGradient().eval_grad(wi, wo, {"rho": [0.2, 1.0]})
    np.testing.assert_allclose(grads["rho"], np.full((50, 2), 1.0 / math.pi), rtol=1e-9)
    np.testing.assert_allclose(value[:, 1], 1.0 / math.pi, rtol=1e-15)
