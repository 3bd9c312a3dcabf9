"""Fresnel reflectance: exact dielectric and conductor forms, Schlick, and their extremes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.brdf_reference import fresnel_complex

from gonio.brdf import fresnel

COS = np.linspace(0.0, 1.0, 1001)


def test_dielectric_at_normal_incidence_is_schlicks_f0():
    for eta in (1.0, 1.2, 1.5, 2.4, 4.0):
        f = fresnel.dielectric(1.0, eta)
        assert f == pytest.approx(((eta - 1) / (eta + 1)) ** 2, abs=1e-16)
        assert fresnel.schlick_f0(eta) == pytest.approx(f, abs=1e-16)


def test_dielectric_matches_the_complex_amplitude_form():
    c = COS[1:]  # the amplitude form is 0/0 at exact grazing
    for eta in (1.01, 1.5, 3.0):
        np.testing.assert_allclose(
            fresnel.dielectric(c, eta), fresnel_complex(c, eta, 0.0)[:, 0], rtol=1e-10
        )


def test_conductor_matches_the_complex_amplitude_form():
    c = COS[1:]
    for eta, k in ((0.18, 3.42), (1.37, 1.77), (0.01, 10.0), (10.0, 10.0), (2.0, 0.5)):
        np.testing.assert_allclose(
            fresnel.conductor(c, eta, k), fresnel_complex(c, eta, k)[:, 0], rtol=1e-9, atol=1e-15
        )


def test_conductor_without_absorption_is_the_dielectric():
    for eta in (1.0, 1.3, 2.5):
        np.testing.assert_allclose(
            fresnel.conductor(COS, eta, 0.0), fresnel.dielectric(COS, eta), atol=1e-14
        )


def test_every_form_reflects_everything_at_grazing():
    assert fresnel.schlick(0.0, 0.04) == 1.0
    assert fresnel.dielectric(0.0, 1.5) == pytest.approx(1.0)
    assert fresnel.conductor(0.0, 0.2, 3.0) == pytest.approx(1.0)


def test_total_internal_reflection_at_and_just_past_the_critical_angle():
    eta = 1 / 1.5  # from glass into air
    theta_c = math.asin(eta)
    at = math.cos(theta_c)
    assert fresnel.dielectric(at, eta) == 1.0
    past = np.cos(theta_c + np.array([1e-12, 1e-9, 1e-6, 0.1, 0.5]))
    np.testing.assert_array_equal(fresnel.dielectric(past, eta), 1.0)
    # Approaching from below, F rises continuously to 1 (no jump at theta_c).
    before = np.cos(theta_c - np.array([1e-3, 1e-6, 1e-9, 1e-12]))
    f = fresnel.dielectric(before, eta)
    assert np.all(np.diff(f) > 0)
    assert 1 - f[-1] < 1e-4


def test_dielectric_is_continuous_as_eta_approaches_one():
    eps = np.array([1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 0.0])
    for c in (0.05, 0.5, 1.0):
        f = fresnel.dielectric(c, 1 + eps)
        assert np.all(np.diff(f) <= 0)
        assert f[-1] == 0.0
        # F grows as (eta - 1)^2: a hundredth of the step, a ten-thousandth of F.
        assert f[-3] / f[-2] == pytest.approx(1e4, rel=1e-3)
    # from either side
    assert fresnel.dielectric(0.5, 1 - 1e-8) < 1e-15


def test_reflectances_stay_in_zero_one_for_extreme_indices():
    for eta in (0.01, 1.0, 10.0):
        for k in (0.0, 10.0, 20.0):
            f = fresnel.conductor(COS, eta, k)
            assert np.all(np.isfinite(f))
            assert np.all((f >= 0) & (f <= 1))
    for eta in (0.2, 0.999999, 1.0, 1.000001, 4.0):
        f = fresnel.dielectric(COS, eta)
        assert np.all((f >= 0) & (f <= 1))


def test_no_interface_reflects_nothing_even_at_grazing():
    assert fresnel.conductor(0.0, 1.0, 0.0) == 0.0


def test_fresnel_broadcasts_channels_against_cosines():
    f = fresnel.conductor(COS[None, :], np.array([0.2, 0.4, 1.3])[:, None], 3.0)
    assert f.shape == (3, COS.size)
