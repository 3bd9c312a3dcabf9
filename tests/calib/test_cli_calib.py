"""``gonio calib`` as a user runs it: one JSON object, or one line on stderr and exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
from support.calib_rig import SCENES, fast_rig
from support.cli import gonio

from gonio.calibration import load_calibration


def test_calib_radiometric_json_has_e_ref_and_d_ref_and_writes_the_file(tmp_path: Path) -> None:
    out = tmp_path / "calib.toml"
    rig = fast_rig(tmp_path)
    done = gonio(
        "calib", "radiometric", "--rig", rig, "--scene", SCENES / "gold.toml",
        "--out", out, "--ledger", tmp_path / "ledger.sqlite", "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    payload = json.loads(done.stdout)
    assert payload["passes"] is True
    assert len(payload["E_ref"]) == 3
    assert payload["d_ref_m"] == 0.5
    assert all(abs(e) < 1.0 for e in payload["truth"]["E_ref_error_pct"])
    calibration = load_calibration(out)
    assert list(calibration.light.e_ref) == payload["E_ref"]
    assert [list(row) for row in calibration.camera_to_xyz] == payload["camera_to_xyz"]
    assert payload["colour_delta_e_mean"] <= 3.0
    assert payload["colour_stage"].startswith("ColorChecker")
    assert calibration.flat is not None
    assert calibration.flat.exists()
    assert calibration.source == "gonio calib radiometric"
    plot = Path(payload["plot"])
    assert plot == tmp_path / "calib.toml.files" / "radiometric.png"
    image = cv2.imread(str(plot))
    assert image is not None
    assert image.shape[0] > 500
    assert image.shape[1] > 1000


def test_calib_with_a_bad_out_name_is_one_line_and_exit_2(tmp_path: Path) -> None:
    done = gonio(
        "calib", "radiometric", "--rig", fast_rig(tmp_path), "--scene", SCENES / "gold.toml",
        "--out", tmp_path / "calib.txt", "--ledger", tmp_path / "ledger.sqlite",
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--out" in done.stderr
    assert ".toml" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_bad_dark_setting_is_one_line_saying_what_is_accepted(tmp_path: Path) -> None:
    done = gonio(
        "calib", "radiometric", "--rig", fast_rig(tmp_path), "--scene", SCENES / "gold.toml",
        "--out", tmp_path / "calib.toml", "--dark", "10:100", "--dark", "1ms",
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--dark '1ms': expected SECONDS:ISO" in done.stderr
    assert not (tmp_path / "calib.toml").exists()


def test_a_misstated_black_level_fails_the_radiometric_calibration_naming_it(
    tmp_path: Path,
) -> None:
    scene = tmp_path / "biased.toml"
    scene.write_text(
        (SCENES / "gold.toml").read_text().replace("[sensor]", "[sensor]\nbias_dn = 3")
    )
    done = gonio(
        "calib", "radiometric", "--rig", fast_rig(tmp_path), "--scene", scene,
        "--out", tmp_path / "calib.toml", "--ledger", tmp_path / "ledger.sqlite",
        "--dark", "10:100", "--dark", "0.001:100",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "dark at 0.001 s ISO 100" in done.stdout
    assert "the camera's black level is off" in done.stdout
    assert "DOES NOT PASS" in done.stdout


def test_calib_kinematic_json_has_offsets_by_joint(tmp_path: Path) -> None:
    scene = tmp_path / "gold-offsets.toml"
    text = (SCENES / "gold.toml").read_text()
    scene.write_text(
        text.replace("[sensor]", "[errors]\nzero_offset_deg = { camera_pitch = 1.5 }\n\n[sensor]")
    )
    done = gonio(
        "calib", "kinematic", "--rig", fast_rig(tmp_path), "--scene", scene,
        "--out", tmp_path / "c.toml", "--ledger", tmp_path / "ledger.sqlite", "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    payload = json.loads(done.stdout)
    assert payload["passes"] is True
    assert abs(payload["offsets_deg"]["camera_pitch"] - 1.5) < 0.05
    assert payload["offsets_deg"]["light_pitch"] is None
    assert "written" not in payload
    mount = load_calibration(tmp_path / "c.toml").camera_mount
    assert mount == tuple(payload["camera_mount_rvec"])
    assert payload["plot"] == str(tmp_path / "c.toml.files" / "kinematic.png")
    assert cv2.imread(payload["plot"]) is not None
