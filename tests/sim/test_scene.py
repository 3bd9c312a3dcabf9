"""Scene files: what the simulated rig photographs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gonio.errors import ConfigError
from sim.light import SimLight
from sim.scene import WAVELENGTHS_NM, channel_albedo, channel_sensitivities, load_scene

SCENES = Path(__file__).resolve().parents[2] / "configs" / "scenes"
SHIPPED = ("gold", "plastic", "mirror", "retro", "matte")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenes_load_with_their_ground_truth(name: str) -> None:
    scene = load_scene(SCENES / f"{name}.toml")
    assert scene.name == name
    assert scene.sample_size_m == pytest.approx(0.080 if name == "gold" else 0.030)
    assert len(scene.intensity) == scene.channels


def test_gold_is_ggx_with_the_conductor_fresnel_of_gold() -> None:
    scene = load_scene(SCENES / "gold.toml")
    assert scene.model_name == "ggx"
    assert scene.options == {"fresnel": "conductor"}
    assert scene.params["alpha"] == 0.2
    assert scene.params["eta"] == (0.18, 0.42, 1.37)


def test_matte_is_a_monochrome_camera() -> None:
    scene = load_scene(SCENES / "matte.toml")
    assert scene.camera.cfa is None
    assert scene.channels == 1


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def edited(old: str, new: str) -> str:
    text = (SCENES / "gold.toml").read_text()
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("size_mm = 80.0", "size_mm = -1.0", "sample.size_mm: "),
        ('model = "ggx"', 'model = "gxx"', "sample.brdf: "),
        ('fresnel = "conductor"', 'fresnel = "metal"', "sample.brdf: "),
        ("alpha = 0.2", "alpha = 0.2\nbeta = 1.0", "sample.brdf: "),
        ("width = 640", "width = 641", "camera.width: 641 is odd"),
        ('cfa = "RGGB"', 'cfa = "RGBW"', "camera.cfa: "),
        ("bits = 14", "bits = 13", "sensor.bits: "),
        (
            "black_level = [512, 512, 512]",
            "black_level = [512, 512]",
            "sensor.black_level: expected 1 or 3",
        ),
        (
            "black_level = [512, 512, 512]",
            "black_level = [20000]",
            "sensor.black_level: expected below",
        ),
        ("eta = [0.18, 0.42, 1.37]", "eta = [0.18, 0.42]", "sample.brdf: "),
        (
            "intensity = [1.0, 1.0, 1.0]",
            "intensity = [1.0, -1.0, 1.0]",
            "light.intensity: expected numbers > 0",
        ),
        (
            "pixel_pitch_um = 6.0",
            "pixel_pitch = 6.0",
            "camera.pixel_pitch_um: missing required key",
        ),
        ("pixel_pitch_um = 6.0", "pixel_pitch_um = 6.0\npitch = 1", "camera.pitch: unknown key"),
    ],
)
def test_a_bad_scene_is_one_line_naming_the_key(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    path = write(tmp_path, edited(old, new))
    with pytest.raises(ConfigError) as err:
        load_scene(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ")
    assert expected in message
    assert "\n" not in message


def test_a_light_spectrum_gives_each_channel_its_share(tmp_path: Path) -> None:
    text = edited(
        "intensity = [1.0, 1.0, 1.0]   # W/sr per channel", 'spectrum = "A"\npower_w_sr = 2.0'
    )
    scene = load_scene(write(tmp_path, text))
    red, green, blue = scene.intensity
    assert red > green > blue > 0  # illuminant A is reddish
    text = edited("intensity = [1.0, 1.0, 1.0]   # W/sr per channel", 'spectrum = "Z99"')
    with pytest.raises(ConfigError, match=r"light\.spectrum: unknown illuminant 'Z99'"):
        load_scene(write(tmp_path, text))


def test_the_light_reports_its_output_and_refuses_bad_levels() -> None:
    light = SimLight()
    assert light.output == 0.0
    light.set(True, 0.25)
    assert light.output == 0.25
    light.set(False)
    assert light.output == 0.0
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        light.set(True, 1.5)


def test_a_spectral_target_reflects_per_channel_through_the_light_and_the_sensitivities(
    tmp_path: Path,
) -> None:
    gold = load_scene(SCENES / "gold.toml")
    assert gold.light_spectrum == "E"  # per-channel intensities: an equal-energy light
    lamp = load_scene(write(tmp_path, edited("intensity = [1.0, 1.0, 1.0]", 'spectrum = "A"')))
    assert lamp.light_spectrum == "A"
    wl = WAVELENGTHS_NM
    white, grey = np.ones_like(wl), np.full_like(wl, 0.18)
    red = np.where(wl > 580.0, 0.9, 0.05)  # reflects long wavelengths only
    for scene in (gold, lamp):
        # white balance: a white of reflectance 1 reads 1 in every channel, under any light
        np.testing.assert_allclose(
            channel_albedo(scene, np.stack([white, grey])), [[1.0] * 3, [0.18] * 3]
        )
    r_gold, r_lamp = channel_albedo(gold, red), channel_albedo(lamp, red)
    assert r_gold[0] > 0.6 > 0.1 > r_gold[2]
    # the red channel's sensitivity straddles 580 nm: the reddish lamp weights its red side more
    assert r_lamp[0] > r_gold[0]
    # the curves the intensities came from: Gaussians about the peaks, 1 at each
    sens = channel_sensitivities(gold.sensitivity_nm)
    assert sens.shape == (3, wl.size)
    np.testing.assert_allclose(sens.max(axis=1), 1.0)
    assert [float(wl[i]) for i in sens.argmax(axis=1)] == [600.0, 540.0, 460.0]
