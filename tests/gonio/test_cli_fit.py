"""``gonio fit`` and ``gonio bench fit`` as a user runs them: a subprocess, stdout, stderr, exit."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gonio import brdf
from gonio.samples import BRDFSamples

TRUTH = {"alpha": 0.25, "f0": [0.9, 0.6, 0.3]}


def gonio(*args: str) -> subprocess.CompletedProcess[str]:
    """The real command in a subprocess (used where start-up and exit code matter most)."""
    return subprocess.run(
        [sys.executable, "-m", "gonio.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.fixture
def cli(capsys, monkeypatch):
    """The same entry point in this process: (exit code, stdout, stderr)."""
    from gonio import cli as module

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        monkeypatch.setattr(sys, "argv", ["gonio", *args])
        code = 0
        try:
            module.main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        captured = capsys.readouterr()
        return subprocess.CompletedProcess(args, code, captured.out, captured.err)

    return run


def ggx_samples(n: int, seed: int = 0, sigma: bool = True) -> BRDFSamples:
    rng = np.random.default_rng(seed)

    def dirs() -> np.ndarray:
        c = rng.uniform(0.1, 1.0, n)
        s = np.sqrt(1 - c * c)
        p = rng.uniform(0, 2 * math.pi, n)
        return np.stack([s * np.cos(p), s * np.sin(p), c], axis=1)

    wi, wo = dirs(), dirs()
    f = brdf.get("ggx").eval(wi, wo, TRUTH)
    return BRDFSamples(wi, wo, f, sigma=0.01 * f + 1e-4 if sigma else None)


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fit") / "ggx.csv"
    ggx_samples(2000).to_csv(path)
    return path


def test_fit_json_is_one_object_with_the_contracted_keys(csv_file):
    # a real subprocess: the JSON is the whole of stdout
    run = gonio("fit", str(csv_file), "--model", "ggx", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    for key in ("model", "params", "errors", "uncertainty", "n_samples", "evaluations", "wall_s"):
        assert key in payload, key
    assert payload["model"] == "ggx(fresnel=schlick)"
    assert payload["n_samples"] == 2000
    assert isinstance(payload["params"]["alpha"], float)
    assert isinstance(payload["params"]["f0"], list)
    assert len(payload["params"]["f0"]) == 3
    assert payload["params"]["alpha"] == pytest.approx(0.25, rel=1e-6)
    np.testing.assert_allclose(payload["params"]["f0"], TRUTH["f0"], rtol=1e-6)
    assert set(payload["uncertainty"]) == {"alpha", "f0"}
    assert payload["objective"] == "wls"  # the CSV carries sigma
    assert payload["evaluations"] > 0
    assert payload["wall_s"] > 0


def test_a_missing_source_from_a_real_shell_is_one_line_and_exit_code_2():
    run = gonio("fit", "no-such-file.csv", "--model", "ggx", "--json")
    assert run.returncode == 2
    assert run.stdout == ""
    assert run.stderr.strip().count("\n") == 0
    assert "no-such-file.csv: no such file or folder" in run.stderr


def test_fit_prints_a_table_for_people(cli, csv_file):
    run = cli("fit", str(csv_file), "--model", "ggx")
    assert run.returncode == 0, run.stderr
    assert "alpha" in run.stdout
    assert "f0" in run.stdout
    assert "uncertainty" in run.stdout


def test_compare_ranks_the_generating_model_first(cli, tmp_path):
    path = tmp_path / "plain.csv"
    ggx_samples(1500, seed=3, sigma=False).to_csv(path)
    run = cli("fit", str(path), "--compare", "beckmann,ggx,lambert", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["objective"] == "log"  # no sigma: the log metric
    names = [r["model"] for r in payload["ranking"]]
    assert names[0].startswith("ggx")
    assert [r["rank"] for r in payload["ranking"]] == [1, 2, 3]
    assert payload["ranking"][0]["delta_bic"] == 0.0


def test_the_fresnel_option_reaches_the_model(cli, csv_file):
    run = cli("fit", str(csv_file), "--model", "ggx", "--fresnel", "dielectric", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["model"] == "ggx(fresnel=dielectric)"
    assert set(payload["params"]) == {"alpha", "eta"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fit", "missing.csv", "--model", "ggx"], "missing.csv: no such file or folder"),
        (["fit", "{csv}", "--model", "gxx"], "unknown BRDF model 'gxx'"),
        (["fit", "{csv}"], "name a model with --model NAME"),
        (["fit", "{csv}", "--model", "ggx", "--objective", "chi"], "unknown objective 'chi'"),
        (["fit", "{csv}", "--model", "ggx", "--algorithm", "newton"], "unknown algorithm"),
        (["fit", "{txt}", "--model", "ggx"], "not a kind of source gonio reads"),
        (["fit", "{bad}", "--model", "ggx"], "bad.csv:2: expected 10 comma-separated values"),
    ],
)
def test_a_bad_source_or_option_is_one_line_and_exit_code_2(cli, args, message, csv_file, tmp_path):
    txt = tmp_path / "notes.txt"
    txt.write_text("hello\n")
    bad = tmp_path / "bad.csv"
    bad.write_text("theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b\n1,2,3\n")
    filled = [a.format(csv=csv_file, txt=txt, bad=bad) for a in args]
    run = cli(*filled, "--json")
    assert run.returncode == 2
    assert run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("gonio: error: ")
    assert message in lines[0]


def test_too_few_samples_is_one_line_saying_how_many(cli, tmp_path):
    path = tmp_path / "three.csv"
    ggx_samples(3).to_csv(path)
    run = cli("fit", str(path), "--model", "lambert+ggx")
    assert run.returncode == 2
    assert "needs at least 4 samples" in run.stderr
    assert "got 3" in run.stderr


def test_a_run_folder_is_fitted_from_its_store(cli, tmp_path):
    from gonio.store import CaptureRecord, PoseRecord, RunStore

    samples = ggx_samples(1200, seed=5)
    folder = tmp_path / "run"
    poses = [PoseRecord(index=k, wi=(0.0, 0.0, 1.0), wo=(0.0, 0.0, 1.0)) for k in range(3)]
    with RunStore.create(folder, rig_text="r", plan_text="p", poses=poses) as store:
        for k in range(3):
            frame = folder / "frames" / f"p{k}.raw"
            frame.parent.mkdir(exist_ok=True)
            frame.write_bytes(bytes([k]) * 64)
            part = samples[k * 400 : (k + 1) * 400]
            part = BRDFSamples(part.wi, part.wo, part.value, part.sigma, pose=np.full(400, k))
            record = CaptureRecord.from_file(folder, frame, frame=0, exposure_s=0.01, iso=100)
            store.commit_pose(k, [record], part)
    run = cli("fit", str(folder), "--model", "ggx", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["n_samples"] == 1200
    assert payload["params"]["alpha"] == pytest.approx(0.25, rel=1e-6)


def test_a_merl_binary_is_fitted_after_export_and_import(cli, tmp_path):
    from gonio.store import export_merl

    path = tmp_path / "ggx.binary"
    export_merl(ggx_samples(20000, seed=6, sigma=False), path)
    run = cli("fit", str(path), "--model", "ggx", "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["n_samples"] > 1000  # one sample per filled cell
    # Cell centres are not the samples' own directions: the fit is close, not exact.
    assert payload["params"]["alpha"] == pytest.approx(0.25, rel=0.05)
    np.testing.assert_allclose(payload["params"]["f0"], TRUTH["f0"], rtol=0.1)


def test_bench_fit_json_reports_curves_ratios_and_writes_the_png(cli, tmp_path):
    png = tmp_path / "curves.png"
    run = cli(
        "bench", "fit", "--n", "3000", "--methods", "LD_LBFGS,scipy-fd,scipy-jac",
        "--cases", "ggx,blinn-phong n=200", "--png", str(png), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["benchmark"] == "fit"
    assert payload["default_algorithm"] == "LD_LBFGS"
    runs = {(r["method"], r["case"]): r for r in payload["runs"]}
    assert set(runs) == {
        (m, c) for m in ("LD_LBFGS", "scipy-fd", "scipy-jac") for c in ("ggx", "blinn-phong n=200")
    }
    mine = runs[("LD_LBFGS", "ggx")]
    assert mine["final_param_error"] < 1e-6
    assert mine["time_to_1e-6_s"] is not None
    assert mine["time_to_1e-3_s"] <= mine["time_to_1e-6_s"]
    times = [t for t, _ in mine["curve"]]
    assert times == sorted(times)
    assert mine["curve"][-1][1] == mine["final_param_error"]
    assert {r["case"] for r in payload["ratios_time_to_1e-6"]} == {"ggx", "blinn-phong n=200"}
    import cv2

    image = cv2.imread(str(png))
    assert image is not None
    assert image.shape[0] > 100
    assert image.shape[1] > 100


def test_bench_fit_refuses_an_unknown_method(cli):
    run = cli("bench", "fit", "--n", "1000", "--methods", "simplex")
    assert run.returncode == 2
    assert "unknown method 'simplex'" in run.stderr
