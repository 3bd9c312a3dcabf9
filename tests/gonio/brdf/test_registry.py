"""The registry, parameter handling and sums: gonio.brdf.get and Model.resolve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.brdf_cases import CONFIGS, build, config_id, direction

from gonio import brdf
from gonio.errors import ModelError

DOCUMENTED = (
    "lambert",
    "phong",
    "phong-original",
    "phong-reciprocal",
    "blinn-phong",
    "cook-torrance",
    "beckmann",
    "ggx",
    "ward",
    "oren-nayar",
    "retro",
)

WI = direction(0.4, 0.3)
WO = direction(0.7, 3.0)


def test_every_documented_model_is_registered():
    assert set(brdf.names()) == set(DOCUMENTED)
    for name in DOCUMENTED:
        assert brdf.get(name).name == name


@pytest.mark.parametrize("config", CONFIGS, ids=config_id)
def test_param_spec_is_consistent(config):
    model, _ = build(config)
    for spec in model.param_spec:
        assert spec.lower < spec.upper, spec
        assert spec.lower <= spec.default <= spec.upper, spec
        assert spec.scale in ("linear", "log")
        if spec.scale == "log":
            assert spec.lower > 0, spec
    assert len(set(model.param_names)) == len(model.param_names)


def test_parameter_table_names_match_the_contract():
    expected = {
        "lambert": ["rho"],
        "phong-original": ["k_d", "k_s", "n"],
        "phong-reciprocal": ["k_d", "k_s", "n"],
        "phong": ["rho_d", "rho_s", "n"],
        "blinn-phong": ["rho_d", "rho_s", "n"],
        "beckmann": ["alpha", "f0"],
        "ggx": ["alpha", "f0"],
        "cook-torrance": ["m", "f0"],
        "ward": ["rho_s", "alpha_x", "alpha_y"],
        "oren-nayar": ["rho", "roughness"],
        "retro": ["rho_r", "n"],
    }
    for name, params in expected.items():
        assert list(brdf.get(name).param_names) == params, name
    assert list(brdf.get("ggx", fresnel="conductor").param_names) == ["alpha", "eta", "k"]
    assert list(brdf.get("ggx", fresnel="dielectric").param_names) == ["alpha", "eta"]
    per_channel = {s.name: s.per_channel for s in brdf.get("ggx", fresnel="conductor").param_spec}
    assert per_channel == {"alpha": False, "eta": True, "k": True}
    dielectric = {s.name: s.per_channel for s in brdf.get("ggx", fresnel="dielectric").param_spec}
    assert dielectric == {"alpha": False, "eta": False}


def test_channel_count_is_the_common_length_of_per_channel_values():
    m = brdf.get("phong")
    assert m.eval(WI, WO, {"rho_d": 0.2, "rho_s": 0.3, "n": 10}).shape == (1, 1)
    f3 = m.eval(WI, WO, {"rho_d": [0.1, 0.2, 0.3], "rho_s": 0.3, "n": 10})
    assert f3.shape == (1, 3)
    # A scalar per-channel value applies to every channel.
    f_scalar = m.eval(WI, WO, {"rho_d": 0.2, "rho_s": 0.3, "n": 10})
    assert f3[0, 1] == pytest.approx(f_scalar[0, 0], rel=1e-15)


def test_sum_takes_each_terms_parameters_under_their_own_names():
    m = brdf.get("lambert+ggx", fresnel="schlick")
    assert list(m.param_names) == ["rho", "alpha", "f0"]
    assert m.options == {"fresnel": "schlick"}


def test_sum_prefixes_only_the_later_of_two_clashing_names():
    m = brdf.get("phong+retro")
    assert list(m.param_names) == ["rho_d", "rho_s", "n", "rho_r", "retro.n"]
    m2 = brdf.get("lambert+oren-nayar")
    assert list(m2.param_names) == ["rho", "oren-nayar.rho", "roughness"]


def test_sum_equals_the_sum_of_its_terms():
    wi = np.stack([direction(0.2, 0.1), direction(1.2, 2.0), direction(0.5, 4.0)])
    wo = np.stack([direction(0.3, 3.0), direction(0.9, 5.0), direction(0.5, 1.0)])
    m = brdf.get("phong+retro")
    p = {"rho_d": [0.1, 0.2], "rho_s": 0.3, "n": 20.0, "rho_r": 0.4, "retro.n": 5.0}
    phong = brdf.get("phong").eval(wi, wo, {"rho_d": [0.1, 0.2], "rho_s": 0.3, "n": 20.0})
    retro = brdf.get("retro").eval(wi, wo, {"rho_r": 0.4, "n": 5.0})
    np.testing.assert_allclose(m.eval(wi, wo, p), phong + retro, rtol=1e-14)


def test_options_go_to_the_terms_that_accept_them():
    m = brdf.get("lambert+ggx", fresnel="conductor")
    assert m.terms[1].options == {"fresnel": "conductor"}
    assert m.terms[0].options == {}
    assert "k" in m.param_names


@pytest.mark.parametrize(
    ("call", "fragment"),
    [
        (lambda: brdf.get("gxx"), "unknown BRDF model 'gxx'; accepted: lambert"),
        (lambda: brdf.get("lambert+"), "unknown BRDF model ''"),
        (lambda: brdf.get("lambert", fresnel="schlick"), "takes no option 'fresnel'"),
        (lambda: brdf.get("ggx", fresnel="metal"), "not one of schlick, conductor, dielectric"),
        (lambda: brdf.get("ggx", g1="exact"), "accepted: fresnel"),
    ],
)
def test_bad_names_and_options_are_model_errors_that_list_what_is_accepted(call, fragment):
    with pytest.raises(ModelError) as info:
        call()
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    ("params", "fragment"),
    [
        ({"alpha": 0.2}, "missing parameter 'f0'"),
        ({"alpha": 0.2, "f0": 0.04, "rho": 1}, "unknown parameter 'rho'; accepted: alpha, f0"),
        ({"alpha": 0.0, "f0": 0.04}, "outside its bounds [0.0001, 1]"),
        ({"alpha": 0.2, "f0": [0.04, 1.5]}, "outside its bounds [0, 1]"),
        ({"alpha": [0.1, 0.2], "f0": 0.04}, "shared by all channels"),
        ({"alpha": math.nan, "f0": 0.04}, "must be finite"),
        ({"alpha": 0.2, "f0": []}, "empty list"),
        ({"alpha": 0.2, "f0": "0.04"}, "must be a number"),
        ({"alpha": 0.2, "f0": ["a", "b"]}, "must be a number"),
        ({"alpha": 0.2, "f0": [[0.1, 0.2]]}, "must be a number"),
        ({"alpha": None, "f0": 0.04}, "must be finite"),
    ],
)
def test_bad_parameters_are_model_errors_naming_the_parameter(params, fragment):
    with pytest.raises(ModelError) as info:
        brdf.get("ggx").eval(WI, WO, params)
    assert fragment in str(info.value)


def test_per_channel_lengths_must_agree():
    with pytest.raises(ModelError, match="disagree in length"):
        brdf.get("ggx", fresnel="conductor").eval(
            WI, WO, {"alpha": 0.2, "eta": [0.2, 0.4, 1.3], "k": [3.0, 2.0]}
        )


def test_directions_of_the_wrong_shape_are_rejected():
    m = brdf.get("lambert")
    with pytest.raises(ModelError, match=r"shape \(N, 3\)"):
        m.eval(np.zeros((4, 2)), np.zeros((4, 2)), {"rho": 0.5})
    with pytest.raises(ModelError, match="same length"):
        m.eval(np.tile(WI, (3, 1)), np.tile(WO, (2, 1)), {"rho": 0.5})


def test_a_single_direction_broadcasts_against_many():
    m = brdf.get("ggx")
    wos = np.stack([direction(0.1 * k, 0.5 * k) for k in range(1, 6)])
    p = {"alpha": 0.3, "f0": 0.5}
    many = m.eval(WI, wos, p)
    assert many.shape == (5, 1)
    for k in range(5):
        assert many[k, 0] == pytest.approx(m.eval(WI, wos[k], p)[0, 0], rel=1e-15)


def test_defaults_evaluate():
    for name in DOCUMENTED:
        m = brdf.get(name)
        assert np.isfinite(m.eval(WI, WO, m.defaults())).all()


def test_a_sum_may_repeat_a_model_once_and_not_twice():
    twice = brdf.get("ggx+ggx")
    assert list(twice.param_names) == ["alpha", "f0", "ggx.alpha", "ggx.f0"]
    with pytest.raises(ModelError, match="ambiguous"):
        brdf.get("ggx+ggx+ggx")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e200])
@pytest.mark.parametrize("component", [0, 2])
def test_a_non_finite_or_absurd_direction_is_a_model_error_naming_the_row(bad, component):
    wi = np.tile(WI, (4, 1))
    wi[2, component] = bad
    for model in (brdf.get("lambert"), brdf.get("ggx")):
        params = model.defaults()
        with pytest.raises(ModelError, match=r"wi\[2\] = .* is not a unit vector"):
            model.eval(wi, WO, params)
        with pytest.raises(ModelError, match=r"wo\[2\]"):
            model.eval(WO, wi, params)


def test_no_pairs_give_an_empty_result():
    assert brdf.get("ggx").eval(
        np.zeros((0, 3)), np.zeros((0, 3)), {"alpha": 0.2, "f0": 0.04}
    ).shape == (0, 1)
