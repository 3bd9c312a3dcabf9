"""What fit() refuses, and what it says: one clear error per bad input, never a NaN."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from gonio import brdf
from gonio.errors import DataError, ModelError
from gonio.fit import fit
from gonio.fit.objectives import prepare
from gonio.samples import BRDFSamples


def test_too_few_samples_says_how_many_the_model_needs(sim):
    model = brdf.get("lambert+ggx")  # rho, alpha, f0 per channel: 3 parameters, so 4 samples
    samples = sim(model, {"rho": 0.3, "alpha": 0.2, "f0": 0.5}, n=3)
    with pytest.raises(DataError, match=r"needs at least 4 samples .* 3 parameters .* got 3"):
        fit(samples, model)


def test_four_samples_are_enough_for_three_parameters_per_channel(sim):
    model = brdf.get("lambert+ggx")
    samples = sim(model, {"rho": 0.3, "alpha": 0.2, "f0": 0.5}, n=4)
    result = fit(samples, model)
    assert result.n_samples == 4


def test_the_log_objective_counts_only_samples_it_weights(sim):
    model = brdf.get("lambert")
    s = sim(model, {"rho": 0.5}, n=5)
    normal = np.tile([0.0, 0.0, 1.0], (5, 1))  # sin(theta_i) = 0: weight 0 in the log metric
    samples = BRDFSamples(normal, s.wo, s.value)
    with pytest.raises(DataError, match=r"needs at least 2 samples.*got 0 with sin\(theta_i\) > 0"):
        fit(samples, model, objective="log")


def test_non_positive_sigma_is_rejected_with_the_count(sim):
    model = brdf.get("ggx")
    s = sim(model, {"alpha": 0.2, "f0": [0.5, 0.6]}, n=100)
    sigma = np.array(s.sigma)
    sigma[7, 1] = 0.0
    sigma[42, 0] = 0.0
    bad = BRDFSamples(s.wi, s.wo, s.value, sigma=sigma, channels=s.channels)
    with pytest.raises(
        DataError, match=r"2 of 200 uncertainties are NaN or <= 0 \(first at sample 7"
    ):
        fit(bad, model, objective="wls")


def test_a_nan_sigma_never_reaches_the_fit():
    # BRDFSamples refuses it where it is built...
    n = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(DataError, match="sigma"):
        BRDFSamples(n, n, [0.1], sigma=[math.nan])
    # ...and the objective counts NaN among the bad sigmas if anything else hands one over.
    duck = SimpleNamespace(
        value=np.array([[0.1], [0.2], [0.3]]),
        sigma=np.array([[math.nan], [0.01], [-1.0]]),
        channels=("f",),
        wi=np.tile([0.0, 0.0, 1.0], (3, 1)),
    )
    with pytest.raises(
        DataError, match=r"2 of 3 uncertainties are NaN or <= 0 \(first at sample 0"
    ):
        prepare("wls", duck)


def test_the_log_objective_rejects_values_no_noise_explains(sim):
    model = brdf.get("lambert")
    s = sim(model, {"rho": 0.5}, n=50)
    value = np.array(s.value)
    value[3] = -1.0 / s.wi[3, 2] - 0.5  # 1 + f cos(theta_i) < 0
    with pytest.raises(DataError, match=r"1 of 50 values have 1 \+ f cos\(theta_i\) <= 0"):
        fit(BRDFSamples(s.wi, s.wo, value), model, objective="log")


def test_negative_values_from_noise_are_fitted_not_refused(sim):
    model = brdf.get("lambert")
    s = sim(model, {"rho": 0.001}, n=400, noise=0.0, floor=0.0)
    rng = np.random.default_rng(0)
    noisy = s.value + rng.normal(0.0, 0.01, s.value.shape)  # dips well below zero
    assert (noisy < 0).any()
    result = fit(BRDFSamples(s.wi, s.wo, noisy, sigma=np.full(s.value.shape, 0.01)), model)
    assert abs(result.params["rho"] - 0.001) < 5 * result.uncertainty["rho"]


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (
            {"objective": "chi2"},
            DataError,
            "unknown objective 'chi2'; accepted: wls, log, relative",
        ),
        (
            {"algorithm": "LD_NEWTON"},
            ModelError,
            "unknown algorithm 'LD_NEWTON'; accepted: LD_LBFGS",
        ),
        (
            {"start": {"alpha": 2.0}},
            ModelError,
            r"'alpha' = 2.0 is outside its bounds \[0.0001, 1\]",
        ),
        ({"start": {"beta": 0.1}}, ModelError, "start names unknown parameter 'beta'"),
        ({"fixed": {"alpha": 0.2}, "start": {"alpha": 0.1}}, ModelError, "both fixed and a start"),
        ({"starts": 0}, ModelError, "starts must be at least 1"),
    ],
)
def test_bad_options_are_one_clear_error(kwargs, error, message, sim):
    model = brdf.get("ggx")
    samples = sim(model, {"alpha": 0.2, "f0": 0.5}, n=50)
    with pytest.raises(error, match=message):
        fit(samples, model, **kwargs)


def test_algorithm_aliases_and_case_are_accepted(sim):
    model = brdf.get("ggx")
    samples = sim(model, {"alpha": 0.2, "f0": 0.5}, n=200)
    assert fit(samples, model, algorithm="bobyqa").algorithm == "LN_BOBYQA"
    assert fit(samples, model, algorithm="ld_slsqp").algorithm == "LD_SLSQP"


def test_a_fixed_parameter_is_held_and_has_no_uncertainty(sim, relerr):
    model = brdf.get("lambert+ggx")
    truth = {"rho": 0.2, "alpha": 0.15, "f0": 0.3}
    samples = sim(model, truth, n=1000, width=0.15)
    result = fit(samples, model, fixed={"alpha": 0.15})
    assert result.params["alpha"] == 0.15
    assert result.uncertainty["alpha"] == 0.0
    assert result.n_params == 2
    assert relerr(result.params, truth) < 1e-7


def test_a_parameter_the_samples_cannot_see_gets_an_infinite_uncertainty_and_json_null():
    # Every sample in the x-z plane: Ward's alpha_y (the spread along y) is unconstrained.
    rng = np.random.default_rng(2)
    t_i, t_o = rng.uniform(0.1, 1.3, 300), rng.uniform(0.1, 1.3, 300)
    side = rng.choice([-1.0, 1.0], 300)
    wi = np.stack([np.sin(t_i), np.zeros(300), np.cos(t_i)], axis=1)
    wo = np.stack([side * np.sin(t_o), np.zeros(300), np.cos(t_o)], axis=1)
    model = brdf.get("ward")
    truth = {"rho_s": 0.3, "alpha_x": 0.2, "alpha_y": 0.2}
    f = model.eval(wi, wo, truth)
    result = fit(BRDFSamples(wi, wo, f, sigma=0.01 * f + 1e-3), model, start={"alpha_y": 0.3})
    assert math.isinf(result.uncertainty["alpha_y"])
    assert math.isfinite(result.uncertainty["alpha_x"])
    payload = json.loads(json.dumps(result.as_dict(), allow_nan=False))
    assert payload["uncertainty"]["alpha_y"] is None


def test_a_time_budget_returns_the_best_point_so_far(sim):
    model = brdf.get("ggx")
    samples = sim(model, {"alpha": 0.2, "f0": 0.5}, n=500)
    result = fit(samples, model, maxtime=0.0, starts=1)
    assert result.status == "time-limit"
    assert not result.converged
    assert all(math.isfinite(v) for v in (result.params["alpha"], result.params["f0"]))


def test_the_trace_is_one_entry_per_evaluation_in_time_order(sim):
    model = brdf.get("ggx")
    seen = []
    samples = sim(model, {"alpha": 0.2, "f0": 0.5}, n=500)
    result = fit(samples, model, monitor=lambda t, theta: seen.append((t, theta.copy())))
    times = [t for t, _ in result.trace]
    assert len(result.trace) == len(seen) > 0
    assert times == sorted(times)
    assert times[-1] <= result.wall_s
    assert [t for t, _ in seen] == times
    assert all(np.isfinite(m) and m >= 0 for _, m in result.trace)
    assert result.evaluations >= len(result.trace)


def test_fit_takes_samples_and_a_model_object(sim):
    model = brdf.get("ggx")
    samples = sim(model, {"alpha": 0.2, "f0": 0.5}, n=50)
    with pytest.raises(TypeError, match=r"model must be a gonio\.brdf Model"):
        fit(samples, "ggx")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="samples must be BRDFSamples"):
        fit({"value": [1.0]}, model)  # type: ignore[arg-type]
