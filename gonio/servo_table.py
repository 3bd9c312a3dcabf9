"""The Dynamixel X-series control table and motion model, shared by driver and emulator.

One table of entries (address, size, EEPROM or RAM, access, range, default,
unit) describes the registers of a Protocol 2.0 X-series servo.  The driver
(``drivers/dynamixel.py``) uses it for addresses, sizes and unit conversions;
the emulator (``sim/servo_emulator.py``) builds its registers, defaults and
range checks from it; the planner (``gonio/plan.py``) takes its move times from
:func:`move_time`.  ``sim/`` never imports ``drivers/``, so what both ends of the
wire must agree on lives here.

Units and conventions
---------------------
* Positions are in pulses, 4096 per servo revolution
  (:data:`PULSES_PER_REV`).  Pulse 2048 is servo angle 0, the middle of the
  single-turn range 0..4095.  A joint angle ``q`` (radians) maps to the servo
  angle ``zero_offset + direction * gear_ratio * q`` (see
  :func:`joint_to_pulses`).
* Profile Velocity (112) and Profile Acceleration (108) are integers in the
  manual's units, 0.229 rev/min and 214.577 rev/min^2; the motion model uses
  the manual's own profile arithmetic, in which they are ``V / 64`` pulse/ms
  and ``A / 4096`` pulse/ms^2.

The motion model (position control, one move from rest to rest)
---------------------------------------------------------------
The velocity-based profile of the X-series manual (Drive Mode bit 2 clear):

* cruise velocity ``v = V / 64`` pulse/ms, where ``V`` is Profile Velocity; ``V = 0``
  means no velocity profile, and the servo then runs at its Velocity Limit (44),
  as the hardware does; a Profile Velocity above the Velocity Limit is clipped
  to it;
* acceleration ``a = A / 4096`` pulse/ms^2, where ``A`` is Profile Acceleration;
  ``A = 0`` means infinite acceleration (a rectangular velocity profile);
* for a move of ``d`` pulses, the acceleration time is ``t1 = 64 V / A`` ms and
  ``t2 = 64 d / V`` ms; if ``t2 >= t1`` the profile is a trapezoid lasting
  ``t1 + t2``; otherwise the servo never reaches cruise and the profile is a
  triangle lasting ``2 sqrt(d / a)``.

The time-based profile (Drive Mode bit 2 set) is also modelled: Profile
Velocity is then the whole move time in ms and Profile Acceleration the
acceleration time (clipped to half of it).  A goal written during a move starts
a new profile from the present position at rest: gonio always waits for a
move to settle, so rest-to-rest is the case that matters, and this is stated
rather than guessed at.  Settling (the servo's position loop closing in on the
goal after the profile ends) is not part of this function; the planner adds a
settle time and the emulator a configurable settling noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gonio.errors import ConfigError

__all__ = [
    "ACCELERATION_UNIT_RPM2",
    "ADDRESS",
    "HARDWARE_ERROR_BITS",
    "MODELS",
    "PULSES_PER_REV",
    "STATUS_ERRORS",
    "VELOCITY_UNIT_RPM",
    "ControlTable",
    "Entry",
    "MoveProfile",
    "decode_hardware_error",
    "decode_status_error",
    "joint_to_pulses",
    "move_time",
    "profile_for_joint",
    "profile_position",
    "pulses_to_joint",
]

#: Encoder pulses per servo revolution.
PULSES_PER_REV = 4096
#: Pulse number of servo angle 0 (the middle of the single-turn range).
CENTRE_PULSE = 2048
#: Unit of Profile Velocity / Velocity Limit / Present Velocity, in rev/min.
VELOCITY_UNIT_RPM = 0.229
#: Unit of Profile Acceleration, in rev/min^2.
ACCELERATION_UNIT_RPM2 = 214.577
#: Largest Profile Velocity / Profile Acceleration register value.
PROFILE_MAX = 32767
_RAD_PER_PULSE = 2.0 * math.pi / PULSES_PER_REV

Area = Literal["EEPROM", "RAM"]
Access = Literal["R", "RW"]


@dataclass(frozen=True)
class Entry:
    """One register of the control table.

    Attributes
    ----------
    name:
        Register name, snake case (``goal_position``).
    address:
        First byte's address.
    size:
        Width in bytes (1, 2 or 4); values are little-endian, signed where
        ``minimum < 0``.
    area:
        ``"EEPROM"`` (writable only with torque off; survives a reboot) or ``"RAM"``.
    access:
        ``"R"`` or ``"RW"``.
    minimum, maximum:
        Accepted range for writes (inclusive).
    default:
        Factory value.
    unit:
        What one count is, for people (``"0.229 rev/min"``).
    """

    name: str
    address: int
    size: int
    area: Area
    access: Access
    minimum: int
    maximum: int
    default: int
    unit: str = ""

    @property
    def signed(self) -> bool:
        """Whether the register holds a two's-complement value."""
        return self.minimum < 0

    @property
    def end(self) -> int:
        """One past the last byte's address."""
        return self.address + self.size

    def encode(self, value: int) -> bytes:
        """The register's bytes for ``value`` (little-endian)."""
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, raw: bytes | bytearray | list[int]) -> int:
        """The value held in ``raw`` (exactly :attr:`size` bytes, little-endian)."""
        return int.from_bytes(bytes(raw), "little", signed=self.signed)


def _e(
    name: str,
    address: int,
    size: int,
    area: Area,
    access: Access,
    minimum: int,
    maximum: int,
    default: int,
    unit: str = "",
) -> Entry:
    return Entry(name, address, size, area, access, minimum, maximum, default, unit)


_I32 = (-(2**31), 2**31 - 1)
#: The X-series (Protocol 2.0) control table of the XM430-W350, as the ROBOTIS
#: e-Manual lists it (indirect addresses left out: gonio does not use them).
_XM430_W350: tuple[Entry, ...] = (
    # EEPROM
    _e("model_number", 0, 2, "EEPROM", "R", 0, 65535, 1020),
    _e("model_information", 2, 4, "EEPROM", "R", 0, 2**32 - 1, 0),
    _e("firmware_version", 6, 1, "EEPROM", "R", 0, 255, 52),
    _e("id", 7, 1, "EEPROM", "RW", 0, 252, 1),
    _e("baud_rate", 8, 1, "EEPROM", "RW", 0, 7, 1, "code (1 = 57600 bit/s)"),
    _e("return_delay_time", 9, 1, "EEPROM", "RW", 0, 254, 250, "2 us"),
    _e("drive_mode", 10, 1, "EEPROM", "RW", 0, 13, 0, "bits"),
    _e("operating_mode", 11, 1, "EEPROM", "RW", 0, 16, 3, "mode"),
    _e("secondary_id", 12, 1, "EEPROM", "RW", 0, 255, 255),
    _e("protocol_type", 13, 1, "EEPROM", "RW", 1, 2, 2),
    _e("homing_offset", 20, 4, "EEPROM", "RW", -1044479, 1044479, 0, "pulse"),
    _e("moving_threshold", 24, 4, "EEPROM", "RW", 0, 1023, 10, "0.229 rev/min"),
    _e("temperature_limit", 31, 1, "EEPROM", "RW", 0, 100, 80, "degC"),
    _e("max_voltage_limit", 32, 2, "EEPROM", "RW", 95, 160, 160, "0.1 V"),
    _e("min_voltage_limit", 34, 2, "EEPROM", "RW", 95, 160, 95, "0.1 V"),
    _e("pwm_limit", 36, 2, "EEPROM", "RW", 0, 885, 885, "0.113 %"),
    _e("current_limit", 38, 2, "EEPROM", "RW", 0, 1193, 1193, "2.69 mA"),
    _e("velocity_limit", 44, 4, "EEPROM", "RW", 0, 1023, 200, "0.229 rev/min"),
    _e("max_position_limit", 48, 4, "EEPROM", "RW", 0, 4095, 4095, "pulse"),
    _e("min_position_limit", 52, 4, "EEPROM", "RW", 0, 4095, 0, "pulse"),
    _e("startup_configuration", 60, 1, "EEPROM", "RW", 0, 3, 0, "bits"),
    _e("shutdown", 63, 1, "EEPROM", "RW", 0, 255, 52, "bits"),
    # RAM
    _e("torque_enable", 64, 1, "RAM", "RW", 0, 1, 0),
    _e("led", 65, 1, "RAM", "RW", 0, 1, 0),
    _e("status_return_level", 68, 1, "RAM", "RW", 0, 2, 2),
    _e("registered_instruction", 69, 1, "RAM", "R", 0, 1, 0),
    _e("hardware_error_status", 70, 1, "RAM", "R", 0, 255, 0, "bits"),
    _e("velocity_i_gain", 76, 2, "RAM", "RW", 0, 16383, 1920),
    _e("velocity_p_gain", 78, 2, "RAM", "RW", 0, 16383, 100),
    _e("position_d_gain", 80, 2, "RAM", "RW", 0, 16383, 0),
    _e("position_i_gain", 82, 2, "RAM", "RW", 0, 16383, 0),
    _e("position_p_gain", 84, 2, "RAM", "RW", 0, 16383, 800),
    _e("feedforward_2nd_gain", 88, 2, "RAM", "RW", 0, 16383, 0),
    _e("feedforward_1st_gain", 90, 2, "RAM", "RW", 0, 16383, 0),
    _e("bus_watchdog", 98, 1, "RAM", "RW", 0, 127, 0, "20 ms"),
    _e("goal_pwm", 100, 2, "RAM", "RW", -885, 885, 0, "0.113 %"),
    _e("goal_current", 102, 2, "RAM", "RW", -1193, 1193, 0, "2.69 mA"),
    _e("goal_velocity", 104, 4, "RAM", "RW", -1023, 1023, 0, "0.229 rev/min"),
    _e("profile_acceleration", 108, 4, "RAM", "RW", 0, PROFILE_MAX, 0, "214.577 rev/min^2"),
    _e("profile_velocity", 112, 4, "RAM", "RW", 0, PROFILE_MAX, 0, "0.229 rev/min"),
    _e("goal_position", 116, 4, "RAM", "RW", -1048575, 1048575, 0, "pulse"),
    _e("realtime_tick", 120, 2, "RAM", "R", 0, 32767, 0, "ms"),
    _e("moving", 122, 1, "RAM", "R", 0, 1, 0),
    _e("moving_status", 123, 1, "RAM", "R", 0, 255, 0, "bits"),
    _e("present_pwm", 124, 2, "RAM", "R", -885, 885, 0, "0.113 %"),
    _e("present_current", 126, 2, "RAM", "R", -1193, 1193, 0, "2.69 mA"),
    _e("present_velocity", 128, 4, "RAM", "R", *_I32, 0, "0.229 rev/min"),
    _e("present_position", 132, 4, "RAM", "R", *_I32, 0, "pulse"),
    _e("velocity_trajectory", 136, 4, "RAM", "R", *_I32, 0, "0.229 rev/min"),
    _e("position_trajectory", 140, 4, "RAM", "R", *_I32, 0, "pulse"),
    _e("present_input_voltage", 144, 2, "RAM", "R", 0, 65535, 120, "0.1 V"),
    _e("present_temperature", 146, 1, "RAM", "R", 0, 255, 25, "degC"),
    _e("backup_ready", 147, 1, "RAM", "R", 0, 1, 0),
)


@dataclass(frozen=True)
class ControlTable:
    """The registers of one servo model.

    Attributes
    ----------
    model:
        Model name (``"XM430-W350"``).
    model_number:
        What the servo answers to PING.
    entries:
        The registers in address order.
    """

    model: str
    model_number: int
    entries: tuple[Entry, ...]
    _by_name: Mapping[str, Entry] = field(init=False, repr=False, compare=False)
    _by_address: Mapping[int, Entry] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {e.name: e for e in self.entries})
        object.__setattr__(self, "_by_address", {e.address: e for e in self.entries})

    def __getitem__(self, name: str) -> Entry:
        return self._by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def at(self, address: int) -> Entry | None:
        """The register starting at ``address``, if any."""
        return self._by_address.get(address)

    def covering(self, address: int) -> Entry | None:
        """The register whose bytes include ``address``, if any."""
        for entry in self.entries:
            if entry.address <= address < entry.end:
                return entry
        return None

    @property
    def size(self) -> int:
        """Bytes of register space (one past the last register)."""
        return max(e.end for e in self.entries)


def _variant(model: str, number: int, **defaults: int) -> ControlTable:
    drop = {name for name, value in defaults.items() if value < 0}
    entries = tuple(
        Entry(**{**e.__dict__, "default": defaults.get(e.name, e.default)})
        if e.name != "model_number"
        else Entry(**{**e.__dict__, "default": number})
        for e in _XM430_W350
        if e.name not in drop
    )
    return ControlTable(model, number, entries)


#: Control tables by model name.  The XL430-W250 has no current sensing, so its
#: table has no current registers (a negative default above drops an entry).
MODELS: Mapping[str, ControlTable] = {
    "XM430-W350": ControlTable("XM430-W350", 1020, _XM430_W350),
    "XL430-W250": _variant(
        "XL430-W250",
        1060,
        velocity_limit=265,
        position_p_gain=640,
        current_limit=-1,
        goal_current=-1,
        present_current=-1,
    ),
}

#: Addresses of the registers the driver and emulator use most.
ADDRESS: Mapping[str, int] = {e.name: e.address for e in _XM430_W350}

#: Baud Rate (8) register codes, in bit/s.
BAUD_CODES: Mapping[int, int] = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}

#: Operating Mode (11) values.
OPERATING_MODES: Mapping[str, int] = {
    "current": 0,
    "velocity": 1,
    "position": 3,
    "extended_position": 4,
    "current_position": 5,
    "pwm": 16,
}

#: Drive Mode (10) bits.
DRIVE_REVERSE = 0x01
DRIVE_TIME_BASED = 0x04

#: Hardware Error Status (70) bits and what they mean.
HARDWARE_ERROR_BITS: Mapping[int, str] = {
    0x01: "input voltage error",
    0x04: "overheating",
    0x08: "motor encoder error",
    0x10: "electrical shock",
    0x20: "overload",
}

#: The status packet's error numbers (bits 0..6 of the error byte).
STATUS_ERRORS: Mapping[int, str] = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}
#: Bit 7 of the status error byte: the servo has a hardware error.
ALERT_BIT = 0x80


def decode_hardware_error(bits: int) -> list[str]:
    """The names of the Hardware Error Status bits set in ``bits``."""
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & bit]
    unknown = bits & ~sum(HARDWARE_ERROR_BITS)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02x}")
    return names


def decode_status_error(error: int) -> str:
    """A status packet's error byte in words (``"alert, data limit error"``)."""
    parts = ["alert (hardware error)"] if error & ALERT_BIT else []
    number = error & 0x7F
    if number:
        parts.append(STATUS_ERRORS.get(number, f"unknown error {number}"))
    return ", ".join(parts) or "no error"


# --------------------------------------------------------------------------- units


def joint_to_pulses(
    angle: ArrayLike, *, gear_ratio: float, direction: int, zero_offset: float
) -> NDArray[np.float64]:
    """Servo position in pulses (unrounded) for a joint angle in radians.

    Servo angle = ``zero_offset + direction * gear_ratio * angle``; servo angle 0
    is pulse :data:`CENTRE_PULSE`.
    """
    servo_angle = zero_offset + direction * gear_ratio * np.asarray(angle, dtype=np.float64)
    return CENTRE_PULSE + servo_angle / _RAD_PER_PULSE


def pulses_to_joint(
    pulses: ArrayLike, *, gear_ratio: float, direction: int, zero_offset: float
) -> NDArray[np.float64]:
    """Joint angle in radians for a servo position in pulses; inverts :func:`joint_to_pulses`."""
    servo_angle = (np.asarray(pulses, dtype=np.float64) - CENTRE_PULSE) * _RAD_PER_PULSE
    return (servo_angle - zero_offset) / (direction * gear_ratio)


def velocity_to_register(servo_rad_s: float) -> float:
    """Profile Velocity counts (unrounded) for a servo speed in rad/s (``V / 64`` pulse/ms)."""
    return servo_rad_s / _RAD_PER_PULSE / 1000.0 * 64.0


def register_to_velocity(counts: float) -> float:
    """Servo speed in rad/s for Profile Velocity counts."""
    return counts / 64.0 * 1000.0 * _RAD_PER_PULSE


def acceleration_to_register(servo_rad_s2: float) -> float:
    """Profile Acceleration counts (unrounded) for a servo acceleration in rad/s^2."""
    return servo_rad_s2 / _RAD_PER_PULSE / 1e6 * 4096.0


def register_to_acceleration(counts: float) -> float:
    """Servo acceleration in rad/s^2 for Profile Acceleration counts."""
    return counts / 4096.0 * 1e6 * _RAD_PER_PULSE


@dataclass(frozen=True)
class MoveProfile:
    """The integer profile registers of one servo, as the driver writes them.

    Attributes
    ----------
    velocity:
        Profile Velocity (112), counts of 0.229 rev/min; 0 = the velocity limit.
    acceleration:
        Profile Acceleration (108), counts of 214.577 rev/min^2; 0 = infinite.
    velocity_limit:
        Velocity Limit (44), counts of 0.229 rev/min.
    time_based:
        Drive Mode bit 2: ``velocity`` and ``acceleration`` are times in ms.
    """

    velocity: int
    acceleration: int
    velocity_limit: int = 200
    time_based: bool = False


def profile_for_joint(
    max_velocity: float,
    max_acceleration: float,
    gear_ratio: float,
    *,
    velocity_limit: int = 200,
    joint: str = "joint",
) -> MoveProfile:
    """Profile registers that keep a joint within its speed and acceleration.

    The joint's limits (rad/s, rad/s^2 at the joint) are multiplied by the gear
    ratio and rounded *down* to whole register counts, so the servo never
    exceeds them; the planner uses the same quantised values.

    Raises
    ------
    ConfigError
        A limit is below one register count (0 would mean *unlimited* to the
        servo), or the velocity is above the servo's Velocity Limit.
    """
    v = math.floor(velocity_to_register(max_velocity * gear_ratio) + 1e-9)
    a = math.floor(acceleration_to_register(max_acceleration * gear_ratio) + 1e-9)
    smallest_v = math.degrees(register_to_velocity(1) / gear_ratio)
    smallest_a = math.degrees(register_to_acceleration(1) / gear_ratio)
    if v < 1:
        raise ConfigError(
            f"{joint}: max_velocity_deg_s {math.degrees(max_velocity):g} is below the servo's "
            f"smallest profile step; expected at least {smallest_v:.4g} deg/s at this gear ratio"
        )
    if a < 1:
        raise ConfigError(
            f"{joint}: max_acceleration_deg_s2 {math.degrees(max_acceleration):g} is below the "
            f"servo's smallest profile step; expected at least {smallest_a:.4g} deg/s^2 at this "
            "gear ratio"
        )
    if v > velocity_limit:
        top = math.degrees(register_to_velocity(velocity_limit) / gear_ratio)
        raise ConfigError(
            f"{joint}: max_velocity_deg_s {math.degrees(max_velocity):g} exceeds the servo's "
            f"velocity limit; expected at most {top:.4g} deg/s at this gear ratio"
        )
    return MoveProfile(min(v, PROFILE_MAX), min(a, PROFILE_MAX), velocity_limit)


def _effective_rates(profile: MoveProfile) -> tuple[float, float]:
    """(cruise pulse/ms, acceleration pulse/ms^2, inf for none) of a velocity-based profile."""
    v_counts = profile.velocity if profile.velocity > 0 else profile.velocity_limit
    v_counts = min(v_counts, profile.velocity_limit) if profile.velocity_limit > 0 else v_counts
    if v_counts <= 0:
        raise ValueError("a servo with Velocity Limit 0 and Profile Velocity 0 cannot move")
    accel = profile.acceleration / 4096.0 if profile.acceleration > 0 else math.inf
    return v_counts / 64.0, accel


def move_time(distance: ArrayLike, profile: MoveProfile) -> NDArray[np.float64]:
    """Seconds a rest-to-rest move of ``distance`` pulses takes under ``profile``.

    Vectorised over ``distance`` (its sign is ignored).  Settling after the
    profile ends is not included.
    """
    d = np.abs(np.asarray(distance, dtype=np.float64))
    if profile.time_based:
        total = np.where(d > 0, float(profile.velocity), 0.0)
        return total / 1000.0
    v, a = _effective_rates(profile)
    if math.isinf(a):
        return d / v / 1000.0
    t1 = v / a  # ms to reach cruise
    cruise = d / v + t1  # trapezoid: t1 + t2 with t2 = d / v
    triangle = 2.0 * np.sqrt(d / a)
    return np.where(d >= v * t1, cruise, triangle) / 1000.0


def profile_shape(distance: float, profile: MoveProfile) -> int:
    """Moving Status (123) bits 4-5 for a move: 3 trapezoid, 2 triangle, 1 rectangle, 0 step."""
    if profile.time_based:
        return 3 if profile.acceleration > 0 else 1
    v, a = _effective_rates(profile)
    if math.isinf(a):
        return 1
    return 3 if abs(distance) >= v * (v / a) else 2


def profile_position(t: float, distance: float, profile: MoveProfile) -> tuple[float, float]:
    """(pulses travelled, velocity in pulse/s) ``t`` seconds into a move of ``distance`` pulses.

    Follows the same profile as :func:`move_time`; signed like ``distance``;
    holds at ``distance`` once the move is over.
    """
    sign = 1.0 if distance >= 0 else -1.0
    d = abs(distance)
    t_ms = max(t, 0.0) * 1000.0
    if d == 0.0:
        return 0.0, 0.0
    if profile.time_based:
        total = float(profile.velocity)
        if total <= 0.0:
            return float(distance), 0.0
        t_acc = min(float(profile.acceleration), total / 2.0)
        v = d / (total - t_acc)  # pulse/ms at cruise
        a = v / t_acc if t_acc > 0 else math.inf
    else:
        v, a = _effective_rates(profile)
        total = float(move_time(d, profile)) * 1000.0
        if not math.isinf(a) and d < v * v / a:  # triangle: peak below cruise
            v = math.sqrt(a * d)
    if t_ms >= total:
        return float(distance), 0.0
    if math.isinf(a):
        return float(sign * v * t_ms), float(sign * v * 1000.0)
    t_acc = v / a
    if t_ms < t_acc:
        s, vel = 0.5 * a * t_ms * t_ms, a * t_ms
    elif t_ms <= total - t_acc:
        s, vel = 0.5 * v * t_acc + v * (t_ms - t_acc), v
    else:
        left = total - t_ms
        s, vel = d - 0.5 * a * left * left, a * left
    return float(sign * min(s, d)), float(sign * vel * 1000.0)
