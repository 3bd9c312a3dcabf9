"""An independent model of the four-joint rig, written from the rig file and the servo manual.

The rig and planner tests check gonio.rig and gonio.plan against these helpers,
which share no code with them: the rig file is read with tomllib, the profile
registers come from the manual's units (0.229 rev/min, 214.577 rev/min^2), the
move time from the manual's trapezoid (t1 = 64 V / A ms, t2 = 64 d / V ms), the
path from a piecewise-constant-acceleration profile written out here, and the
arm angle from a clipped arccos.  Angles in degrees unless named ``_rad``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SIM_RIG = ROOT / "configs" / "rigs" / "sim.toml"
LAB_RIG = ROOT / "configs" / "rigs" / "lab-example.toml"
PLANS = ROOT / "configs" / "plans"
ORDER = ("sample_yaw", "light_pitch", "camera_yaw", "camera_pitch")


@dataclass(frozen=True)
class JointNumbers:
    lower: float
    upper: float
    gear: float
    direction: int
    zero: float
    velocity: int  # Profile Velocity register
    acceleration: int  # Profile Acceleration register


@dataclass(frozen=True)
class RigNumbers:
    joints: dict[str, JointNumbers]
    light_m: float
    camera_m: float
    light_size: float
    camera_size: float
    min_separation: float

    @property
    def retro_limit(self) -> float:
        """Degrees: the larger of the heads' discs touching and the arms' clearance."""
        return max(0.5 * (self.light_size + self.camera_size), self.min_separation)


def read_rig(path: Path) -> RigNumbers:
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    joints = {}
    for j in data["joints"]:
        gear = float(j.get("gear_ratio", 1.0))
        rpm = j["max_velocity_deg_s"] * gear / 360.0 * 60.0
        rpm2 = j["max_acceleration_deg_s2"] * gear / 360.0 * 3600.0
        joints[j["name"]] = JointNumbers(
            lower=j["limits_deg"][0],
            upper=j["limits_deg"][1],
            gear=gear,
            direction=int(j.get("direction", 1)),
            zero=float(j.get("zero_offset_deg", 0.0)),
            velocity=math.floor(rpm / 0.229 + 1e-9),
            acceleration=math.floor(rpm2 / 214.577 + 1e-9),
        )
    arms = data["arms"]
    return RigNumbers(
        joints=joints,
        light_m=arms["light"]["distance_m"],
        camera_m=arms["camera"]["distance_m"],
        light_size=arms["light"]["angular_size_deg"],
        camera_size=arms["camera"]["angular_size_deg"],
        min_separation=arms["min_separation_deg"],
    )


def pulses(rig: RigNumbers, name: str, angle_deg: np.ndarray) -> np.ndarray:
    """Servo position: pulse 2048 is servo angle 0, 4096 pulses per turn."""
    j = rig.joints[name]
    servo_deg = j.zero + j.direction * j.gear * np.asarray(angle_deg, dtype=float)
    return 2048.0 + servo_deg / 360.0 * 4096.0


def manual_move_ms(distance: np.ndarray, velocity: int, acceleration: int) -> np.ndarray:
    """The e-Manual's velocity-based profile: trapezoid t1 + t2 or triangle."""
    d = np.abs(np.asarray(distance, dtype=float))
    t1 = 64.0 * velocity / acceleration
    t2 = 64.0 * d / velocity
    triangle = 2.0 * np.sqrt(d / (acceleration / 4096.0))
    return np.where(t2 >= t1, t1 + t2, triangle)


def move_seconds(rig: RigNumbers, q0_deg: np.ndarray, q1_deg: np.ndarray) -> np.ndarray:
    """Slowest joint's profile time of moves (..., 4) in degrees, in seconds."""
    q0 = np.asarray(q0_deg, dtype=float)
    q1 = np.asarray(q1_deg, dtype=float)
    times = []
    for k, name in enumerate(ORDER):
        j = rig.joints[name]
        d = np.abs(pulses(rig, name, q1[..., k]) - pulses(rig, name, q0[..., k]))
        times.append(manual_move_ms(d, j.velocity, j.acceleration) / 1000.0)
    return np.max(np.stack(times), axis=0)


def _travel(t_ms: np.ndarray, d: float, velocity: int, acceleration: int) -> np.ndarray:
    """Pulses travelled t ms into a rest-to-rest move of d pulses (constant-acceleration pieces)."""
    if d == 0.0:
        return np.zeros_like(t_ms)
    a = acceleration / 4096.0  # pulse/ms^2
    v = min(velocity / 64.0, math.sqrt(a * d))  # peak, pulse/ms
    ramp = v / a
    total = float(manual_move_ms(d, velocity, acceleration))
    t = np.clip(t_ms, 0.0, total)
    return np.select(
        [t < ramp, t <= total - ramp],
        [0.5 * a * t**2, 0.5 * a * ramp**2 + v * (t - ramp)],
        d - 0.5 * a * (total - t) ** 2,
    )


def path(rig: RigNumbers, q0_deg: np.ndarray, q1_deg: np.ndarray, samples: int) -> np.ndarray:
    """Joints (samples, 4) in degrees along a move: every joint starts at once on its profile."""
    q0 = np.asarray(q0_deg, dtype=float)
    q1 = np.asarray(q1_deg, dtype=float)
    total = float(move_seconds(rig, q0, q1)) * 1000.0
    t = np.linspace(0.0, total, samples)
    out = np.empty((samples, 4))
    for k, name in enumerate(ORDER):
        j = rig.joints[name]
        d = abs(float(pulses(rig, name, q1[k]) - pulses(rig, name, q0[k])))
        frac = _travel(t, d, j.velocity, j.acceleration) / d if d else np.zeros(samples)
        out[:, k] = q0[k] + (q1[k] - q0[k]) * frac
    return out


def lab_directions(q_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Light and camera directions in the lab for joints (..., 4) in degrees."""
    q = np.radians(np.asarray(q_deg, dtype=float))
    lp, cy, cp = q[..., 1], q[..., 2], q[..., 3]
    light = np.stack([np.sin(lp), 0.0 * lp, np.cos(lp)], axis=-1)
    camera = np.stack([np.sin(cp) * np.cos(cy), np.sin(cp) * np.sin(cy), np.cos(cp)], axis=-1)
    return light, camera


def sample_directions(q_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """w_i and w_o in the sample frame (the lab turned back by sample_yaw)."""
    light, camera = lab_directions(q_deg)
    yaw = np.radians(np.asarray(q_deg, dtype=float)[..., 0])
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]

    def back(v: np.ndarray) -> np.ndarray:
        x, y, z = v[..., 0:1], v[..., 1:2], v[..., 2:3]
        return np.concatenate([c * x + s * y, -s * x + c * y, z], axis=-1)

    return back(light), back(camera)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(np.asarray(a) * np.asarray(b), axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def min_path_separation(rig: RigNumbers, q0_deg, q1_deg, samples: int = 200) -> float:
    """Smallest sampled angle between the arms along a move, degrees."""
    light, camera = lab_directions(path(rig, q0_deg, q1_deg, samples))
    return float(angle_deg(light, camera).min())


def within_limits(rig: RigNumbers, q_deg: np.ndarray, tol: float = 1e-9) -> bool:
    q = np.asarray(q_deg, dtype=float)
    return all(
        np.all((q[..., k] >= rig.joints[n].lower - tol) & (q[..., k] <= rig.joints[n].upper + tol))
        for k, n in enumerate(ORDER)
    )
