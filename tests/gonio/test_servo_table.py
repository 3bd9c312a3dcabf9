"""The shared control table and the servo motion model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gonio.errors import ConfigError
from gonio.servo_table import (
    MODELS,
    MoveProfile,
    decode_hardware_error,
    decode_status_error,
    joint_to_pulses,
    move_time,
    profile_for_joint,
    profile_position,
    pulses_to_joint,
    register_to_acceleration,
    register_to_velocity,
)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_registers_do_not_overlap_and_defaults_are_in_range(model: str) -> None:
    table = MODELS[model]
    ends = 0
    for entry in table.entries:
        assert entry.address >= ends, entry.name
        assert entry.size in (1, 2, 4)
        assert entry.minimum <= entry.default <= entry.maximum, entry.name
        ends = entry.end
    assert table["model_number"].default == table.model_number


def test_the_xm430_answers_1020_and_has_the_manuals_addresses() -> None:
    table = MODELS["XM430-W350"]
    assert table.model_number == 1020
    addresses = {
        "operating_mode": 11,
        "torque_enable": 64,
        "hardware_error_status": 70,
        "profile_acceleration": 108,
        "profile_velocity": 112,
        "goal_position": 116,
        "moving": 122,
        "present_position": 132,
    }
    assert {n: table[n].address for n in addresses} == addresses
    assert "present_current" not in MODELS["XL430-W250"]


@given(st.integers(-(2**31), 2**31 - 1))
def test_signed_registers_round_trip(value: int) -> None:
    entry = MODELS["XM430-W350"]["present_position"]
    assert entry.decode(entry.encode(value)) == value


def manual_time_ms(d: float, v: int, a: int) -> float:
    """The e-Manual's velocity-based profile time, in ms."""
    t1 = 64.0 * v / a
    t2 = 64.0 * d / v
    return t1 + t2 if t2 >= t1 else 2.0 * math.sqrt(4096.0 * d / a)


@given(st.floats(0.0, 1e6), st.integers(1, 1023), st.integers(1, 32767))
def test_move_time_is_the_manuals_formula(d: float, v: int, a: int) -> None:
    profile = MoveProfile(v, a, velocity_limit=1023)
    assert float(move_time(d, profile)) * 1000.0 == pytest.approx(
        manual_time_ms(d, v, a), rel=1e-12
    )


def test_zero_profile_velocity_means_the_velocity_limit() -> None:
    assert float(move_time(4096, MoveProfile(0, 50, velocity_limit=200))) == float(
        move_time(4096, MoveProfile(200, 50, velocity_limit=200))
    )
    # and a profile velocity above the limit is clipped to it
    assert float(move_time(4096, MoveProfile(900, 50, velocity_limit=200))) == float(
        move_time(4096, MoveProfile(200, 50, velocity_limit=200))
    )


def test_zero_profile_acceleration_is_a_rectangle() -> None:
    assert float(move_time(640, MoveProfile(100, 0))) == pytest.approx(640 / (100 / 64) / 1000)


def test_move_time_is_vectorised_and_ignores_sign() -> None:
    profile = MoveProfile(43, 5)
    d = np.array([-1000.0, 0.0, 1000.0, 2.5])
    got = move_time(d, profile)
    assert got.shape == (4,)
    assert got[0] == got[2]
    assert got[1] == 0.0


@given(st.floats(1.0, 1e5), st.integers(1, 500), st.integers(1, 5000), st.floats(0.0, 1.0))
def test_profile_position_is_monotone_bounded_and_ends_on_the_goal(
    d: float, v: int, a: int, frac: float
) -> None:
    profile = MoveProfile(v, a, velocity_limit=500)
    total = float(move_time(d, profile))
    with np.errstate(all="raise"):
        s1, vel1 = profile_position(frac * total, d, profile)
        s2, _ = profile_position(min(frac * total + 1e-3, total), d, profile)
        end, vel_end = profile_position(total, d, profile)
    assert 0.0 <= s1 <= s2 <= d
    assert 0.0 <= vel1 <= v / 64.0 * 1000.0 * (1 + 1e-12)
    assert (end, vel_end) == (d, 0.0)
    back, _ = profile_position(frac * total, -d, profile)
    assert back == -s1


def test_time_based_profile_takes_its_stated_time() -> None:
    profile = MoveProfile(1500, 300, time_based=True)
    assert float(move_time(1234, profile)) == 1.5
    assert profile_position(0.75, 1200, profile)[0] == pytest.approx(600.0)


def test_profile_for_joint_rounds_down_so_limits_hold() -> None:
    profile = profile_for_joint(math.radians(60), math.radians(120), 1.0)
    assert register_to_velocity(profile.velocity) <= math.radians(60)
    assert register_to_velocity(profile.velocity + 1) > math.radians(60)
    assert register_to_acceleration(profile.acceleration) <= math.radians(120)
    assert register_to_acceleration(profile.acceleration + 1) > math.radians(120)
    # gearing multiplies what the servo must do
    geared = profile_for_joint(math.radians(60), math.radians(120), 3.0)
    assert geared.velocity == math.floor(3.0 * math.radians(60) / register_to_velocity(1) + 1e-9)


def test_a_limit_below_one_register_count_is_a_config_error() -> None:
    # 0 would tell the servo "no limit at all"
    with pytest.raises(ConfigError, match="light_pitch: max_acceleration_deg_s2 10 is below"):
        profile_for_joint(math.radians(30), math.radians(10), 1.0, joint="light_pitch")
    with pytest.raises(ConfigError, match="exceeds the servo's velocity limit"):
        profile_for_joint(math.radians(400), math.radians(100), 1.0)


@given(st.floats(-math.pi, math.pi), st.sampled_from([1, -1]), st.floats(0.1, 100.0))
def test_pulses_and_joint_angles_invert(angle: float, direction: int, gear: float) -> None:
    kw = {"gear_ratio": gear, "direction": direction, "zero_offset": 0.3}
    back = pulses_to_joint(joint_to_pulses(angle, **kw), **kw)
    assert float(back) == pytest.approx(angle, abs=1e-12)


def test_joint_zero_is_the_middle_of_the_turn() -> None:
    assert float(joint_to_pulses(0.0, gear_ratio=1, direction=1, zero_offset=0.0)) == 2048.0


def test_error_bits_are_decoded_in_words() -> None:
    assert decode_hardware_error(0x24) == ["overheating", "overload"]
    assert decode_hardware_error(0x02) == ["unknown bits 0x02"]
    assert decode_status_error(0x86) == "alert (hardware error), data limit error"
    assert decode_status_error(0) == "no error"
