"""fit() recovers known parameters: exactly from noiseless samples, within its stated
uncertainty from noisy ones, and from distant starts on the stiff and extreme cases."""

from __future__ import annotations

import numpy as np
import pytest

from gonio import bench_fit, brdf
from gonio.fit import fit

# (model, options, truth, lobe width for sampling, fit keywords): one of every family.
FAMILIES = [
    ("lambert", {}, {"rho": [0.2, 0.5, 0.8]}, None, {}),
    ("phong-original", {}, {"k_d": [0.05, 0.1, 0.15], "k_s": 2.0, "n": 30.0}, 0.2, {}),
    ("phong-reciprocal", {}, {"k_d": 0.1, "k_s": [2.0, 1.0, 0.5], "n": 30.0}, 0.2, {}),
    ("phong", {}, {"rho_d": [0.2, 0.3, 0.4], "rho_s": [0.4, 0.3, 0.2], "n": 30.0}, 0.2, {}),
    ("blinn-phong", {}, {"rho_d": [0.2, 0.3, 0.4], "rho_s": 0.3, "n": 60.0}, 0.2, {}),
    ("beckmann", {}, {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}, 0.2, {}),
    ("beckmann", {"g1": "exact"}, {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}, 0.2, {}),
    ("beckmann", {"fresnel": "dielectric"}, {"alpha": 0.25, "eta": 1.6}, 0.25, {}),
    ("ggx", {}, {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}, 0.2, {}),
    (
        "ggx",
        {"fresnel": "conductor"},
        {"alpha": 0.2, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
        0.2,
        {},
    ),
    ("ggx", {"fresnel": "dielectric"}, {"alpha": 0.25, "eta": 1.6}, 0.25, {}),
    ("cook-torrance", {}, {"m": 0.25, "f0": [0.9, 0.6, 0.3]}, 0.25, {}),
    ("ward", {}, {"rho_s": [0.1, 0.2, 0.3], "alpha_x": 0.15}, 0.15, {}),
    (
        "ward",
        {},
        {"rho_s": [0.1, 0.2, 0.3], "alpha_x": 0.1, "alpha_y": 0.3},
        0.2,
        {"start": {"alpha_y": 0.2}},
    ),
    ("oren-nayar", {}, {"rho": [0.2, 0.5, 0.8], "roughness": 0.5}, None, {}),
    ("retro", {}, {"rho_r": [0.2, 0.3, 0.4], "n": 30.0}, None, {}),
    ("lambert+ggx", {}, {"rho": [0.1, 0.2, 0.3], "alpha": 0.1, "f0": [0.04, 0.05, 0.06]}, 0.1, {}),
    ("lambert+retro", {}, {"rho": [0.1, 0.2, 0.3], "rho_r": 0.4, "n": 50.0}, None, {}),
]


def family_id(case):
    name, options, truth, _, _ = case
    tag = "-aniso" if "alpha_y" in truth else ""
    return name + "".join(f"-{v}" for v in options.values()) + tag


@pytest.mark.parametrize("case", FAMILIES, ids=family_id)
def test_noiseless_samples_give_back_the_true_parameters(case, sim, relerr):
    name, options, truth, width, kwargs = case
    model = brdf.get(name, **options)
    samples = sim(model, truth, n=3000, width=width)
    result = fit(samples, model, **kwargs)
    assert relerr(result.params, truth) < 1e-7
    assert result.converged
    assert result.errors["chi2_red"] < 1e-10


# Noisy recovery: the normalised errors (fitted - true) / reported sigma over several
# seeds must scatter like a standard normal; their RMS is checked against 1.
NOISY = [
    ("ggx", {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}, "wls"),
    ("phong", {"rho_d": [0.1, 0.2, 0.3], "rho_s": 0.5, "n": 50.0}, "wls"),
    ("lambert+ggx", {"rho": 0.3, "alpha": 0.1, "f0": 0.04}, "wls"),
    ("oren-nayar", {"rho": 0.5, "roughness": 0.4}, "wls"),
    ("beckmann", {"alpha": 0.15, "f0": [0.8, 0.4]}, "log"),
]
SEEDS = range(10)


@pytest.mark.parametrize("case", NOISY, ids=lambda c: f"{c[0]}-{c[2]}")
def test_noisy_fits_land_within_their_reported_uncertainty(case, sim):
    name, truth, objective = case
    model = brdf.get(name)
    z = []
    for seed in SEEDS:
        samples = sim(model, truth, n=2500, seed=100 + seed, noise=0.02)
        result = fit(samples, model, objective=objective)
        for pname, value in truth.items():
            got = np.atleast_1d(result.params[pname])
            sd = np.atleast_1d(result.uncertainty[pname])
            assert np.all(np.isfinite(sd))
            assert np.all(sd > 0)
            z.extend(((got - np.atleast_1d(value)) / sd).tolist())
    z = np.asarray(z)
    # With k >= 20 normalised errors, RMS z has a standard deviation of about 1/sqrt(2k) < 0.16.
    rms = float(np.sqrt(np.mean(z * z)))
    assert 0.6 < rms < 1.5, f"RMS of normalised errors {rms:.2f} over {z.size} values"
    assert abs(float(np.mean(z))) < 3.0 / np.sqrt(len(SEEDS))


def test_wls_uncertainty_shrinks_like_one_over_root_n(sim):
    model = brdf.get("ggx")
    truth = {"alpha": 0.2, "f0": 0.8}
    small = fit(sim(model, truth, n=1000, seed=1, noise=0.02), model)
    large = fit(sim(model, truth, n=16000, seed=1, noise=0.02), model)
    ratio = small.uncertainty["alpha"] / large.uncertainty["alpha"]
    assert 3.0 < ratio < 5.3  # sqrt(16) = 4, give or take the sample's geometry


STIFF = [c for c in bench_fit.CASES if c.label != "ggx"]


@pytest.mark.parametrize("case", STIFF, ids=lambda c: c.label.replace(" ", "-"))
def test_stiff_and_extreme_cases_converge_from_a_distant_start(case, relerr):
    # The bench's cases: alpha = 0.005, n = 1e4, grazing-only samples, channels 1000x apart,
    # two lobes; each starts from the model's defaults (alpha 0.2, n 20, f0 0.04) or from
    # an explicitly distant point (rho = f0 = 1, alpha = 0.9).
    samples = bench_fit.make_samples(case, n=12000, seed=5)
    result = fit(samples, case.build(), start=case.start)
    assert relerr(result.params, case.truth) < 1e-6


def test_a_sharp_lobe_from_a_start_forty_times_too_wide(relerr):
    case = next(c for c in bench_fit.CASES if c.model == "ggx" and c.truth["alpha"] == 0.005)
    samples = bench_fit.make_samples(case, n=12000, seed=9)
    result = fit(samples, case.build(), start={"alpha": 0.2, "f0": 0.5}, starts=3)
    assert relerr(result.params, case.truth) < 1e-6
    assert result.params["alpha"] == pytest.approx(0.005, rel=1e-6)
