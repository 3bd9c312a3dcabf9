"""The radiometric calibration on the simulated rig, where the truth is known."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from support.calib_rig import open_session

from calib import radiometric
from calib.session import Session
from gonio.calibration import Calibration, load_calibration, save_calibration
from gonio.capture import ShutterLedger
from gonio.errors import CaptureError


@dataclass(frozen=True)
class Measured:
    result: radiometric.RadiometricResult
    truth: Calibration
    folder: Path
    run_id: str


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> Measured:
    folder = tmp_path_factory.mktemp("radiometric")
    with open_session(folder) as s:
        truth = s.devices.true_calibration
        assert truth is not None
        result = radiometric.calibrate(
            s, truth, folder / "out", size_m=s.devices.scene.sample_size_m
        )
        return Measured(result, truth, folder, s.run_id)


def test_the_white_reference_gives_e_ref_within_one_percent(measured: Measured) -> None:
    result, truth = measured.result, measured.truth
    measured_e = np.array(result.white.e_ref)
    true_e = np.array(truth.light.e_ref)
    assert np.all(np.abs(measured_e / true_e - 1.0) < 0.01)
    assert result.white.d_ref_m == truth.light.d_ref_m
    # the stated uncertainty is honest: the truth lies within a few sigma (or 1e-4)
    assert np.all(
        np.abs(measured_e - true_e) < np.maximum(5 * np.array(result.white.sigma), 1e-4 * true_e)
    )
    assert result.passes


def test_the_flat_field_has_unit_mean_and_follows_the_vignetting(measured: Measured) -> None:
    result, truth = measured.result, measured.truth
    flat = result.flat.flat
    true_flat = np.load(truth.flat)
    assert flat.shape == true_flat.shape
    assert np.allclose(flat.mean(axis=(0, 1)), 1.0)
    # far better than no flat at all: the residual is the noise of the averaged frames
    assert np.std(flat - true_flat) < 0.5 * np.std(true_flat)
    corner, centre = flat[:8, :8].mean(), flat[110:130, 150:170].mean()
    assert corner / centre == pytest.approx(
        true_flat[:8, :8].mean() / true_flat[110:130, 150:170].mean(), rel=2e-3
    )


def test_the_dark_frame_is_the_dark_current_and_finds_no_hot_pixels(measured: Measured) -> None:
    result, truth = measured.result, measured.truth
    true_dark = np.load(truth.dark)
    assert result.dark.rate.mean() == pytest.approx(true_dark.mean(), rel=0.02)
    assert int(result.dark.hot.sum()) == 0


def test_the_sensor_is_linear_over_the_range(measured: Measured) -> None:
    result = measured.result
    assert result.linearity is not None
    assert result.linearity.max_deviation < radiometric.LINEARITY_LIMIT
    assert result.linearity.linear_up_to > 0.7


def test_every_calibration_frame_is_in_the_shutter_ledger(measured: Measured) -> None:
    folder, run_id = measured.folder, measured.run_id
    assert run_id.startswith("calib-")
    with ShutterLedger(folder / "ledger.sqlite") as ledger:
        spent = ledger.run_actuations(run_id)
        frames = sorted((folder / "session" / "frames").glob("*.dng"))
        assert len(spent) == len(frames) == ledger.body("SIM-0001").actuations
        assert all(a.arrived for a in spent)


def test_the_measured_calibration_round_trips_through_its_file(
    measured: Measured, tmp_path: Path
) -> None:
    result = measured.result
    path = save_calibration(result.calibration, tmp_path / "calib.toml")
    back = load_calibration(path)
    assert back.light == result.calibration.light
    assert back.source == "gonio calib radiometric"
    assert back.captures
    assert back.date
    assert np.array_equal(np.load(back.flat), result.flat.flat)


def test_a_saturated_white_reference_says_to_shorten_the_exposure(session: Session) -> None:
    truth = session.devices.true_calibration
    with pytest.raises(CaptureError, match=r"saturated.*shorten the exposure"):
        radiometric.white_reference(
            session, truth, None, None, size_m=0.05, exposure_s=1.0, frames=1
        )


def test_a_white_reference_out_of_view_is_a_clear_error(session: Session) -> None:
    truth = session.devices.true_calibration
    # a target 1 mm across gives fewer patches than the procedure trusts
    with pytest.raises(CaptureError, match="patches of the target are in view"):
        radiometric.white_reference(
            session, truth, None, None, size_m=0.001, exposure_s=0.005, frames=1, grid=1
        )
