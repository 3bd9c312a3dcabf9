"""Rig kinematics: joints, forward and inverse kinematics, occlusion, collision, paths.

The rig of DESIGN.md has four joints, each driven by one servo:

* ``sample_yaw`` (axis z) turns the sample about its normal;
* ``light_pitch`` (axis y) tilts the light arm from the normal in the fixed
  vertical x-z plane of the lab;
* ``camera_yaw`` (axis z) turns the camera arm's base about the vertical;
* ``camera_pitch`` (axis y) tilts the camera arm from the normal.

Frames
------
The *lab* frame has its origin at the sample centre, +z up along the sample
normal and the light arm swinging in its x-z plane.  The *sample* frame is the
lab frame turned by ``sample_yaw`` about z (a vector fixed to the sample is
``R_z(sample_yaw) v`` in the lab).  Directions point away from the sample, in
the sample frame, as everywhere in gonio.  In the lab, the light sits at
``d_L (sin lp, 0, cos lp)`` and the camera at ``d_C R_z(cy) (sin cp, 0, cos cp)``,
so at the sample centre ``theta_i = |lp|``, ``phi_i = -sample_yaw`` (``+ pi`` for
``lp < 0``), ``theta_o = |cp|`` and ``phi_o = cy - sample_yaw`` (``+ pi`` for
``cp < 0``).

Decisions
---------
* The topology is fixed: a rig file must have exactly the four joints above,
  with those axes; anything else is a :class:`~gonio.errors.ConfigError` (a
  general serial chain would buy nothing this instrument needs).  Each joint's
  limits must map to servo pulses within 0..4095, so the servos run in
  single-turn position mode with their own position limits as a second layer.
* Inverse kinematics is closed form.  The light has two branches (``lp = +-theta_i``
  with ``sample_yaw`` = ``-phi_i`` or ``pi - phi_i``), the camera two (``cp =
  +-theta_o``), and each yaw may wrap by a whole turn where its limits allow:
  every combination inside the limits is a solution.  Limits are compared with a
  tolerance of :data:`LIMIT_TOLERANCE` and solutions clipped into them, so a
  plan asking for exactly the limit angle is reachable.  Where a direction is
  the pole (theta = 0 exactly) its azimuth is undefined and the joint it would
  set is free: it stays where ``current`` has it, or at 0.
* Occlusion and collision depend only on the angle ``gamma`` between the light
  and camera directions seen from the sample centre, which is the same in the
  lab and sample frames: ``gamma = angle(w_i, w_o)``.  Each head is a disc of
  its configured apparent diameter; when the discs overlap
  (``gamma < (size_L + size_C) / 2``) the nearer head blocks the farther one
  (``camera-blocks-light`` when the camera is nearer, ``light-hides-camera``
  when the light is; heads at equal distances overlap physically:
  ``arms-collide``).  The arms collide when ``gamma < min_separation`` (from the
  rig file).  The closest approach to retroreflection the rig allows is the
  larger of the two thresholds (:attr:`Rig.min_retro_separation`).  The angular
  sizes are taken to include whatever margin the sample's own extent needs.
* Reasons are reported in the order of :data:`~gonio.errors.UNREACHABLE_REASONS`:
  a direction below the horizon (z < 0), then no solution inside the joint
  limits, then occlusion, then collision.
* A move is rest to rest with all joints starting together, each on its own
  trapezoidal profile (the servo motion model of :mod:`gonio.servo_table`, with
  the integer profile registers the driver writes).  Its joint-space path is
  therefore not a straight line: fast joints arrive first.  :meth:`Rig.path_clear`
  checks the forbidden region ``gamma < min_retro_separation`` along that
  actual path with a certified bound: between samples ``gamma`` changes by at
  most the summed travel of light_pitch, camera_pitch and camera_yaw, so a move
  is clear when every interval's lower bound ``(gamma_k + gamma_k+1 - travel_k)
  / 2`` is above the threshold; moves neither proven clear nor seen blocked are
  resampled finer, and any still undecided at the finest level count as blocked.
* Where a move is blocked, :meth:`Rig.routes` tries one via-point from a
  small candidate set (one arm first then the other; the midpoint or an end
  with one pitch pushed away by one to three times the threshold, or the
  camera's yaw swung out of the light's plane), then two, and picks the
  fastest clear route; with none it raises ``Unreachable("arms-collide")``.
* Near field: the light and camera sit at finite distances, so a point ``p`` on
  the sample plane sees ``w_i = normalize(light_pos - p)`` and ``w_o =
  normalize(camera_pos - p)`` (:meth:`Rig.near_field`); forward kinematics
  returns the positions in the sample frame for exactly this.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gonio.config import JointSpec, RigConfig, load_rig
from gonio.errors import UNREACHABLE_REASONS, ConfigError, Unreachable
from gonio.servo_table import (
    PULSES_PER_REV,
    MoveProfile,
    joint_to_pulses,
    move_time,
    profile_for_joint,
)

__all__ = [
    "JOINTS",
    "LIMIT_TOLERANCE",
    "ArmPositions",
    "NearField",
    "PathCheck",
    "Rig",
    "Solutions",
    "separation",
]

FloatArray = NDArray[np.float64]

#: The joints in the order gonio keeps them in arrays, with their axes.
JOINTS: tuple[tuple[str, str], ...] = (
    ("sample_yaw", "z"),
    ("light_pitch", "y"),
    ("camera_yaw", "z"),
    ("camera_pitch", "y"),
)
SY, LP, CY, CP = range(4)
#: Joint limits are compared with this tolerance (rad) and solutions clipped into them.
LIMIT_TOLERANCE = 1e-12
_TWO_PI = 2.0 * math.pi
_PULSE_MAX = PULSES_PER_REV - 1
# Samples per move at each refinement level of the path check.
_PATH_LEVELS = (16, 128, 1024)
# Largest samples x moves held at once by the path check.
_PATH_CHUNK = 1 << 19
# Poses solved at once by the inverse kinematics (36 candidate solutions each).
_IK_CHUNK = 8192
_REASON_CODE = {name: k for k, name in enumerate(UNREACHABLE_REASONS)}


def separation(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Angle between directions, stable at 0 and at pi.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Unit vectors.

    Returns
    -------
    ndarray, shape (...)
        ``2 atan2(|a - b|, |a + b|)`` in rad, in [0, pi].
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return 2.0 * np.arctan2(_norm(a - b), _norm(a + b))


def _norm(v: FloatArray) -> FloatArray:
    """Lengths of vectors (..., 3) through hypot: no overflow, no underflow."""
    return np.hypot(np.hypot(v[..., 0], v[..., 1]), v[..., 2])


def _unit_rows(w: ArrayLike, name: str) -> FloatArray:
    """(N, 3) unit vectors from any finite non-zero directions."""
    w = np.asarray(w, dtype=np.float64)
    if w.ndim == 0 or w.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {w.shape}")
    w = w.reshape(-1, 3)
    if not np.all(np.isfinite(w)):
        raise ValueError(f"{name} must be finite")
    length = _norm(w)[:, None]
    if np.any(length == 0.0):
        raise ValueError(f"{name} must not be the zero vector")
    return w / length


def _wrap(angle: FloatArray) -> FloatArray:
    """Angles reduced to [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class ArmPositions:
    """Forward kinematics at given joints (leading shape of the joints).

    Attributes
    ----------
    wi, wo : ndarray, shape (..., 3)
        Unit directions from the sample centre to the light and to the camera,
        in the sample frame.
    light_pos, camera_pos : ndarray, shape (..., 3)
        Centres of the light head and camera body in the sample frame, in metres.
    """

    wi: FloatArray
    wo: FloatArray
    light_pos: FloatArray
    camera_pos: FloatArray


@dataclass(frozen=True)
class NearField:
    """What individual points of the sample see (leading shape of the points).

    Attributes
    ----------
    wi, wo : ndarray, shape (..., 3)
        Unit directions from each point to the light head and to the camera, in
        the sample frame.
    light_distance, camera_distance : ndarray, shape (...)
        Distances from each point to the light head and to the camera, in metres.
    """

    wi: FloatArray
    wo: FloatArray
    light_distance: FloatArray
    camera_distance: FloatArray


@dataclass(frozen=True)
class Solutions:
    """Inverse kinematics of N direction pairs, vectorised.

    Attributes
    ----------
    joints : ndarray, shape (N, S, 4)
        Joint solutions in radians (``JOINTS`` order), best first along axis 1;
        NaN where ``valid`` is False.  S is the largest number of solutions of
        any pair (at least 1).
    valid : ndarray of bool, shape (N, S)
        Which entries of ``joints`` are solutions inside the limits.
    reason : ndarray of int, shape (N,)
        -1 where the pair is reachable, else the index of its reason in
        :data:`~gonio.errors.UNREACHABLE_REASONS`.
    separation : ndarray, shape (N,)
        Angle between w_i and w_o, rad.
    """

    joints: FloatArray
    valid: NDArray[np.bool_]
    reason: NDArray[np.int64]
    separation: FloatArray

    @property
    def reachable(self) -> NDArray[np.bool_]:
        """True where the pair has a solution free of occlusion and collision."""
        return self.reason < 0

    def reasons(self) -> list[str | None]:
        """The reason of each pair as a string, None where reachable."""
        return [UNREACHABLE_REASONS[r] if r >= 0 else None for r in self.reason.tolist()]


@dataclass(frozen=True)
class PathCheck:
    """Whether moves stay out of the forbidden region (vectorised over moves).

    Attributes
    ----------
    clear : ndarray of bool, shape (M,)
        True where the whole path is proven to keep
        ``gamma >= min_retro_separation``.
    min_separation : ndarray, shape (M,)
        Smallest sampled angle between the arms along each path, rad.
    """

    clear: NDArray[np.bool_]
    min_separation: FloatArray


@dataclass(frozen=True)
class Rig:
    """The rig's kinematics, limits and motion model.

    Build one with :meth:`from_toml` or :meth:`from_config`.  Joint vectors are
    arrays ``(..., 4)`` in :data:`JOINTS` order, in radians; the public methods
    also accept a mapping ``joint name -> radians``.

    Attributes
    ----------
    config:
        The validated rig file.
    joints:
        The four joints in :data:`JOINTS` order.
    limits : ndarray, shape (4, 2)
        Lower and upper joint limits, rad.
    profiles:
        The servo profile registers of each joint (what the driver writes).
    """

    config: RigConfig
    joints: tuple[JointSpec, ...]
    limits: FloatArray = field(repr=False)
    profiles: tuple[MoveProfile, ...] = field(repr=False)
    _pulses_per_rad: FloatArray = field(repr=False)
    _speed: FloatArray = field(repr=False)  # cruise speed, pulse/s
    _accel: FloatArray = field(repr=False)  # acceleration, pulse/s^2

    # ----------------------------------------------------------------- construction

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> Rig:
        """Load a rig file (see ``configs/rigs/sim.toml``) and build its kinematics.

        Raises
        ------
        ConfigError
            The file is invalid, lacks the ``[arms]`` table, does not have the
            four joints with their axes, or a joint's limits leave the servo's
            single-turn range (one line naming the file and the key).
        """
        return cls.from_config(load_rig(path))

    @classmethod
    def from_config(cls, config: RigConfig) -> Rig:
        """Build the kinematics of a validated rig file; see :meth:`from_toml`."""
        src = config.source
        index = {j.name: k for k, j in enumerate(config.joints)}
        wanted = [name for name, _ in JOINTS]
        missing = [n for n in wanted if n not in index]
        extra = [n for n in index if n not in wanted]
        if missing or extra:
            parts = [f"missing {', '.join(missing)}"] if missing else []
            parts += [f"unknown {', '.join(extra)}"] if extra else []
            raise ConfigError(
                f"{src}: joints: the kinematics needs exactly the joints "
                f"{', '.join(wanted)} ({'; '.join(parts)})"
            )
        joints = tuple(config.joints[index[name]] for name in wanted)
        for (name, axis), joint in zip(JOINTS, joints, strict=True):
            if joint.axis != axis:
                raise ConfigError(
                    f"{src}: joints[{index[name]}].axis: {name} turns about {axis!r} in this "
                    f"rig's kinematics; accepted: {axis!r} (got {joint.axis!r})"
                )
            pulses = joint_to_pulses(
                np.array(joint.limits),
                gear_ratio=joint.gear_ratio,
                direction=joint.direction,
                zero_offset=joint.zero_offset,
            )
            if pulses.min() < 0.0 or pulses.max() > _PULSE_MAX:
                lo, hi = (math.degrees(x) for x in joint.limits)
                raise ConfigError(
                    f"{src}: joints[{index[name]}].limits_deg: {name}'s limits map to servo "
                    f"pulses {pulses.min():.1f}..{pulses.max():.1f}, outside the single-turn "
                    "range 0..4095; accepted: limits whose servo angle (zero_offset_deg + "
                    "direction * gear_ratio * angle) stays within -180..+179.9 degrees "
                    f"(got [{lo:g}, {hi:g}])"
                )
        if config.arms is None:
            raise ConfigError(
                f"{src}: arms: missing required table; the kinematics needs [arms] with "
                "min_separation_deg, and [arms.light] and [arms.camera] with distance_m and "
                "angular_size_deg"
            )
        profiles = []
        for joint in joints:
            try:
                profiles.append(
                    profile_for_joint(
                        joint.max_velocity,
                        joint.max_acceleration,
                        joint.gear_ratio,
                        joint=joint.name,
                    )
                )
            except ConfigError as exc:
                raise ConfigError(f"{src}: {exc}") from None
        speed, accel = zip(*(_rates(p) for p in profiles), strict=True)
        return cls(
            config=config,
            joints=joints,
            limits=np.array([j.limits for j in joints], dtype=np.float64),
            profiles=tuple(profiles),
            _pulses_per_rad=np.array(
                [j.gear_ratio * PULSES_PER_REV / _TWO_PI for j in joints], dtype=np.float64
            ),
            _speed=np.array(speed, dtype=np.float64),
            _accel=np.array(accel, dtype=np.float64),
        )

    # ----------------------------------------------------------------- properties

    @property
    def name(self) -> str:
        """The rig's name from its file."""
        return self.config.name

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joint names in :data:`JOINTS` order."""
        return tuple(name for name, _ in JOINTS)

    @property
    def occlusion_limit(self) -> float:
        """Angle between the arms below which one head hides the other, rad."""
        arms = self._arms
        return arms.light.half_angle + arms.camera.half_angle

    @property
    def collision_limit(self) -> float:
        """Angle between the arms below which they collide (the rig file's), rad."""
        return self._arms.min_separation

    @property
    def min_retro_separation(self) -> float:
        """The closest approach to retroreflection the rig allows, rad.

        The larger of :attr:`occlusion_limit` and :attr:`collision_limit`: no
        pose, and no point on the path of a move, has the arms closer.
        """
        return max(self.occlusion_limit, self.collision_limit)

    @property
    def _arms(self) -> Any:
        assert self.config.arms is not None  # checked in from_config
        return self.config.arms

    @property
    def motion_scale(self) -> FloatArray:
        """Seconds per radian of each joint at cruise speed, shape (4,)."""
        return self._pulses_per_rad / self._speed

    @property
    def motion_ramp(self) -> FloatArray:
        """Seconds each joint takes to reach cruise speed, shape (4,).

        With ``x = q * motion_scale``, a rest-to-rest move of ``d = |dx|``
        takes ``d + ramp`` when ``d >= ramp`` (trapezoid) and
        ``2 sqrt(ramp d)`` otherwise (triangle): :func:`servo_table.move_time`
        in scaled form, which the tour heuristics use.
        """
        return self._speed / self._accel

    # ----------------------------------------------------------------- joints

    def as_array(self, joints: Mapping[str, ArrayLike] | ArrayLike) -> FloatArray:
        """Joint vectors ``(..., 4)`` from a mapping ``name -> radians`` or an array."""
        if isinstance(joints, Mapping):
            names = self.joint_names
            unknown = sorted(set(joints) - set(names))
            absent = [n for n in names if n not in joints]
            if unknown or absent:
                raise ValueError(
                    f"joints must name exactly {', '.join(names)}"
                    + (f"; unknown: {', '.join(unknown)}" if unknown else "")
                    + (f"; missing: {', '.join(absent)}" if absent else "")
                )
            parts = np.broadcast_arrays(*(np.asarray(joints[n], dtype=np.float64) for n in names))
            return np.stack(parts, axis=-1)
        q = np.asarray(joints, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != 4:
            raise ValueError(f"joint vectors must have shape (..., 4), got {q.shape}")
        return q

    def as_mapping(self, q: ArrayLike) -> dict[str, float]:
        """One joint vector (4,) as ``name -> radians``."""
        q = np.asarray(q, dtype=np.float64).reshape(4)
        return {name: float(v) for name, v in zip(self.joint_names, q, strict=True)}

    def within_limits(self, q: ArrayLike) -> NDArray[np.bool_]:
        """True where every joint of ``q (..., 4)`` is inside its limits (with tolerance)."""
        q = self.as_array(q)
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        return np.all((q >= lo - LIMIT_TOLERANCE) & (q <= hi + LIMIT_TOLERANCE), axis=-1)

    # ----------------------------------------------------------------- forward

    def forward(self, joints: Mapping[str, ArrayLike] | ArrayLike) -> ArmPositions:
        """Directions and head positions at given joints.

        Parameters
        ----------
        joints:
            A mapping ``joint name -> radians`` (values broadcast) or an array
            ``(..., 4)`` in :data:`JOINTS` order.

        Returns
        -------
        ArmPositions
            ``wi``, ``wo`` at the sample centre and ``light_pos``, ``camera_pos``
            in metres, all in the sample frame.
        """
        q = self.as_array(joints)
        light_lab, camera_lab = _arm_directions(q)
        wi = _lab_to_sample(light_lab, q[..., SY])
        wo = _lab_to_sample(camera_lab, q[..., SY])
        arms = self._arms
        return ArmPositions(wi, wo, arms.light.distance * wi, arms.camera.distance * wo)

    def near_field(
        self, points: ArrayLike, joints: Mapping[str, ArrayLike] | ArrayLike
    ) -> NearField:
        """What points of the sample plane see: their own w_i and w_o.

        Parameters
        ----------
        points : array_like, shape (..., 2) or (..., 3)
            Points in the sample frame, metres; ``(x, y)`` for points on the
            sample plane (z = 0).
        joints:
            As for :meth:`forward`; its leading shape broadcasts against the points'.

        Returns
        -------
        NearField
            Unit directions from each point to the light head and the camera
            (sample frame) and the distances to them, metres.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 0 or p.shape[-1] not in (2, 3):
            raise ValueError(f"points must have shape (..., 2) or (..., 3), got {p.shape}")
        if p.shape[-1] == 2:
            p = np.concatenate([p, np.zeros((*p.shape[:-1], 1))], axis=-1)
        pos = self.forward(joints)
        to_light = pos.light_pos - p
        to_camera = pos.camera_pos - p
        light_distance = _norm(to_light)
        camera_distance = _norm(to_camera)
        return NearField(
            to_light / light_distance[..., None],
            to_camera / camera_distance[..., None],
            light_distance,
            camera_distance,
        )

    def camera_pose(self, joints: Mapping[str, float] | ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The camera's orientation and optical centre in the sample frame at one joint vector.

        The camera body sits at ``camera_pos`` and looks at the sample centre;
        its image x axis is level (along ``R_z(camera_yaw) y`` in the lab) and
        its y axis completes OpenCV's right-handed frame (x right, y down, z
        forward).  The chain of joint rotations fixes it, so it is defined at
        every pose, the pole (camera_pitch = 0) included.

        Returns
        -------
        rotation : ndarray, shape (3, 3)
            Columns: the camera's x, y and z axes in the sample frame.
        centre : ndarray, shape (3,)
            The optical centre in the sample frame, metres.
        """
        q = self.as_array(joints)
        if q.shape != (4,):
            raise ValueError(f"camera_pose takes one joint vector, got shape {q.shape}")
        sy, cy, cp = float(q[SY]), float(q[CY]), float(q[CP])

        def rz(a: float) -> FloatArray:
            c, s = math.cos(a), math.sin(a)
            return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

        c, s = math.cos(cp), math.sin(cp)
        ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        # at zero the camera looks straight down: x along lab y, y along lab x, z down
        base = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        rotation = rz(-sy) @ rz(cy) @ ry @ base
        centre = -self._arms.camera.distance * rotation[:, 2]
        return rotation, centre

    # ----------------------------------------------------------------- inverse

    def solve(
        self, wi: ArrayLike, wo: ArrayLike, current: Mapping[str, float] | ArrayLike | None = None
    ) -> Solutions:
        """Inverse kinematics of N direction pairs at once.

        Parameters
        ----------
        wi, wo : array_like, shape (N, 3) or (3,)
            Directions to the light and to the camera in the sample frame (any
            length; they are normalised).
        current:
            Joints (4,) to rank the solutions by (move time from there, fastest
            first) and to hold free joints at.  Without it solutions are ranked
            by the move time from all joints at 0.

        Returns
        -------
        Solutions
            Every solution inside the limits of each pair, best first, with the
            reason of the pairs that have none or are occluded or collide.
        """
        wi = _unit_rows(wi, "wi")
        wo = _unit_rows(wo, "wo")
        if wi.shape != wo.shape:
            raise ValueError(f"wi and wo must have the same shape, got {wi.shape} and {wo.shape}")
        ref = np.zeros(4) if current is None else self.as_array(current).reshape(4)
        chunks = [
            self._solve_chunk(wi[s : s + _IK_CHUNK], wo[s : s + _IK_CHUNK], ref)
            for s in range(0, max(len(wi), 1), _IK_CHUNK)
        ]
        width = max(c[0].shape[1] for c in chunks)
        joints = np.concatenate([_pad(c[0], width, np.nan) for c in chunks])
        valid = np.concatenate([_pad(c[1], width, False) for c in chunks])
        gamma = separation(wi, wo)
        reason = np.full(len(wi), -1, dtype=np.int64)
        reason[gamma < self.collision_limit] = _REASON_CODE["arms-collide"]
        reason[gamma < self.occlusion_limit] = _REASON_CODE[self._occlusion_reason()]
        reason[~valid.any(axis=1)] = _REASON_CODE["joint-limit"]
        reason[(wi[:, 2] < 0.0) | (wo[:, 2] < 0.0)] = _REASON_CODE["below-horizon"]
        return Solutions(joints, valid, reason, gamma)

    def inverse(
        self, wi: ArrayLike, wo: ArrayLike, current: Mapping[str, float] | ArrayLike | None = None
    ) -> list[dict[str, float]]:
        """Every joint solution of one direction pair, best first.

        Parameters
        ----------
        wi, wo : array_like, shape (3,)
            Directions to the light and to the camera in the sample frame.
        current:
            Present joints (mapping or (4,) array); solutions are then ranked by
            the move time from there, and a joint left free at a pole stays put.

        Returns
        -------
        list of dict
            ``joint name -> radians`` for each solution inside the limits.

        Raises
        ------
        Unreachable
            With ``.reason`` ``below-horizon``, ``joint-limit``,
            ``camera-blocks-light``, ``light-hides-camera`` or ``arms-collide``.
        """
        if np.asarray(wi).reshape(-1).size != 3 or np.asarray(wo).reshape(-1).size != 3:
            raise ValueError("inverse() takes one pair of 3-vectors; use solve() for many")
        sol = self.solve(wi, wo, current)
        code = int(sol.reason[0])
        if code >= 0:
            reason = UNREACHABLE_REASONS[code]
            gamma = math.degrees(float(sol.separation[0]))
            detail = {
                "below-horizon": "a direction is below the sample plane (z < 0)",
                "joint-limit": "no joint solution inside the limits",
                "camera-blocks-light": f"the camera body blocks the light at {gamma:.3g} deg "
                f"between the arms (needs {math.degrees(self.occlusion_limit):.3g})",
                "light-hides-camera": f"the light head hides the sample from the camera at "
                f"{gamma:.3g} deg between the arms (needs "
                f"{math.degrees(self.occlusion_limit):.3g})",
                "arms-collide": f"the arms collide at {gamma:.3g} deg between them (needs "
                f"{math.degrees(self.collision_limit):.3g})",
            }[reason]
            raise Unreachable(reason, f"{reason}: {detail}")
        rows = sol.joints[0][sol.valid[0]]
        return [self.as_mapping(q) for q in rows]

    def _occlusion_reason(self) -> str:
        light, camera = self._arms.light.distance, self._arms.camera.distance
        if camera < light:
            return "camera-blocks-light"
        if light < camera:
            return "light-hides-camera"
        return "arms-collide"

    def _solve_chunk(
        self, wi: FloatArray, wo: FloatArray, ref: FloatArray
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        n = len(wi)
        rho_i = np.hypot(wi[:, 0], wi[:, 1])
        rho_o = np.hypot(wo[:, 0], wo[:, 1])
        theta_i = np.arctan2(rho_i, wi[:, 2])
        theta_o = np.arctan2(rho_o, wo[:, 2])
        # At a pole the azimuth is free: hold the joint it sets at the reference.
        phi_i = np.where(rho_i == 0.0, -ref[SY], np.arctan2(wi[:, 1], wi[:, 0]))
        turns = np.array([-1.0, 0.0, 1.0]) * _TWO_PI
        # Light: 2 branches x 3 turns -> (n, 6) of (sample_yaw, light_pitch).
        lp = np.stack([theta_i, -theta_i], axis=1)  # (n, 2)
        sy0 = _wrap(np.stack([-phi_i, math.pi - phi_i], axis=1))
        sy = (sy0[:, :, None] + turns).reshape(n, 6)
        lp = np.repeat(lp, 3, axis=1)
        # Camera: its lab azimuth is phi_o + sample_yaw.
        pole_o = (rho_o == 0.0)[:, None]
        phi_o = np.arctan2(wo[:, 1], wo[:, 0])[:, None]
        cam_az = np.where(pole_o, ref[CY], phi_o + sy)  # (n, 6)
        cy0 = _wrap(np.stack([cam_az, cam_az + math.pi], axis=2))  # (n, 6, 2)
        cy = (cy0[..., None] + turns).reshape(n, 6, 6)
        cp = np.repeat(np.stack([theta_o, -theta_o], axis=1), 3, axis=1)  # (n, 6)
        q = np.empty((n, 6, 6, 4))
        q[..., SY] = sy[:, :, None]
        q[..., LP] = lp[:, :, None]
        q[..., CY] = cy
        q[..., CP] = cp[:, None, :]
        q = q.reshape(n, 36, 4)
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        ok = np.all((q >= lo - LIMIT_TOLERANCE) & (q <= hi + LIMIT_TOLERANCE), axis=-1)
        q = np.clip(q, lo, hi)
        # Rank: move time from the reference (ties: total joint travel, then branch order).
        t = np.max(self._move_times_scaled(ref, q), axis=-1)
        travel = np.sum(np.abs(q - ref), axis=-1)
        key = np.where(ok, t, np.inf)
        order = np.lexsort((np.arange(36)[None, :].repeat(n, 0), travel, key), axis=-1)
        q = np.take_along_axis(q, order[..., None], axis=1)
        ok = np.take_along_axis(ok, order, axis=1)
        width = max(int(ok.sum(axis=1).max(initial=0)), 1)
        q = q[:, :width]
        ok = ok[:, :width]
        q[~ok] = np.nan
        return q, ok

    # ----------------------------------------------------------------- motion

    def move_time(self, q0: ArrayLike, q1: ArrayLike) -> FloatArray:
        """Seconds of rest-to-rest moves, all joints starting together, settling excluded.

        The slowest joint's :func:`gonio.servo_table.move_time` under its
        profile registers.

        Parameters
        ----------
        q0, q1 : array_like, shape (..., 4)
            Start and goal joints, rad (broadcast).
        """
        q0 = self.as_array(q0)
        q1 = self.as_array(q1)
        pulses = np.abs(q1 - q0) * self._pulses_per_rad
        times = [move_time(pulses[..., j], self.profiles[j]) for j in range(4)]
        return np.maximum.reduce(times)

    def scaled(self, q: ArrayLike) -> FloatArray:
        """Joint vectors in the tour heuristics' scaled coordinates (s); see :attr:`motion_ramp`."""
        return self.as_array(q) * self.motion_scale

    def _move_times_scaled(self, q0: FloatArray, q1: FloatArray) -> FloatArray:
        """Per-joint move times (..., 4) in the scaled form (agrees with move_time)."""
        d = np.abs(q1 - q0) * self.motion_scale
        ramp = self.motion_ramp
        return np.where(d >= ramp, d + ramp, 2.0 * np.sqrt(ramp * d))

    def trajectory(self, q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> FloatArray:
        """Joints along rest-to-rest moves at given times.

        Parameters
        ----------
        q0, q1 : array_like, shape (M, 4)
            Start and goal of each move, rad.
        t : array_like, shape (M, K)
            Seconds since the move started (clipped to each joint's profile).

        Returns
        -------
        ndarray, shape (M, K, 4)
            Joint angles, rad: every joint starts at t = 0 and follows its own
            trapezoid (or triangle), as the servos do.
        """
        q0 = np.atleast_2d(np.asarray(q0, dtype=np.float64))
        q1 = np.atleast_2d(np.asarray(q1, dtype=np.float64))
        t = np.asarray(t, dtype=np.float64)[..., None]  # (M, K, 1)
        delta = q1 - q0
        dist = np.abs(delta) * self._pulses_per_rad  # (M, 4) pulses
        a = self._accel
        v = np.minimum(self._speed, np.sqrt(a * dist))  # peak speed, pulse/s
        moving = dist > 0.0
        t_acc = v / a
        total = np.where(moving, dist / np.where(moving, v, 1.0) + t_acc, 0.0)
        v, t_acc, total, dist = (x[:, None, :] for x in (v, t_acc, total, dist))
        tc = np.clip(t, 0.0, total)
        rise = 0.5 * a * tc * tc
        cruise = 0.5 * a * t_acc * t_acc + v * (tc - t_acc)
        fall = dist - 0.5 * a * (total - tc) ** 2
        s = np.where(tc <= t_acc, rise, np.where(tc >= total - t_acc, fall, cruise))
        s = np.clip(s, 0.0, dist)
        frac = np.where(dist > 0.0, s / np.where(dist > 0.0, dist, 1.0), 0.0)
        return q0[:, None, :] + delta[:, None, :] * frac

    def arm_separation(self, q: ArrayLike) -> FloatArray:
        """Angle between the light and camera directions at joints ``q (..., 4)``, rad."""
        light, camera = _arm_directions(self.as_array(q))
        return separation(light, camera)

    def path_clear(self, q0: ArrayLike, q1: ArrayLike) -> PathCheck:
        """Check that moves keep the arms at least :attr:`min_retro_separation` apart.

        Parameters
        ----------
        q0, q1 : array_like, shape (M, 4) or (4,)
            Start and goal of each move, rad.

        Returns
        -------
        PathCheck
            ``clear`` is True only where the whole path is proven clear (see the
            module docstring for the bound).
        """
        q0 = np.atleast_2d(self.as_array(q0))
        q1 = np.atleast_2d(self.as_array(q1))
        q0, q1 = np.broadcast_arrays(q0, q1)
        m = len(q0)
        limit = self.min_retro_separation
        clear = np.zeros(m, dtype=bool)
        lowest = self.arm_separation(q0)
        lowest = np.minimum(lowest, self.arm_separation(q1))
        todo = np.flatnonzero(lowest >= limit)  # an end inside the region: blocked
        for level, k in enumerate(_PATH_LEVELS):
            if len(todo) == 0:
                break
            undecided = []
            step = max(1, _PATH_CHUNK // (k + 1))
            for s in range(0, len(todo), step):
                idx = todo[s : s + step]
                lb, sampled = self._path_bound(q0[idx], q1[idx], k)
                lowest[idx] = np.minimum(lowest[idx], sampled)
                proven = lb >= limit
                clear[idx[proven]] = True
                if level + 1 < len(_PATH_LEVELS):
                    undecided.append(idx[~proven & (sampled >= limit)])
            todo = np.concatenate(undecided) if undecided else np.zeros(0, dtype=np.intp)
        return PathCheck(clear, lowest)

    def _path_bound(self, q0: FloatArray, q1: FloatArray, k: int) -> tuple[FloatArray, FloatArray]:
        """(certified lower bound, smallest sample) of the arm angle along each move."""
        total = self.move_time(q0, q1)
        t = total[:, None] * np.linspace(0.0, 1.0, k + 1)[None, :]
        path = self.trajectory(q0, q1, t)  # (M, k+1, 4)
        gamma = self.arm_separation(path)
        travel = np.sum(np.abs(np.diff(path[..., 1:], axis=1)), axis=-1)  # lp, cy, cp
        bound = 0.5 * (gamma[:, 1:] + gamma[:, :-1] - travel)
        return bound.min(axis=1), gamma.min(axis=1)

    def via_points(self, q0: ArrayLike, q1: ArrayLike) -> FloatArray:
        """Via-points for one move (see :meth:`routes`).

        Parameters
        ----------
        q0, q1 : array_like, shape (4,)
            Start and goal joints, rad; both must be clear poses.

        Returns
        -------
        ndarray, shape (V, 4)
            The via-points to pass through in order: none when the direct move
            is clear, else one or two.

        Raises
        ------
        Unreachable
            ``arms-collide``: no route through at most two via-points is clear.
        """
        q0 = self.as_array(q0).reshape(1, 4)
        q1 = self.as_array(q1).reshape(1, 4)
        return self.routes(q0, q1)[0]

    def routes(self, q0: ArrayLike, q1: ArrayLike) -> list[FloatArray]:
        """Via-points for many moves: the fastest clear route of each.

        A move whose path is clear keeps no via-point.  For a blocked one, every
        single via-point of :meth:`_via_candidates` is tried (both legs must be
        clear), then, where none works, every pair; the route of least move
        time wins.

        Parameters
        ----------
        q0, q1 : array_like, shape (M, 4)
            Starts and goals, rad.

        Returns
        -------
        list of ndarray
            For each move the via-points (V, 4), V in 0..2.

        Raises
        ------
        Unreachable
            ``arms-collide``: a move has no clear route through at most two
            via-points (the message gives its joints).
        """
        q0 = np.atleast_2d(self.as_array(q0))
        q1 = np.atleast_2d(self.as_array(q1))
        out: list[FloatArray] = [np.zeros((0, 4)) for _ in range(len(q0))]
        blocked = np.flatnonzero(~self.path_clear(q0, q1).clear)
        if len(blocked) == 0:
            return out
        a, b = q0[blocked], q1[blocked]
        cands, usable = self._via_candidates(a, b)  # (B, C, 4), (B, C)
        n_c = cands.shape[1]
        legs0 = np.repeat(a, n_c, axis=0)
        legs1 = np.repeat(b, n_c, axis=0)
        flat = cands.reshape(-1, 4)
        use = usable.reshape(-1)
        ok0 = (self.path_clear(legs0, flat).clear & use).reshape(len(blocked), n_c)
        ok1 = (self.path_clear(flat, legs1).clear & use).reshape(len(blocked), n_c)
        t0 = self.move_time(legs0, flat).reshape(len(blocked), n_c)
        t1 = self.move_time(flat, legs1).reshape(len(blocked), n_c)
        cost = np.where(ok0 & ok1, t0 + t1, np.inf)
        best = np.argmin(cost, axis=1)
        for k, move in enumerate(blocked.tolist()):
            if np.isfinite(cost[k, best[k]]):
                out[move] = cands[k, best[k]][None, :]
                continue
            # Two via-points: v reachable from q0, w reaching q1, and v -> w clear.
            v_idx, w_idx = np.flatnonzero(ok0[k]), np.flatnonzero(ok1[k])
            v = np.repeat(cands[k, v_idx], len(w_idx), axis=0)
            w = np.tile(cands[k, w_idx], (len(v_idx), 1))
            if len(v):
                mid = self.path_clear(v, w)
                pair = np.where(
                    mid.clear,
                    np.repeat(t0[k, v_idx], len(w_idx))
                    + self.move_time(v, w)
                    + np.tile(t1[k, w_idx], len(v_idx)),
                    np.inf,
                )
                j = int(np.argmin(pair))
                if np.isfinite(pair[j]):
                    out[move] = np.stack([v[j], w[j]])
                    continue
            out[move] = self._two_vias(a[k], b[k], cands[k][usable[k]])
        return out

    def _two_vias(self, q0: FloatArray, q1: FloatArray, singles: FloatArray) -> FloatArray:
        """The fastest clear route q0 -> v -> w -> q1 with v, w from the candidates."""
        firsts, seconds = [], []
        for v in singles:
            w, use = self._via_candidates(v[None, :], q1[None, :])
            firsts.append(np.repeat(v[None, :], int(use.sum()), axis=0))
            seconds.append(w[0][use[0]])
            w, use = self._via_candidates(q0[None, :], v[None, :])
            seconds.append(np.repeat(v[None, :], int(use.sum()), axis=0))
            firsts.append(w[0][use[0]])
        if firsts:
            v = np.concatenate(firsts)
            w = np.concatenate(seconds)
            start = np.broadcast_to(q0, v.shape)
            goal = np.broadcast_to(q1, v.shape)
            ok = (
                self.path_clear(start, v).clear
                & self.path_clear(v, w).clear
                & self.path_clear(w, goal).clear
            )
            cost = self.move_time(start, v) + self.move_time(v, w) + self.move_time(w, goal)
            cost = np.where(ok, cost, np.inf)
            k = int(np.argmin(cost)) if len(cost) else 0
            if len(cost) and np.isfinite(cost[k]):
                return np.stack([v[k], w[k]])
        moves = ", ".join(
            f"{n} {math.degrees(x):.1f}->{math.degrees(y):.1f} deg"
            for n, x, y in zip(self.joint_names, q0, q1, strict=True)
        )
        raise Unreachable("arms-collide", f"arms-collide: no collision-free path for {moves}")

    def _via_candidates(
        self, q0: FloatArray, q1: FloatArray
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Via-points worth trying between each q0 and q1 (B, 4).

        Returns the candidates (B, C, 4), clipped into the limits, and which of
        them are clear poses themselves (B, C).  One arm first then the other;
        the midpoint or either end with a pitch pushed by one to three times
        the threshold, or the camera's yaw swung by 30 to 90 degrees out of the
        light's plane (the only way for the arms to pass each other in it).
        """
        q0 = np.atleast_2d(q0)
        q1 = np.atleast_2d(q1)
        light_first = np.concatenate([q1[:, :2], q0[:, 2:]], axis=1)
        camera_first = np.concatenate([q0[:, :2], q1[:, 2:]], axis=1)
        bases = np.stack([0.5 * (q0 + q1), q0, q1], axis=1)  # (B, 3, 4)
        step = self.min_retro_separation
        push = [(j, k * step) for j in (CP, LP) for k in (1.0, 2.0, 3.0)]
        push += [(CY, math.radians(deg)) for deg in (30.0, 60.0, 90.0)]
        delta = np.zeros((2 * len(push), 4))
        for i, (joint, amount) in enumerate(push):
            delta[2 * i, joint] = amount
            delta[2 * i + 1, joint] = -amount
        pushed = (bases[:, :, None, :] + delta[None, None, :, :]).reshape(len(q0), -1, 4)
        cands = np.concatenate([light_first[:, None], camera_first[:, None], pushed], axis=1)
        cands = np.clip(cands, self.limits[:, 0], self.limits[:, 1])
        return cands, self.arm_separation(cands) >= self.min_retro_separation


def _rates(profile: MoveProfile) -> tuple[float, float]:
    """(cruise pulse/s, acceleration pulse/s^2) of a velocity-based profile.

    The same reading of the registers as :func:`gonio.servo_table.move_time`:
    ``V / 64`` pulse/ms (Profile Velocity 0 means the Velocity Limit, and it is
    clipped to the Velocity Limit) and ``A / 4096`` pulse/ms^2.
    """
    if profile.time_based:
        raise ValueError("gonio plans with velocity-based profiles only")
    v = profile.velocity if profile.velocity > 0 else profile.velocity_limit
    v = min(v, profile.velocity_limit) if profile.velocity_limit > 0 else v
    if v <= 0 or profile.acceleration <= 0:
        raise ValueError("a planned joint needs a finite speed and acceleration")
    return v / 64.0 * 1000.0, profile.acceleration / 4096.0 * 1e6


def _pad(a: np.ndarray, width: int, fill: Any) -> np.ndarray:
    if a.shape[1] == width:
        return a
    pad = [(0, 0), (0, width - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
    return np.pad(a, pad, constant_values=fill)


def _arm_directions(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit directions of the light and the camera in the lab frame, (..., 3) each."""
    lp, cy, cp = q[..., LP], q[..., CY], q[..., CP]
    s_lp = np.sin(lp)
    light = np.stack([s_lp, np.zeros_like(s_lp), np.cos(lp)], axis=-1)
    s_cp = np.sin(cp)
    camera = np.stack([s_cp * np.cos(cy), s_cp * np.sin(cy), np.cos(cp)], axis=-1)
    return light, camera


def _lab_to_sample(v: FloatArray, sample_yaw: FloatArray) -> FloatArray:
    """Lab vectors in the sample frame: R_z(-sample_yaw) v."""
    c, s = np.cos(sample_yaw), np.sin(sample_yaw)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x + s * y, c * y - s * x, v[..., 2]], axis=-1)
