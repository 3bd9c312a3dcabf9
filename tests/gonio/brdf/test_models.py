"""Every model against its textbook form, and the properties each one must have."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.brdf_cases import CONFIGS, build, config_id, direction, hemisphere
from support.brdf_reference import reference

from gonio import brdf

SINGLE = [c for c in CONFIGS if "+" not in c[0]]
RECIPROCAL = [c for c in CONFIGS if brdf.get(c[0], **c[1]).reciprocal]
ISOTROPIC = [c for c in CONFIGS if "alpha_y" not in c[2]]


def moderate_pairs(n: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Random pairs with theta in [0.05, 1.4] rad, where the textbook forms are accurate."""
    rng = np.random.default_rng(seed)

    def dirs():
        t = rng.uniform(0.05, 1.4, n)
        p = rng.uniform(0, 2 * math.pi, n)
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=1)

    return dirs(), dirs()


@pytest.mark.parametrize("config", SINGLE, ids=config_id)
def test_model_matches_its_textbook_form(config):
    name, options, params = config
    model, _ = build(config)
    wi, wo = moderate_pairs(2000)
    got = model.eval(wi, wo, params)
    with np.errstate(all="ignore"):
        want = reference(name, options, params, wi, wo)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-300)


def test_ggx_at_normal_incidence_is_f0_over_4_pi_alpha_squared():
    n = np.array([0.0, 0.0, 1.0])
    for alpha in (1e-4, 0.01, 0.3, 1.0):
        f = brdf.get("ggx").eval(n, n, {"alpha": alpha, "f0": 0.04})[0, 0]
        assert f == pytest.approx(0.04 / (4 * math.pi * alpha**2), rel=1e-12)


def test_beckmann_on_its_specular_peak_with_the_sharpest_alpha():
    # theta_h = 0 exactly: D = 1/(pi alpha^2); G1 at 30 degrees is 1 to double precision.
    wi, wo = direction(math.radians(30), 0.0), direction(math.radians(30), math.pi)
    alpha = 1e-4
    f = brdf.get("beckmann").eval(wi, wo, {"alpha": alpha, "f0": 1.0})[0, 0]
    c = math.cos(math.radians(30))
    assert f == pytest.approx(1 / (math.pi * alpha**2) / (4 * c * c), rel=1e-9)


def test_lambert_is_rho_over_pi_everywhere_above_the_horizon():
    wi, wo = hemisphere(100, 1), hemisphere(100, 2)
    f = brdf.get("lambert").eval(wi, wo, {"rho": [0.25, 0.5]})
    np.testing.assert_array_equal(f, np.tile([0.25 / math.pi, 0.5 / math.pi], (100, 1)))


def test_retro_peaks_back_toward_the_light():
    w = direction(0.6, 1.0)
    f = brdf.get("retro").eval(w, w, {"rho_r": 0.5, "n": 100.0})[0, 0]
    assert f == pytest.approx(0.5 * 102 / (2 * math.pi), rel=1e-14)
    mirror = direction(0.6, 1.0 + math.pi)
    assert brdf.get("retro").eval(w, mirror, {"rho_r": 0.5, "n": 100.0})[0, 0] < 1e-10


def test_oren_nayar_brightens_toward_retroreflection():
    m, p = brdf.get("oren-nayar"), {"rho": 0.8, "roughness": 0.5}
    wi = direction(1.0, 0.0)
    back = m.eval(wi, direction(1.0, 0.0), p)[0, 0]
    forward = m.eval(wi, direction(1.0, math.pi), p)[0, 0]
    assert back > forward > 0
    # With zero roughness it is Lambertian.
    flat = m.eval(wi, direction(1.0, 0.0), {"rho": 0.8, "roughness": 0.0})[0, 0]
    assert flat == pytest.approx(0.8 / math.pi, rel=1e-15)


@pytest.mark.parametrize("config", CONFIGS, ids=config_id)
def test_zero_wherever_either_direction_is_at_or_below_the_horizon(config):
    model, params = build(config)
    up = hemisphere(50, 3)
    down = hemisphere(50, 4, lower=True)
    grazing = np.stack([direction(math.pi / 2, 0.1 * k) for k in range(50)])
    grazing[:, 2] = 0.0  # exactly on the horizon
    for wi, wo in ((up, down), (down, up), (down, down), (grazing, up), (up, grazing)):
        f = model.eval(wi, wo, params)
        assert np.all(f == 0.0)


@pytest.mark.parametrize("config", CONFIGS, ids=config_id)
def test_non_negative_and_finite_on_random_pairs(config):
    model, params = build(config)
    wi = np.concatenate([hemisphere(3000, 5), hemisphere(500, 6, lower=True)])
    wo = np.concatenate([hemisphere(3000, 7), hemisphere(500, 8)])
    f = model.eval(wi, wo, params)
    assert np.all(np.isfinite(f))
    assert np.all(f >= 0.0)


angles = st.tuples(
    st.floats(0.0, math.pi / 2 - 1e-9, allow_nan=False),
    st.floats(0.0, 2 * math.pi, allow_nan=False),
)


@pytest.mark.parametrize("config", RECIPROCAL, ids=config_id)
@settings(max_examples=60, deadline=None)
@given(a=angles, b=angles)
def test_reciprocal_models_are_symmetric_in_their_directions(config, a, b):
    model, params = build(config)
    wi, wo = direction(*a), direction(*b)
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        f = model.eval(wi, wo, params)
        g = model.eval(wo, wi, params)
    np.testing.assert_allclose(f, g, rtol=1e-9, atol=1e-290)


def test_phong_original_is_not_reciprocal():
    model = brdf.get("phong-original")
    assert not model.reciprocal
    p = {"k_d": 0.0, "k_s": 1.0, "n": 5.0}
    wi, wo = direction(1.2, 0.0), direction(0.3, math.pi)
    f, g = model.eval(wi, wo, p)[0, 0], model.eval(wo, wi, p)[0, 0]
    # The lobe is symmetric, the 1/cos theta_i is not: f/g = cos theta_o / cos theta_i.
    assert f / g == pytest.approx(math.cos(0.3) / math.cos(1.2), rel=1e-12)
    assert f > 2 * g


@pytest.mark.parametrize("config", ISOTROPIC, ids=config_id)
@settings(max_examples=40, deadline=None)
@given(a=angles, b=angles, turn=st.floats(0.0, 2 * math.pi))
def test_isotropic_models_are_unchanged_by_rotation_about_the_normal(config, a, b, turn):
    model, params = build(config)
    assert model.is_isotropic(params)
    wi, wo = direction(*a), direction(*b)
    wi2, wo2 = direction(a[0], a[1] + turn), direction(b[0], b[1] + turn)
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        f, g = model.eval(wi, wo, params), model.eval(wi2, wo2, params)
    np.testing.assert_allclose(f, g, rtol=1e-8, atol=1e-290)


def test_anisotropic_ward_changes_under_rotation_and_isotropic_ward_does_not():
    model = brdf.get("ward")
    aniso = {"rho_s": 0.2, "alpha_x": 0.1, "alpha_y": 0.4}
    assert not model.is_isotropic(aniso)
    # The half vector leans 0.2 rad off the normal: along x in the first pair, along y
    # in the second, the same pair turned by 90 degrees.
    wi, wo = direction(0.3, 0.0), direction(0.7, math.pi)
    wi2, wo2 = direction(0.3, math.pi / 2), direction(0.7, 3 * math.pi / 2)
    a, b = model.eval(wi, wo, aniso)[0, 0], model.eval(wi2, wo2, aniso)[0, 0]
    assert a < 0.1 * b  # the lobe is much narrower along x
    iso = {"rho_s": 0.2, "alpha_x": 0.1}
    assert model.eval(wi, wo, iso)[0, 0] == pytest.approx(model.eval(wi2, wo2, iso)[0, 0])


# --- the stiff and extreme grid ---------------------------------------------------------

THETAS = [0.0, 1e-8, 0.3, 1.0, math.radians(89), math.radians(89.999), math.pi / 2]
PHIS = [0.0, 0.7, math.pi, 4.0]


def extreme_pairs() -> tuple[np.ndarray, np.ndarray]:
    dirs = []
    for t in THETAS:
        for p in PHIS:
            d = direction(t, p)
            if t == math.pi / 2:
                d[2] = 0.0  # exactly on the horizon
            dirs.append(d)
    dirs = np.array(dirs)
    below = dirs.copy()
    below[:, 2] = -np.maximum(below[:, 2], 1e-3)
    everything = np.concatenate([dirs, below])
    wi = np.repeat(everything, len(everything), axis=0)
    wo = np.tile(everything, (len(everything), 1))
    # Exact mirror configurations and w_i = w_o are in the grid; add the mirror of each.
    mirror = dirs * np.array([-1.0, -1.0, 1.0])
    return np.concatenate([wi, dirs, dirs]), np.concatenate([wo, mirror, dirs])


N_VALUES = [0.01, 1.0, 1e4, 1e6]
ALPHAS = [1e-4, 1e-3, 0.01, 0.5, 1.0]
EXTREMES = (
    [("phong-original", {}, {"k_d": 0.1, "k_s": 1e7, "n": n}) for n in N_VALUES]
    + [("phong-reciprocal", {}, {"k_d": 1.0, "k_s": 1e7, "n": n}) for n in N_VALUES]
    + [("phong", {}, {"rho_d": 0.5, "rho_s": 0.5, "n": n}) for n in N_VALUES]
    + [("blinn-phong", {}, {"rho_d": 0.5, "rho_s": 0.5, "n": n}) for n in N_VALUES]
    + [("retro", {}, {"rho_r": 1.0, "n": n}) for n in N_VALUES]
    + [(d, {}, {"alpha": a, "f0": [0.0, 1.0]}) for d in ("ggx", "beckmann") for a in ALPHAS]
    + [("beckmann", {"g1": "exact"}, {"alpha": a, "f0": 1.0}) for a in ALPHAS]
    + [("cook-torrance", {}, {"m": a, "f0": [0.0, 1.0]}) for a in ALPHAS]
    + [
        (d, {"fresnel": "conductor"}, {"alpha": a, "eta": [0.01, 1.0, 10.0], "k": [0, 10, 20]})
        for d in ("ggx", "beckmann")
        for a in ALPHAS
    ]
    + [
        ("ggx", {"fresnel": "dielectric"}, {"alpha": a, "eta": e})
        for a in ALPHAS
        for e in (1.0, 1.0 + 1e-12, 1.5, 4.0)
    ]
    + [
        ("ward", {}, {"rho_s": 1.0, "alpha_x": ax, "alpha_y": ay})
        for ax in (1e-4, 1.0)
        for ay in (1e-4, 1.0)
    ]
    + [("oren-nayar", {}, {"rho": 1.0, "roughness": r}) for r in (0.0, math.pi / 2)]
)


def grazing_mirror_pairs() -> tuple[np.ndarray, np.ndarray]:
    """Mirror pairs a hair above the horizon, down to the smallest denormal cosine."""
    z = np.array([1e-20, 1e-100, 1e-160, 1e-200, 1e-300, 5e-324])
    wi = np.stack([np.ones_like(z), np.zeros_like(z), z], axis=1)
    wo = wi * np.array([-1.0, -1.0, 1.0])
    return wi, wo


def extreme_id(case):
    name, options, params = case
    return f"{name}-{options}-{params}"


@pytest.mark.parametrize("case", EXTREMES, ids=extreme_id)
def test_no_nan_inf_or_floating_point_exception_on_the_extreme_grid(case):
    name, options, params = case
    wi, wo = extreme_pairs()
    f = brdf.get(name, **options).eval(wi, wo, params)
    assert np.all(np.isfinite(f))
    assert np.all(f >= 0.0)
    assert np.all(f[(wi[:, 2] <= 0) | (wo[:, 2] <= 0)] == 0.0)
    gi, go = grazing_mirror_pairs()
    g = brdf.get(name, **options).eval(gi, go, params)
    assert np.all(np.isfinite(g))
    assert np.all(g >= 0.0)


def test_a_grazing_mirror_pair_below_the_cosine_floor_is_still_on_the_specular_peak():
    # cos theta = 1e-300: the half vector is the normal, G1/cos -> 2/alpha, F -> 1,
    # so f -> D(0) (2/alpha)^2 / 4 = 1 / (pi alpha^4).
    wi, wo = grazing_mirror_pairs()
    alpha = 0.1
    f = brdf.get("ggx").eval(wi, wo, {"alpha": alpha, "f0": 0.04})[:, 0]
    np.testing.assert_allclose(f[1:], 1 / (math.pi * alpha**4), rtol=1e-12)


@pytest.mark.parametrize("config", SINGLE, ids=config_id)
def test_values_are_continuous_as_parameters_approach_their_bounds(config):
    """A step of 1e-7 (relative for log-scaled parameters) away from a bound moves f by
    at most 1e-4 of its size (at the bound or at ordinary parameters): no jump, no
    blow-up at the bound itself."""
    model, params = build(config)
    wi, wo = moderate_pairs(200, seed=11)
    typical = np.max(np.abs(model.eval(wi, wo, params)))
    for spec in model.param_spec:
        if spec.name not in params and spec.optional:
            continue
        for bound, sign in ((spec.lower, 1.0), (spec.upper, -1.0)):
            if spec.scale == "log":
                inside = bound * (1.0 + sign * 1e-7)
            else:
                inside = bound + sign * 1e-7 * max(1.0, abs(bound))
            f_at = model.eval(wi, wo, dict(params, **{spec.name: bound}))
            f_in = model.eval(wi, wo, dict(params, **{spec.name: inside}))
            assert np.all(np.isfinite(f_at))
            scale = max(np.max(np.abs(f_at)), np.max(np.abs(f_in)), typical)
            assert np.max(np.abs(f_in - f_at)) <= 1e-4 * scale, (spec.name, bound)


def test_dielectric_microfacet_fades_to_zero_as_eta_approaches_one():
    model = brdf.get("ggx", fresnel="dielectric")
    wi, wo = direction(0.4, 0.0), direction(0.5, 3.0)
    values = [model.eval(wi, wo, {"alpha": 0.3, "eta": 1 + e})[0, 0] for e in (1e-3, 1e-6, 1e-9)]
    assert values[0] > values[1] > values[2] > 0
    assert values[1] < 1e-10
    assert model.eval(wi, wo, {"alpha": 0.3, "eta": 1.0})[0, 0] == 0.0
