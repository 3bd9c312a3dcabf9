"""The two sides of the camera meet only through the file: sim camera -> DNG -> radiometry."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gonio import radiometry
from gonio.connect import SimulatedServoBus, open_servo_bus
from gonio.rig import Rig
from sim.camera import SimCamera
from sim.light import SimLight
from sim.render import Region, channel_map, render
from sim.scene import load_scene, true_calibration

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"
SCENES = REPO / "configs" / "scenes"
POSE = {"sample_yaw": 0.3, "light_pitch": 0.5, "camera_yaw": 2.6, "camera_pitch": 0.4}


@pytest.fixture
def rig() -> Rig:
    rig = Rig.from_toml(SIM_RIG)
    fast = rig.config.servos.model_copy(update={"time_scale": 50.0})
    return Rig.from_config(dataclasses.replace(rig.config, servos=fast))


@pytest.fixture
def bus(rig: Rig) -> Iterator[SimulatedServoBus]:
    b = open_servo_bus(rig.config)
    assert isinstance(b, SimulatedServoBus)
    try:
        b.move(POSE)
        b.wait_settled(timeout_s=30.0)
        yield b
    finally:
        b.close()


def test_decode_recovers_the_rendered_signal_within_the_predicted_noise(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    scene = load_scene(SCENES / "plastic.toml")
    light = SimLight()
    light.set(True)
    camera = SimCamera(scene, rig, bus.emulator, light)
    exposure, iso = 0.004, 100
    info = camera.capture(exposure, iso, tmp_path / "f.dng", lambda: None)
    image = radiometry.decode(info.path)
    truth = camera.last
    assert truth is not None
    rotation, centre = rig.camera_pose(truth.joints)
    region, rate = render(scene, rotation, centre, rig.forward(truth.joints).light_pos)
    s = scene.sensor
    gain = s.gain_e_per_dn * 100 / iso
    full = np.array([s.white_level - b for b in s.black_level], dtype=np.float64)
    colour = channel_map(scene, Region(0, scene.camera.height, 0, scene.camera.width))
    electrons = np.full(colour.shape, s.dark_current_e_s * exposure)
    electrons[region.top : region.bottom, region.left : region.right] += rate * exposure
    # each photosite's expected normalised value and variance, then per superpixel channel
    value = electrons / gain / full[colour]
    var = (electrons / gain**2 + (s.read_noise_e / gain) ** 2 + 1 / 12) / full[colour] ** 2
    expected = np.zeros(image.rgb.shape)
    variance = np.zeros(image.rgb.shape)
    count = np.zeros(image.rgb.shape)
    for di in (0, 1):
        for dj in (0, 1):
            ch = colour[di, dj]
            expected[..., ch] += value[di::2, dj::2]
            variance[..., ch] += var[di::2, dj::2]
            count[..., ch] += 1
    expected /= count
    variance /= count**2
    sl = np.s_[region.top // 2 : region.bottom // 2, region.left // 2 : region.right // 2]
    usable = ~image.saturated_channels[sl]
    chi = (image.rgb[sl] - expected[sl]) / np.sqrt(variance[sl])
    n = int(usable.sum())
    assert n > 0.9 * usable.size
    assert float(np.mean(chi[usable] ** 2)) == pytest.approx(1.0, abs=6 * math.sqrt(2 / n))


def test_brdf_samples_from_a_bracket_are_the_scene_brdf_within_their_sigma(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    scene = load_scene(SCENES / "gold.toml")
    light = SimLight()
    light.set(True)
    camera = SimCamera(scene, rig, bus.emulator, light)
    calibration = true_calibration(scene, rig.config.arms.light.distance, tmp_path)
    frames = [
        camera.capture(t, 100, tmp_path / f"f{k}.dng", lambda: None)
        for k, t in enumerate((0.002, 0.008, 0.032))
    ]
    radiance = radiometry.radiance_from_captures(frames, calibration)
    joints = bus.driver.state()  # what the instrument believes, as a real run would use
    q = {name: st.position for name, st in joints.items()}
    rotation, centre = rig.camera_pose(q)
    patches = radiometry.sample_patches(
        radiance,
        calibration,
        rotation,
        centre,
        rig.forward(q).light_pos,
        scene.sample_size_m,
        # small patches (1.5 mm): a patch's value is the mean of f over its pixels, which
        # departs from f at the patch's mean directions by the lobe's curvature times size^2
        (round(scene.sample_size_m / 0.0015),) * 2,
        pose=7,
    )
    samples = patches.samples
    assert len(samples.value) >= 250
    assert set(samples.pose.tolist()) == {7}
    truth = scene.model.eval(samples.wi, samples.wo, scene.params)
    z = (samples.value - truth) / samples.sigma
    assert np.all(np.isfinite(z))
    assert np.all(np.abs(z.mean(axis=0)) < 0.1)  # per channel: no bias (R, B re-centred)
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.8 < rms < 1.25
