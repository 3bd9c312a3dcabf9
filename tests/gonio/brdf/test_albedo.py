"""Directional albedo: the notes' exercise, energy conservation, and sharp lobes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.brdf_cases import direction

from gonio import brdf
from gonio.errors import ModelError

NORMAL = np.array([0.0, 0.0, 1.0])
VIEWS_DEG = (0, 10, 30, 45, 60, 75, 85, 89, 89.9)


def view(deg: float) -> np.ndarray:
    return direction(math.radians(deg), 0.3)


def brute_force(model, params, wo, n=1500):
    """Midpoint rule in (cos theta, phi): slow and dumb, an independent check for broad lobes."""
    mu = (np.arange(n) + 0.5) / n
    phi = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * math.pi
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - m * m)
    wi = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    f = model.eval(wi, wo, params)
    return (f * m.reshape(-1, 1)).sum(axis=0) * (1 / n) * (math.pi / n)


@pytest.mark.parametrize("n", [1.0, 10.0, 100.0, 1e3, 1e4])
def test_phong_reciprocal_reproduces_the_notes_exercise(n):
    # Seen along the normal: albedo = k_d pi + k_s 2 pi / (n + 2).
    k_d, k_s = 0.05, 0.8
    a = brdf.albedo(brdf.get("phong-reciprocal"), {"k_d": k_d, "k_s": k_s, "n": n}, NORMAL)
    assert a[0] == pytest.approx(k_d * math.pi + k_s * 2 * math.pi / (n + 2), rel=1e-4)


def test_lambert_albedo_is_rho_from_every_view():
    for deg in VIEWS_DEG:
        a = brdf.albedo(brdf.get("lambert"), {"rho": [0.2, 0.9]}, view(deg))
        np.testing.assert_allclose(a, [0.2, 0.9], rtol=1e-10)


def test_normalised_lobes_have_exactly_their_albedo_along_the_normal():
    for name, params, expected in (
        ("phong", {"rho_d": 0.3, "rho_s": 0.6, "n": 1e4}, 0.9),
        ("retro", {"rho_r": 0.7, "n": 1e5}, 0.7),
        ("ward", {"rho_s": 0.8, "alpha_x": 1e-3}, 0.8),
    ):
        a = brdf.albedo(brdf.get(name), params, NORMAL)
        assert a[0] == pytest.approx(expected, rel=1e-4), name


def test_a_near_mirror_microfacet_lobe_integrates_to_its_fresnel_reflectance():
    for alpha in (1e-4, 1e-3):
        for name in ("ggx", "beckmann"):
            a = brdf.albedo(brdf.get(name), {"alpha": alpha, "f0": 0.5}, NORMAL)
            assert a[0] == pytest.approx(0.5, rel=1e-4), (name, alpha)


@pytest.mark.parametrize(
    ("name", "options", "params", "deg"),
    [
        ("ggx", {}, {"alpha": 0.5, "f0": [0.9, 0.3]}, 57),
        ("beckmann", {"fresnel": "conductor"}, {"alpha": 0.4, "eta": 0.2, "k": 3.0}, 30),
        ("oren-nayar", {}, {"rho": 0.8, "roughness": 1.0}, 70),
        ("cook-torrance", {}, {"m": 0.6, "f0": 0.5}, 45),
        ("blinn-phong", {}, {"rho_d": 0.2, "rho_s": 0.5, "n": 3.0}, 20),
    ],
)
def test_quadrature_agrees_with_brute_force_for_broad_lobes(name, options, params, deg):
    model = brdf.get(name, **options)
    wo = view(deg)
    np.testing.assert_allclose(
        brdf.albedo(model, params, wo), brute_force(model, params, wo), rtol=2e-4
    )


def test_a_sum_integrates_term_by_term():
    model = brdf.get("lambert+retro")
    a = brdf.albedo(model, {"rho": 0.3, "rho_r": 0.5, "n": 1e4}, NORMAL)
    assert a[0] == pytest.approx(0.8, rel=1e-4)


def max_albedo(name, grid, options=None):
    model = brdf.get(name, **(options or {}))
    return max(float(np.max(brdf.albedo(model, p, view(d)))) for p in grid for d in VIEWS_DEG)


ALPHAS = (1e-4, 1e-3, 0.01, 0.1, 0.3, 1.0)
ENERGY_CASES = [
    ("lambert", None, [{"rho": 1.0}]),
    (
        "phong",
        None,
        [{"rho_d": d, "rho_s": 1 - d, "n": n} for d in (0.0, 0.5) for n in (0.01, 1, 10, 1e3, 1e6)],
    ),
    ("retro", None, [{"rho_r": 1.0, "n": n} for n in (0.01, 1, 10, 1e3, 1e6)]),
    ("ggx", None, [{"alpha": a, "f0": 1.0} for a in ALPHAS]),
    ("beckmann", None, [{"alpha": a, "f0": 1.0} for a in ALPHAS]),
    (
        "ggx",
        {"fresnel": "conductor"},
        [{"alpha": a, "eta": e, "k": k} for a in (1e-3, 0.3) for e in (0.01, 10) for k in (0, 10)],
    ),
    ("ggx", {"fresnel": "dielectric"}, [{"alpha": a, "eta": 4.0} for a in ALPHAS]),
    ("beckmann", {"fresnel": "dielectric"}, [{"alpha": a, "eta": 4.0} for a in ALPHAS]),
    ("cook-torrance", None, [{"m": a, "f0": 1.0} for a in ALPHAS]),
    (
        "ward",
        None,
        [{"rho_s": 1.0, "alpha_x": a} for a in ALPHAS]
        + [{"rho_s": 1.0, "alpha_x": 0.05, "alpha_y": 0.5}],
    ),
]


@pytest.mark.parametrize(("name", "options", "grid"), ENERGY_CASES, ids=lambda v: str(v)[:40])
def test_energy_conserving_models_never_reflect_more_than_they_receive(name, options, grid):
    assert max_albedo(name, grid, options) <= 1.0 + 1e-6


def test_beckmann_with_the_exact_smith_term_conserves_energy_too():
    grid = [{"alpha": a, "f0": 1.0} for a in ALPHAS]
    assert max_albedo("beckmann", grid, {"g1": "exact"}) <= 1.0 + 1e-6


def test_phong_reciprocal_can_reflect_more_than_it_receives():
    a = brdf.albedo(brdf.get("phong-reciprocal"), {"k_d": 0.3, "k_s": 1.0, "n": 1.0}, NORMAL)
    assert a[0] > 1.5  # 0.3 pi + 2 pi / 3 = 3.04


def test_blinn_phong_maximum_albedo_is_the_readme_figure():
    grid = [{"rho_d": 0.0, "rho_s": 1.0, "n": n} for n in (0.01, 0.5, 1, 3, 10, 100, 1e4, 1e6)]
    # README: 1.000 (along the normal its normalisation is exact; elsewhere lower).
    assert max_albedo("blinn-phong", grid) == pytest.approx(1.0, abs=5e-4)


def test_oren_nayar_maximum_albedo_is_the_readme_figure():
    # README: 1.015 for rho = 1, roughness 0.2 rad, seen at grazing (theta_o -> 90 deg).
    model = brdf.get("oren-nayar")
    grid = [{"rho": 1.0, "roughness": r} for r in (0.0, 0.1, 0.2, 0.3, 0.5, 1.0, math.pi / 2)]
    views = [direction(math.radians(d), 0.0) for d in (0, 30, 60, 85, 89.9, 89.999)]
    best = max(float(brdf.albedo(model, p, w)[0]) for p in grid for w in views)
    assert best == pytest.approx(1.015, abs=1e-3)


def test_albedo_is_zero_below_the_horizon_and_vectorises_over_views():
    m, p = brdf.get("lambert"), {"rho": 0.5}
    assert brdf.albedo(m, p, [0.0, 0.0, -1.0])[0] == 0.0
    many = brdf.albedo(m, p, np.stack([NORMAL, view(60), [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(many[:, 0], [0.5, 0.5, 0.0], rtol=1e-12)


def test_albedo_normalises_the_view_direction_and_rejects_bad_ones():
    m, p = brdf.get("lambert"), {"rho": 0.5}
    assert brdf.albedo(m, p, [0.0, 0.0, 7.0])[0] == pytest.approx(0.5)
    with pytest.raises(ModelError, match="zero vector"):
        brdf.albedo(m, p, [0.0, 0.0, 0.0])
    with pytest.raises(ModelError, match="shape"):
        brdf.albedo(m, p, [0.0, 1.0])
    with pytest.raises(ModelError, match="at least 64"):
        brdf.albedo(m, p, NORMAL, n_samples=10)
