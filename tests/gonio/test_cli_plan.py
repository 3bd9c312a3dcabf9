"""`gonio plan` and `gonio bench plan` as a user runs them: a subprocess, output, exit code."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from support.cli import gonio
from support.rig_check import PLANS, SIM_RIG, read_rig, sample_directions, within_limits

QUICK = PLANS / "quick.toml"


def one_line_error(run: subprocess.CompletedProcess[str]) -> str:
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("gonio: error: ")
    return lines[0]


def test_plan_json_is_one_object_with_poses_in_execution_order(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    run = gonio("plan", SIM_RIG, QUICK, "--json", "--out", out)
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert json.loads(out.read_text(encoding="utf-8")) == payload
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"], "no temporary file is left"
    numbers = read_rig(SIM_RIG)
    assert payload["min_retro_separation_deg"] == pytest.approx(numbers.retro_limit)
    poses = payload["poses"]
    assert len(poses) == payload["counts"]["poses"] > 20
    joints = np.array([[p["joints"][n] for n in payload["joint_names"]] for p in poses])
    assert within_limits(numbers, joints)
    wi, wo = sample_directions(joints)
    np.testing.assert_allclose(wi, [p["wi"] for p in poses], atol=1e-9)
    np.testing.assert_allclose(wo, [p["wo"] for p in poses], atol=1e-9)
    for p in poses:
        assert len(p["wi"]) == len(p["wo"]) == 3
        assert math.isclose(np.linalg.norm(p["wi"]), 1.0)
    assert {u["reason"] for u in payload["unreachable"]} == {"light-hides-camera", "arms-collide"}
    times = payload["time_s"]
    assert times["lower_bound"] <= times["ordered"] < times["raster"]
    assert payload["actuations"] == 3 * len(poses)
    assert set(payload["reductions"]) == {"duplicate", "isotropic", "reciprocal", "mirror"}


def test_plan_prints_a_summary_for_people() -> None:
    run = gonio("plan", SIM_RIG, QUICK)
    assert run.returncode == 0, run.stderr
    for text in (
        "poses to measure",
        "removed as isotropic",
        "light-hides-camera",
        "lower bound",
        "raster order",
        "shutter actuations",
        "closest approach to retroreflection",
    ):
        assert text in run.stdout, text


def test_bad_plan_rig_and_out_path_are_one_line_and_exit_code_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[plan]\nname = "x"\n\n[sampling]\nscheme = "spiral"\n', encoding="utf-8")
    line = one_line_error(gonio("plan", SIM_RIG, bad))
    assert f"{bad}: sampling.scheme: unknown scheme 'spiral'" in line
    no_arms = tmp_path / "rig.toml"
    text = SIM_RIG.read_text(encoding="utf-8")
    no_arms.write_text(text[: text.index("\n[arms]\n")] + text[text.index("\n[servos]\n") :])
    assert "arms: missing required table" in one_line_error(gonio("plan", no_arms, QUICK))
    missing = tmp_path / "nowhere" / "plan.json"
    assert "--out" in one_line_error(gonio("plan", SIM_RIG, QUICK, "--out", missing))


def test_bench_plan_reports_planning_time_and_the_order_against_its_bounds() -> None:
    run = gonio("bench", "plan", "--sizes", "300", "--plan", QUICK, "--rig", SIM_RIG, "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["benchmark"] == "plan"
    (size,) = payload["sizes"]
    assert size["target_poses"] == 300
    assert size["poses"] > 150
    assert size["planning_s"] > 0
    assert 0 < size["ordered_over_raster"] < 1
    full = payload["full_plan"]
    assert full["lower_bound_method"] == "held-karp"
    assert full["ordered_over_bound"] >= 1.0 - 1e-9
    assert full["ordered_over_raster"] < 1.0
    bad = gonio("bench", "plan", "--sizes", "many")
    assert "--sizes" in one_line_error(bad)
