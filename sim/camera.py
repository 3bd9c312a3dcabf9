"""The simulated camera: renders the sample where the servos *really* are and writes a DNG.

:class:`SimCamera` implements :class:`gonio.devices.Camera`.  At each capture it
calls ``on_trigger`` first (the shutter ledger counts the actuation before
anything can fail), reads the servo emulator's true joint state (the output
shafts, backlash included: not what the planner asked for), renders the region
of interest with :func:`sim.render.render` under the simulated light's present
output, integrates over the exposure in simulated time (it never sleeps
through an exposure), adds shot noise, dark current, read noise and PRNU with
a seeded generator, quantises, clips at the white level and writes a DNG with
:func:`gonio.dng.write_dng`.  So a wrong inverse kinematics or unit conversion
anywhere upstream shows up as a wrong image.

The camera pose is the rig's (:meth:`gonio.rig.Rig.camera_pose`) at the true
joints: the camera looks at the sample centre with its image x axis level.

Calibration targets
-------------------
:meth:`SimCamera.set_target` swaps what lies in front of the camera, as a lab
technician would (the procedures of ``calib/`` call it on a simulated rig and
ask the operator on a real one): ``"sample"`` (the scene's sample, the
default), ``"white"`` (a Lambertian square of reflectance ``albedo`` and side
``size_m`` in the sample's place), ``"uniform"`` (a uniform source of
``radiance`` W m^-2 sr^-1 per channel filling the field: a flat-field light
box), ``"cap"`` (the lens cap: dark frames) and ``"board"`` (a diffuse
``texture`` in [0, 1], such as ``cv2.aruco.CharucoBoard.generateImage``'s,
covering a square of side ``size_m`` on the sample plane, of reflectance
``albedo``; with ``tilt_deg`` it lies on a wedge: its plane turned by that
angle about the sample's y axis through the centre) and ``"chart"`` (a
colour chart flat on the sample plane: square Lambertian patches of side
``patch_m`` centred at ``centres_m`` (N, 2) sample-plane (x, y) metres, each
of spectral reflectance factor ``reflectance`` (N, W) at ``wavelengths_nm``
(W,), black (reflectance 0) between and around them; each channel reflects
the patch's :func:`sim.scene.channel_albedo` under the scene's light
spectrum, so a white of reflectance 1 reads 1 in every channel after white
balance).  The procedure that places a target says what it is (the board's
image, the chart's layout and spectra): the simulator knows no calibration
target's design.  Everything else (lens, distortion, sensor, noise, the
light's falloff) is the scene's, so a calibration measured from the targets
can be checked against :func:`sim.scene.true_calibration`.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gonio import brdf
from gonio.devices import CaptureInfo
from gonio.dng import write_dng
from gonio.errors import CaptureError, ConfigError
from gonio.servo_table import pulses_to_joint
from sim.faults import FaultInjector
from sim.light import SimLight
from sim.render import (
    Region,
    channel_map,
    dark_current,
    render,
    render_texture,
    render_uniform,
)
from sim.scene import Scene, channel_albedo

__all__ = ["SimCamera", "Truth"]


@dataclass(frozen=True)
class Truth:
    """What the camera really saw at its last capture (for tests and diagnostics)."""

    joints: dict[str, float]
    region: Region
    exposure_s: float
    iso: int
    light_output: float


class SimCamera:
    """A camera that photographs the simulated rig (see the module docstring).

    Parameters
    ----------
    scene:
        The sample, light, lens and sensor.
    rig:
        The rig's kinematics (a :class:`gonio.rig.Rig`).
    emulator:
        The servo emulator whose true state the camera renders from.
    light:
        The simulated light.
    seed:
        Seeds the noise (default: the scene's sensor seed).
    faults:
        Injected failures: ``no_file`` (the shutter fires, no file arrives: a
        CaptureError after the trigger) and ``corrupt_file`` (the file is cut
        short, as a broken transfer leaves it).
    """

    shutter = "mechanical"

    def __init__(
        self,
        scene: Scene,
        rig: Any,
        emulator: Any,
        light: SimLight,
        *,
        seed: int | None = None,
        faults: FaultInjector | None = None,
    ) -> None:
        self.scene = scene
        self.rig = rig
        self.emulator = emulator
        self.light = light
        self.serial = scene.camera.serial
        self._seed = scene.sensor.seed if seed is None else seed
        self.frames = 0
        self.last: Truth | None = None
        self.faults = faults or FaultInjector()
        self.target: tuple[str, dict[str, Any]] = ("sample", {})
        self._dark: NDArray[np.float64] | None = None  # dark current per photosite, e-/s
        unknown = set(getattr(scene, "zero_offset_errors", {})) - {
            j.name for j in rig.config.joints
        }
        if unknown:
            raise ConfigError(
                f"{scene.source}: errors.zero_offset_deg: unknown joints {sorted(unknown)}; "
                f"accepted: {', '.join(j.name for j in rig.config.joints)}"
            )

    TARGETS = ("sample", "white", "uniform", "cap", "board", "chart")
    #: Texels of a chart's texture along a patch's side (bilinear sampling blurs one texel).
    CHART_TEXELS_PER_PATCH = 32

    def set_target(self, kind: str, **spec: Any) -> None:
        """Put a calibration target in front of the camera (see the module docstring).

        Raises
        ------
        ValueError
            An unknown kind, or a spec it does not take.
        """
        needed = {
            "sample": set(),
            "white": {"albedo", "size_m"},
            "uniform": {"radiance"},
            "cap": set(),
            "board": {"texture", "size_m", "albedo"},
            "chart": {"centres_m", "patch_m", "reflectance", "wavelengths_nm"},
        }
        if kind not in needed:
            raise ValueError(f"unknown target {kind!r}; accepted: {', '.join(self.TARGETS)}")
        optional = {"tilt_deg"} if kind == "board" else set()
        if not needed[kind] <= set(spec) <= needed[kind] | optional:
            raise ValueError(
                f"target {kind!r} takes {sorted(needed[kind])} (and {sorted(optional)}), "
                f"got {sorted(spec)}"
            )
        if kind == "chart":
            spec = {"texture": self._chart_texture(**spec), "size_m": self._chart_size(**spec)}
        self.target = (kind, dict(spec))

    @staticmethod
    def _chart_size(centres_m: Any, patch_m: float, **_: Any) -> float:
        """The side of the square centred on the sample that holds every patch, metres."""
        return 2.0 * (float(np.abs(np.asarray(centres_m, dtype=np.float64)).max()) + patch_m / 2)

    def _chart_texture(
        self, centres_m: Any, patch_m: float, reflectance: Any, wavelengths_nm: Any
    ) -> NDArray[np.float64]:
        """(n, n, C) per-channel albedo of a chart (render_texture's layout: row 0 at +y)."""
        centres = np.asarray(centres_m, dtype=np.float64)
        albedo = channel_albedo(self.scene, np.asarray(reflectance), np.asarray(wavelengths_nm))
        if centres.ndim != 2 or centres.shape[1] != 2 or len(centres) != len(albedo):
            raise ValueError(
                f"chart: centres_m {centres.shape} must be (N, 2) for {len(albedo)} reflectances"
            )
        size = self._chart_size(centres, patch_m)
        n = math.ceil(size / patch_m * self.CHART_TEXELS_PER_PATCH)
        along = (np.arange(n) + 0.5) * (size / n) - size / 2
        x, y = along[None, :], -along[:, None]  # column j at x, row i at y (row 0 at +y)
        texture = np.zeros((n, n, self.scene.channels))
        for (cx, cy), a in zip(centres, albedo, strict=True):
            inside = (np.abs(x - cx) <= patch_m / 2) & (np.abs(y - cy) <= patch_m / 2)
            texture[inside] = a
        return texture

    def _render(self, joints: dict[str, float], output: float) -> tuple[Region, Any]:
        kind, spec = self.target
        if kind == "cap":
            return Region(0, 0, 0, 0), np.zeros((0, 0))
        if kind == "uniform":
            return render_uniform(self.scene, tuple(spec["radiance"]))
        arms = self.rig.forward(joints)
        rotation, centre = self.rig.camera_pose(joints)
        if kind == "chart":
            return render_texture(
                self.scene,
                rotation,
                centre,
                arms.light_pos,
                spec["texture"],
                spec["size_m"],
                albedo=1.0,
                light_level=output,
            )
        if kind == "board":
            # on a wedge: the board's plane turned about the sample's y axis by tilt_deg
            a = math.radians(float(spec.get("tilt_deg", 0.0)))
            ry = np.array(
                [[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]]
            )
            return render_texture(
                self.scene,
                ry.T @ rotation,
                ry.T @ centre,
                ry.T @ arms.light_pos,
                spec["texture"],
                float(spec["size_m"]),
                albedo=float(spec["albedo"]),
                light_level=output,
            )
        scene = self.scene
        if kind == "white":
            albedo = spec["albedo"]
            scene = dataclasses.replace(
                scene,
                model=brdf.get("lambert"),
                model_name="lambert",
                options={},
                params={"rho": tuple(albedo) if isinstance(albedo, (list, tuple)) else albedo},
                sample_size_m=float(spec["size_m"]),
            )
        return render(scene, rotation, centre, arms.light_pos, light_level=output)

    def true_joints(self) -> dict[str, float]:
        """The joint angles the servos' output shafts are really at, radians.

        The scene's ``zero_offset_errors`` (if any) are added: the rig's true
        zeros differ from its file's by that much.
        """
        out = {}
        errors = getattr(self.scene, "zero_offset_errors", {})
        for spec in self.rig.config.joints:
            state = self.emulator.servo(spec.servo_id)
            out[spec.name] = float(
                pulses_to_joint(
                    state.output_position,
                    gear_ratio=spec.gear_ratio,
                    direction=spec.direction,
                    zero_offset=spec.zero_offset,
                )
            ) + float(errors.get(spec.name, 0.0))
        return out

    def capture(
        self, exposure_s: float, iso: int, path: Path, on_trigger: Callable[[], None]
    ) -> CaptureInfo:
        """Take one frame and write it to ``path`` as a DNG (see the module docstring)."""
        if not (math.isfinite(exposure_s) and 0.0 < exposure_s <= 3600.0):
            raise CaptureError(
                f"camera {self.serial}: exposure {exposure_s} s; expected a time in (0, 3600] s"
            )
        if not 100 <= int(iso) <= 102400:
            raise CaptureError(f"camera {self.serial}: ISO {iso}; expected 100..102400")
        on_trigger()
        self.frames += 1
        if self.faults.fire("no_file", 0):
            raise CaptureError(
                f"camera {self.serial}: the shutter fired but no file arrived for {path}"
            )
        joints = self.true_joints()
        output = self.light.output
        region, rate = self._render(joints, output)
        # the noise of a frame is drawn from (seed, its file name): reproducible, different
        # for every frame, and not restarted by a new process (a resumed run would otherwise
        # repeat the first frames' noise exactly)
        rng = np.random.default_rng([self._seed, zlib.crc32(Path(path).name.encode())])
        raw, white = self._expose(region, rate, exposure_s, int(iso), rng)
        s = self.scene.sensor
        try:
            write_dng(
                path,
                raw,
                cfa=self.scene.camera.cfa,
                black_level=s.black_level,
                white_level=white,
                camera_model=self.scene.camera.model,
                exposure_s=exposure_s,
                iso=int(iso),
                serial=self.serial,
            )
        except OSError as exc:
            raise CaptureError(f"camera {self.serial}: cannot write {path}: {exc}") from None
        if self.faults.fire("corrupt_file", 0):
            Path(path).write_bytes(Path(path).read_bytes()[:4096])  # a transfer cut short
        self.last = Truth(joints, region, exposure_s, int(iso), output)
        return CaptureInfo(Path(path), exposure_s, int(iso), "mechanical", True)

    def _expose(
        self,
        region: Region,
        rate: NDArray[np.float64],
        exposure_s: float,
        iso: int,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.uint16], int]:
        """The frame's DN and its white level (where it really clips at this ISO)."""
        c, s = self.scene.camera, self.scene.sensor
        if self._dark is None:
            self._dark = dark_current(self.scene)
        mean = self._dark * exposure_s
        mean[region.top : region.bottom, region.left : region.right] += rate * exposure_s
        electrons = rng.poisson(np.minimum(mean, 4.0 * s.full_well_e)).astype(np.float64)
        np.minimum(electrons, s.full_well_e, out=electrons)
        if s.read_noise_e > 0:
            electrons += rng.normal(0.0, s.read_noise_e, electrons.shape)
        gain = s.gain_e_per_dn * 100.0 / iso  # electrons per DN at this ISO
        whole = Region(0, c.height, 0, c.width)
        black = np.asarray(s.black_level, dtype=np.float64)[channel_map(self.scene, whole)]
        # a full well reads below the ADC's top at low gain: that is where this ISO clips
        white = min(s.white_level, int(min(s.black_level) + s.full_well_e / gain))
        dn = np.rint(electrons / gain + black + s.bias_dn)  # bias_dn: not in the file's BlackLevel
        return np.clip(dn, 0, white).astype(np.uint16), white
