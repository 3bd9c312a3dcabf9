"""The gonio command as a user runs it: a real subprocess, its stdout, stderr and exit code."""

from __future__ import annotations

import json

import pytest
from support.cli import gonio

from gonio import brdf


def test_demo_materials_json_is_one_object_with_every_material_and_flags_the_non_conserving_one():
    run = gonio("demo", "--materials", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    rows = {row["material"]: row for row in payload["materials"]}
    assert len(rows) >= len(brdf.names())
    models_used = {row["model"].split("(")[0] for row in payload["materials"]}
    for name in brdf.names():
        assert any(name in used.split("+") for used in models_used), name
    assert rows["Phong, reciprocal"]["max_albedo"] > 1.0
    assert rows["matte white"]["max_albedo"] == pytest.approx(0.9, rel=1e-9)
    assert rows["Phong, original"]["reciprocal"] is False


def test_demo_materials_prints_a_table_for_people():
    run = gonio("demo", "--materials")
    assert run.returncode == 0, run.stderr
    assert "matte white" in run.stdout
    assert "89 deg" in run.stdout


def test_models_json_lists_every_model_with_its_parameters():
    run = gonio("models", "--json")
    assert run.returncode == 0, run.stderr
    models = {m["name"]: m for m in json.loads(run.stdout)["models"]}
    assert set(models) == set(brdf.names())
    ggx = models["ggx"]
    assert ggx["options"]["fresnel"] == ["schlick", "conductor", "dielectric"]
    alpha = next(p for p in ggx["params"] if p["name"] == "alpha")
    assert alpha["scale"] == "log"
    assert alpha["lower"] == 1e-4


def test_bench_brdf_json_reports_every_model_against_its_inline_twin():
    run = gonio("bench", "brdf", "--n", "2000", "--repeat", "1", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["benchmark"] == "brdf"
    labels = {row["model"] for row in payload["rows"]}
    assert set(brdf.names()) <= labels
    for row in payload["rows"]:
        assert row["model_evals_per_s"] > 0
        assert row["inline_evals_per_s"] > 0
        assert row["max_rel_diff"] <= 1e-9


def test_an_unknown_benchmark_model_is_one_line_and_exit_code_2():
    run = gonio("bench", "brdf", "--model", "gxx", "--n", "2000")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "gxx" in lines[0]
    assert "accepted: lambert" in lines[0]
    assert "Traceback" not in run.stderr


def test_a_bad_option_value_is_a_usage_error_with_exit_code_2():
    run = gonio("bench", "brdf", "--n", "10")
    assert run.returncode == 2
    assert "Traceback" not in run.stderr


def test_demo_draws_the_lobes_when_asked(tmp_path):
    target = tmp_path / "lobes.png"
    run = gonio("demo", "--materials", "--plot", str(target), "--json")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["plot"] == str(target)
    assert target.stat().st_size > 1000


def test_demo_plot_into_a_missing_folder_is_one_line_and_exit_code_2(tmp_path):
    run = gonio("demo", "--materials", "--plot", str(tmp_path / "nowhere" / "lobes.png"))
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1
    assert "cannot write the plot" in run.stderr
