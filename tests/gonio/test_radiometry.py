"""Specification of gonio.radiometry: RAW -> linear image -> HDR radiance -> BRDF samples.

Nothing here uses the simulator.  Each test builds its own sensor data with its
own seeded noise model (Poisson shot noise, Gaussian read noise, rounding to DN,
clipping at the white level), writes it with gonio.dng, and checks what
radiometry recovers against the truth it started from.  Noise checks are
statistical (chi-square over the image, standardised residuals), with bounds
several standard errors wide; the generators are seeded, so a run is
reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from gonio import brdf, optics
from gonio import radiometry as rm
from gonio.calibration import Calibration, Intrinsics, LightReference, SensorModel
from gonio.dng import CFA_PATTERNS, write_dng
from gonio.errors import CaptureError, ConfigError, DataError

# --------------------------------------------------------------------------- a synthetic sensor


@dataclass(frozen=True)
class SyntheticSensor:
    """A sensor as the tests model it (independently of gonio.radiometry)."""

    bits: int = 14
    black: tuple[int, int, int] = (512, 1000, 2000)  # per colour R, G, B: very different
    gain_e: float = 30000.0  # electrons per normalised full scale at ISO 100
    read_noise_e: float = 3.0  # electrons, the same at every ISO
    iso_reference: int = 100

    @property
    def white(self) -> int:
        return 2**self.bits - 1

    @property
    def model(self) -> SensorModel:
        return SensorModel(self.iso_reference, self.gain_e, self.read_noise_e)

    def colours(self, cfa: str, height: int, width: int) -> np.ndarray:
        """Colour index (0 R, 1 G, 2 B) of each photosite."""
        return np.tile(np.array(CFA_PATTERNS[cfa]).reshape(2, 2), (height // 2, width // 2))

    def mosaic(self, signal: np.ndarray, cfa: str) -> np.ndarray:
        """(h, w, 3) expected normalised signal per superpixel -> (2h, 2w) per photosite."""
        h, w, _ = signal.shape
        colour = self.colours(cfa, 2 * h, 2 * w)
        full = np.repeat(np.repeat(signal, 2, axis=0), 2, axis=1)
        return np.take_along_axis(full, colour[..., None], axis=-1)[..., 0]

    def expose(
        self,
        photosite_signal: np.ndarray,
        colour: np.ndarray | None,
        rng: np.random.Generator,
        iso: float = 100.0,
        noise: bool = True,
    ) -> np.ndarray:
        """Expected normalised signal per photosite -> uint16 DN with noise, black and clipping."""
        black = np.asarray(self.black, dtype=np.float64)
        b = black[0] if colour is None else black[colour]
        s = np.maximum(photosite_signal, 0.0)
        if noise:
            g = self.gain_e * self.iso_reference / iso
            s = (rng.poisson(s * g) + rng.normal(0.0, self.read_noise_e, s.shape)) / g
        dn = np.round(b + s * (self.white - b))
        return np.clip(dn, 0, self.white).astype(np.uint16)

    def variance(self, signal: np.ndarray, cfa: str | None, iso: float = 100.0) -> np.ndarray:
        """Predicted variance of a decoded value: shot + read + rounding, averaged photosites."""
        g = self.gain_e * self.iso_reference / iso
        read = (self.read_noise_e / g) ** 2
        if cfa is None:
            q = 1.0 / (self.white - self.black[0])
            return signal / g + read + q * q / 12.0
        q = 1.0 / (self.white - np.asarray(self.black, dtype=np.float64))
        var = signal / g + read + q * q / 12.0
        return var / np.array([1.0, 2.0, 1.0])  # two greens averaged

    def write(self, path: Path, dn: np.ndarray, cfa: str | None, **tags) -> Path:
        black = (self.black[0],) if cfa is None else self.black
        return write_dng(
            path,
            dn,
            cfa=cfa,
            black_level=black,
            white_level=self.white,
            camera_model="test",
            **tags,
        )

    def capture(
        self,
        path: Path,
        signal: np.ndarray,
        cfa: str,
        rng: np.random.Generator,
        iso: float = 100.0,
        noise: bool = True,
    ) -> Path:
        h, w = signal.shape[:2]
        dn = self.expose(self.mosaic(signal, cfa), self.colours(cfa, 2 * h, 2 * w), rng, iso, noise)
        return self.write(path, dn, cfa)


def smooth_scene(h: int, w: int, low: float = 0.05, high: float = 0.9) -> np.ndarray:
    """(h, w, 3) expected signals between low and high, different in each channel."""
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    base = 0.5 + 0.5 * np.sin(5.0 * x + 3.0 * y)
    return low + (high - low) * np.stack([base, base[::-1], 1.0 - base], axis=-1)


def chi_square_per_value(residual: np.ndarray, variance: np.ndarray) -> float:
    return float(np.sum(residual**2 / variance) / residual.size)


def assert_within_noise(decoded: np.ndarray, truth: np.ndarray, variance: np.ndarray) -> None:
    """Chi-square per value ~ 1 and unbiased in every channel, to 4 standard errors."""
    n = decoded.size
    chi2 = chi_square_per_value(decoded - truth, variance)
    assert abs(chi2 - 1.0) < 4.0 * math.sqrt(2.0 / n), f"chi2/N = {chi2:.4f} over {n} values"
    z = (decoded - truth) / np.sqrt(variance)
    z = z.reshape(-1, z.shape[-1]) if z.ndim == 3 else z.reshape(-1, 1)
    bias = np.abs(z.mean(axis=0))
    assert np.all(bias < 4.0 / math.sqrt(z.shape[0])), f"mean standardised residuals {bias}"


# --------------------------------------------------------------------------- decode


@pytest.mark.parametrize("bits", [12, 14, 16])
@pytest.mark.parametrize("cfa", sorted(CFA_PATTERNS))
def test_decode_recovers_linear_values_within_the_sensor_noise(tmp_path, cfa, bits):
    sensor = SyntheticSensor(bits=bits)
    truth = smooth_scene(48, 64)
    rng = np.random.default_rng(bits * 100 + sorted(CFA_PATTERNS).index(cfa))
    path = sensor.capture(tmp_path / "f.dng", truth, cfa, rng)
    image = rm.decode(path)
    assert image.rgb.shape == (48, 64, 3)
    assert image.mono is None
    assert image.cfa == cfa
    assert image.black_level == (512.0, 1000.0, 2000.0)
    assert image.white_level == sensor.white
    assert not image.saturated.any()
    assert_within_noise(image.rgb, truth, sensor.variance(truth, cfa))


def test_decode_gives_values_in_rgb_order_whatever_the_layout(tmp_path):
    # noiseless, three distinct constant channels: any mix-up of position and colour shows
    sensor = SyntheticSensor()
    truth = np.broadcast_to(np.array([0.2, 0.5, 0.8]), (12, 16, 3))
    rng = np.random.default_rng(0)
    for cfa in CFA_PATTERNS:
        image = rm.decode(sensor.capture(tmp_path / f"{cfa}.dng", truth, cfa, rng, noise=False))
        q = image.quantisation_step()
        assert np.all(np.abs(image.rgb - truth) <= 0.5 * q + 1e-12), cfa


def test_a_monochrome_sensor_decodes_to_full_resolution_mono(tmp_path):
    sensor = SyntheticSensor(bits=12, black=(256, 256, 256))
    y, x = np.mgrid[0:40, 0:60]
    truth = 0.1 + 0.7 * (x + y) / (40 + 60)
    rng = np.random.default_rng(7)
    path = sensor.write(tmp_path / "m.dng", sensor.expose(truth, None, rng), None)
    image = rm.decode(path)
    assert image.rgb is None
    assert image.cfa is None
    assert image.mono.shape == (40, 60)
    assert image.channels == ("f",)
    assert image.data.shape == (40, 60, 1)
    assert image.black_level == (256.0,)
    assert_within_noise(image.mono, truth, sensor.variance(truth, None))


def test_saturation_marks_the_superpixels_with_a_photosite_near_white(tmp_path):
    sensor = SyntheticSensor()
    truth = np.full((12, 16, 3), 0.5)
    rng = np.random.default_rng(0)
    dn = sensor.expose(
        sensor.mosaic(truth, "GRBG"), sensor.colours("GRBG", 24, 32), rng, noise=False
    )
    dn[4, 6] = sensor.white  # GRBG: (even, even) is a green, of superpixel (2, 3)
    dn[11, 3] = sensor.white  # and (odd, odd) the other green, of superpixel (5, 1)
    b = sensor.black[2]  # (odd, even) is blue: at 99.5 % of its range, above the 99 % threshold
    dn[7, 10] = round(b + 0.995 * (sensor.white - b))
    dn[9, 12] = round(b + 0.98 * (sensor.white - b))  # below the threshold: not saturated
    image = rm.decode(sensor.write(tmp_path / "s.dng", dn, "GRBG"))
    assert np.argwhere(image.saturated).tolist() == [[2, 3], [3, 5], [5, 1]]
    assert image.saturated_channels[2, 3].tolist() == [False, True, False]
    assert image.saturated_channels[5, 1].tolist() == [False, True, False]
    assert image.saturated_channels[3, 5].tolist() == [False, False, True]


def test_demosaic_is_linear_and_normalised_like_the_superpixels(tmp_path):
    sensor = SyntheticSensor()
    truth = np.broadcast_to(np.array([0.3, 0.6, 0.45]), (16, 20, 3))
    rng = np.random.default_rng(0)
    path = sensor.capture(tmp_path / "d.dng", truth, "BGGR", rng, noise=False)
    full = rm.decode(path, demosaic=True)
    assert full.rgb.shape == (32, 40, 3)
    assert full.binning == 1
    q = full.quantisation_step()
    assert np.all(np.abs(full.rgb - truth[0, 0]) <= 0.5 * q + 1e-12)
    assert not full.saturated.any()


def test_demosaic_marks_pixels_next_to_a_saturated_photosite(tmp_path):
    sensor = SyntheticSensor()
    truth = np.full((16, 20, 3), 0.4)
    rng = np.random.default_rng(0)
    dn = sensor.expose(
        sensor.mosaic(truth, "RGGB"), sensor.colours("RGGB", 32, 40), rng, noise=False
    )
    dn[10, 10] = sensor.white  # a red photosite (even, even)
    full = rm.decode(sensor.write(tmp_path / "d.dng", dn, "RGGB"), demosaic=True)
    expected = np.zeros((32, 40), dtype=bool)
    expected[9:12, 9:12] = True
    assert np.array_equal(full.saturated_channels[..., 0], expected)
    assert not full.saturated_channels[..., 1:].any()


def test_decode_and_merge_give_identical_values_in_one_thread_or_several(tmp_path):
    # tall enough for several row bands per worker, so the pool really runs
    sensor = SyntheticSensor()
    truth = smooth_scene(600, 24)
    rng = np.random.default_rng(8)
    paths = [
        sensor.capture(tmp_path / f"{k}.dng", truth * scale, "GRBG", rng)
        for k, scale in enumerate((1.0, 0.25))
    ]
    one = [rm.decode(p, workers=1) for p in paths]
    many = [rm.decode(p, workers=3) for p in paths]
    for a, b in zip(one, many, strict=True):
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.saturated_channels, b.saturated_channels)
    frames = [rm.Exposure(im, t, 100) for im, t in zip(one, (1.0, 0.25), strict=True)]
    m1 = rm.merge_bracket(frames, sensor.model, workers=1)
    m3 = rm.merge_bracket(frames, sensor.model, workers=3)
    assert np.array_equal(m1.value, m3.value)
    assert np.array_equal(m1.sigma, m3.sigma)
    assert_within_noise(many[0].rgb, truth, sensor.variance(truth, "GRBG"))


# --------------------------------------------------------------------------- bad input


def test_garbage_bytes_are_a_capture_error_naming_the_file(tmp_path):
    path = tmp_path / "garbage.dng"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 50_000, dtype=np.uint8).tobytes())
    with pytest.raises(CaptureError) as err:
        rm.decode(path)
    assert str(err.value).startswith(f"{path}: ")
    assert "\n" not in str(err.value)


def test_a_truncated_dng_is_a_capture_error_naming_the_file(tmp_path):
    sensor = SyntheticSensor()
    good = sensor.capture(
        tmp_path / "good.dng", smooth_scene(24, 32), "RGGB", np.random.default_rng(0)
    )
    data = good.read_bytes()
    for fraction in (0.95, 0.5, 0.02):
        path = tmp_path / f"cut-{fraction}.dng"
        path.write_bytes(data[: int(len(data) * fraction)])
        with pytest.raises(CaptureError) as err:
            rm.decode(path)
        assert str(err.value).startswith(f"{path}: ")
        assert "\n" not in str(err.value)


def test_a_missing_file_is_a_capture_error(tmp_path):
    with pytest.raises(CaptureError, match="no such RAW file"):
        rm.decode(tmp_path / "nothing.dng")


def test_an_all_saturated_image_is_a_capture_error(tmp_path):
    sensor = SyntheticSensor()
    dn = np.full((24, 32), sensor.white, dtype=np.uint16)
    path = sensor.write(tmp_path / "white.dng", dn, "RGGB")
    with pytest.raises(CaptureError, match="every photosite is saturated") as err:
        rm.decode(path)
    assert str(err.value).startswith(f"{path}: ")
    assert rm.decode(path, check=False).all_saturated


def test_an_all_dark_image_is_a_capture_error(tmp_path):
    sensor = SyntheticSensor()
    rng = np.random.default_rng(3)
    # light off: black level plus read noise only
    dn = sensor.expose(np.zeros((24, 32)), sensor.colours("RGGB", 24, 32), rng)
    path = sensor.write(tmp_path / "dark.dng", dn, "RGGB")
    with pytest.raises(CaptureError, match="all dark") as err:
        rm.decode(path)
    assert str(err.value).startswith(f"{path}: ")
    image = rm.decode(path, check=False)
    assert image.all_dark
    assert np.all(np.isfinite(image.rgb))


def test_a_dim_but_exposed_image_is_not_all_dark(tmp_path):
    sensor = SyntheticSensor()
    truth = np.full((12, 16, 3), 0.0)
    truth[3, 4, 1] = 0.02  # one green superpixel at 2 % of full scale
    path = sensor.capture(
        tmp_path / "dim.dng", truth, "RGGB", np.random.default_rng(0), noise=False
    )
    assert not rm.decode(path).all_dark


# --------------------------------------------------------------------------- exposure, dark, flat


def test_exposure_normalisation_divides_by_time_and_relative_iso():
    sensor = SensorModel(iso_reference=100)
    assert rm.normalise_exposure(0.5, 0.01, 400, sensor).item() == pytest.approx(12.5)
    assert rm.exposure_scale(2.0, 50, sensor) == pytest.approx(1.0)
    with pytest.raises(DataError, match="exposure time"):
        rm.exposure_scale(0.0, 100, sensor)
    with pytest.raises(DataError, match="ISO"):
        rm.exposure_scale(1.0, float("nan"), sensor)


def test_dark_is_subtracted_and_flat_divided_per_channel_or_for_all():
    rate = np.full((2, 2, 3), 10.0)
    dark = np.array([[1.0, 2.0], [3.0, 4.0]])
    flat = np.full((2, 2, 3), 0.5)
    assert rm.subtract_dark(rate, dark)[1, 0].tolist() == [7.0, 7.0, 7.0]
    assert rm.divide_flat(rate, flat)[0, 1].tolist() == [20.0, 20.0, 20.0]
    with pytest.raises(DataError, match="> 0"):
        rm.divide_flat(rate, np.zeros((2, 2)))


# --------------------------------------------------------------------------- HDR


def bracket(
    tmp_path: Path,
    sensor: SyntheticSensor,
    radiance: np.ndarray,
    exposures: list[float],
    rng: np.random.Generator,
    cfa: str = "RGGB",
    iso: float = 100.0,
    dark: np.ndarray | None = None,
    flat: np.ndarray | None = None,
) -> list[rm.Exposure]:
    """Capture a (h, w, 3) radiance (camera units) at several exposure times and decode."""
    frames = []
    for k, t in enumerate(exposures):
        a = t * iso / sensor.iso_reference
        seen = radiance * (1.0 if flat is None else flat)
        signal = a * (seen + (0.0 if dark is None else dark))
        path = sensor.capture(tmp_path / f"frame-{k}.dng", signal, cfa, rng, iso=iso)
        frames.append(rm.Exposure(rm.decode(path, check=False), t, iso))
    return frames


def specular_scene(h: int, w: int, diffuse: float, peak_ratio: float) -> np.ndarray:
    """Diffuse level plus a Gaussian highlight peak_ratio times brighter, per channel tints."""
    y, x = np.mgrid[0:h, 0:w]
    r2 = ((x - 0.6 * w) ** 2 + (y - 0.4 * h) ** 2) / (0.12 * min(h, w)) ** 2
    profile = 1.0 + peak_ratio * np.exp(-0.5 * r2)
    return diffuse * profile[..., None] * np.array([1.0, 0.8, 0.6])


def patch_means(a: np.ndarray, size: int) -> np.ndarray:
    h, w, c = a.shape
    return a.reshape(h // size, size, w // size, size, c).mean(axis=(1, 3))


def test_hdr_merge_of_a_1e5_specular_scene_is_within_noise_and_1_percent_per_patch(tmp_path):
    sensor = SyntheticSensor()
    exposures = [1e-5 * 16.0**k for k in range(5)]  # ratio 65536 end to end
    truth = specular_scene(64, 96, diffuse=0.8, peak_ratio=1e5)  # peak: 0.8 of full scale at 1e-5 s
    frames = bracket(tmp_path, sensor, truth, exposures, np.random.default_rng(11))
    assert any(f.image.saturated.any() for f in frames)  # the bracket really clips
    with np.errstate(all="raise"):
        merged = rm.merge_bracket(frames, sensor.model)
    assert merged.valid.all()  # some frame is unsaturated everywhere
    z = (merged.value - truth) / merged.sigma
    assert np.mean(np.abs(z) > 3.0) < 0.006  # 0.27 % expected for Gaussian noise
    assert abs(float(np.mean(z * z)) - 1.0) < 0.08
    assert abs(float(np.mean(z))) < 4.0 / math.sqrt(z.size)  # unbiased weights
    relative = patch_means(merged.value, 8) / patch_means(truth, 8) - 1.0
    assert np.abs(relative).max() < 0.01
    # sigma is the noise model's: every frame's inverse variance, added
    weights = sum(t * t / sensor.variance(truth[0, 0] * t, "RGGB") for t in exposures)
    np.testing.assert_allclose(merged.sigma[0, 0], 1.0 / np.sqrt(weights), rtol=0.01)


def test_merge_weights_leave_no_bias_when_frames_weigh_alike(tmp_path):
    # Weights from each frame's *observed* signal favour frames whose noise came out
    # low (here a bias of about -0.07 sigma); weights from the predicted signal do not.
    sensor = SyntheticSensor(gain_e=2000.0)  # few electrons: strong shot noise
    truth = smooth_scene(64, 96, 0.02, 0.4)
    frames = bracket(tmp_path, sensor, truth, [1.0, 1.0, 2.0], np.random.default_rng(11))
    with np.errstate(all="raise"):
        merged = rm.merge_bracket(frames, sensor.model)
    z = (merged.value - truth) / merged.sigma
    assert abs(float(np.mean(z))) < 3.0 / math.sqrt(z.size)
    assert abs(float(np.mean(z * z)) - 1.0) < 4.0 * math.sqrt(2.0 / z.size)


def test_hdr_merge_spans_exposure_ratios_of_2_to_the_20(tmp_path):
    sensor = SyntheticSensor()
    exposures = [2.0**-20, 2.0**-10, 1.0]
    x = np.mgrid[0:32, 0:48][1]
    level = 0.5 * 2.0 ** (20.0 * x / 47.0)  # 0.5 .. 0.5 * 2^20 across the image
    truth = level[..., None] * np.array([1.0, 0.9, 0.7])
    frames = bracket(tmp_path, sensor, truth, exposures, np.random.default_rng(5))
    with np.errstate(all="raise"):
        merged = rm.merge_bracket(frames, sensor.model)
    assert merged.valid.all()
    assert np.all(np.isfinite(merged.value))
    assert np.all(merged.sigma > 0.0)
    z = (merged.value - truth) / merged.sigma
    assert np.mean(np.abs(z) > 3.0) < 0.01
    assert abs(float(np.mean(z * z)) - 1.0) < 0.12
    # the two ends come from the frames 2^20 apart
    assert merged.frames[0, 0].tolist() == [3, 3, 3]
    assert merged.frames[0, -1].tolist() == [1, 1, 1]


def test_a_pixel_saturated_in_every_frame_is_reported_not_invented(tmp_path):
    sensor = SyntheticSensor()
    truth = np.full((16, 24, 3), 2.0)
    truth[5, 7] = 1e6  # beyond the shortest frame's range
    truth[5, 8, 2] = 1e6  # only blue
    frames = bracket(tmp_path, sensor, truth, [1e-3, 1e-2, 1e-1], np.random.default_rng(2))
    with np.errstate(all="raise"):
        merged = rm.merge_bracket(frames, sensor.model)
    assert np.argwhere(merged.saturated).tolist() == [[5, 7], [5, 8]]
    assert merged.valid[5, 8].tolist() == [True, True, False]
    assert merged.value[5, 7].tolist() == [0.0, 0.0, 0.0]
    assert merged.sigma[5, 7].tolist() == [0.0, 0.0, 0.0]
    assert merged.frames[5, 7].tolist() == [0, 0, 0]
    assert np.all(np.isfinite(merged.value))
    assert np.all(np.isfinite(merged.sigma))
    assert abs(merged.value[5, 8, 0] / 2.0 - 1.0) < 5 * merged.sigma[5, 8, 0] / 2.0


def test_a_bracket_saturated_everywhere_in_every_frame_is_a_capture_error(tmp_path):
    sensor = SyntheticSensor()
    truth = np.full((12, 16, 3), 1e3)
    frames = bracket(tmp_path, sensor, truth, [1.0, 2.0], np.random.default_rng(2))
    with pytest.raises(CaptureError, match="every pixel is saturated in every frame") as err:
        rm.merge_bracket(frames, sensor.model)
    assert str(frames[0].image.path) in str(err.value)


def test_dark_current_and_flat_field_are_taken_out_of_the_merge(tmp_path):
    sensor = SyntheticSensor()
    h, w = 32, 48
    y, x = np.mgrid[0:h, 0:w]
    flat = 1.0 - 0.4 * (((x - w / 2) / w) ** 2 + ((y - h / 2) / h) ** 2)  # vignetting
    flat /= flat.mean()
    dark = np.full((h, w, 3), 0.3)  # normalised units per second at the reference ISO
    truth = smooth_scene(h, w, 1.0, 5.0)
    frames = bracket(
        tmp_path,
        sensor,
        truth,
        [0.02, 0.1],
        np.random.default_rng(9),
        iso=200,
        dark=dark,
        flat=flat[..., None],
    )
    with np.errstate(all="raise"):
        merged = rm.merge_bracket(frames, sensor.model, dark=dark, flat=flat)
    z = (merged.value - truth) / merged.sigma
    assert abs(float(np.mean(z * z)) - 1.0) < 0.1
    assert np.all(np.abs(z.reshape(-1, 3).mean(axis=0)) < 4.0 / math.sqrt(h * w))


def test_radiance_from_captures_merges_a_bracket_with_one_useless_frame(tmp_path):
    sensor = SyntheticSensor()
    truth = smooth_scene(12, 16, 1.0, 10.0)
    frames = bracket(tmp_path, sensor, truth, [0.05, 100.0], np.random.default_rng(4))
    assert frames[1].image.all_saturated  # decoded with check=False by the helper

    @dataclass
    class Info:
        path: Path
        exposure_s: float
        iso: int

    calibration = Calibration(
        intrinsics=Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5),
        light=LightReference((1.0, 1.0, 1.0), 1.0),
        sensor=sensor.model,
    )
    captures = [Info(f.image.path, f.exposure_s, 100) for f in frames]
    merged = rm.radiance_from_captures(captures, calibration)
    assert merged.valid.all()
    assert merged.frames.max() == 1
    with pytest.raises(CaptureError, match="every frame is saturated"):
        rm.radiance_from_captures(captures[1:], calibration)


def test_the_calibrations_hot_pixels_are_left_out_of_the_radiance(tmp_path):
    sensor = SyntheticSensor()
    truth = smooth_scene(12, 16, 1.0, 10.0)
    frames = bracket(tmp_path, sensor, truth, [0.05], np.random.default_rng(5))

    @dataclass
    class Info:
        path: Path
        exposure_s: float
        iso: int

    hot = np.zeros((12, 16), dtype=np.bool_)
    hot[3, 4] = hot[7, 11] = True
    per_channel = np.zeros((12, 16, 3), dtype=np.bool_)
    per_channel[5, 5, 2] = True
    captures = [Info(f.image.path, f.exposure_s, 100) for f in frames]
    base = Calibration(
        intrinsics=Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5),
        light=LightReference((1.0, 1.0, 1.0), 1.0),
        sensor=sensor.model,
    )
    plain = rm.radiance_from_captures(captures, base)
    for name, bad in (("hot.npy", hot), ("hot3.npy", per_channel)):
        np.save(tmp_path / name, bad)
        masked = rm.radiance_from_captures(captures, replace(base, hot_pixels=tmp_path / name))
        dropped = np.broadcast_to(bad[..., None], plain.valid.shape) if bad.ndim == 2 else bad
        assert not masked.valid[dropped].any()
        assert (masked.value[dropped] == 0).all()
        assert (masked.sigma[dropped] == 0).all()
        assert (masked.valid[~dropped] == plain.valid[~dropped]).all()
        assert (masked.value[~dropped] == plain.value[~dropped]).all()
    np.save(tmp_path / "wrong.npy", hot[:6])
    with pytest.raises(
        ConfigError, match=r"hot-pixel map .* accepted: booleans of shape \(12, 16\)"
    ):
        rm.radiance_from_captures(captures, replace(base, hot_pixels=tmp_path / "wrong.npy"))


# --------------------------------------------------------------------------- colour


def test_colour_goes_to_xyz_white_balanced_with_the_calibration_matrix_and_on_to_srgb():
    m = ((0.5, 0.3, 0.15), (0.25, 0.7, 0.05), (0.02, 0.1, 0.9))
    e_ref = np.array([0.5, 2.0, 4.0])  # very different channels: each is divided by its own
    calibration = Calibration(
        intrinsics=Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5),
        light=LightReference(tuple(e_ref), 1.0),
        camera_to_xyz=m,
    )
    value = np.array([[[0.2, 0.4, 0.6], [1.0, 0.0, 0.0]]])
    sigma = np.array([[[0.01, 0.02, 0.03], [0.01, 0.01, 0.01]]])
    valid = np.array([[[True, True, True], [True, False, True]]])
    radiance = rm.Radiance(value, sigma, valid, np.ones(value.shape, np.uint8), ("r", "g", "b"))
    xyz = rm.convert_colour(radiance, calibration, "xyz")
    expected = np.array(m) @ (value[0, 0] / e_ref)
    np.testing.assert_allclose(xyz.value[0, 0], expected, rtol=1e-12)
    np.testing.assert_allclose(
        xyz.sigma[0, 0], np.sqrt(np.array(m) ** 2 @ (sigma[0, 0] / e_ref) ** 2), rtol=1e-12
    )
    assert xyz.channels == ("X", "Y", "Z")
    assert xyz.valid[0, 1].tolist() == [False, False, False]  # every output mixes every input
    assert xyz.value[0, 1].tolist() == [0.0, 0.0, 0.0]
    # IEC 61966-2-1 XYZ -> linear sRGB (4 digits)
    iec = np.array(
        [[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]]
    )
    srgb = rm.convert_colour(radiance, calibration, "srgb")
    np.testing.assert_allclose(srgb.value[0, 0], iec @ expected, rtol=0, atol=2e-3)


# IEC 61966-2-1 linear sRGB -> XYZ: its rows sum to the D65 white point, so it keeps white
SRGB_TO_XYZ = ((0.4124, 0.3576, 0.1805), (0.2126, 0.7152, 0.0722), (0.0193, 0.1192, 0.9505))
D65_WHITE = np.array([0.9505, 1.0, 1.089])


def test_a_perfect_white_diffuser_lit_by_e_ref_converts_to_the_d65_white_over_pi():
    e_ref = (0.8, 1.3, 0.6)
    calibration = Calibration(
        intrinsics=Intrinsics(4, 4, 3.0, 3.0, 1.5, 1.5),
        light=LightReference(e_ref, 0.5),
        camera_to_xyz=SRGB_TO_XYZ,
    )
    white = np.broadcast_to(np.array(e_ref) / np.pi, (2, 2, 3)).copy()  # radiance E_ref / pi
    radiance = rm.Radiance(
        white, np.zeros_like(white), np.ones(white.shape, bool), np.ones(white.shape, np.uint8),
        ("r", "g", "b"),
    )  # fmt: skip
    xyz = rm.convert_colour(radiance, calibration, "xyz")
    np.testing.assert_allclose(xyz.value, np.broadcast_to(D65_WHITE / np.pi, (2, 2, 3)), atol=2e-4)
    # linear sRGB of the white: 1/pi in every channel (to the 4 digits of the IEC matrices)
    srgb = rm.convert_colour(radiance, calibration, "srgb")
    np.testing.assert_allclose(srgb.value, 1.0 / np.pi, atol=5e-4)


def test_brdf_values_go_to_xyz_through_the_matrix_alone():
    calibration = Calibration(
        intrinsics=Intrinsics(4, 4, 3.0, 3.0, 1.5, 1.5),
        light=LightReference((0.8, 1.3, 0.6), 0.5),  # E_ref plays no part: f is balanced already
        camera_to_xyz=SRGB_TO_XYZ,
    )
    f = np.array([[1.0, 1.0, 1.0], [0.2, 0.5, 0.1]]) / np.pi  # a white diffuser and a green one
    xyz = rm.brdf_colour(f, calibration)
    np.testing.assert_allclose(xyz[0], D65_WHITE / np.pi, atol=2e-4)
    np.testing.assert_allclose(xyz[1], np.array(SRGB_TO_XYZ) @ f[1], rtol=1e-12)
    np.testing.assert_allclose(rm.brdf_colour(f, calibration, "srgb")[0], 1.0 / np.pi, atol=5e-4)
    with pytest.raises(DataError, match=r"\(N, 3\)"):
        rm.brdf_colour(np.ones((4, 1)), calibration)


def test_a_monochrome_image_never_goes_through_colour():
    mono = rm.Radiance(
        np.ones((2, 2, 1)),
        np.zeros((2, 2, 1)),
        np.ones((2, 2, 1), bool),
        np.ones((2, 2, 1), np.uint8),
        ("f",),
    )
    calibration = Calibration(
        intrinsics=Intrinsics(4, 4, 3.0, 3.0, 1.5, 1.5), light=LightReference((1.0,), 1.0)
    )
    with pytest.raises(DataError, match="camera RGB"):
        rm.convert_colour(mono, calibration)


# --------------------------------------------------------------------------- patches

SCENE_INTRINSICS = Intrinsics(
    640, 480, 1100.0, 1100.0, 321.0, 238.5, (-0.08, 0.02, 2e-4, -1e-4, 0.0)
)
E_REF = (0.9, 1.1, 0.7)
D_REF = 0.5
SAMPLE = 0.06  # metres


def scene_calibration() -> Calibration:
    return Calibration(intrinsics=SCENE_INTRINSICS, light=LightReference(E_REF, D_REF))


def at(theta_deg: float, phi_deg: float, r: float) -> np.ndarray:
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    return r * np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])


def render_noiseless(model, params, camera, light, binning=2):
    """The test's own near-field render: radiance of each superpixel and its own f."""
    up = (0.0, 1.0, 0.0) if math.hypot(camera[0], camera[1]) < 1e-9 else (0.0, 0.0, 1.0)
    rot = optics.look_at(camera, (0.0, 0.0, 0.0), up)
    h, w = SCENE_INTRINSICS.height // binning, SCENE_INTRINSICS.width // binning
    u, v = optics.superpixel_centres(2 * h, 2 * w) if binning == 2 else optics.pixel_centres(h, w)
    hit = optics.plane_points(SCENE_INTRINSICS, rot, camera, u, v)
    p = hit.points
    to_light = light - p
    d = np.linalg.norm(to_light, axis=-1)
    wi = to_light / d[..., None]
    wo = (camera - p) / np.linalg.norm(camera - p, axis=-1)[..., None]
    f = model.eval(wi.reshape(-1, 3), wo.reshape(-1, 3), params).reshape(h, w, -1)
    e = np.asarray(E_REF) * ((D_REF / d) ** 2 * np.clip(wi[..., 2], 0.0, None))[..., None]
    radiance = np.where(hit.valid[..., None], f * e, 0.0)
    sigma = 0.01 * radiance + 1e-6
    shape = radiance.shape
    image = rm.Radiance(
        radiance, sigma, np.ones(shape, bool), np.ones(shape, np.uint8), ("r", "g", "b"), binning
    )
    return image, hit, rot, dict(f=f, e=e, wi=wi, wo=wo, sigma=sigma)


def expected_patches(hit, truth, nx, ny):
    """Patch by patch, with a Python loop over patches and np.digitize: the test's own."""
    p = hit.points
    on_sample = hit.valid & (np.abs(p[..., 0]) <= SAMPLE / 2) & (np.abs(p[..., 1]) <= SAMPLE / 2)
    # a pixel counts when its whole footprint is on the sample: its 3x3 neighbourhood is
    inside = ndimage.binary_erosion(on_sample, np.ones((3, 3), bool), border_value=1)
    inside &= (truth["wi"][..., 2] > 0) & (truth["wo"][..., 2] > 0)
    ix = np.clip(
        np.digitize(p[..., 0], np.linspace(-SAMPLE / 2, SAMPLE / 2, nx + 1)) - 1, 0, nx - 1
    )
    iy = np.clip(
        np.digitize(p[..., 1], np.linspace(-SAMPLE / 2, SAMPLE / 2, ny + 1)) - 1, 0, ny - 1
    )
    out = {}
    for jx in range(nx):
        for jy in range(ny):
            m = inside & (ix == jx) & (iy == jy)
            if not m.any():
                continue
            wi = truth["wi"][m].sum(axis=0)
            wo = truth["wo"][m].sum(axis=0)
            sf = truth["sigma"][m] / truth["e"][m]
            out[(jx, jy)] = dict(
                value=truth["f"][m].mean(axis=0),
                sigma=np.sqrt((sf**2).sum(axis=0)) / m.sum(),
                wi=wi / np.linalg.norm(wi),
                wo=wo / np.linalg.norm(wo),
                n=int(m.sum()),
            )
    return out


GOLD = (
    "ggx",
    {"fresnel": "conductor"},
    {"alpha": 0.2, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
)
PLASTIC = ("lambert+ggx", {}, {"rho": [0.6, 0.1, 0.1], "alpha": 0.1, "f0": 0.04})


@pytest.mark.parametrize("material", [GOLD, PLASTIC], ids=["gold", "plastic"])
def test_patches_of_a_noiseless_image_are_the_patch_means_of_the_brdf(material):
    name, options, params = material
    model = brdf.get(name, **options)
    camera, light = at(30.0, 20.0, 0.5), at(35.0, 200.0, 0.4)
    image, hit, _, truth = render_noiseless(model, params, camera, light)
    with np.errstate(all="raise"):
        patches = rm.patch_samples(
            image, hit, light, camera, scene_calibration(), SAMPLE, (6, 5), pose=3
        )
    expected = expected_patches(hit, truth, 6, 5)
    assert patches.empty == 0
    assert len(expected) == 30
    assert len(patches.samples) == 30
    for k, (jx, jy) in enumerate(patches.index.tolist()):
        e = expected[(jx, jy)]
        np.testing.assert_allclose(patches.samples.value[k], e["value"], rtol=1e-6)
        np.testing.assert_allclose(patches.samples.sigma[k], e["sigma"], rtol=1e-6)
        np.testing.assert_allclose(patches.samples.wi[k], e["wi"], atol=1e-12)
        np.testing.assert_allclose(patches.samples.wo[k], e["wo"], atol=1e-12)
        assert patches.pixels[k] == e["n"]
    assert patches.samples.pose.tolist() == [3] * 30
    assert patches.samples.channels == ("r", "g", "b")


def render_photosites(model, params, camera, light, cfa):
    """The test's own per-photosite render, like a camera's: each photosite at its own point,
    in its own colour; then 2x2 superpixels.  Returns the radiance, the superpixel centres'
    plane points and f at each superpixel channel's own photosites."""
    rot = optics.look_at(camera, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    height, width = SCENE_INTRINSICS.height, SCENE_INTRINSICS.width
    u, v = optics.pixel_centres(height, width)
    hit = optics.plane_points(SCENE_INTRINSICS, rot, camera, u, v)
    p = hit.points
    to_light = light - p
    d = np.linalg.norm(to_light, axis=-1)
    wi = to_light / d[..., None]
    wo = (camera - p) / np.linalg.norm(camera - p, axis=-1)[..., None]
    colour = np.tile(np.array(CFA_PATTERNS[cfa]).reshape(2, 2), (height // 2, width // 2))
    f_all = model.eval(wi.reshape(-1, 3), wo.reshape(-1, 3), params).reshape(height, width, 3)
    f = np.take_along_axis(f_all, colour[..., None], axis=-1)[..., 0]
    e = np.asarray(E_REF)[colour] * (D_REF / d) ** 2 * wi[..., 2]
    radiance = f * e
    cells = {(i, j): (radiance[i::2, j::2], e[i::2, j::2]) for i in (0, 1) for j in (0, 1)}
    layout = dict(zip(cells, CFA_PATTERNS[cfa], strict=True))
    by_colour = [[cells[pos] for pos in cells if layout[pos] == c] for c in range(3)]
    value = np.stack([np.mean([r for r, _ in cs], axis=0) for cs in by_colour], axis=-1)
    # f of a channel at its own photosites: f itself for R and B; for the two greens,
    # sum(L) / sum(E), their mean weighted by irradiance (what an average of radiances holds)
    f_super = np.stack(
        [sum(r for r, _ in cs) / sum(en for _, en in cs) for cs in by_colour], axis=-1
    )
    shape = value.shape
    image = rm.Radiance(
        value,
        1e-3 * value,
        np.ones(shape, bool),
        np.ones(shape, np.uint8),
        ("r", "g", "b"),
        2,
        (),
        cfa,
    )
    su, sv = optics.superpixel_centres(height, width)
    centres = optics.plane_points(SCENE_INTRINSICS, rot, camera, su, sv)
    return image, centres, f_super


@pytest.mark.parametrize("cfa", ["RGGB", "GBRG"])
def test_each_colour_is_taken_at_its_own_photosites_and_brought_to_the_centre(cfa):
    # A camera's red and blue photosites sit half a photosite either side of their
    # superpixel's centre, where the light's irradiance differs by ~0.1 % and a glossy
    # lobe's BRDF by more.  Each colour is divided by the irradiance at its own
    # photosites, and red and blue are resampled to the centres, whose directions the
    # samples carry: the patch value is then the mean of f at the centres' directions.
    model = brdf.get(GOLD[0], **GOLD[1])
    camera, light = at(35.0, 30.0, 0.45), at(40.0, 200.0, 0.35)
    image, centres, f_super = render_photosites(model, GOLD[2], camera, light, cfa)
    calibration = scene_calibration()
    with np.errstate(all="raise"):
        patches = rm.patch_samples(image, centres, light, camera, calibration, SAMPLE, (4, 4))
    p = centres.points
    on_sample = (
        centres.valid & (np.abs(p[..., 0]) <= SAMPLE / 2) & (np.abs(p[..., 1]) <= SAMPLE / 2)
    )
    inside = ndimage.binary_erosion(on_sample, np.ones((3, 3), bool), border_value=1)
    edges = np.linspace(-SAMPLE / 2, SAMPLE / 2, 5)
    ix = np.clip(np.digitize(p[..., 0], edges) - 1, 0, 3)
    iy = np.clip(np.digitize(p[..., 1], edges) - 1, 0, 3)
    # f at the centres' own directions (the greens are symmetric about the centre already)
    to_light = light - p
    wi = to_light / np.linalg.norm(to_light, axis=-1)[..., None]
    wo = (camera - p) / np.linalg.norm(camera - p, axis=-1)[..., None]
    f_centre = model.eval(wi.reshape(-1, 3), wo.reshape(-1, 3), GOLD[2]).reshape(f_super.shape)
    f_centre[..., 1] = f_super[..., 1]
    assert len(patches.samples) == 16
    worst_here = worst_off_centre = 0.0
    for k, (jx, jy) in enumerate(patches.index.tolist()):
        cell = inside & (ix == jx) & (iy == jy)
        expected = f_centre[cell].mean(axis=0)
        got = patches.samples.value[k]
        worst_here = max(worst_here, float(np.abs(got / expected - 1.0).max()))
        worst_off_centre = max(
            worst_off_centre, float(np.abs(f_super[cell].mean(axis=0) / expected - 1.0).max())
        )
    # linear resampling is exact to first order; what is left is the lobe's curvature
    # over a quarter superpixel, well over an order below what the photosite offset makes
    assert worst_off_centre > 1e-3
    assert worst_here < worst_off_centre / 50
    # the same values taken as if every channel sat at the centre are off by far more
    centred = rm.Radiance(image.value, image.sigma, image.valid, image.frames, image.channels)
    naive = rm.patch_samples(centred, centres, light, camera, calibration, SAMPLE, (4, 4))
    assert np.abs(naive.samples.value / patches.samples.value - 1.0).max() > 1e-4


def test_patches_at_grazing_light_and_view_stay_finite_and_exact():
    model = brdf.get(*PLASTIC[:1], **PLASTIC[1])
    camera, light = at(78.0, 0.0, 0.5), at(89.0, 180.0, 0.4)
    image, hit, _, truth = render_noiseless(model, PLASTIC[2], camera, light)
    with np.errstate(all="raise"):
        patches = rm.patch_samples(image, hit, light, camera, scene_calibration(), SAMPLE, (4, 4))
    expected = expected_patches(hit, truth, 4, 4)
    assert len(patches.samples) == len(expected) > 0
    assert patches.empty == 16 - len(expected)
    for k, key in enumerate(map(tuple, patches.index.tolist())):
        np.testing.assert_allclose(patches.samples.value[k], expected[key]["value"], rtol=1e-6)
    assert np.all(np.isfinite(patches.samples.value))


def test_a_light_in_the_sample_plane_gives_no_samples_and_counts_every_patch_empty():
    model = brdf.get("lambert")
    camera = at(20.0, 0.0, 0.5)
    light = np.array([-0.4, 0.0, 0.0])  # exactly grazing: cos theta_i = 0 everywhere
    image, hit, _, _ = render_noiseless(model, {"rho": [0.5, 0.5, 0.5]}, camera, light)
    with np.errstate(all="raise"):
        patches = rm.patch_samples(image, hit, light, camera, scene_calibration(), SAMPLE, (3, 3))
    assert len(patches.samples) == 0
    assert patches.empty == 9


def test_invalid_pixels_leave_their_patch_and_a_patch_of_only_those_is_counted_empty():
    model = brdf.get("lambert")
    camera, light = at(0.0, 0.0, 0.5), at(40.0, 0.0, 0.5)
    image, hit, _, _ = render_noiseless(model, {"rho": [0.5, 0.4, 0.3]}, camera, light)
    valid = np.array(image.valid)
    x, y = hit.points[..., 0], hit.points[..., 1]
    valid[(x < -SAMPLE / 6) & (y < -SAMPLE / 6)] = False  # patch (0, 0) of 3 x 3: all saturated
    valid[(np.abs(x) < SAMPLE / 6) & (np.abs(y) < SAMPLE / 6), 2] = False  # centre: blue only
    invalid = rm.Radiance(
        np.where(valid, image.value, 0.0), image.sigma, valid, image.frames, image.channels
    )
    patches = rm.patch_samples(invalid, hit, light, camera, scene_calibration(), SAMPLE, (3, 3))
    assert patches.empty == 2
    assert sorted(map(tuple, patches.index.tolist())) == [
        (0, 1),
        (0, 2),
        (1, 0),
        (1, 2),
        (2, 0),
        (2, 1),
        (2, 2),
    ]


def test_a_pixel_straddling_the_sample_edge_is_left_out_of_its_patch():
    # Lambert: every patch is rho / pi exactly, so any rim pixel let in would show.
    model = brdf.get("lambert")
    rho = np.array([0.5, 0.4, 0.3])
    camera, light = at(25.0, 40.0, 0.5), at(40.0, 180.0, 0.5)
    image, hit, _, _ = render_noiseless(model, {"rho": rho.tolist()}, camera, light)
    p = hit.points
    on_sample = hit.valid & (np.abs(p[..., 0]) <= SAMPLE / 2) & (np.abs(p[..., 1]) <= SAMPLE / 2)
    rim = on_sample & ~ndimage.binary_erosion(on_sample, np.ones((3, 3), bool), border_value=1)
    assert rim.sum() > 100
    value = np.array(image.value)
    value[rim] *= 1e3  # half background, half sample: nothing like the sample
    spoilt = rm.Radiance(value, image.sigma, image.valid, image.frames, image.channels)
    patches = rm.patch_samples(spoilt, hit, light, camera, scene_calibration(), SAMPLE, (4, 4))
    assert len(patches.samples) == 16
    np.testing.assert_allclose(patches.samples.value, np.tile(rho / np.pi, (16, 1)), rtol=1e-12)


def test_sample_patches_finds_the_sample_in_the_frame_and_agrees_with_patch_samples():
    model = brdf.get(GOLD[0], **GOLD[1])
    camera, light = at(45.0, 60.0, 0.45), at(30.0, 250.0, 0.4)
    image, hit, rot, _ = render_noiseless(model, GOLD[2], camera, light)
    whole = rm.patch_samples(image, hit, light, camera, scene_calibration(), SAMPLE, (5, 5))
    windowed = rm.sample_patches(image, scene_calibration(), rot, camera, light, SAMPLE, (5, 5))
    assert windowed.index.tolist() == whole.index.tolist()
    assert windowed.pixels.tolist() == whole.pixels.tolist()
    np.testing.assert_allclose(windowed.samples.value, whole.samples.value, rtol=1e-12)


def test_patches_need_one_e_ref_per_channel():
    model = brdf.get("lambert")
    camera, light = at(0.0, 0.0, 0.5), at(40.0, 0.0, 0.5)
    image, hit, _, _ = render_noiseless(model, {"rho": 0.5}, camera, light)
    calibration = replace(scene_calibration(), light=LightReference((1.0,), D_REF))
    with pytest.raises(DataError, match="e_ref has 1 channels"):
        rm.patch_samples(image, hit, light, camera, calibration, SAMPLE, (2, 2))
