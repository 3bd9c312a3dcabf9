"""`gonio export` as a user runs it: a real subprocess on a real run folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.cli import gonio

from gonio.samples import BRDFSamples, read_csv
from gonio.store import CaptureRecord, PoseRecord, RunStore, import_merl

SCALE = np.array([1.0, 1.15, 1.66]) / 1500.0


def pose_samples(index: int) -> BRDFSamples:
    """Four samples per pose, all in one MERL cell per pose, with known values."""
    theta = np.radians(20.0 + 10.0 * index)
    w = np.array([np.sin(theta), 0.0, np.cos(theta)])
    mirror = w * [-1.0, -1.0, 1.0]
    value = np.array([[0.1, 0.2, 0.3]]) * (index + 1) + np.array([[0.0], [0.01], [0.02], [0.03]])
    return BRDFSamples(
        wi=np.tile(w, (4, 1)),
        wo=np.tile(mirror, (4, 1)),
        value=value,
        sigma=0.01 * value,
        pose=np.full(4, index),
    )


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A run of three poses, two of them committed, the run still marked running."""
    folder = tmp_path_factory.mktemp("runs") / "run-1"
    poses = [PoseRecord(index=k, wi=(0.0, 0.0, 1.0), wo=(0.0, 0.0, 1.0)) for k in range(3)]
    with RunStore.create(folder, rig_text="rig", plan_text="plan", poses=poses) as store:
        for index in (0, 1):
            frame = folder / f"p{index}.raw"
            frame.write_bytes(bytes([index]) * 100)
            record = CaptureRecord.from_file(folder, frame, frame=0, exposure_s=0.01, iso=100)
            store.commit_pose(index, [record], pose_samples(index))
    return folder


def test_export_csv_json_names_the_run_and_the_file_holds_the_committed_samples(
    run_folder, tmp_path
):
    out = tmp_path / "samples.csv"
    run = gonio("export", str(run_folder), "--format", "csv", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["run"] == str(run_folder)
    assert payload["format"] == "csv"
    assert payload["out"] == str(out)
    assert payload["samples"] == 8
    assert payload["cells"] is None
    assert payload["poses_done"] == 2
    assert payload["run_status"] == "running"
    back = read_csv(out)
    expected = BRDFSamples.concat(pose_samples(0), pose_samples(1))
    np.testing.assert_array_equal(back.value, expected.value)
    np.testing.assert_array_equal(back.sigma, expected.sigma)
    np.testing.assert_array_equal(back.pose, [0] * 4 + [1] * 4)


def test_export_merl_json_counts_the_cells_and_the_table_holds_the_cell_means(run_folder, tmp_path):
    out = tmp_path / "run.binary"
    run = gonio("export", str(run_folder), "--format", "merl", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert (payload["format"], payload["samples"], payload["cells"]) == ("merl", 8, 2)
    assert (payload["dropped"], payload["clipped"]) == (0, 0)
    back = import_merl(out)
    means = [pose_samples(i).value.mean(axis=0) for i in (0, 1)]
    order = np.argsort(back.wi[:, 0])  # pose 0 is nearer the normal
    np.testing.assert_allclose(back.value[order], means, rtol=1e-14)
    assert np.all(back.value / SCALE > 0)


def test_export_prints_a_line_for_people(run_folder, tmp_path):
    run = gonio("export", str(run_folder), "--format", "merl", "--out", str(tmp_path / "x.binary"))
    assert run.returncode == 0, run.stderr
    assert "wrote 8 samples of run" in run.stdout
    assert "2 of 1,458,000 cells filled" in run.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--format", "tiff", "--out", "{tmp}/x"],
            "--format 'tiff' is not a format; accepted: csv, merl",
        ),
        (["--format", "csv"], "--out FILE is required"),
        (["--format", "csv", "--out", "{tmp}/nowhere/x.csv"], "nowhere/x.csv: cannot write"),
    ],
    ids=["bad-format", "no-out", "unwritable-out"],
)
def test_bad_options_are_one_line_and_exit_code_2(run_folder, tmp_path, args, message):
    run = gonio("export", str(run_folder), *(a.format(tmp=tmp_path) for a in args))
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert message in lines[0]
    assert "Traceback" not in run.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_is_not_a_run_is_one_line_naming_it(tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "run.sqlite").write_bytes(b"not sqlite" * 50)
    run = gonio("export", str(tmp_path / "photos"), "--format", "csv", "--out", "x.csv")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert str(tmp_path / "photos" / "run.sqlite") in lines[0]
    assert "not a gonio run store" in lines[0]
    assert sorted(p.name for p in (tmp_path / "photos").iterdir()) == ["run.sqlite"]
