"""The radiometric calibration on the simulated rig, where the truth is known."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from support.calib_rig import SCENES, open_session

from calib import plots, radiometric
from calib.session import Session
from gonio.calibration import Calibration, load_calibration, save_calibration
from gonio.capture import ShutterLedger
from gonio.errors import CaptureError
from sim.scene import load_scene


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


def test_the_dark_frames_find_exactly_the_hot_pixels_a_sensor_has(tmp_path: Path) -> None:
    scene = tmp_path / "gold-hot.toml"
    text = (SCENES / "gold.toml").read_text()
    scene.write_text(text.replace("[sensor]", "[sensor]\nhot_pixels = 0.002"))
    with open_session(tmp_path, scene) as s:
        truth = s.devices.true_calibration
        assert truth is not None
        assert truth.hot_pixels is not None
        dark = radiometric.dark_frames(s, ((10.0, 100),), frames=2)
    true_hot = np.load(truth.hot_pixels)
    assert 450 < int(true_hot.sum()) < 800  # 0.2 % of 307,200 photosites, in 76,800 superpixels
    assert np.array_equal(dark.hot, true_hot)
    # their excess is in the dark frame as well: it is the true dark rate within its noise
    assert dark.rate[true_hot].mean() == pytest.approx(
        np.load(truth.dark)[true_hot].mean(), rel=0.05
    )


def test_a_black_level_the_files_misstate_shows_in_a_short_dark_frame(tmp_path: Path) -> None:
    """Dark current scales with the exposure, an offset does not: 1 ms frames show 3 DN."""
    text = (SCENES / "gold.toml").read_text()
    for name, bias in (("right", 0.0), ("off", 3.0)):
        scene = tmp_path / f"{name}.toml"
        scene.write_text(text.replace("[sensor]", f"[sensor]\nbias_dn = {bias}"))
        with open_session(tmp_path / name, scene) as s:
            dark = radiometric.dark_frames(s, ((10.0, 100), (0.001, 100)), frames=2)
        long_excess, short_excess = dark.excess
        assert abs(long_excess) < 1e-9  # the longest setting is the rate's own
        if bias == 0.0:
            assert abs(short_excess) < 0.1 * radiometric.DARK_EXCESS_LIMIT
        else:
            full_scale = 2**14 - 1 - 512
            assert short_excess == pytest.approx(bias / full_scale, rel=0.02)
            assert short_excess > radiometric.DARK_EXCESS_LIMIT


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
    assert back.hot_pixels is not None
    assert np.array_equal(np.load(back.hot_pixels), result.dark.hot)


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


# --------------------------------------------------------------------------- colour


def _colour():  # type: ignore[no-untyped-def]
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message='"Matplotlib" related API features')
        import colour
    return colour


def _chart_truth() -> tuple[np.ndarray, np.ndarray]:
    """The gold scene's chart, noise-free and independent of the code under test.

    (24, 3) the white-balanced camera RGB of each patch (its reflectance through
    Gaussian channel sensitivities of 30 nm about the scene's peaks, under the
    scene's equal-energy light, trapezoidal rule as the simulator integrates)
    and (24, 3) its XYZ under D65 (white diffuser Y = 1), from colour-science's data.
    """
    colour = _colour()
    shape = colour.SpectralShape(380, 780, 5)
    wl = np.arange(380.0, 781.0, 5.0)
    chart = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    rho = np.array([sd.copy().align(shape).values for sd in chart.values()])
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape).values
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values
    xyz = (rho * d65) @ cmfs / (d65 @ cmfs[:, 1])
    scene = load_scene(SCENES / "gold.toml")
    assert scene.light_spectrum == "E"  # per-channel intensities: an equal-energy light
    peaks = np.array([600.0, 540.0, 460.0])
    assert scene.sensitivity_nm == tuple(peaks)
    sens = np.exp(-0.5 * ((wl[None, :] - peaks[:, None]) / 30.0) ** 2)
    rgb = np.trapezoid(rho[:, None, :] * sens[None], wl, axis=-1) / np.trapezoid(sens, wl, axis=-1)
    return rgb, xyz


def _fit(rgb: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """The least-squares 3x3 M with xyz ~ M rgb."""
    return np.linalg.lstsq(rgb, xyz, rcond=None)[0].T


def test_the_chart_reads_its_reflectance_in_every_camera_channel(measured: Measured) -> None:
    c = measured.result.colour
    assert c is not None
    rgb, _ = _chart_truth()
    z = (c.measured - rgb) / c.sigma
    assert np.sqrt(np.mean(z**2)) < 2.0  # the noise the procedure states, give or take
    assert np.all(np.abs(c.measured / rgb - 1.0) < 0.015)
    assert np.hypot(*c.offset_m) < 0.3e-3  # found where the simulator put it (centred)


def test_the_colour_matrix_is_the_noise_free_optimum_within_its_noise(measured: Measured) -> None:
    c = measured.result.colour
    assert c is not None
    rgb, xyz = _chart_truth()
    optimum = _fit(rgb, xyz)
    # the fit's own noise: the same fit of the exact chart plus the patches' stated noise
    rng = np.random.default_rng(8)
    draws = np.array([_fit(rgb + rng.normal(0.0, c.sigma), xyz) for _ in range(200)])
    noise = draws.std(axis=0)
    m = np.array(c.camera_to_xyz)
    assert np.all(np.abs(m - optimum) < 5.0 * noise)
    assert np.abs(m - optimum).max() < 5e-3  # half a percent of the matrix's scale
    assert measured.result.calibration.camera_to_xyz == c.camera_to_xyz


def test_the_colour_matrix_maps_the_chart_within_the_lab_threshold(measured: Measured) -> None:
    result = measured.result
    c = result.colour
    assert c is not None
    colour = _colour()
    white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    lab_ref = colour.XYZ_to_Lab(c.reference_xyz, white)
    fitted = colour.delta_E(
        lab_ref, colour.XYZ_to_Lab(c.measured @ np.array(c.camera_to_xyz).T, white), "CIE 2000"
    )
    identity = colour.delta_E(lab_ref, colour.XYZ_to_Lab(c.measured, white), "CIE 2000")
    np.testing.assert_allclose(c.delta_e, fitted, rtol=1e-9)
    # the Gaussian sensitivities are no mix of the colour-matching functions: a residual remains
    assert 0.3 < c.delta_e_mean <= radiometric.COLOUR_DELTA_E_LIMIT
    assert c.delta_e_max < 4.0
    assert identity.mean() > 10.0 * c.delta_e_mean
    assert result.passes
    payload = result.as_dict()
    assert payload["camera_to_xyz"] == [list(row) for row in c.camera_to_xyz]
    assert payload["colour_delta_e_mean"] == c.delta_e_mean
    assert payload["colour_delta_e_max"] == c.delta_e_max


def test_the_colour_matrix_round_trips_through_the_calibration_file(
    measured: Measured, tmp_path: Path
) -> None:
    calibration = measured.result.calibration
    back = load_calibration(save_calibration(calibration, tmp_path / "calib.toml"))
    assert back.camera_to_xyz == calibration.camera_to_xyz
    assert back.camera_to_xyz != Calibration.camera_to_xyz  # measured, not the identity


def test_a_monochrome_camera_skips_the_colour_stage(tmp_path: Path) -> None:
    with open_session(tmp_path, "matte.toml") as s:
        truth = s.devices.true_calibration
        assert truth is not None
        result = radiometric.calibrate(
            s, truth, tmp_path / "out", size_m=0.03, frames=1, check_linearity=False
        )
        frames = [p.name for p in s.files]
    assert result.colour is None
    assert result.calibration.camera_to_xyz == truth.camera_to_xyz
    assert not any("chart" in name for name in frames)
    payload = result.as_dict()
    assert payload["camera_to_xyz"] is None
    assert payload["colour_stage"].startswith("skipped: a monochrome camera")
    # its figure: the flat field (with its colour bar) and the dark rate, no chart, no linearity
    fig = plots.radiometric_png(result, tmp_path / "radiometric.png")
    assert cv2.imread(str(tmp_path / "radiometric.png")) is not None
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 3
    assert titles[0].startswith("Flat field (mono)")
    assert titles[1].startswith("Dark rate")
    assert not any("chart" in t or "inear" in t for t in titles)


def _chart_instead(session: Session, kind: str, **spec: object) -> None:
    """Have the simulated operator put ``kind`` where the chart should go."""

    def place(_kind: str, _instruction: str, **chart: object) -> None:
        session.devices.camera.set_target(kind, **{**chart, **spec} if kind == "chart" else spec)

    session.place = place  # type: ignore[method-assign]


def test_a_white_target_where_the_chart_should_be_is_no_chart(
    session: Session, measured: Measured
) -> None:
    _chart_instead(session, "white", albedo=0.99, size_m=0.05)
    truth = session.devices.true_calibration
    with pytest.raises(CaptureError, match=r"no chart found.*put the chart \(30 x 20 mm"):
        radiometric.colour_chart(
            session, truth, None, None, exposure_s=measured.result.white.exposure_s, frames=1
        )


def test_a_chart_with_the_lens_cap_on_is_too_dark(session: Session, measured: Measured) -> None:
    _chart_instead(session, "cap")
    truth = session.devices.true_calibration
    with pytest.raises(CaptureError, match=r"too dark.*lens cap off"):
        radiometric.colour_chart(
            session, truth, None, None, exposure_s=measured.result.white.exposure_s, frames=1
        )


def test_a_saturated_chart_says_to_shorten_the_exposure(session: Session) -> None:
    truth = session.devices.true_calibration
    with pytest.raises(CaptureError, match=r"saturated.*shorten the exposure"):
        radiometric.colour_chart(session, truth, None, None, exposure_s=1.0, frames=1)


def test_a_chart_upside_down_is_refused(session: Session, measured: Measured) -> None:
    layout = radiometric.ChartLayout()
    _chart_instead(session, "chart", centres_m=layout.centres()[::-1])  # turned 180 degrees
    truth = session.devices.true_calibration
    with pytest.raises(CaptureError, match="right way up"):
        radiometric.colour_chart(
            session, truth, None, None, exposure_s=measured.result.white.exposure_s, frames=1
        )


def test_a_chart_placed_off_centre_is_found_where_it_lies(
    session: Session, measured: Measured
) -> None:
    layout = radiometric.ChartLayout()
    shift = np.array([-1.2e-3, 0.8e-3])  # a millimetre off, as a hand or the intrinsics put it
    _chart_instead(session, "chart", centres_m=layout.centres() + shift)
    truth = session.devices.true_calibration
    assert truth is not None
    c = radiometric.colour_chart(
        session,
        truth.with_(light=measured.result.calibration.light),
        None,
        None,
        exposure_s=measured.result.white.exposure_s,
        frames=1,
    )
    assert np.hypot(*(np.array(c.offset_m) - shift)) < 0.3e-3
    assert float(c.spread.max()) < radiometric.CHART_SPREAD_LIMIT
    assert c.delta_e_mean <= radiometric.COLOUR_DELTA_E_LIMIT


# --------------------------------------------------------------------------- the figure


def test_the_figure_shows_linearity_flat_dark_and_each_patch_of_the_chart(
    measured: Measured, tmp_path: Path
) -> None:
    result = measured.result
    c = result.colour
    assert c is not None
    path = tmp_path / "radiometric.png"
    fig = plots.radiometric_png(result, path)
    image = cv2.imread(str(path))  # BGR, 8 bits
    assert image is not None
    assert image.shape == (940, 1400, 3)
    assert path.stat().st_size < 150_000
    titles = [ax.get_title() for ax in fig.axes]
    for start in ("Linearity", "Deviation from linear", "Flat field (green)", "Dark rate"):
        assert any(t.startswith(start) for t in titles), start
    (chart,) = [ax for ax in fig.axes if ax.get_title().startswith("Colour chart")]
    # each patch's left half is the chart's colour, its right half the measured one, in sRGB
    reference = plots._srgb(c.reference_xyz)
    mapped = plots._srgb(c.measured @ np.array(c.camera_to_xyz).T)
    for k in (0, 5, 14, 18, 23):  # dark skin, bluish green, red, white, black
        row, column = divmod(k, radiometric.ChartLayout.COLUMNS)
        for x, want in ((0.27, reference[k]), (0.73, mapped[k])):
            u, v = chart.transData.transform((column + x, row + 0.3))
            got = image[round(image.shape[0] - v), round(u)][::-1] / 255.0
            np.testing.assert_allclose(got, want, atol=3 / 255, err_msg=c.names[k])
    assert [t.get_text() for t in chart.texts][::2] == [f"{d:.2f}" for d in c.delta_e]
