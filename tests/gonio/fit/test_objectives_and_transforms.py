"""The objectives are what their docstrings define; the transforms map R onto the bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gonio import brdf
from gonio.fit.objectives import OBJECTIVES, prepare
from gonio.fit.problem import Problem
from gonio.fit.transforms import Layout
from gonio.samples import BRDFSamples


@pytest.fixture
def tiny():
    """Four samples in two channels, with sigma, and a model value for each."""
    theta_i = np.array([0.0, 0.3, 0.9, 1.4])
    wi = np.stack([np.sin(theta_i), np.zeros(4), np.cos(theta_i)], axis=1)
    wo = np.array([[0.0, 0.0, 1.0]] * 4)
    y = np.array([[0.5, 2.0], [0.1, 0.0], [3.0, 0.2], [0.05, 0.07]])
    sigma = np.array([[0.1, 0.2], [0.01, 0.05], [0.3, 0.02], [0.005, 0.01]])
    f = np.array([[0.6, 1.8], [0.12, 0.01], [2.5, 0.25], [0.05, 0.06]])
    return BRDFSamples(wi, wo, y, sigma=sigma, channels=("a", "b")), f, theta_i


def test_wls_is_the_mean_chi_square_per_residual(tiny):
    samples, f, _ = tiny
    y, s = samples.value, samples.sigma
    want = np.mean(((f - y) / s) ** 2)
    assert prepare("wls", samples).value(f.T) == pytest.approx(want, rel=1e-14)


def test_wls_without_sigma_is_the_mean_squared_error(tiny):
    samples, f, _ = tiny
    plain = BRDFSamples(samples.wi, samples.wo, samples.value, channels=samples.channels)
    want = np.mean((f - samples.value) ** 2)
    assert prepare("wls", plain).value(f.T) == pytest.approx(want, rel=1e-14)


def test_log_is_the_sin_weighted_cosine_log_metric(tiny):
    samples, f, theta_i = tiny
    y = samples.value
    c, s = np.cos(theta_i)[:, None], np.sin(theta_i)[:, None]
    d = np.log(1 + f * c) - np.log(1 + y * c)
    want = np.sum(s * d**2) / (2 * np.sum(s))  # both channels weighted alike
    assert prepare("log", samples).value(f.T) == pytest.approx(want, rel=1e-12)


def test_relative_divides_by_the_value_floored_at_a_thousandth_of_the_channel_mean(tiny):
    samples, f, _ = tiny
    y = samples.value
    floor = 1e-3 * np.mean(np.abs(y), axis=0)
    want = np.mean(((f - y) / np.maximum(np.abs(y), floor)) ** 2)
    assert prepare("relative", samples).value(f.T) == pytest.approx(want, rel=1e-14)


def test_every_objective_is_defined_in_its_table():
    assert set(OBJECTIVES) == {"wls", "log", "relative"}
    assert "sin(theta_i)" in OBJECTIVES["log"]
    assert "cos theta_i" in OBJECTIVES["log"]


@pytest.mark.parametrize("objective", ["wls", "log", "relative"])
def test_objective_gradient_and_gauss_newton_matrix_agree_with_their_definitions(objective, sim):
    model = brdf.get("lambert+ggx")
    samples = sim(model, {"rho": [0.2, 0.4], "alpha": 0.2, "f0": 0.3}, n=400, noise=0.05)
    layout = Layout(model, samples.channels)
    problem = Problem(model, samples, objective, layout)
    theta = np.array([0.25, 0.35, 0.18, 0.4, 0.2])
    assert layout.labels == ("rho[c0]", "rho[c1]", "alpha", "f0[c0]", "f0[c1]")
    m, g = problem.value_grad(theta)
    assert m == pytest.approx(problem.value(theta), rel=1e-14)
    for k in range(len(theta)):
        h = 1e-6 * theta[k]
        up, down = theta.copy(), theta.copy()
        up[k] += h
        down[k] -= h
        fd = (problem.value(up) - problem.value(down)) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-6, abs=1e-9 * abs(m))
    r, jac = problem.jacobian(theta)
    assert float(r @ r) == pytest.approx(m, rel=1e-12)
    _, _, h_gn, _ = problem.gauss_newton(theta)
    np.testing.assert_allclose(h_gn, jac.T @ jac, rtol=1e-10, atol=1e-14 * np.abs(h_gn).max())


def test_per_channel_parameters_become_one_scalar_per_channel_and_shared_ones_one():
    model = brdf.get("ggx")
    layout = Layout(model, ("r", "g", "b"), start={"f0": [0.1, 0.2, 0.3]})
    assert layout.labels == ("alpha", "f0[r]", "f0[g]", "f0[b]")
    assert layout.params(np.array([0.2, 0.1, 0.2, 0.3])) == {"alpha": 0.2, "f0": [0.1, 0.2, 0.3]}
    one = Layout(model, ("f",))
    assert one.labels == ("alpha", "f0")


def test_the_maps_cover_the_bounds_and_never_leave_them():
    layout = Layout(
        brdf.get("phong"), ("f",)
    )  # rho_d, rho_s linear in [0, 1]; n log in [0.01, 1e6]
    for u in (-1e4, -40.0, -3.0, 0.0, 3.0, 40.0, 1e4):
        theta = layout.to_theta(np.full(3, u))
        assert np.all(theta >= [0.0, 0.0, 0.01])
        assert np.all(theta <= [1.0, 1.0, 1e6])
    theta = np.array([0.3, 0.02, 1e4])
    np.testing.assert_allclose(layout.to_theta(layout.to_u(theta)), theta, rtol=1e-12)


def test_a_log_scaled_parameter_moves_by_the_same_factor_anywhere_in_its_range():
    layout = Layout(brdf.get("ggx"), ("f",))
    for alpha in (0.005, 0.05, 0.5):
        theta = np.array([alpha, 0.5])
        u = layout.to_u(theta)
        slope = layout.dtheta_du(u, theta)[0] / alpha  # d log(alpha) / du
        q = (math.log(alpha) - math.log(1e-4)) / (0.0 - math.log(1e-4))
        assert slope == pytest.approx(-math.log(1e-4) * q * (1 - q), rel=1e-9)


def test_dtheta_du_is_the_derivative_of_the_map():
    layout = Layout(brdf.get("phong-original"), ("f",))  # k_s spans [0, 1e7]
    u = np.array([-2.0, -15.0, 1.5])
    h = 1e-6
    fd = (layout.to_theta(u + h) - layout.to_theta(u - h)) / (2 * h)
    np.testing.assert_allclose(layout.dtheta_du(u, layout.to_theta(u)), fd, rtol=1e-6)


def test_a_start_on_a_bound_is_moved_just_inside_and_other_starts_are_kept():
    layout = Layout(brdf.get("phong-original"), ("f",), start={"k_d": 0.0, "k_s": 2.0})
    theta = layout.to_theta(layout.to_u(layout.theta0))
    assert 0.0 < theta[0] <= 1e-4 * 1.0 * 1.0001  # k_d in [0, 1]: 1e-4 of the range
    assert theta[1] == pytest.approx(2.0, rel=1e-9)  # k_s = 2 of [0, 1e7] is not moved
