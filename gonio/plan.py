"""Measurement plans: which direction pairs to measure, in which order, and how long it takes.

A plan file (``configs/plans/*.toml``, described in ``configs/plans/README.md``)
names a sampling scheme, the symmetries of the sample, and the timing of a
pose.  :func:`load_plan` turns it into a :class:`PlanSpec` (the raw direction
pairs in the plan's own nested-loop order, SI units); :func:`build_plan` turns a
spec and a :class:`~gonio.rig.Rig` into a :class:`Plan`, a plain value: the
poses with their joints in execution order, the via-points between them, the
unreachable pairs with their reasons, and the time estimates.  Nothing here
touches a device.

Decisions
---------
* Schemes: ``grid`` (a regular grid in theta_i, phi_i, theta_o, phi_o; a phi
  axis left out is 0, so an isotropic 3-D grid omits phi_i), ``plane`` (the
  plane of incidence: both directions in the sample's x-z plane, given by
  signed angles from the normal, positive toward +x), ``half-diff``
  (Rusinkiewicz theta_h, phi_h, theta_d, phi_d; ``spacing = "merl"`` spaces
  theta_h quadratically as the MERL table does) and ``list`` (explicit pairs).
  Axes are listed outer to inner: that is the plan's raster order.
* Reductions are applied in the order exact duplicates (e.g. every phi at
  theta = 0), ``isotropic``, ``reciprocal``, ``mirror``, each one merging pairs
  the previous ones left apart, and each reports how many it removed.  They
  are canonical forms on vectors: isotropic turns the pair about the normal
  until w_i has azimuth 0 (w_o when w_i is the normal); reciprocal identifies
  (w_i, w_o) with (w_o, w_i); mirror identifies a pair with its reflection in
  the sample's x-z plane (phi -> -phi), which for an isotropic sample is the
  mirror symmetry about the plane of incidence.  Keys are the canonical
  vectors rounded to 1e-9.  A merged class is measured at its first member in
  raster order that the rig can reach; a class with none is listed as
  unreachable at its first member, with that member's reason.
* Each pose keeps every joint solution; the tour is built on the first
  (fastest from the joints' zero), then each pose's solution is chosen by
  dynamic programming along the order, the order improved once more and the
  solutions chosen again.  Raster order gets the same dynamic programming, so
  the comparison is of orders, not of branch choices.
* Time: a move is the slowest joint's trapezoid time (the servo registers'
  own arithmetic, :func:`gonio.servo_table.move_time`) plus ``settle_s``; a
  via-point is a stop like any other (move, then settle).  Times cover the
  moves between poses; the move from wherever the rig starts to the first
  pose is not counted.  The lower bound is :func:`gonio.tour.lower_bound` on
  the poses at the solutions the ordered path uses.
* Exposure is kept simple until the capture scheduler exists: every pose
  takes ``frames_per_pose`` frames of ``exposure_s`` each, plus
  ``frame_overhead_s`` per frame (readout, transfer); every frame is one
  shutter actuation.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator, model_validator

from gonio import tour
from gonio.config import ConfigModel, config_error, load_toml, validate
from gonio.errors import UNREACHABLE_REASONS, Unreachable
from gonio.geometry import (
    cartesian_to_spherical,
    directions_from_half_diff,
    spherical_to_cartesian,
)
from gonio.rig import Rig

__all__ = [
    "MAX_RAW_POSES",
    "REDUCTIONS",
    "Plan",
    "PlanFile",
    "PlanSpec",
    "build_plan",
    "load_plan",
    "plan_from_files",
]

FloatArray = NDArray[np.float64]

#: Most direction pairs a plan may generate before reductions.
MAX_RAW_POSES = 2_000_000
#: The reductions in the order they are applied.
REDUCTIONS = ("duplicate", "isotropic", "reciprocal", "mirror")
_KEY_SCALE = 1e9

# --------------------------------------------------------------------------- the schema

_AXIS_FORMS = (
    "either values_deg, or start_deg and stop_deg with step_deg or count "
    "(spacing = 'merl' needs count)"
)
_RANGES = {
    "grid": {"theta_i": (0, 180), "theta_o": (0, 180), "phi_i": (-360, 360), "phi_o": (-360, 360)},
    "plane": {"theta_i": (-180, 180), "theta_o": (-180, 180)},
    "half-diff": {
        "theta_h": (0, 90),
        "theta_d": (0, 90),
        "phi_h": (-360, 360),
        "phi_d": (-360, 360),
    },
}
_REQUIRED = {
    "grid": ("theta_i", "theta_o"),
    "plane": ("theta_i", "theta_o"),
    "half-diff": ("theta_h", "theta_d", "phi_d"),
}


class PlanInfoFile(ConfigModel):
    """The ``[plan]`` table."""

    name: str = Field(min_length=1, description="a non-empty string naming the plan")
    description: str = Field("", description="a string")


class _AxisFile(ConfigModel):
    """One axis of a grid: explicit values or a range (degrees)."""

    start_deg: float | None = Field(None, description="a number, the first value in degrees")
    stop_deg: float | None = Field(
        None, description="a number >= start_deg, the last value in degrees (inclusive)"
    )
    step_deg: float | None = Field(None, gt=0.0, description="a number > 0, degrees")
    count: int | None = Field(None, ge=1, le=100_000, description="an integer 1..100000")
    spacing: Literal["uniform", "merl"] = Field(
        "uniform",
        description="'uniform' or 'merl' (values start + (stop - start) (k / (count - 1))^2)",
    )
    values_deg: list[float] | None = Field(
        None, min_length=1, description="a non-empty list of numbers, degrees"
    )

    @model_validator(mode="after")
    def _one_form(self) -> _AxisFile:
        ranged = self.start_deg is not None or self.stop_deg is not None
        if self.values_deg is not None:
            for key in ("start_deg", "stop_deg", "step_deg", "count"):
                if getattr(self, key) is not None:
                    raise config_error(
                        f"values_deg and {key} both given; expected " + _AXIS_FORMS, at=(key,)
                    )
            if self.spacing != "uniform":
                raise config_error(
                    "spacing applies to a range; expected " + _AXIS_FORMS,
                    at=("spacing",),
                    got=self.spacing,
                )
            return self
        if not ranged or self.start_deg is None or self.stop_deg is None:
            missing = "start_deg" if self.start_deg is None else "stop_deg"
            raise config_error("missing required key; expected " + _AXIS_FORMS, at=(missing,))
        if self.stop_deg < self.start_deg:
            raise config_error(
                f"stop_deg {self.stop_deg:g} is below start_deg {self.start_deg:g}; expected "
                "a number >= start_deg",
                at=("stop_deg",),
                got=self.stop_deg,
            )
        if (self.step_deg is None) == (self.count is None):
            raise config_error(
                "give exactly one of step_deg and count; expected " + _AXIS_FORMS,
                at=("step_deg" if self.step_deg is not None else "count",),
            )
        if self.spacing == "merl" and self.count is None:
            raise config_error(
                "spacing = 'merl' needs count; expected " + _AXIS_FORMS,
                at=("spacing",),
                got=self.spacing,
            )
        if self.step_deg is not None and (self.stop_deg - self.start_deg) / self.step_deg > 1e5:
            raise config_error(
                "more than 100000 values; expected a larger step_deg",
                at=("step_deg",),
                got=self.step_deg,
            )
        return self

    def values(self) -> FloatArray:
        """The axis values in degrees, in order."""
        if self.values_deg is not None:
            return np.array(self.values_deg, dtype=np.float64)
        start, stop = float(self.start_deg or 0.0), float(self.stop_deg or 0.0)
        if self.count is not None:
            if self.count == 1:
                return np.array([start])
            k = np.arange(self.count) / (self.count - 1)
            frac = k * k if self.spacing == "merl" else k
            return start + (stop - start) * frac
        assert self.step_deg is not None
        n = math.floor((stop - start) / self.step_deg + 1e-9)
        return start + self.step_deg * np.arange(n + 1)


class GridAxisFile(_AxisFile):
    """An axis of ``scheme = "grid"``."""

    name: Literal["theta_i", "phi_i", "theta_o", "phi_o"] = Field(
        description="'theta_i', 'phi_i', 'theta_o' or 'phi_o'"
    )


class PlaneAxisFile(_AxisFile):
    """An axis of ``scheme = "plane"`` (signed angles in the x-z plane)."""

    name: Literal["theta_i", "theta_o"] = Field(description="'theta_i' or 'theta_o'")


class HalfDiffAxisFile(_AxisFile):
    """An axis of ``scheme = "half-diff"``."""

    name: Literal["theta_h", "phi_h", "theta_d", "phi_d"] = Field(
        description="'theta_h', 'phi_h', 'theta_d' or 'phi_d'"
    )


def _check_axes(scheme: str, axes: list[Any]) -> list[Any]:
    seen: dict[str, int] = {}
    total = 1
    for k, axis in enumerate(axes):
        if axis.name in seen:
            raise config_error(
                f"axis {axis.name!r} is already axes[{seen[axis.name]}]; each axis once",
                at=(k, "name"),
                got=axis.name,
            )
        seen[axis.name] = k
        lo, hi = _RANGES[scheme][axis.name]
        values = axis.values()
        bad = values[(values < lo - 1e-9) | (values > hi + 1e-9)]
        if len(bad):
            raise config_error(
                f"{axis.name} values must lie within [{lo}, {hi}] degrees",
                at=(k,),
                got=float(bad[0]),
            )
        total *= len(values)
    missing = [name for name in _REQUIRED[scheme] if name not in seen]
    if missing:
        raise config_error(
            f"missing axis {', '.join(missing)}; a {scheme} needs {', '.join(_REQUIRED[scheme])}"
        )
    if total > MAX_RAW_POSES:
        raise config_error(
            f"the axes make {total} direction pairs; accepted: at most {MAX_RAW_POSES}"
        )
    return axes


_AXES_TEXT = (
    "a list of axis tables {name, start_deg, stop_deg, step_deg | count} or "
    "{name, values_deg}, outer to inner"
)


class GridSamplingFile(ConfigModel):
    """``[sampling] scheme = "grid"``."""

    scheme: Literal["grid"] = Field(description="'grid', 'plane', 'half-diff' or 'list'")
    axes: list[GridAxisFile] = Field(min_length=1, description=_AXES_TEXT)

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: list[GridAxisFile]) -> list[GridAxisFile]:
        return _check_axes("grid", axes)


class PlaneSamplingFile(ConfigModel):
    """``[sampling] scheme = "plane"``."""

    scheme: Literal["plane"] = Field(description="'grid', 'plane', 'half-diff' or 'list'")
    axes: list[PlaneAxisFile] = Field(min_length=1, description=_AXES_TEXT)

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: list[PlaneAxisFile]) -> list[PlaneAxisFile]:
        return _check_axes("plane", axes)


class HalfDiffSamplingFile(ConfigModel):
    """``[sampling] scheme = "half-diff"``."""

    scheme: Literal["half-diff"] = Field(description="'grid', 'plane', 'half-diff' or 'list'")
    axes: list[HalfDiffAxisFile] = Field(min_length=1, description=_AXES_TEXT)

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: list[HalfDiffAxisFile]) -> list[HalfDiffAxisFile]:
        return _check_axes("half-diff", axes)


_Pair = Annotated[list[float], Field(min_length=4, max_length=4)]


class ListSamplingFile(ConfigModel):
    """``[sampling] scheme = "list"``."""

    scheme: Literal["list"] = Field(description="'grid', 'plane', 'half-diff' or 'list'")
    pairs_deg: list[_Pair] = Field(
        min_length=1,
        max_length=MAX_RAW_POSES,
        description="a non-empty list of [theta_i, phi_i, theta_o, phi_o] in degrees",
    )

    @field_validator("pairs_deg")
    @classmethod
    def _ranges(cls, pairs: list[list[float]]) -> list[list[float]]:
        for k, (ti, pi, to, po) in enumerate(pairs):
            for j, (v, lo, hi) in enumerate(
                ((ti, 0, 180), (pi, -360, 360), (to, 0, 180), (po, -360, 360))
            ):
                if not lo <= v <= hi:
                    name = ("theta_i", "phi_i", "theta_o", "phi_o")[j]
                    raise config_error(
                        f"{name} must lie within [{lo}, {hi}] degrees", at=(k, j), got=v
                    )
        return pairs


SamplingFile = GridSamplingFile | PlaneSamplingFile | HalfDiffSamplingFile | ListSamplingFile


class SymmetryFile(ConfigModel):
    """The ``[symmetry]`` table: what the sample does not need measured."""

    isotropic: bool = Field(False, description="true or false: f depends on phi_o - phi_i only")
    reciprocal: bool = Field(False, description="true or false: f(wi, wo) = f(wo, wi)")
    mirror: bool = Field(
        False, description="true or false: f is unchanged by reflection in the x-z plane"
    )


class TimingFile(ConfigModel):
    """The ``[timing]`` table."""

    settle_s: float = Field(
        0.3, ge=0.0, le=60.0, description="a number in [0, 60], seconds to settle after a move"
    )
    exposure_s: float = Field(
        0.05, gt=0.0, le=3600.0, description="a number in (0, 3600], seconds per frame"
    )
    frames_per_pose: int = Field(
        1, ge=1, le=100, description="an integer 1..100, frames (shutter actuations) per pose"
    )
    frame_overhead_s: float = Field(
        0.5,
        ge=0.0,
        le=600.0,
        description="a number in [0, 600], seconds per frame beyond the exposure",
    )


class OrderingFile(ConfigModel):
    """The ``[ordering]`` table."""

    order: Literal["optimised", "raster"] = Field(
        "optimised", description="'optimised' (shortest move time found) or 'raster'"
    )
    neighbours: int = Field(8, ge=2, le=32, description="an integer 2..32, candidate list length")
    bound_iterations: int = Field(
        40, ge=0, le=1000, description="an integer 0..1000, subgradient iterations of the bound"
    )


class PlanFile(ConfigModel):
    """A whole plan file, as written (degrees)."""

    plan: PlanInfoFile = Field(description="a [plan] table with name and optional description")
    sampling: SamplingFile = Field(
        discriminator="scheme",
        description="a [sampling] table with scheme = 'grid', 'plane', 'half-diff' or 'list'",
    )
    symmetry: SymmetryFile = Field(
        default_factory=lambda: SymmetryFile(),
        description="a [symmetry] table with isotropic, reciprocal, mirror",
    )
    timing: TimingFile = Field(
        default_factory=lambda: TimingFile(),
        description="a [timing] table with settle_s, exposure_s, frames_per_pose, frame_overhead_s",
    )
    ordering: OrderingFile = Field(
        default_factory=lambda: OrderingFile(),
        description="an [ordering] table with order, neighbours, bound_iterations",
    )


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class PlanSpec:
    """A validated plan file, in SI units: the raw pairs in raster order.

    Attributes
    ----------
    name, description:
        From the ``[plan]`` table.
    scheme:
        ``"grid"``, ``"plane"``, ``"half-diff"`` or ``"list"``.
    wi, wo : ndarray, shape (N, 3)
        Every direction pair the scheme generates, unit vectors in the sample
        frame, in the plan's nested-loop (raster) order.
    isotropic, reciprocal, mirror:
        The declared symmetries.
    settle, exposure, frame_overhead:
        Seconds: after each move, per frame, per frame beyond the exposure.
    frames_per_pose:
        Frames (shutter actuations) per pose.
    order:
        ``"optimised"`` or ``"raster"``: which order the plan executes.
    neighbours, bound_iterations:
        Tour heuristic and bound settings.
    source:
        The file, or None for a spec built in code.
    """

    name: str
    scheme: str
    wi: FloatArray
    wo: FloatArray
    description: str = ""
    isotropic: bool = False
    reciprocal: bool = False
    mirror: bool = False
    settle: float = 0.3
    exposure: float = 0.05
    frame_overhead: float = 0.5
    frames_per_pose: int = 1
    order: str = "optimised"
    neighbours: int = 8
    bound_iterations: int = 40
    source: Path | None = None


def _grid_directions(sampling: Any) -> tuple[FloatArray, FloatArray]:
    names = [a.name for a in sampling.axes]
    values = [np.radians(a.values()) for a in sampling.axes]
    grids = np.meshgrid(*values, indexing="ij") if values else []
    flat = {name: g.ravel() for name, g in zip(names, grids, strict=True)}
    n = grids[0].size
    get = {name: flat.get(name, np.zeros(n)) for name in _RANGES[sampling.scheme]}
    if sampling.scheme == "grid":
        wi = spherical_to_cartesian(get["theta_i"], get["phi_i"])
        wo = spherical_to_cartesian(get["theta_o"], get["phi_o"])
    elif sampling.scheme == "plane":
        si, so = get["theta_i"], get["theta_o"]
        zeros = np.zeros(n)
        wi = np.stack([np.sin(si), zeros, np.cos(si)], axis=-1)
        wo = np.stack([np.sin(so), zeros, np.cos(so)], axis=-1)
    else:
        wi, wo = directions_from_half_diff(
            get["theta_h"], get["phi_h"], get["theta_d"], get["phi_d"]
        )
    return wi, wo


def spec_from_file(plan_file: PlanFile, source: str | os.PathLike[str] | None) -> PlanSpec:
    """Convert a validated :class:`PlanFile` (degrees) to a :class:`PlanSpec` (SI)."""
    sampling = plan_file.sampling
    if isinstance(sampling, ListSamplingFile):
        pairs = np.radians(np.array(sampling.pairs_deg, dtype=np.float64))
        wi = spherical_to_cartesian(pairs[:, 0], pairs[:, 1])
        wo = spherical_to_cartesian(pairs[:, 2], pairs[:, 3])
    else:
        wi, wo = _grid_directions(sampling)
    sym, timing, ordering = plan_file.symmetry, plan_file.timing, plan_file.ordering
    return PlanSpec(
        name=plan_file.plan.name,
        description=plan_file.plan.description,
        scheme=sampling.scheme,
        wi=wi,
        wo=wo,
        isotropic=sym.isotropic,
        reciprocal=sym.reciprocal,
        mirror=sym.mirror,
        settle=timing.settle_s,
        exposure=timing.exposure_s,
        frame_overhead=timing.frame_overhead_s,
        frames_per_pose=timing.frames_per_pose,
        order=ordering.order,
        neighbours=ordering.neighbours,
        bound_iterations=ordering.bound_iterations,
        source=None if source is None else Path(source),
    )


def load_plan(path: str | os.PathLike[str]) -> PlanSpec:
    """Load and validate a plan file.

    Raises
    ------
    ConfigError
        The file cannot be read, is not TOML, or breaks the schema (one line
        naming the file, the key and what is accepted).
    """
    return spec_from_file(validate(path, load_toml(path), PlanFile), path)


# --------------------------------------------------------------------------- reductions


def _iso_canonical(wi: FloatArray, wo: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Turn each pair about z until wi has azimuth 0 (wo, where wi is the normal)."""
    rho_i = np.hypot(wi[:, 0], wi[:, 1])
    pole = rho_i == 0.0
    az = np.where(pole, np.arctan2(wo[:, 1], wo[:, 0]), np.arctan2(wi[:, 1], wi[:, 0]))
    c, s = np.cos(az), np.sin(az)
    x = c * wo[:, 0] + s * wo[:, 1]
    y = c * wo[:, 1] - s * wo[:, 0]
    rho_o = np.hypot(wo[:, 0], wo[:, 1])
    wo_c = np.stack([np.where(pole, rho_o, x), np.where(pole, 0.0, y), wo[:, 2]], axis=-1)
    wi_c = np.stack([rho_i, np.zeros_like(rho_i), wi[:, 2]], axis=-1)
    return wi_c, wo_c


def _key(wi: FloatArray, wo: FloatArray) -> NDArray[np.int64]:
    both = np.concatenate([wi, wo], axis=1)
    return np.rint(both * _KEY_SCALE).astype(np.int64) + 0


def _lex_min(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    """Row-wise lexicographic minimum of two (N, K) integer arrays."""
    diff = a != b
    first = np.argmax(diff, axis=1)
    rows = np.arange(len(a))
    take_b = diff.any(axis=1) & (b[rows, first] < a[rows, first])
    return np.where(take_b[:, None], b, a)


def _class_keys(spec: PlanSpec) -> list[NDArray[np.int64]]:
    """Keys after each reduction in :data:`REDUCTIONS` (each coarser than the last)."""
    wi, wo = spec.wi, spec.wo
    keys = [_key(wi, wo)]
    canon = _iso_canonical if spec.isotropic else (lambda a, b: (a, b))
    variants = [canon(wi, wo)]
    keys.append(_key(*variants[0]))
    if spec.reciprocal:
        variants.append(canon(wo, wi))
    keys.append(_fold(variants))
    if spec.mirror:
        flip = np.array([1.0, -1.0, 1.0])
        variants = variants + [(a * flip, b * flip) for a, b in variants]
    keys.append(_fold(variants))
    return keys


def _fold(variants: list[tuple[FloatArray, FloatArray]]) -> NDArray[np.int64]:
    out = _key(*variants[0])
    for a, b in variants[1:]:
        out = _lex_min(out, _key(a, b))
    return out


def _group(key: NDArray[np.int64]) -> NDArray[np.intp]:
    """Class label of every row of ``key`` (labels 0..k-1)."""
    if len(key) == 0:
        return np.zeros(0, dtype=np.intp)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    return inverse.reshape(-1)


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class Route:
    """Poses visited in order, with their joints, via-points and time.

    Attributes
    ----------
    index : ndarray of int, shape (n,)
        Rows of the plan's reachable poses, in visiting order.
    joints : ndarray, shape (n, 4)
        The chosen solution of each pose, rad.
    vias:
        For each pose, the via-points (k, 4) passed on the way to it from the
        previous pose (k = 0 for a direct move; always 0 for the first).
    move, settle:
        Seconds of moving and of settling over the whole route.
    stops:
        Number of stops after the first pose (poses and via-points).
    """

    index: NDArray[np.intp]
    joints: FloatArray
    vias: tuple[FloatArray, ...]
    move: float
    settle: float
    stops: int

    @property
    def time(self) -> float:
        """Move and settle time, s."""
        return self.move + self.settle


@dataclass(frozen=True)
class Plan:
    """A planned measurement: a plain value, printable, countable, testable.

    Attributes
    ----------
    spec:
        The plan file it came from.
    rig:
        The rig it was planned for.
    wi, wo : ndarray, shape (n, 3)
        The reachable poses' directions at the sample centre (sample frame),
        in execution order.
    joints : ndarray, shape (n, 4)
        Joint solution of each pose in execution order, rad (:data:`gonio.rig.JOINTS`).
    vias:
        Via-points before each pose, each (k, 4), rad.
    grid_index : ndarray of int, shape (n,)
        Each pose's position in the plan's raw raster order.
    unreachable_wi, unreachable_wo : ndarray, shape (u, 3)
        Pairs the rig cannot measure, one per merged class, in raster order.
    unreachable_reason:
        Their reasons (:data:`gonio.errors.UNREACHABLE_REASONS`).
    unreachable_index : ndarray of int, shape (u,)
        Their positions in the raw raster order.
    raw:
        Pairs the scheme generated.
    removed:
        Pairs each reduction removed, by name (:data:`REDUCTIONS`).
    ordered, raster:
        The executed route and the raster-order route.
    bound:
        Lower bound on the move and settle time of any order of the poses.
    planning_s:
        Wall-clock seconds :func:`build_plan` took (for the benchmark; not part
        of the plan's meaning).
    """

    spec: PlanSpec
    rig: Rig
    wi: FloatArray
    wo: FloatArray
    joints: FloatArray
    vias: tuple[FloatArray, ...]
    grid_index: NDArray[np.intp]
    unreachable_wi: FloatArray
    unreachable_wo: FloatArray
    unreachable_reason: tuple[str, ...]
    unreachable_index: NDArray[np.intp]
    raw: int
    removed: dict[str, int]
    ordered: Route
    raster: Route
    bound: tour.Bound | None
    planning_s: float = field(default=0.0, compare=False)

    @property
    def poses(self) -> int:
        """Number of poses to measure."""
        return len(self.wi)

    @property
    def actuations(self) -> int:
        """Shutter actuations the plan spends."""
        return self.poses * self.spec.frames_per_pose

    @property
    def exposure_s(self) -> float:
        """Total exposure time, s."""
        return self.actuations * self.spec.exposure

    @property
    def overhead_s(self) -> float:
        """Total per-frame overhead (readout, transfer), s."""
        return self.actuations * self.spec.frame_overhead

    @property
    def total_s(self) -> float:
        """Estimated duration: moves, settling, exposures and frame overheads, s."""
        return self.ordered.time + self.exposure_s + self.overhead_s

    def unreachable_counts(self) -> dict[str, int]:
        """Unreachable pairs by reason (every reason listed, 0 included)."""
        counts = Counter(self.unreachable_reason)
        return {reason: counts.get(reason, 0) for reason in UNREACHABLE_REASONS}

    def as_dict(self) -> dict[str, Any]:
        """The plan as JSON-ready data (angles in degrees)."""
        names = self.rig.joint_names

        def joints_deg(q: FloatArray) -> dict[str, float]:
            return {n: math.degrees(float(v)) + 0.0 for n, v in zip(names, q, strict=True)}

        def angles(w: FloatArray) -> tuple[FloatArray, FloatArray]:
            theta, phi = cartesian_to_spherical(w) if len(w) else (np.zeros(0), np.zeros(0))
            return np.degrees(theta), np.degrees(phi)

        ti, pi = angles(self.wi)
        to, po = angles(self.wo)
        poses = [
            {
                "index": k,
                "grid_index": int(self.grid_index[k]),
                "wi": self.wi[k].tolist(),
                "wo": self.wo[k].tolist(),
                "theta_i_deg": float(ti[k]),
                "phi_i_deg": float(pi[k]),
                "theta_o_deg": float(to[k]),
                "phi_o_deg": float(po[k]),
                "joints": joints_deg(self.joints[k]),
                "via": [joints_deg(v) for v in self.vias[k]],
            }
            for k in range(self.poses)
        ]
        uti, upi = angles(self.unreachable_wi)
        uto, upo = angles(self.unreachable_wo)
        unreachable = [
            {
                "grid_index": int(self.unreachable_index[k]),
                "wi": self.unreachable_wi[k].tolist(),
                "wo": self.unreachable_wo[k].tolist(),
                "theta_i_deg": float(uti[k]),
                "phi_i_deg": float(upi[k]),
                "theta_o_deg": float(uto[k]),
                "phi_o_deg": float(upo[k]),
                "reason": self.unreachable_reason[k],
            }
            for k in range(len(self.unreachable_reason))
        ]
        bound = self.bound
        return {
            "plan": self.spec.name,
            "plan_file": None if self.spec.source is None else str(self.spec.source),
            "rig": self.rig.name,
            "rig_file": str(self.rig.config.source),
            "scheme": self.spec.scheme,
            "joint_names": list(names),
            "order": self.spec.order,
            "counts": {
                "raw": self.raw,
                "after_reductions": self.poses + len(unreachable),
                "poses": self.poses,
                "unreachable": len(unreachable),
            },
            "reductions": dict(self.removed),
            "symmetry": {
                "isotropic": self.spec.isotropic,
                "reciprocal": self.spec.reciprocal,
                "mirror": self.spec.mirror,
            },
            "unreachable_by_reason": self.unreachable_counts(),
            "min_retro_separation_deg": math.degrees(self.rig.min_retro_separation),
            "time_s": {
                "ordered": self.ordered.time,
                "raster": self.raster.time,
                "lower_bound": None if bound is None else bound.value,
                "lower_bound_method": None if bound is None else bound.method,
                "move": self.ordered.move,
                "settle": self.ordered.settle,
                "exposure": self.exposure_s,
                "frame_overhead": self.overhead_s,
                "total": self.total_s,
            },
            "via_points": sum(len(v) for v in self.vias),
            "actuations": self.actuations,
            "frames_per_pose": self.spec.frames_per_pose,
            "poses": poses,
            "unreachable": unreachable,
        }


def _route(rig: Rig, index: NDArray[np.intp], joints: FloatArray, settle: float) -> Route:
    """Via-points and time of visiting ``joints`` in the given order."""
    n = len(joints)
    vias: list[FloatArray] = [np.zeros((0, 4)) for _ in range(n)]
    if n >= 2:
        vias[1:] = rig.routes(joints[:-1], joints[1:])
    stops = [joints[0]] if n else []
    for k in range(1, n):
        stops.extend(vias[k])
        stops.append(joints[k])
    stops_a = np.array(stops).reshape(-1, 4)
    move = float(np.sum(rig.move_time(stops_a[:-1], stops_a[1:]))) if len(stops_a) > 1 else 0.0
    legs = max(len(stops_a) - 1, 0)
    return Route(index, joints, tuple(vias), move, legs * settle, legs)


def _choose(
    rig: Rig, configs: FloatArray, valid: NDArray[np.bool_], visit: NDArray[np.intp], settle: float
) -> FloatArray:
    """Each pose's solution by dynamic programming along ``visit``: (n, 4), visit order."""
    metric = tour.Metric(rig.motion_ramp, settle)
    cfg = configs[visit]
    scaled = np.where(valid[visit][..., None], cfg * rig.motion_scale, 0.0)
    choice, _ = tour.choose_configurations(scaled, valid[visit], metric)
    return cfg[np.arange(len(visit)), choice]


def build_plan(rig: Rig, spec: PlanSpec, *, bound: bool = True) -> Plan:
    """Plan a measurement: reduce, solve, order, route, estimate.

    Parameters
    ----------
    rig:
        The rig to plan for.
    spec:
        The plan.
    bound:
        Also compute the lower bound (the slowest part for thousands of poses).

    Returns
    -------
    Plan
        Every pair of the spec is either measured (possibly as another member
        of its symmetry class) or listed as unreachable with its reason.
    """
    t0 = time.perf_counter()
    raw = len(spec.wi)
    keys = _class_keys(spec)
    sizes = [len(np.unique(k, axis=0)) if raw else 0 for k in keys]
    removed = {"duplicate": raw - sizes[0]}
    for name, before, after in zip(REDUCTIONS[1:], sizes[:-1], sizes[1:], strict=True):
        removed[name] = before - after
    label = _group(keys[-1])
    sol = rig.solve(spec.wi, spec.wo) if raw else None
    reachable = sol.reachable if sol is not None else np.zeros(0, dtype=bool)
    # Representative of each class: first reachable member in raster order, else first member.
    rows = np.arange(raw)
    pick = np.lexsort((rows, ~reachable, label)) if raw else rows
    first = np.ones(raw, dtype=bool)
    if raw:
        first[1:] = label[pick][1:] != label[pick][:-1]
    reps = np.sort(pick[first])  # raster order of the representatives
    good = reps[reachable[reps]]
    bad = reps[~reachable[reps]]
    if sol is not None:
        configs = sol.joints[good]
        valid = sol.valid[good]
        reasons = tuple(UNREACHABLE_REASONS[int(r)] for r in sol.reason[bad])
    else:
        configs = np.zeros((0, 1, 4))
        valid = np.zeros((0, 1), dtype=bool)
        reasons = ()
    n = len(good)
    settle = spec.settle
    metric = tour.Metric(rig.motion_ramp, settle)

    raster_visit = np.arange(n)
    raster_joints = _choose(rig, configs, valid, raster_visit, settle) if n else configs[:, 0]
    raster = _route(rig, raster_visit, raster_joints, settle)

    if spec.order == "raster" or n <= 2:
        ordered = raster
    else:
        first_cfg = configs[:, 0] * rig.motion_scale
        visit = np.array(tour.order(first_cfg, metric, neighbours=spec.neighbours), dtype=np.intp)
        joints = _choose(rig, configs, valid, visit, settle)
        again = tour.improve(
            joints * rig.motion_scale, metric, range(n), neighbours=spec.neighbours
        )
        visit = visit[np.array(again, dtype=np.intp)]
        joints = _choose(rig, configs, valid, visit, settle)
        ordered = _route(rig, visit, joints, settle)

    lower = None
    if bound:
        x = ordered.joints * rig.motion_scale
        upper = metric.path(x)
        lower = tour.lower_bound(x, metric, upper=upper, iterations=spec.bound_iterations)
    rows_exec = good[ordered.index]
    return Plan(
        spec=spec,
        rig=rig,
        wi=spec.wi[rows_exec],
        wo=spec.wo[rows_exec],
        joints=ordered.joints,
        vias=ordered.vias,
        grid_index=rows_exec,
        unreachable_wi=spec.wi[bad],
        unreachable_wo=spec.wo[bad],
        unreachable_reason=reasons,
        unreachable_index=bad,
        raw=raw,
        removed=removed,
        ordered=ordered,
        raster=raster,
        bound=lower,
        planning_s=time.perf_counter() - t0,
    )


def plan_from_files(
    rig_path: str | os.PathLike[str], plan_path: str | os.PathLike[str], *, bound: bool = True
) -> Plan:
    """Load a rig file and a plan file and plan the measurement (see :func:`build_plan`)."""
    rig = Rig.from_toml(rig_path)
    spec = load_plan(plan_path)
    try:
        return build_plan(rig, spec, bound=bound)
    except Unreachable as exc:
        raise Unreachable(exc.reason, f"{plan_path}: {exc}") from None
