"""TOML loading and validation for gonio's config files, and the rig schema.

A config file is read by :func:`load_toml`, checked against a pydantic model by
:func:`validate`, and turned into plain frozen values in SI units.  The rig
file (``configs/rigs/*.toml``) is in degrees for people; :func:`load_rig`
returns a :class:`RigConfig` in radians and seconds for code.

Decisions
---------
* Schemas are pydantic models deriving from :class:`ConfigModel`: unknown
  keys are errors (``extra="forbid"``), models are frozen, and matching is
  strict (TOML is typed, so ``servo_id = 1.0`` or ``gear_ratio = "1"`` is a
  mistake, not something to coerce; an integer is accepted where a float is
  expected).  ``inf`` and ``nan`` (valid TOML) are rejected everywhere.
* Every field carries a ``description`` that says what is accepted; the error
  formatter quotes it, so adding a key to a schema is one ``Field(...)`` line
  and its error messages come for free.  Cross-field rules raise
  :func:`config_error`, which may point at a deeper key (``joints[1].servo_id``).
* A :class:`~pydantic.ValidationError` becomes ONE
  :class:`~gonio.errors.ConfigError` line,
  ``"<file>: <key path>: <what is wrong; what is accepted> (got <value>)"``,
  reporting the first error and ``(and N more)``.  Device tables are
  discriminated unions on ``kind``; the tag pydantic puts into error locations
  is removed, so paths read as in the file (``servos.port``).
* The rig's required keys: ``rig.name``, and per joint ``name``, ``servo_id``,
  ``axis``, ``limits_deg``, ``max_velocity_deg_s`` and
  ``max_acceleration_deg_s2`` (speeds are never implied, for the hardware's
  sake); ``gear_ratio`` defaults to 1, ``direction`` to +1, ``zero_offset_deg``
  to 0.  The ``[servos]``, ``[camera]`` and ``[light]`` tables and their
  ``kind`` are required, as is the camera's ``serial`` (the shutter ledger is
  keyed on it).
* The device tables are returned as their frozen pydantic models (each with
  ``.kind``; their units are already SI).  The joints are returned as
  :class:`JointSpec` dataclasses in radians.
* ``ShutterKind`` is spelled out here rather than imported: the import
  contract makes ``gonio.config`` and ``gonio.devices`` independent siblings.
* Extending the rig file (arm lengths and the like) means: a model or field
  in :class:`RigFile`, and the matching SI field in :class:`RigConfig` filled
  in by :func:`rig_from_file`.
* The ``[arms]`` table (the light and camera arms and the clearance they need)
  is optional here, so that a bus-only rig (a servo test bench) still loads;
  :class:`gonio.rig.Rig` requires it.  An arm is described by what the
  kinematics needs: the distance from the sample centre to the head, and the
  head's apparent diameter seen from the sample centre (``angular_size_deg``).
"""

from __future__ import annotations

import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

from gonio.errors import ConfigError

__all__ = [
    "BAUDRATES",
    "ArmFile",
    "ArmSpec",
    "ArmsConfig",
    "ArmsFile",
    "CameraConfig",
    "ConfigModel",
    "DynamixelServosConfig",
    "Gphoto2CameraConfig",
    "JointSpec",
    "LightConfig",
    "RigConfig",
    "RigFile",
    "SerialLightConfig",
    "ServosConfig",
    "SimCameraConfig",
    "SimLightConfig",
    "SimServosConfig",
    "config_error",
    "load_rig",
    "load_toml",
    "rig_from_file",
    "validate",
]

M = TypeVar("M", bound=BaseModel)

# --------------------------------------------------------------------------- loading


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML file.

    Parameters
    ----------
    path:
        The file.

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    ConfigError
        The file is missing or unreadable, is not UTF-8, or is not valid TOML
        (the message gives the line and column).
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc.strerror or exc}") from exc
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}: not UTF-8 text at line {line}; expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None


# --------------------------------------------------------------------------- validation


class ConfigModel(BaseModel):
    """Base of every config schema: frozen, strict, no unknown keys, no inf/nan."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def config_error(message: str, *, at: tuple[str | int, ...] = (), got: Any = ...) -> Exception:
    """An error for a validator to raise, reported like any other.

    Parameters
    ----------
    message:
        What is wrong and what would be accepted.
    at:
        Key path below the validated field that the error is about, e.g.
        ``(1, "servo_id")`` from a validator of ``joints``.
    got:
        The offending value to quote; omitted when not given.
    """
    return PydanticCustomError(
        "gonio", "{gonio_message}", {"gonio_message": message, "at": at, "got": got}
    )


def _is_model(node: Any) -> bool:
    return isinstance(node, type) and issubclass(node, BaseModel)


def _strip_annotated(node: Any) -> Any:
    while typing.get_origin(node) is Annotated:
        node = typing.get_args(node)[0]
    return node


def _union_members(node: Any) -> list[Any]:
    node = _strip_annotated(node)
    if typing.get_origin(node) in (typing.Union, types.UnionType):
        return [_strip_annotated(arg) for arg in typing.get_args(node)]
    return [node]


def _optional_model(node: Any) -> Any:
    """The model of an optional table (``Model | None``); anything else unchanged."""
    members = _union_members(node)
    models = [m for m in members if _is_model(m)]
    if len(members) == 2 and len(models) == 1 and type(None) in members:
        return models[0]
    return node


def _tag_of(model: Any, discriminator: str) -> Any:
    field = model.model_fields.get(discriminator)
    args = typing.get_args(field.annotation) if field is not None else ()
    return args[0] if args else None


def _discriminator(field: FieldInfo) -> str | None:
    if isinstance(field.discriminator, str):
        return field.discriminator
    return None


@dataclass(frozen=True)
class _Where:
    path: str  # "joints[2].gear_ratio"
    owner: type[BaseModel] | None  # the model whose key is the last name in the path
    field: FieldInfo | None  # the nearest enclosing field
    union: tuple[str, list[Any]] | None  # (discriminator, tags) when the path ends at a union


def _locate(schema: type[BaseModel], loc: tuple[str | int, ...]) -> _Where:
    """Walk ``loc`` through the schema, dropping discriminated-union tags."""
    text = ""
    node: Any = schema
    owner: type[BaseModel] | None = None
    field: FieldInfo | None = None
    union: tuple[str, list[Any]] | None = None
    i = 0
    while i < len(loc):
        item = loc[i]
        union = None
        if isinstance(item, int):
            text += f"[{item}]"
            args = typing.get_args(_strip_annotated(node))
            node = _strip_annotated(args[0]) if args else None
        else:
            text += f".{item}" if text else str(item)
            node = _optional_model(node)
            if _is_model(node):
                owner = node
                field = node.model_fields.get(item)
                node = field.annotation if field is not None else None
                key = _discriminator(field) if field is not None else None
                if key is not None:
                    members = _union_members(node)
                    tags = [_tag_of(m, key) for m in members]
                    if i + 1 < len(loc) and loc[i + 1] in tags:
                        node = members[tags.index(loc[i + 1])]
                        i += 1
                    else:
                        union = (key, tags)
            else:
                node = None
        i += 1
    return _Where(text, owner, field, union)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _describe(schema: type[BaseModel], error: Mapping[str, Any]) -> str:
    """One error as ``"<key path>: <problem> (got <value>)"``."""
    kind = error["type"]
    loc = tuple(error["loc"])
    ctx = error.get("ctx") or {}
    got: Any = error.get("input", ...)
    if kind == "gonio":
        loc = loc + tuple(ctx.get("at", ()))
        got = ctx.get("got", ...)
    where = _locate(schema, loc)
    path = where.path
    accepted = where.field.description if where.field is not None else None

    if kind == "extra_forbidden":
        # "kind" first: it names the table; inherited options follow the kind's own keys.
        names = sorted(where.owner.model_fields, key=lambda n: n != "kind") if where.owner else []
        keys = ", ".join(names) or "none"
        problem = f"unknown key {str(loc[-1])!r}; accepted: {keys}"
        got = ...
    elif kind == "missing":
        problem = "missing required key" + (f"; expected {accepted}" if accepted else "")
        got = ...
    elif kind in ("union_tag_invalid", "union_tag_not_found"):
        key, tags = where.union or (str(ctx.get("discriminator", "kind")).strip("'"), [])
        path = f"{path}.{key}" if path else key
        choices = ", ".join(repr(t) for t in tags) or str(ctx.get("expected_tags", ""))
        if kind == "union_tag_invalid":
            problem = f"unknown {key} {ctx.get('tag')!r}; accepted: {choices}"
            got = ...
        else:
            problem = f"missing required key; accepted {key}s: {choices}"
            got = ...
    elif kind == "gonio":
        problem = str(ctx["gonio_message"])
    elif kind in ("model_type", "model_attributes_type", "dict_type") and where.field is None:
        keys = ", ".join(schema.model_fields)
        problem = f"expected a table with keys {keys}"
    elif accepted:
        problem = f"expected {accepted}"
    else:
        message = str(error["msg"]).removeprefix("Value error, ")
        problem = message[:1].lower() + message[1:]
    line = f"{path}: {problem}" if path else problem
    return line if got is ... else f"{line} (got {_show(got)})"


def validate(path: str | os.PathLike[str], data: Mapping[str, Any], schema: type[M]) -> M:
    """Check parsed config data against a schema.

    Parameters
    ----------
    path:
        The file the data came from (quoted in the error).
    data:
        The parsed document, e.g. from :func:`load_toml`.
    schema:
        A pydantic model class (normally a :class:`ConfigModel`).

    Returns
    -------
    The validated model instance.

    Raises
    ------
    ConfigError
        One line, ``"<file>: <key path>: <what is wrong and what is accepted>
        (got <value>)"``, for the first error, ending ``(and N more)`` when
        there are several.
    """
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        line = f"{path}: {_describe(schema, errors[0])}"
        if len(errors) > 1:
            line += f" (and {len(errors) - 1} more)"
        raise ConfigError(line) from None


# --------------------------------------------------------------------------- rig schema

IDENTIFIER = r"^[A-Za-z_][A-Za-z0-9_]*$"
#: Baud rates a Dynamixel X-series servo accepts, in bit/s.
BAUDRATES = (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)
_ANGLE_RANGE_DEG = 360.0
_LIMITS_TEXT = (
    "[lower, upper] in degrees with lower < upper, both within [-360, 360], e.g. [-180.0, 180.0]"
)

ShutterKind = Literal["mechanical", "electronic"]
_Angle = Annotated[float, Field(ge=-_ANGLE_RANGE_DEG, le=_ANGLE_RANGE_DEG)]


class RigInfoFile(ConfigModel):
    """The ``[rig]`` table."""

    name: str = Field(min_length=1, description="a non-empty string naming the rig")
    description: str = Field("", description="a string")


class JointFile(ConfigModel):
    """One ``[[joints]]`` table (degrees)."""

    name: str = Field(
        pattern=IDENTIFIER,
        description="an identifier (letters, digits, '_', not starting with a digit), "
        "unique across joints",
    )
    servo_id: int = Field(ge=0, le=252, description="an integer 0..252, unique across joints")
    axis: Literal["x", "y", "z"] = Field(
        description="'x', 'y' or 'z', the rotation axis in the joint's parent frame"
    )
    limits_deg: list[_Angle] = Field(min_length=2, max_length=2, description=_LIMITS_TEXT)
    gear_ratio: float = Field(1.0, gt=0.0, description="a number > 0, servo turns per joint turn")
    direction: Literal[1, -1] = Field(1, description="1 or -1")
    zero_offset_deg: _Angle = Field(
        0.0, description="the servo angle at joint zero, degrees within [-360, 360]"
    )
    max_velocity_deg_s: float = Field(gt=0.0, description="a number > 0, in degrees per second")
    max_acceleration_deg_s2: float = Field(
        gt=0.0, description="a number > 0, in degrees per second squared"
    )

    @field_validator("limits_deg")
    @classmethod
    def _lower_below_upper(cls, limits: list[float]) -> list[float]:
        lower, upper = limits
        if not lower < upper:
            raise config_error(
                f"lower limit {lower:g} is not below upper limit {upper:g}; expected "
                + _LIMITS_TEXT,
                got=limits,
            )
        return limits


class _BusOptions(ConfigModel):
    """What the driver needs on every bus, simulated or real."""

    retries: int = Field(
        3, ge=0, le=20, description="an integer 0..20, retries of a timed-out or corrupt reply"
    )
    sync_read: Literal["sync", "fast"] = Field(
        "sync", description="'sync' (SYNC_READ) or 'fast' (FAST_SYNC_READ, firmware 45+)"
    )
    on_hardware_error: Literal["stop", "reboot"] = Field(
        "stop",
        description="'stop' (torque off, raise) or 'reboot' (REBOOT, restore the "
        "configuration, re-enable torque, once per move)",
    )
    settle_tolerance_deg: float = Field(
        0.2, gt=0.0, le=10.0, description="a number in (0, 10], degrees at the joint"
    )
    timeout_s: float = Field(
        0.05,
        gt=0.0,
        le=2.0,
        description="a number in (0, 2], seconds a reply may take beyond its transmission time",
    )
    return_delay_us: int = Field(
        0, ge=0, le=508, multiple_of=2, description="an even integer 0..508, microseconds"
    )


class FaultFile(ConfigModel):
    """One injected fault of a simulated device (see ``sim/faults.py``)."""

    kind: Literal[
        "drop",
        "corrupt",
        "garbage",
        "delay",
        "lost_instruction",
        "hardware",
        "silent",
        "no_file",
        "corrupt_file",
        "reset",
    ] = Field(
        description="a fault kind: servos: drop, corrupt, garbage, delay, lost_instruction, "
        "hardware, silent; camera: no_file, corrupt_file; light: drop, corrupt, garbage, "
        "delay, reset",
    )
    servo: int | None = Field(None, ge=0, le=252, description="a servo ID (default: every one)")
    probability: float = Field(1.0, ge=0.0, le=1.0, description="a number in [0, 1]")
    after: int = Field(0, ge=0, description="an integer >= 0: events to let pass first")
    count: int | None = Field(1, ge=0, description="an integer >= 0: most times it fires")
    bit: int = Field(0x20, ge=1, le=255, description="a Hardware Error Status bit (hardware)")
    delay_s: float = Field(0.2, ge=0.0, le=10.0, description="seconds (delay)")


class SimServosConfig(_BusOptions):
    """``[servos] kind = "sim"``: the real driver against the servo emulator on a pty."""

    kind: Literal["sim"] = Field(description="'sim' or 'dynamixel'")
    time_scale: float = Field(
        1.0, gt=0.0, description="a number > 0, simulated seconds per wall-clock second"
    )
    model: Literal["XM430-W350", "XL430-W250"] = Field(
        "XM430-W350", description="'XM430-W350' or 'XL430-W250'"
    )
    baudrate: Literal[BAUDRATES] = Field(  # type: ignore[valid-type]
        1000000, description="one of " + ", ".join(str(b) for b in BAUDRATES) + " (bit/s)"
    )
    backlash_pulses: float = Field(
        0.0, ge=0.0, le=64.0, description="a number 0..64, transmission backlash in pulses"
    )
    settle_noise_pulses: float = Field(
        0.0, ge=0.0, le=64.0, description="a number 0..64, position noise while settling"
    )
    settle_s: float = Field(
        0.0, ge=0.0, le=5.0, description="a number 0..5, seconds the position loop takes to settle"
    )
    seed: int = Field(0, ge=0, description="an integer >= 0, seeds the emulator's noise")
    faults: list[FaultFile] = Field(
        default_factory=list, description="a list of faults to inject (tables with kind ...)"
    )


class DynamixelServosConfig(_BusOptions):
    """``[servos] kind = "dynamixel"``: a Dynamixel Protocol 2.0 bus."""

    kind: Literal["dynamixel"] = Field(description="'sim' or 'dynamixel'")
    port: str = Field(
        min_length=1,
        description="a serial port such as '/dev/ttyUSB0' (required when kind = 'dynamixel')",
    )
    baudrate: Literal[BAUDRATES] = Field(  # type: ignore[valid-type]
        57600, description="one of " + ", ".join(str(b) for b in BAUDRATES) + " (bit/s)"
    )
    model: Literal["XM430-W350", "XL430-W250"] = Field(
        "XM430-W350", description="'XM430-W350' or 'XL430-W250', the model every servo must be"
    )


_SERIAL_TEXT = "a non-empty string, the camera body's serial number (keys the shutter ledger)"
_SHUTTER_TEXT = "'mechanical' or 'electronic'"
_LIFE_TEXT = "an integer > 0, the rated shutter actuations"


class _CameraBase(ConfigModel):
    """What every camera table has: the body's identity and its shutter."""

    serial: str = Field(min_length=1, description=_SERIAL_TEXT)
    shutter: ShutterKind = Field("mechanical", description=_SHUTTER_TEXT)
    rated_life: int = Field(100_000, gt=0, description=_LIFE_TEXT)
    retries: int = Field(
        1,
        ge=0,
        le=5,
        description="an integer 0..5: captures of a frame repeated after a failed one "
        "(each costs an actuation)",
    )


class SimCameraConfig(_CameraBase):
    """``[camera] kind = "sim"``: the rendering camera."""

    kind: Literal["sim"] = Field(description="'sim' or 'gphoto2'")
    faults: list[FaultFile] = Field(
        default_factory=list, description="a list of faults to inject (tables with kind ...)"
    )


class Gphoto2CameraConfig(_CameraBase):
    """``[camera] kind = "gphoto2"``: a body driven through libgphoto2."""

    kind: Literal["gphoto2"] = Field(description="'sim' or 'gphoto2'")
    model: str | None = Field(
        None,
        min_length=1,
        description="a string, the camera model gphoto2 reports (as 'gphoto2 --auto-detect' "
        "lists it; picks the body when several are attached)",
    )
    aperture: float | None = Field(
        None,
        gt=0.0,
        le=128.0,
        description="a number in (0, 128], the f-number to set (the nearest the lens offers); "
        "default: leave the lens as it is",
    )
    delete_from_card: bool = Field(
        True,
        description="true or false: delete each frame from the camera's card once it is "
        "downloaded (false keeps a copy on the card, which fills up)",
    )
    allow_unreported_serial: bool = Field(
        False,
        description="true or false: accept a body that reports no serial number (the shutter "
        "ledger then trusts the rig file's serial); a serial that differs is always refused",
    )


class _LightOptions(ConfigModel):
    """What the light driver needs, simulated controller or real."""

    retries: int = Field(
        3, ge=0, le=20, description="an integer 0..20, retries of a timed-out or garbled reply"
    )
    timeout_s: float = Field(
        0.2, gt=0.0, le=5.0, description="a number in (0, 5], seconds a reply may take"
    )


class SimLightConfig(_LightOptions):
    """``[light] kind = "sim"``: the real driver against the light-controller emulator on a pty."""

    kind: Literal["sim"] = Field(description="'sim' or 'serial'")
    time_scale: float = Field(
        1.0, gt=0.0, description="a number > 0, simulated seconds per wall-clock second"
    )
    seed: int = Field(0, ge=0, description="an integer >= 0, seeds the emulator's faults")
    faults: list[FaultFile] = Field(
        default_factory=list, description="a list of faults to inject (tables with kind ...)"
    )


class SerialLightConfig(_LightOptions):
    """``[light] kind = "serial"``: a light controller on a serial port."""

    kind: Literal["serial"] = Field(description="'sim' or 'serial'")
    port: str = Field(
        min_length=1,
        description="a serial port such as '/dev/ttyACM0' (required when kind = 'serial')",
    )
    baudrate: int = Field(115200, gt=0, description="an integer > 0, in bit/s")
    connect_s: float = Field(
        3.0,
        gt=0.0,
        le=30.0,
        description="a number in (0, 30], seconds to wait for the controller to boot after "
        "the port opens (opening resets an Arduino)",
    )


ServosConfig = SimServosConfig | DynamixelServosConfig
CameraConfig = SimCameraConfig | Gphoto2CameraConfig
LightConfig = SimLightConfig | SerialLightConfig

_DISTANCE_TEXT = "a number in (0, 5], metres from the sample centre to the centre of the head"
_SIZE_TEXT = (
    "a number in (0, 60], degrees: the head's apparent diameter seen from the sample centre"
)
_SEPARATION_TEXT = (
    "a number in [0, 90), degrees: the smallest angle between the light and camera directions, "
    "seen from the sample centre, at which the arms clear each other"
)


class ArmFile(ConfigModel):
    """An ``[arms.light]`` or ``[arms.camera]`` table."""

    distance_m: float = Field(gt=0.0, le=5.0, description=_DISTANCE_TEXT)
    angular_size_deg: float = Field(gt=0.0, le=60.0, description=_SIZE_TEXT)


class ArmsFile(ConfigModel):
    """The ``[arms]`` table: the two arms and the clearance between them."""

    light: ArmFile = Field(description="an [arms.light] table with distance_m, angular_size_deg")
    camera: ArmFile = Field(description="an [arms.camera] table with distance_m, angular_size_deg")
    min_separation_deg: float = Field(ge=0.0, lt=90.0, description=_SEPARATION_TEXT)


class RigFile(ConfigModel):
    """A whole rig file, as written (degrees)."""

    rig: RigInfoFile = Field(description="a [rig] table with name and optional description")
    joints: list[JointFile] = Field(min_length=1, description="one or more [[joints]] tables")
    servos: ServosConfig = Field(
        discriminator="kind", description="a [servos] table with kind = 'sim' or 'dynamixel'"
    )
    camera: CameraConfig = Field(
        discriminator="kind", description="a [camera] table with kind = 'sim' or 'gphoto2'"
    )
    light: LightConfig = Field(
        discriminator="kind", description="a [light] table with kind = 'sim' or 'serial'"
    )
    arms: ArmsFile | None = Field(
        None,
        description="an [arms] table with min_separation_deg and [arms.light], [arms.camera] "
        "tables",
    )

    @field_validator("joints")
    @classmethod
    def _unique_names_and_servos(cls, joints: list[JointFile]) -> list[JointFile]:
        names: dict[str, int] = {}
        servos: dict[int, int] = {}
        for k, joint in enumerate(joints):
            if joint.name in names:
                raise config_error(
                    f"joint name {joint.name!r} is already used by joints[{names[joint.name]}]; "
                    "each joint needs its own name",
                    at=(k, "name"),
                    got=joint.name,
                )
            if joint.servo_id in servos:
                first = joints[servos[joint.servo_id]]
                raise config_error(
                    f"servo ID {joint.servo_id} is already used by joint {first.name!r}; "
                    "each joint needs its own servo ID, an integer 0..252",
                    at=(k, "servo_id"),
                    got=joint.servo_id,
                )
            names[joint.name] = k
            servos[joint.servo_id] = k
        return joints


# --------------------------------------------------------------------------- SI values


@dataclass(frozen=True)
class JointSpec:
    """One joint of the rig, in SI units.

    Attributes
    ----------
    name:
        Identifier, unique within the rig.
    servo_id:
        Dynamixel ID of the servo driving the joint (0..252).
    axis:
        ``"x"``, ``"y"`` or ``"z"``: rotation axis in the joint's parent frame.
    limits:
        (lower, upper) joint angle in radians, lower < upper.
    gear_ratio:
        Servo turns per joint turn (> 0).
    direction:
        +1 or -1: sign of the servo rotation for a positive joint rotation.
    zero_offset:
        Servo angle at joint zero, in radians.
    max_velocity:
        Largest joint speed, in rad/s.
    max_acceleration:
        Largest joint acceleration, in rad/s^2.
    """

    name: str
    servo_id: int
    axis: Literal["x", "y", "z"]
    limits: tuple[float, float]
    gear_ratio: float
    direction: int
    zero_offset: float
    max_velocity: float
    max_acceleration: float


@dataclass(frozen=True)
class ArmSpec:
    """One arm of the rig, in SI units.

    Attributes
    ----------
    distance:
        From the sample centre to the centre of the head (light head or camera
        body), in metres.
    angular_size:
        The head's apparent diameter seen from the sample centre, in radians.
    """

    distance: float
    angular_size: float

    @property
    def half_angle(self) -> float:
        """Half the apparent diameter, in radians."""
        return 0.5 * self.angular_size


@dataclass(frozen=True)
class ArmsConfig:
    """The light and camera arms and the clearance between them (SI units).

    Attributes
    ----------
    light, camera:
        The two arms.
    min_separation:
        Smallest angle between the light and camera directions (seen from the
        sample centre) at which the arms clear each other, in radians.
    """

    light: ArmSpec
    camera: ArmSpec
    min_separation: float


@dataclass(frozen=True)
class RigConfig:
    """A validated rig file, in SI units.

    Attributes
    ----------
    name, description:
        From the ``[rig]`` table.
    joints:
        The joints in file order.
    servos, camera, light:
        The device tables (frozen models with ``.kind``; SI units).
    source:
        The file this was loaded from.
    arms:
        The ``[arms]`` table in SI units, or None when the file has none.
    """

    name: str
    description: str
    joints: tuple[JointSpec, ...]
    servos: ServosConfig
    camera: CameraConfig
    light: LightConfig
    source: Path
    arms: ArmsConfig | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joint names in file order."""
        return tuple(joint.name for joint in self.joints)

    def joint(self, name: str) -> JointSpec:
        """The joint called ``name``.

        Raises
        ------
        ConfigError
            No such joint; the message lists the rig's joint names.
        """
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise ConfigError(
            f"{self.source}: no joint named {name!r}; accepted: {', '.join(self.joint_names)}"
        )


def rig_from_file(rig_file: RigFile, source: str | os.PathLike[str]) -> RigConfig:
    """Convert a validated :class:`RigFile` (degrees) to a :class:`RigConfig` (SI)."""
    joints = tuple(
        JointSpec(
            name=j.name,
            servo_id=j.servo_id,
            axis=j.axis,
            limits=(math.radians(j.limits_deg[0]), math.radians(j.limits_deg[1])),
            gear_ratio=j.gear_ratio,
            direction=j.direction,
            zero_offset=math.radians(j.zero_offset_deg),
            max_velocity=math.radians(j.max_velocity_deg_s),
            max_acceleration=math.radians(j.max_acceleration_deg_s2),
        )
        for j in rig_file.joints
    )
    arms = None
    if rig_file.arms is not None:
        arms = ArmsConfig(
            light=ArmSpec(
                rig_file.arms.light.distance_m, math.radians(rig_file.arms.light.angular_size_deg)
            ),
            camera=ArmSpec(
                rig_file.arms.camera.distance_m,
                math.radians(rig_file.arms.camera.angular_size_deg),
            ),
            min_separation=math.radians(rig_file.arms.min_separation_deg),
        )
    return RigConfig(
        name=rig_file.rig.name,
        description=rig_file.rig.description,
        joints=joints,
        servos=rig_file.servos,
        camera=rig_file.camera,
        light=rig_file.light,
        source=Path(source),
        arms=arms,
    )


def load_rig(path: str | os.PathLike[str]) -> RigConfig:
    """Load and validate a rig file.

    Parameters
    ----------
    path:
        A rig TOML file (angles in degrees).

    Returns
    -------
    RigConfig
        The rig in SI units (radians, rad/s, rad/s^2, seconds).

    Raises
    ------
    ConfigError
        The file cannot be read, is not TOML, or breaks the schema (one line
        naming the file, the key and what is accepted).
    """
    return rig_from_file(validate(path, load_toml(path), RigFile), path)
