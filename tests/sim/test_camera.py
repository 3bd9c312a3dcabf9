"""The simulated camera: renders where the servos really are, writes DNGs LibRaw reads."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import rawpy

from gonio.connect import SimulatedServoBus, open_servo_bus
from gonio.errors import CaptureError
from gonio.rig import Rig
from sim.camera import SimCamera
from sim.light import SimLight
from sim.render import channel_map, flat_field, render
from sim.scene import Scene, intrinsics, load_scene

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"
SCENES = REPO / "configs" / "scenes"
POSE = {"sample_yaw": 0.3, "light_pitch": 0.5, "camera_yaw": 2.6, "camera_pitch": 0.4}


def fast_rig(**servos: object) -> Rig:
    rig = Rig.from_toml(SIM_RIG)
    fast = rig.config.servos.model_copy(update={"time_scale": 50.0, **servos})
    return Rig.from_config(dataclasses.replace(rig.config, servos=fast))


@pytest.fixture
def rig() -> Rig:
    return fast_rig()


@pytest.fixture
def bus(rig: Rig) -> Iterator[SimulatedServoBus]:
    b = open_servo_bus(rig.config)
    assert isinstance(b, SimulatedServoBus)
    try:
        yield b
    finally:
        b.close()


def camera_for(scene: Scene, rig: Rig, bus: SimulatedServoBus, light: SimLight) -> SimCamera:
    return SimCamera(scene, rig, bus.emulator, light)


def at(bus: SimulatedServoBus, pose: dict[str, float]) -> None:
    bus.move(pose)
    bus.wait_settled(timeout_s=30.0)


def test_the_trigger_comes_before_anything_else(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    camera = camera_for(load_scene(SCENES / "plastic.toml"), rig, bus, SimLight())

    def refuse() -> None:
        raise RuntimeError("ledger full")

    with pytest.raises(RuntimeError, match="ledger full"):
        camera.capture(0.01, 100, tmp_path / "a.dng", refuse)
    assert not (tmp_path / "a.dng").exists()
    assert camera.frames == 0
    calls: list[str] = []
    info = camera.capture(0.01, 100, tmp_path / "b.dng", lambda: calls.append("trigger"))
    assert calls == ["trigger"]
    assert info.fired
    assert info.shutter == "mechanical"
    assert info.path.exists()


def test_a_frame_is_the_rendered_signal_plus_the_noise_the_sensor_model_predicts(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    scene = load_scene(SCENES / "plastic.toml")
    light = SimLight()
    light.set(True)
    at(bus, POSE)
    camera = camera_for(scene, rig, bus, light)
    exposure, iso = 0.004, 200
    path = camera.capture(exposure, iso, tmp_path / "f.dng", lambda: None).path
    truth = camera.last
    assert truth is not None
    # what the sensor should have received, from an independent render at the true joints
    arms = rig.forward(truth.joints)
    rotation, centre = rig.camera_pose(truth.joints)
    region, rate = render(scene, rotation, centre, arms.light_pos)
    assert region == truth.region
    s = scene.sensor
    gain = s.gain_e_per_dn * 100 / iso
    electrons = rate * exposure + s.dark_current_e_s * exposure
    black = np.asarray(s.black_level)[channel_map(scene, region)]
    mean = black + electrons / gain
    var = electrons / gain**2 + (s.read_noise_e / gain) ** 2 + 1 / 12
    with rawpy.imread(str(path)) as raw:
        frame = raw.raw_image_visible.astype(np.float64)
        white = raw.white_level
    roi = frame[region.top : region.bottom, region.left : region.right]
    unclipped = (roi < white) & (electrons < 0.9 * s.full_well_e)
    assert unclipped.mean() > 0.9
    chi2 = ((roi - mean) ** 2 / var)[unclipped]
    # chi-square per degree of freedom: 1 within its sampling error (sqrt(2/n))
    assert chi2.mean() == pytest.approx(1.0, abs=6 * math.sqrt(2 / chi2.size))
    assert np.mean((roi - mean)[unclipped] / np.sqrt(var[unclipped])) == pytest.approx(
        0.0, abs=6 / math.sqrt(chi2.size)
    )


def test_with_the_light_off_only_dark_current_and_read_noise_remain(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    scene = load_scene(SCENES / "plastic.toml")
    camera = camera_for(scene, rig, bus, SimLight())
    path = camera.capture(2.0, 100, tmp_path / "dark.dng", lambda: None).path
    s = scene.sensor
    with rawpy.imread(str(path)) as raw:
        frame = raw.raw_image_visible.astype(np.float64)
    expected = 512 + s.dark_current_e_s * 2.0 / s.gain_e_per_dn
    assert frame.mean() == pytest.approx(expected, abs=0.05)
    sigma = math.sqrt(
        s.dark_current_e_s * 2.0 / s.gain_e_per_dn**2
        + (s.read_noise_e / s.gain_e_per_dn) ** 2
        + 1 / 12
    )
    assert frame.std() == pytest.approx(sigma, rel=0.05)


def test_the_camera_renders_where_the_output_shafts_really_are(tmp_path: Path) -> None:
    rig = fast_rig(backlash_pulses=10.0)
    bus = open_servo_bus(rig.config)
    assert isinstance(bus, SimulatedServoBus)
    try:
        at(bus, POSE)
        reported = {name: st.position for name, st in bus.state().items()}
        camera = camera_for(load_scene(SCENES / "gold.toml"), rig, bus, SimLight())
        true = camera.true_joints()
    finally:
        bus.close()
    pulse = 2 * math.pi / 4096
    for name, angle in POSE.items():
        assert reported[name] == pytest.approx(angle, abs=pulse)
        moved = angle != 0.0
        # the output trails the encoder by half the backlash, against the motion
        assert abs(true[name] - reported[name]) == pytest.approx(
            5 * pulse if moved else 0.0, abs=1e-9
        )


def test_a_different_pose_is_a_different_picture(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    scene = load_scene(SCENES / "gold.toml")
    light = SimLight()
    light.set(True)
    camera = camera_for(scene, rig, bus, light)
    at(bus, POSE)
    a = camera.capture(0.01, 100, tmp_path / "a.dng", lambda: None)
    at(bus, {**POSE, "camera_pitch": 0.9})
    b = camera.capture(0.01, 100, tmp_path / "b.dng", lambda: None)
    with rawpy.imread(str(a.path)) as ra, rawpy.imread(str(b.path)) as rb:
        diff = np.abs(ra.raw_image_visible.astype(float) - rb.raw_image_visible.astype(float))
    assert diff.mean() > 20.0


def test_only_the_region_of_interest_is_rendered(rig: Rig) -> None:
    small = load_scene(SCENES / "plastic.toml")
    # the same lens and pixels on a sensor 16 times the area
    big_camera = dataclasses.replace(small.camera, width=2560, height=1920, cx=1279.5, cy=959.5)
    big = dataclasses.replace(small, camera=big_camera)
    for pitch in (0.0, 0.6, 1.3):
        pose = {**POSE, "camera_pitch": pitch}
        arms = rig.forward(pose)
        rotation, centre = rig.camera_pose(pose)
        region_small, rate = render(small, rotation, centre, arms.light_pos)
        region_big, _ = render(big, rotation, centre, arms.light_pos)
        assert rate.shape == region_small.shape
        assert region_big.shape == region_small.shape  # the sample's image, not the sensor
        assert region_big.size < 0.05 * big_camera.width * big_camera.height
        assert (region_big.top % 2, region_big.left % 2) == (0, 0)  # the CFA phase is kept


def test_the_centre_photosite_sees_the_brdf_at_its_own_directions(rig: Rig) -> None:
    scene = load_scene(SCENES / "gold.toml")
    arms = rig.forward(POSE)
    rotation, centre = rig.camera_pose(POSE)
    # where the sample's centre lands, by OpenCV (independently of gonio.optics)
    rvec, _ = cv2.Rodrigues(rotation.T)
    tvec = -rotation.T @ centre
    k = intrinsics(scene)
    uv, _ = cv2.projectPoints(
        np.zeros((1, 3)), rvec, tvec, k.matrix, np.asarray(k.distortion, dtype=np.float64)
    )
    u, v = (round(float(c)) for c in uv.ravel())
    region, rate = render(scene, rotation, centre, arms.light_pos)
    got = rate[v - region.top, u - region.left]
    # the photosite's centre is within half a pixel of the sample centre: ~2e-5 m at 0.6 m
    wi, wo = arms.wi[None, :], arms.wo[None, :]
    channel = channel_map(scene, region)[v - region.top, u - region.left]
    params = {n: (p[channel] if isinstance(p, tuple) else p) for n, p in scene.params.items()}
    f = scene.model.eval(wi, wo, params)[0, 0]
    d = float(np.linalg.norm(arms.light_pos))
    expected = (
        scene.sensor.responsivity[channel]
        * f
        * scene.intensity[channel]
        * arms.wi[2]
        / d**2
        * flat_field(scene)[v, u]
    )
    assert got == pytest.approx(expected, rel=2e-3)


def test_a_monochrome_sensor_writes_a_linear_raw(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    light = SimLight()
    light.set(True)
    camera = camera_for(load_scene(SCENES / "matte.toml"), rig, bus, light)
    info = camera.capture(0.01, 100, tmp_path / "m.dng", lambda: None)
    with rawpy.imread(str(info.path)) as raw:
        assert raw.num_colors == 1


def test_an_overexposed_frame_clips_at_the_white_level_it_declares(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus
) -> None:
    light = SimLight()
    light.set(True)
    at(bus, POSE)
    camera = camera_for(load_scene(SCENES / "plastic.toml"), rig, bus, light)
    info = camera.capture(1.0, 100, tmp_path / "bright.dng", lambda: None)
    with rawpy.imread(str(info.path)) as raw:
        frame = raw.raw_image_visible
        assert frame.max() == raw.white_level
        assert (frame == raw.white_level).sum() > 1000


@pytest.mark.parametrize(
    ("exposure", "iso"), [(0.0, 100), (-1.0, 100), (math.nan, 100), (0.01, 50)]
)
def test_impossible_settings_are_capture_errors(
    tmp_path: Path, rig: Rig, bus: SimulatedServoBus, exposure: float, iso: int
) -> None:
    camera = camera_for(load_scene(SCENES / "plastic.toml"), rig, bus, SimLight())
    with pytest.raises(CaptureError, match="camera SIM-0001"):
        camera.capture(exposure, iso, tmp_path / "x.dng", lambda: None)
