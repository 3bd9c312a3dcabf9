"""Config loading and the rig schema: the shipped rig loads in SI, bad rigs say why."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pydantic import Field

from gonio.config import (
    ConfigModel,
    DynamixelServosConfig,
    Gphoto2CameraConfig,
    JointSpec,
    SerialLightConfig,
    SimCameraConfig,
    SimLightConfig,
    SimServosConfig,
    load_rig,
    load_toml,
    validate,
)
from gonio.errors import ConfigError

SIM_RIG = Path(__file__).resolve().parents[2] / "configs" / "rigs" / "sim.toml"

JOINT_KEYS = (
    "name, servo_id, axis, limits_deg, gear_ratio, direction, zero_offset_deg, "
    "max_velocity_deg_s, max_acceleration_deg_s2"
)

MINIMAL_RIG = """\
[rig]
name = "bench"

[[joints]]
name = "sample_yaw"
servo_id = 1
axis = "z"
limits_deg = [-180.0, 180.0]
gear_ratio = 1.0
max_velocity_deg_s = 60.0
max_acceleration_deg_s2 = 120.0

[[joints]]
name = "light_pitch"
servo_id = 2
axis = "y"
limits_deg = [0.0, 85.0]
max_velocity_deg_s = 30.0
max_acceleration_deg_s2 = 60.0

[servos]
kind = "sim"

[camera]
kind = "sim"
serial = "SIM-1"

[light]
kind = "sim"
"""


def rig_file(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def edited(old: str, new: str, count: int = 1) -> str:
    assert old in MINIMAL_RIG, f"test setup: {old!r} is not in the rig"
    return MINIMAL_RIG.replace(old, new, count)


def config_error_of(path: Path) -> str:
    with pytest.raises(ConfigError) as caught:
        load_rig(path)
    message = str(caught.value)
    assert "\n" not in message, "a ConfigError is one line"
    assert message.startswith(f"{path}: "), "a ConfigError names the file first"
    return message


# --------------------------------------------------------------------------- the shipped rig


def test_shipped_sim_rig_loads_in_si_units() -> None:
    rig = load_rig(SIM_RIG)
    assert rig.name == "sim"
    assert rig.source == SIM_RIG
    assert rig.joint_names == ("sample_yaw", "light_pitch", "camera_yaw", "camera_pitch")
    assert [(j.axis, j.servo_id) for j in rig.joints] == [("z", 1), ("y", 2), ("z", 3), ("y", 4)]
    light = rig.joint("light_pitch")
    assert isinstance(light, JointSpec)
    assert light.limits == (-math.radians(85.0), math.radians(85.0))
    assert light.limits[1] == pytest.approx(1.4835298641951802, abs=1e-15)
    # +-179, not +-180: the servos' single-turn range is pulses 0..4095.
    assert rig.joint("sample_yaw").limits == (-math.radians(179.0), math.radians(179.0))
    assert rig.joint("camera_yaw").limits == pytest.approx(
        (-math.radians(175.0), math.radians(175.0))
    )
    for joint in rig.joints:
        assert joint.gear_ratio == 1.0
        assert joint.direction == 1
        assert joint.zero_offset == 0.0
        assert 0.0 < joint.max_velocity < math.radians(360.0)
        assert joint.max_acceleration > 0.0
    assert rig.joint("sample_yaw").max_velocity == pytest.approx(math.radians(60.0))
    assert rig.joint("sample_yaw").max_acceleration == pytest.approx(math.radians(120.0))
    assert isinstance(rig.servos, SimServosConfig)
    assert rig.servos.kind == "sim"
    assert isinstance(rig.camera, SimCameraConfig)
    assert rig.camera.kind == "sim"
    assert rig.camera.shutter == "mechanical"
    assert rig.camera.rated_life == 100_000
    assert isinstance(rig.light, SimLightConfig)


def test_shipped_sim_rig_explains_every_joint_key_in_its_header() -> None:
    header = "".join(line for line in SIM_RIG.read_text().splitlines() if line.startswith("#"))
    for key in JOINT_KEYS.split(", "):
        assert key in header


def test_rig_values_are_frozen() -> None:
    rig = load_rig(SIM_RIG)
    with pytest.raises(AttributeError):
        rig.name = "other"  # type: ignore[misc]
    with pytest.raises(AttributeError):
        rig.joints[0].gear_ratio = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="frozen"):
        rig.camera.serial = "other"  # type: ignore[misc]


def test_defaults_fill_in_gear_ratio_direction_and_devices(tmp_path: Path) -> None:
    rig = load_rig(rig_file(tmp_path, MINIMAL_RIG))
    pitch = rig.joint("light_pitch")
    assert (pitch.gear_ratio, pitch.direction, pitch.zero_offset) == (1.0, 1, 0.0)
    assert rig.description == ""
    assert rig.servos == SimServosConfig(kind="sim", time_scale=1.0)
    assert rig.camera == SimCameraConfig(
        kind="sim", serial="SIM-1", shutter="mechanical", rated_life=100_000
    )


def test_degree_keys_become_radians(tmp_path: Path) -> None:
    text = edited("gear_ratio = 1.0\n", "gear_ratio = 2.5\ndirection = -1\nzero_offset_deg = -90\n")
    joint = load_rig(rig_file(tmp_path, text)).joint("sample_yaw")
    assert joint.gear_ratio == 2.5
    assert joint.direction == -1
    assert joint.zero_offset == pytest.approx(-math.pi / 2, abs=1e-15)


def test_hardware_device_tables_load_with_their_defaults(tmp_path: Path) -> None:
    text = (
        edited('[servos]\nkind = "sim"', '[servos]\nkind = "dynamixel"\nport = "/dev/ttyUSB0"')
        .replace('kind = "sim"\nserial = "SIM-1"', 'kind = "gphoto2"\nserial = "123"\nmodel = "D1"')
        .replace('[light]\nkind = "sim"', '[light]\nkind = "serial"\nport = "/dev/ttyACM0"')
    )
    rig = load_rig(rig_file(tmp_path, text))
    assert rig.servos == DynamixelServosConfig(
        kind="dynamixel", port="/dev/ttyUSB0", baudrate=57600, timeout_s=0.05, retries=3
    )
    assert isinstance(rig.camera, Gphoto2CameraConfig)
    assert rig.camera.model == "D1"
    assert (rig.camera.aperture, rig.camera.delete_from_card) == (None, True)
    assert rig.camera.allow_unreported_serial is False
    assert rig.light == SerialLightConfig(kind="serial", port="/dev/ttyACM0", baudrate=115200)


@pytest.mark.parametrize(
    ("extra", "key", "accepted"),
    [
        ("aperture = 0", "camera.aperture", "a number in (0, 128], the f-number"),
        ('aperture = "f/8"', "camera.aperture", "a number in (0, 128], the f-number"),
        ('delete_from_card = "yes"', "camera.delete_from_card", "true or false"),
        ('model = ""', "camera.model", "a string, the camera model gphoto2 reports"),
    ],
)
def test_the_gphoto2_camera_keys_say_what_is_accepted(
    tmp_path: Path, extra: str, key: str, accepted: str
) -> None:
    text = edited('kind = "sim"\nserial = "SIM-1"', f'kind = "gphoto2"\nserial = "1"\n{extra}')
    message = config_error_of(rig_file(tmp_path, text))
    assert f": {key}: expected {accepted}" in message
    good = edited('kind = "sim"\nserial = "SIM-1"', 'kind = "gphoto2"\nserial = "1"\naperture = 8')
    assert load_rig(rig_file(tmp_path, good)).camera.aperture == 8.0  # type: ignore[union-attr]


def test_unknown_joint_name_lists_the_accepted_names() -> None:
    rig = load_rig(SIM_RIG)
    with pytest.raises(ConfigError) as caught:
        rig.joint("arm")
    assert str(caught.value) == (
        f"{SIM_RIG}: no joint named 'arm'; accepted: "
        "sample_yaw, light_pitch, camera_yaw, camera_pitch"
    )


# --------------------------------------------------------------------------- bad rigs


def test_reversed_limits_name_the_file_and_key(tmp_path: Path) -> None:
    message = config_error_of(
        rig_file(tmp_path, edited("limits_deg = [0.0, 85.0]", "limits_deg = [85.0, 0.0]"))
    )
    assert "joints[1].limits_deg: " in message
    assert "lower < upper" in message
    assert "(got [85.0, 0.0])" in message


def test_limits_beyond_one_turn_name_the_element(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited("[-180.0, 180.0]", "[-180.0, 400.0]")))
    assert "joints[0].limits_deg[1]: " in message
    assert "within [-360, 360]" in message
    assert "(got 400.0)" in message


def test_zero_gear_ratio_names_the_file_and_key(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited("gear_ratio = 1.0", "gear_ratio = 0")))
    assert message == (
        f"{tmp_path / 'rig.toml'}: joints[0].gear_ratio: expected a number > 0, "
        "servo turns per joint turn (got 0)"
    )


def test_two_joints_on_one_servo_id_are_rejected(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited("servo_id = 2", "servo_id = 1")))
    assert "joints[1].servo_id: " in message
    assert "servo ID 1 is already used by joint 'sample_yaw'" in message
    assert "0..252" in message
    assert "(got 1)" in message


def test_duplicate_joint_name_is_rejected(tmp_path: Path) -> None:
    message = config_error_of(
        rig_file(tmp_path, edited('name = "light_pitch"', 'name = "sample_yaw"'))
    )
    assert "joints[1].name: joint name 'sample_yaw' is already used by joints[0]" in message
    assert "(got 'sample_yaw')" in message


def test_unknown_top_level_key_lists_the_accepted_keys(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, "wheels = 2\n" + MINIMAL_RIG))
    assert message.endswith(
        "wheels: unknown key 'wheels'; accepted: rig, joints, servos, camera, light, arms"
    )


def test_unknown_joint_key_lists_the_accepted_joint_keys(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited("gear_ratio = 1.0", "gearratio = 1.0")))
    assert message.endswith(f"joints[0].gearratio: unknown key 'gearratio'; accepted: {JOINT_KEYS}")


def test_unknown_device_key_lists_the_keys_of_that_kind(tmp_path: Path) -> None:
    text = edited('[servos]\nkind = "sim"', '[servos]\nkind = "dynamixel"\nport = "/x"\nbaud = 1')
    message = config_error_of(rig_file(tmp_path, text))
    assert message.endswith(
        "servos.baud: unknown key 'baud'; accepted: kind, retries, sync_read, on_hardware_error, "
        "settle_tolerance_deg, timeout_s, return_delay_us, port, baudrate, model"
    )


@pytest.mark.parametrize(
    ("table", "kinds"),
    [
        ("servos", "'sim', 'dynamixel'"),
        ("camera", "'sim', 'gphoto2'"),
        ("light", "'sim', 'serial'"),
    ],
)
def test_unknown_kind_lists_the_accepted_kinds(tmp_path: Path, table: str, kinds: str) -> None:
    text = edited(f'[{table}]\nkind = "sim"', f'[{table}]\nkind = "usb"')
    message = config_error_of(rig_file(tmp_path, text))
    assert message.endswith(f"{table}.kind: unknown kind 'usb'; accepted: {kinds}")


def test_missing_kind_lists_the_accepted_kinds(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited('[servos]\nkind = "sim"', "[servos]")))
    assert "servos.kind: missing required key; accepted kinds: 'sim', 'dynamixel'" in message


def test_dynamixel_without_port_names_the_key(tmp_path: Path) -> None:
    message = config_error_of(
        rig_file(tmp_path, edited('[servos]\nkind = "sim"', '[servos]\nkind = "dynamixel"'))
    )
    assert "servos.port: missing required key; expected a serial port" in message
    assert "kind = 'dynamixel'" in message


def test_unsupported_baudrate_lists_the_accepted_rates(tmp_path: Path) -> None:
    text = edited(
        '[servos]\nkind = "sim"', '[servos]\nkind = "dynamixel"\nport = "/x"\nbaudrate = 19200'
    )
    message = config_error_of(rig_file(tmp_path, text))
    assert "servos.baudrate: expected one of 9600, 57600, 115200, 1000000" in message
    assert "(got 19200)" in message


@pytest.mark.parametrize(
    ("old", "new", "key", "accepted"),
    [
        ("servo_id = 1", "servo_id = 253", "joints[0].servo_id", "an integer 0..252"),
        ("servo_id = 1", "servo_id = 1.0", "joints[0].servo_id", "an integer 0..252"),
        ('axis = "z"', 'axis = "w"', "joints[0].axis", "'x', 'y' or 'z'"),
        ("gear_ratio = 1.0", "gear_ratio = nan", "joints[0].gear_ratio", "a number > 0"),
        ("gear_ratio = 1.0", 'gear_ratio = "1"', "joints[0].gear_ratio", "a number > 0"),
        ("gear_ratio = 1.0", "direction = 0", "joints[0].direction", "1 or -1"),
        ('name = "sample_yaw"', 'name = "2nd"', "joints[0].name", "an identifier"),
        ("[-180.0, 180.0]", "[-180.0]", "joints[0].limits_deg", "[lower, upper]"),
        (
            "max_velocity_deg_s = 60.0",
            "max_velocity_deg_s = -1",
            "joints[0].max_velocity_deg_s",
            "a number > 0",
        ),
        ('name = "bench"', 'name = ""', "rig.name", "a non-empty string"),
        (
            'serial = "SIM-1"',
            'serial = "SIM-1"\nrated_life = 0',
            "camera.rated_life",
            "an integer > 0",
        ),
        (
            'serial = "SIM-1"',
            'serial = "SIM-1"\nshutter = "rolling"',
            "camera.shutter",
            "'mechanical' or 'electronic'",
        ),
    ],
)
def test_bad_values_name_the_key_what_is_accepted_and_what_was_given(
    tmp_path: Path, old: str, new: str, key: str, accepted: str
) -> None:
    message = config_error_of(rig_file(tmp_path, edited(old, new)))
    assert f": {key}: expected {accepted}" in message
    assert "(got " in message


def test_missing_required_key_names_it(tmp_path: Path) -> None:
    message = config_error_of(rig_file(tmp_path, edited("max_velocity_deg_s = 30.0\n", "")))
    assert "joints[1].max_velocity_deg_s: missing required key; expected a number > 0" in message


def test_missing_tables_and_empty_joint_list_are_reported(tmp_path: Path) -> None:
    no_camera = edited('[camera]\nkind = "sim"\nserial = "SIM-1"\n', "")
    assert "camera: missing required key; expected a [camera] table" in config_error_of(
        rig_file(tmp_path, no_camera)
    )
    rig_table = MINIMAL_RIG.split("[[joints]]")[0]
    device_tables = "[servos]" + MINIMAL_RIG.split("[servos]")[1]
    no_joints = "joints = []\n" + rig_table + device_tables
    assert "joints: expected one or more [[joints]] tables (got [])" in config_error_of(
        rig_file(tmp_path, no_joints)
    )


def test_several_errors_report_the_first_and_count_the_rest(tmp_path: Path) -> None:
    text = edited("servo_id = 1", "servo_id = -1").replace("gear_ratio = 1.0", "gear_ratio = 0")
    text = text.replace('axis = "y"', 'axis = "q"')
    message = config_error_of(rig_file(tmp_path, text))
    assert ": joints[0].servo_id: " in message
    assert message.endswith(" (and 2 more)")


def test_toml_syntax_error_gives_file_line_and_column(tmp_path: Path) -> None:
    path = rig_file(tmp_path, edited("servo_id = 2", "servo_id = = 2"))
    with pytest.raises(ConfigError) as caught:
        load_rig(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: TOML syntax error: ")
    line = MINIMAL_RIG.splitlines().index("servo_id = 2") + 1
    assert f"line {line}, column 12" in message


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match=r"absent\.toml: cannot read config file: No such file"):
        load_rig(path)
    with pytest.raises(ConfigError, match=r"absent\.toml: cannot read"):
        load_toml(path)


def test_directory_instead_of_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_toml(tmp_path)


def test_non_utf8_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[rig]\nname = "caf\xe9"\n')
    with pytest.raises(ConfigError, match=r"latin1\.toml: not UTF-8 text at line 2"):
        load_toml(path)


# --------------------------------------------------------------------------- validate()


class Lens(ConfigModel):
    focal_length_m: float = Field(gt=0, description="a number > 0, in metres")


class Optics(ConfigModel):
    lenses: list[Lens] = Field(description="a list of lens tables")


def test_validate_works_for_any_schema() -> None:
    optics = validate("optics.toml", {"lenses": [{"focal_length_m": 0.05}]}, Optics)
    assert optics.lenses[0].focal_length_m == 0.05
    with pytest.raises(ConfigError) as caught:
        validate(
            "optics.toml", {"lenses": [{"focal_length_m": 0.05}, {"focal_length_m": 0}]}, Optics
        )
    assert str(caught.value) == (
        "optics.toml: lenses[1].focal_length_m: expected a number > 0, in metres (got 0)"
    )


def test_validate_reports_a_non_table_document() -> None:
    with pytest.raises(ConfigError, match=r"^optics\.toml: expected a table with keys lenses"):
        validate("optics.toml", [], Optics)  # type: ignore[arg-type]
