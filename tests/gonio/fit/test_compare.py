"""compare() ranks models fitted to the same samples by BIC, under one objective."""

from __future__ import annotations

import json

import pytest

from gonio import brdf
from gonio.errors import ModelError
from gonio.fit import compare


def test_the_generating_model_wins_and_a_superset_pays_for_its_extra_parameters(sim):
    truth = {"alpha": 0.15, "f0": [0.9, 0.5, 0.2]}
    samples = sim(brdf.get("ggx"), truth, n=3000, seed=4, noise=0.02, width=0.15)
    result = compare(samples, ["beckmann", "lambert+ggx", "ggx", "phong"])
    ranked = [e.result.model.split("(")[0] for e in result.entries]
    assert ranked[0] == "ggx"
    assert {e.result.objective for e in result.entries} == {"wls"}
    superset = next(e for e in result.entries if e.result.model.startswith("lambert+ggx"))
    # lambert+ggx contains ggx (rho = 0): it fits at least as well, but not 3 parameters better.
    assert superset.result.errors["objective"] <= result.best.errors["objective"] * (1 + 1e-9)
    assert superset.delta_bic > 0
    assert result.entries[0].delta_bic == 0.0
    assert [e.rank for e in result.entries] == [1, 2, 3, 4]
    assert sorted(e.rank_by_error for e in result.entries) == [1, 2, 3, 4]
    json.dumps(result.as_dict(), allow_nan=False)


def test_every_model_is_fitted_under_the_same_resolved_objective(sim):
    samples = sim(brdf.get("lambert"), {"rho": 0.4}, n=200)
    plain = type(samples)(samples.wi, samples.wo, samples.value)  # no sigma: auto -> log
    result = compare(plain, ["lambert", "oren-nayar"])
    assert result.objective == "log"
    assert {e.result.objective for e in result.entries} == {"log"}


def test_compare_refuses_one_models_start_for_all(sim):
    samples = sim(brdf.get("lambert"), {"rho": 0.4}, n=50)
    with pytest.raises(ModelError, match="'start' names one model's parameters"):
        compare(samples, ["lambert", "ggx"], start={"rho": 0.3})
    with pytest.raises(ModelError, match="name at least one model"):
        compare(samples, [])
