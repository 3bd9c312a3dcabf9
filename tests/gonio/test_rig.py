"""Rig kinematics: shipped rigs, forward and inverse kinematics, reasons, paths, bad rig files."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from support.rig_check import (
    LAB_RIG,
    ORDER,
    SIM_RIG,
    angle_deg,
    manual_move_ms,
    min_path_separation,
    move_seconds,
    path,
    pulses,
    read_rig,
    sample_directions,
    within_limits,
)

from gonio.config import ArmsConfig, ArmSpec, load_rig
from gonio.errors import ConfigError, Unreachable
from gonio.geometry import spherical_to_cartesian
from gonio.rig import JOINTS, Rig
from gonio.servo_table import profile_for_joint, profile_position
from gonio.tour import Metric

RIG = Rig.from_toml(SIM_RIG)
NUMBERS = read_rig(SIM_RIG)
SIM_TEXT = SIM_RIG.read_text(encoding="utf-8")


def rig_text(old: str, new: str) -> str:
    assert old in SIM_TEXT, f"test setup: {old!r} is not in sim.toml"
    return SIM_TEXT.replace(old, new, 1)


def rig_error(tmp_path: Path, text: str) -> str:
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        Rig.from_toml(path)
    message = str(caught.value)
    assert "\n" not in message, "a ConfigError is one line"
    assert message.startswith(f"{path}: "), "a ConfigError names the file first"
    return message


def direction(theta_deg: float, phi_deg: float) -> np.ndarray:
    return spherical_to_cartesian(math.radians(theta_deg), math.radians(phi_deg))


def as_deg(q: dict[str, float]) -> np.ndarray:
    return np.degrees([q[n] for n in ORDER])


# --------------------------------------------------------------------------- shipped rigs


def test_shipped_rigs_have_the_four_joints_and_arms_in_si_units() -> None:
    for file in (SIM_RIG, LAB_RIG):
        rig = Rig.from_toml(file)
        assert rig.joint_names == ("sample_yaw", "light_pitch", "camera_yaw", "camera_pitch")
        assert [j.axis for j in rig.joints] == ["z", "y", "z", "y"]
        assert rig.config.arms == ArmsConfig(
            light=ArmSpec(0.5, math.radians(7.0)),
            camera=ArmSpec(0.6, math.radians(12.0)),
            min_separation=math.radians(12.0),
        )


def test_lab_example_has_the_sim_geometry_on_real_devices() -> None:
    sim, lab = load_rig(SIM_RIG), load_rig(LAB_RIG)
    assert lab.joints == sim.joints
    assert lab.arms == sim.arms
    assert (lab.servos.kind, lab.camera.kind, lab.light.kind) == ("dynamixel", "gphoto2", "serial")
    assert lab.servos.port == "/dev/ttyUSB0"  # type: ignore[union-attr]
    assert lab.servos.baudrate == 1_000_000
    assert lab.light.port  # type: ignore[union-attr]


def test_every_shipped_joint_range_fits_the_servo_single_turn_range() -> None:
    for file in (SIM_RIG, LAB_RIG):
        numbers = read_rig(file)
        for name, j in numbers.joints.items():
            ends = pulses(numbers, name, np.array([j.lower, j.upper]))
            assert ends.min() >= 0.0, name
            assert ends.max() <= 4095.0, name


def test_the_sim_rig_header_documents_the_arm_keys() -> None:
    header = "".join(line for line in SIM_TEXT.splitlines() if line.startswith("#"))
    for key in ("[arms]", "min_separation_deg", "[arms.light]", "[arms.camera]", "distance_m"):
        assert key in header
    assert "angular_size_deg" in header


def test_closest_approach_to_retroreflection_is_the_larger_threshold() -> None:
    assert math.degrees(RIG.occlusion_limit) == pytest.approx(9.5, abs=1e-12)
    assert math.degrees(RIG.collision_limit) == pytest.approx(12.0, abs=1e-12)
    assert math.degrees(RIG.min_retro_separation) == pytest.approx(NUMBERS.retro_limit, abs=1e-12)


# --------------------------------------------------------------------------- forward


def test_forward_follows_the_arms_written_out_by_hand() -> None:
    q = {"sample_yaw": math.radians(90), "light_pitch": math.radians(30)}
    q |= {"camera_yaw": math.radians(90), "camera_pitch": math.radians(45)}
    pos = RIG.forward(q)
    # Light in the lab (sin 30, 0, cos 30); the sample turned by 90 deg sees it at -y.
    np.testing.assert_allclose(pos.wi, [0.0, -0.5, math.sqrt(3) / 2], atol=1e-15)
    # Camera in the lab at +y, 45 deg up: along +x of the turned sample.
    np.testing.assert_allclose(pos.wo, [math.sqrt(0.5), 0.0, math.sqrt(0.5)], atol=1e-15)
    assert np.linalg.norm(pos.light_pos) == pytest.approx(0.5)
    assert np.linalg.norm(pos.camera_pos) == pytest.approx(0.6)
    np.testing.assert_allclose(pos.light_pos, 0.5 * pos.wi, atol=1e-15)


def test_forward_is_vectorised_and_agrees_with_the_independent_model() -> None:
    rng = np.random.default_rng(3)
    lo = np.array([NUMBERS.joints[n].lower for n in ORDER])
    hi = np.array([NUMBERS.joints[n].upper for n in ORDER])
    q_deg = rng.uniform(lo, hi, size=(500, 4))
    pos = RIG.forward(np.radians(q_deg))
    wi, wo = sample_directions(q_deg)
    np.testing.assert_allclose(pos.wi, wi, atol=1e-14)
    np.testing.assert_allclose(pos.wo, wo, atol=1e-14)


def test_near_field_points_see_their_own_directions() -> None:
    q = dict.fromkeys(ORDER, 0.0) | {"camera_pitch": math.radians(40)}
    centre = RIG.near_field([[0.0, 0.0]], q)
    np.testing.assert_allclose(centre.wi[0], RIG.forward(q).wi, atol=1e-15)
    np.testing.assert_allclose(centre.light_distance, [0.5])
    # The light at the zenith, 0.5 m up, seen from 0.1 m along +x: atan(0.1 / 0.5) off normal.
    points = np.array([[0.1, 0.0, 0.0], [0.0, -0.05, 0.0], [-0.1, 0.0, 0.0]])
    near = RIG.near_field(points, q)
    assert near.wi.shape == (3, 3)
    theta = np.degrees(np.arctan2(np.hypot(near.wi[:, 0], near.wi[:, 1]), near.wi[:, 2]))
    np.testing.assert_allclose(theta, np.degrees(np.arctan([0.2, 0.1, 0.2])), atol=1e-12)
    np.testing.assert_allclose(near.wi[0], np.array([-0.1, 0, 0.5]) / math.hypot(0.1, 0.5))
    np.testing.assert_allclose(near.light_distance[0], math.hypot(0.1, 0.5))
    camera = 0.6 * np.array([math.sin(math.radians(40)), 0.0, math.cos(math.radians(40))])
    expected = (camera - points) / np.linalg.norm(camera - points, axis=1, keepdims=True)
    np.testing.assert_allclose(near.wo, expected, atol=1e-15)


# --------------------------------------------------------------------------- inverse

REACH = 84.9
angles = st.tuples(
    st.floats(0.0, REACH), st.floats(0.0, 360.0), st.floats(0.0, REACH), st.floats(0.0, 360.0)
)


@settings(max_examples=150)
@given(angles)
def test_forward_of_every_inverse_solution_returns_the_directions(a) -> None:
    wi, wo = direction(a[0], a[1]), direction(a[2], a[3])
    assume(angle_deg(wi, wo) > NUMBERS.retro_limit + 1e-6)
    solutions = RIG.inverse(wi, wo)
    assert solutions
    for q in solutions:
        assert within_limits(NUMBERS, as_deg(q))
        pos = RIG.forward(q)
        # The chord is the angle to first order, and exact near 0 (arccos is not).
        assert np.linalg.norm(pos.wi - wi) < 1e-9
        assert np.linalg.norm(pos.wo - wo) < 1e-9


@settings(max_examples=100)
@given(st.tuples(*(st.floats(-170.0, 170.0) for _ in range(4))))
def test_inverse_of_forward_contains_the_joints(q) -> None:
    q_deg = np.array([q[0], q[1] / 2.0, q[2], q[3] / 2.0])  # pitches within +-85
    assume(abs(q_deg[1]) > 1e-3 and abs(q_deg[3]) > 1e-3)  # not at a pole
    wi, wo = sample_directions(q_deg)
    assume(angle_deg(wi, wo) > NUMBERS.retro_limit + 1e-6)
    found = [as_deg(s) for s in RIG.inverse(wi, wo)]
    assert min(np.max(np.abs(f - q_deg)) for f in found) < 1e-7


def test_inverse_ranks_solutions_by_move_time_from_current() -> None:
    wi, wo = direction(30, 40), direction(50, 200)
    plain = RIG.inverse(wi, wo)
    assert len(plain) == 4  # two light branches x two camera branches
    for current in plain:
        ranked = RIG.inverse(wi, wo, current=current)
        assert as_deg(ranked[0]) == pytest.approx(as_deg(current), abs=1e-9)
        times = [float(move_seconds(NUMBERS, as_deg(current), as_deg(s))) for s in ranked]
        assert times == sorted(times)


def test_a_free_joint_at_the_pole_stays_where_it_is() -> None:
    current = {"sample_yaw": 0.4, "light_pitch": 0.1, "camera_yaw": -0.7, "camera_pitch": 0.3}
    with np.errstate(all="raise"):
        light_up = RIG.inverse([0.0, 0.0, 1.0], direction(50, 20), current=current)
        camera_up = RIG.inverse(direction(50, 20), [0.0, 0.0, 1.0], current=current)
    assert light_up[0]["sample_yaw"] == pytest.approx(0.4)
    assert light_up[0]["light_pitch"] == 0.0
    assert camera_up[0]["camera_yaw"] == pytest.approx(-0.7)
    assert camera_up[0]["camera_pitch"] == 0.0
    for q, wi, wo in ((light_up[0], [0, 0, 1.0], direction(50, 20)),):
        pos = RIG.forward(q)
        np.testing.assert_allclose(pos.wi, wi, atol=1e-12)
        np.testing.assert_allclose(pos.wo, wo, atol=1e-12)


def test_solve_is_vectorised_over_pairs() -> None:
    rng = np.random.default_rng(5)
    n = 20_000  # more than one internal chunk
    wi = direction(0, 0) + 0 * rng.uniform(size=(n, 1))
    wo = spherical_to_cartesian(
        np.radians(rng.uniform(20, 80, n)), np.radians(rng.uniform(0, 360, n))
    )
    sol = RIG.solve(wi, wo)
    assert sol.joints.shape[0] == n
    assert sol.valid.shape[0] == n
    assert sol.reachable.all()
    pos = RIG.forward(sol.joints[:, 0])
    np.testing.assert_allclose(pos.wo, wo, atol=1e-12)


@pytest.mark.parametrize(
    ("wi", "wo", "reason"),
    [
        (direction(30, 0), direction(100, 90), "below-horizon"),
        (direction(120, 0), direction(30, 90), "below-horizon"),
        (direction(88, 0), direction(30, 90), "joint-limit"),
        (direction(30, 0), direction(89.5, 180), "joint-limit"),
        (direction(30, 0), direction(30, 0), "light-hides-camera"),
        (direction(40, 10), direction(35, 10), "light-hides-camera"),
        (direction(40, 10), direction(51, 10), "arms-collide"),
    ],
)
def test_each_unreachable_reason_comes_from_its_own_case(wi, wo, reason) -> None:
    with pytest.raises(Unreachable) as caught:
        RIG.inverse(wi, wo)
    assert caught.value.reason == reason
    assert reason in str(caught.value)


def test_a_camera_nearer_than_the_light_blocks_it(tmp_path: Path) -> None:
    near = tmp_path / "near.toml"
    near.write_text(rig_text("distance_m = 0.6", "distance_m = 0.4"), encoding="utf-8")
    with pytest.raises(Unreachable) as caught:
        Rig.from_toml(near).inverse(direction(40, 0), direction(35, 0))
    assert caught.value.reason == "camera-blocks-light"


def test_heads_at_one_distance_overlapping_collide(tmp_path: Path) -> None:
    same = tmp_path / "same.toml"
    same.write_text(rig_text("distance_m = 0.6", "distance_m = 0.5"), encoding="utf-8")
    with pytest.raises(Unreachable) as caught:
        Rig.from_toml(same).inverse(direction(40, 0), direction(40, 0))
    assert caught.value.reason == "arms-collide"


def test_large_heads_set_the_closest_approach(tmp_path: Path) -> None:
    big = tmp_path / "big.toml"
    big.write_text(rig_text("angular_size_deg = 12.0", "angular_size_deg = 30.0"), encoding="utf-8")
    rig = Rig.from_toml(big)
    assert math.degrees(rig.min_retro_separation) == pytest.approx((7.0 + 30.0) / 2)
    with pytest.raises(Unreachable) as caught:  # 15 deg apart: inside the discs, outside 12
        rig.inverse(direction(30, 0), direction(45, 0))
    assert caught.value.reason == "light-hides-camera"


def test_extremes_raise_no_floating_point_errors() -> None:
    with np.errstate(all="raise"):
        for wi, wo in (
            (direction(0, 0), direction(0, 0)),  # both at the pole: retroreflection
            (direction(45, 30), direction(45, 30)),  # exact retroreflection
            (direction(90, 0), direction(30, 180)),  # grazing incidence
            (direction(30, 0), direction(90, 180)),  # grazing view
            (direction(85, 0), direction(85, 180)),  # exactly at the limits
            (np.array([1e-300, 0.0, 1.0]), direction(40, 180)),  # next to the pole
            (direction(0, 0), -direction(0, 0)),  # opposite
        ):
            sol = RIG.solve(wi, wo)
            assert sol.joints.shape[-1] == 4
            if sol.reachable[0]:
                q = sol.joints[0, 0]
                pos = RIG.forward(q)
                assert np.max(np.abs(pos.wi - wi / math.hypot(*wi))) < 1e-9
        assert RIG.solve(direction(85, 0), direction(85, 180)).reachable[0]
        assert not RIG.solve(direction(90, 0), direction(30, 180)).reachable[0]


def test_bad_direction_arrays_are_value_errors() -> None:
    with pytest.raises(ValueError, match="zero vector"):
        RIG.inverse([0.0, 0.0, 0.0], direction(30, 0))
    with pytest.raises(ValueError, match="finite"):
        RIG.inverse([math.nan, 0.0, 1.0], direction(30, 0))
    with pytest.raises(ValueError, match="exactly sample_yaw"):
        RIG.forward({"sample_yaw": 0.0})


# --------------------------------------------------------------------------- motion


def test_move_time_agrees_with_the_servo_manuals_profile_formula() -> None:
    rng = np.random.default_rng(7)
    lo = np.array([NUMBERS.joints[n].lower for n in ORDER])
    hi = np.array([NUMBERS.joints[n].upper for n in ORDER])
    q0 = rng.uniform(lo, hi, size=(2000, 4))
    q1 = rng.uniform(lo, hi, size=(2000, 4))
    q1[:500] = q0[:500] + rng.uniform(-3, 3, size=(500, 4))  # short moves: triangles
    expected = move_seconds(NUMBERS, q0, q1)
    got = RIG.move_time(np.radians(q0), np.radians(q1))
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # The tour's scaled form is the same model.
    scaled = Metric(RIG.motion_ramp, 0.0).times(
        RIG.scaled(np.radians(q0)), RIG.scaled(np.radians(q1))
    )
    np.testing.assert_allclose(scaled, expected, rtol=1e-12)
    # And the profile registers are what the manual's units give.
    for profile, name in zip(RIG.profiles, ORDER, strict=True):
        j = NUMBERS.joints[name]
        assert (profile.velocity, profile.acceleration) == (j.velocity, j.acceleration)


def test_manual_formula_reference_is_checked_on_a_hand_example() -> None:
    # 21 counts of Profile Velocity, 2 of acceleration: t1 = 64 * 21 / 2 = 672 ms.
    assert float(manual_move_ms(2000.0, 21, 2)) == pytest.approx(672 + 64 * 2000 / 21)
    assert float(manual_move_ms(100.0, 21, 2)) == pytest.approx(2 * math.sqrt(100 / (2 / 4096)))


def test_trajectory_follows_each_servos_profile_and_ends_at_the_goal() -> None:
    q0 = np.radians([[-170.0, -80.0, 170.0, 80.0], [0.0, 10.0, 20.0, 30.0]])
    q1 = np.radians([[170.0, 80.0, -170.0, -80.0], [1.0, 12.0, 20.0, 31.0]])
    total = RIG.move_time(q0, q1)
    t = total[:, None] * np.linspace(0.0, 1.0, 41)[None, :]
    traj = RIG.trajectory(q0, q1, t)
    np.testing.assert_allclose(traj[:, 0], q0, atol=1e-15)
    np.testing.assert_allclose(traj[:, -1], q1, atol=1e-12)
    for m in range(2):
        for k, joint in enumerate(RIG.joints):
            profile = profile_for_joint(
                joint.max_velocity, joint.max_acceleration, joint.gear_ratio, joint=joint.name
            )
            scale = joint.gear_ratio * 4096 / (2 * math.pi)
            distance = (q1[m, k] - q0[m, k]) * scale
            for s in range(41):
                travelled, _ = profile_position(float(t[m, s]), float(distance), profile)
                assert (traj[m, s, k] - q0[m, k]) * scale == pytest.approx(travelled, abs=1e-6)


def test_trajectory_reference_matches_the_servo_table() -> None:
    q0, q1 = np.array([10.0, -30.0, 100.0, 60.0]), np.array([-50.0, 40.0, -90.0, -10.0])
    sampled = path(NUMBERS, q0, q1, 31)
    got = RIG.trajectory(
        np.radians(q0),
        np.radians(q1),
        RIG.move_time(np.radians(q0), np.radians(q1)) * np.linspace(0, 1, 31)[None, :],
    )
    np.testing.assert_allclose(np.degrees(got[0]), sampled, atol=1e-9)


def test_a_move_through_retroreflection_is_blocked_and_one_beside_it_is_clear() -> None:
    # The camera sweeps the plane of incidence through the light at 30 deg.
    q0 = np.radians([0.0, 30.0, 0.0, 0.0])
    q1 = np.radians([0.0, 30.0, 0.0, 60.0])
    beside = np.radians([0.0, 30.0, 90.0, 0.0]), np.radians([0.0, 30.0, 90.0, 60.0])
    check = RIG.path_clear(np.stack([q0, beside[0]]), np.stack([q1, beside[1]]))
    assert check.clear.tolist() == [False, True]
    assert min_path_separation(NUMBERS, np.degrees(q0), np.degrees(q1)) < 1.0
    assert min_path_separation(NUMBERS, *(np.degrees(b) for b in beside)) >= 12.0


def test_a_clear_path_check_holds_between_its_samples() -> None:
    rng = np.random.default_rng(11)
    lo = np.array([NUMBERS.joints[n].lower for n in ORDER])
    hi = np.array([NUMBERS.joints[n].upper for n in ORDER])
    q0 = rng.uniform(lo, hi, size=(300, 4))
    q1 = rng.uniform(lo, hi, size=(300, 4))
    clear = RIG.path_clear(np.radians(q0), np.radians(q1)).clear
    assert 0 < clear.sum() < len(clear)
    for a, b in zip(q0[clear], q1[clear], strict=True):
        assert min_path_separation(NUMBERS, a, b, samples=400) >= 12.0 - 1e-9


def test_via_points_take_the_camera_round_the_light() -> None:
    q0 = np.radians([0.0, 30.0, 0.0, 10.0])
    q1 = np.radians([0.0, 30.0, 0.0, 50.0])
    vias = RIG.via_points(q0, q1)
    assert 1 <= len(vias) <= 2
    stops = np.degrees(np.vstack([q0, vias, q1]))
    assert within_limits(NUMBERS, stops)
    for a, b in itertools.pairwise(stops):
        assert min_path_separation(NUMBERS, a, b, samples=400) >= 12.0 - 1e-9
    assert len(RIG.via_points(q0, np.radians([0.0, 30.0, 0.0, -10.0]))) == 0


# --------------------------------------------------------------------------- bad rig files


@pytest.mark.parametrize(
    ("old", "new", "where", "accepted"),
    [
        ("distance_m = 0.5", "distance_m = 0", "arms.light.distance_m", "a number in (0, 5]"),
        ("distance_m = 0.6", "distance_m = -1.0", "arms.camera.distance_m", "(0, 5]"),
        (
            "angular_size_deg = 7.0",
            "angular_size_deg = 90.0",
            "arms.light.angular_size_deg",
            "(0, 60]",
        ),
        (
            "angular_size_deg = 12.0",
            "angular_size_deg = nan",
            "arms.camera.angular_size_deg",
            "(0, 60]",
        ),
        (
            "min_separation_deg = 12.0",
            "min_separation_deg = -1.0",
            "arms.min_separation_deg",
            "[0, 90)",
        ),
        (
            "min_separation_deg = 12.0",
            'min_separation_deg = "12"',
            "arms.min_separation_deg",
            "[0, 90)",
        ),
    ],
)
def test_bad_arm_values_name_the_key_and_the_accepted_range(
    tmp_path: Path, old: str, new: str, where: str, accepted: str
) -> None:
    message = rig_error(tmp_path, rig_text(old, new))
    assert f": {where}: expected " in message
    assert accepted in message
    assert "(got " in message


def test_unknown_arm_key_lists_the_accepted_keys(tmp_path: Path) -> None:
    message = rig_error(tmp_path, rig_text("distance_m = 0.5", "distance_m = 0.5\nlength_m = 1"))
    assert message.endswith(
        "arms.light.length_m: unknown key 'length_m'; accepted: distance_m, angular_size_deg"
    )


def test_a_rig_without_arms_is_refused_by_the_kinematics(tmp_path: Path) -> None:
    start = SIM_TEXT.index("\n[arms]\n")
    end = SIM_TEXT.index("\n[servos]\n")
    message = rig_error(tmp_path, SIM_TEXT[:start] + SIM_TEXT[end:])
    assert ": arms: missing required table" in message
    assert "min_separation_deg" in message
    assert "distance_m" in message


def test_a_rig_missing_a_joint_names_the_joints_needed(tmp_path: Path) -> None:
    text = rig_text('name = "camera_yaw"', 'name = "camera_turn"')
    message = rig_error(tmp_path, text)
    assert ": joints: the kinematics needs exactly the joints sample_yaw, light_pitch" in message
    assert "missing camera_yaw" in message
    assert "unknown camera_turn" in message


def test_a_joint_on_the_wrong_axis_is_refused(tmp_path: Path) -> None:
    text = rig_text(
        'name = "light_pitch"\nservo_id = 2\naxis = "y"',
        'name = "light_pitch"\nservo_id = 2\naxis = "x"',
    )
    message = rig_error(tmp_path, text)
    assert ": joints[1].axis: light_pitch turns about 'y'" in message
    assert "(got 'x')" in message


def test_limits_beyond_the_servos_single_turn_are_refused(tmp_path: Path) -> None:
    message = rig_error(tmp_path, rig_text("[-179.0, 179.0]", "[-180.0, 180.0]"))
    assert ": joints[0].limits_deg: sample_yaw's limits map to servo pulses 0.0..4096.0" in message
    assert "0..4095" in message
    assert "(got [-180, 180])" in message


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ("limits_deg = [-85.0, 85.0]", "limits_deg = [85.0, -85.0]", "joints[1].limits_deg: lower"),
        ("gear_ratio = 1.0", "gear_ratio = 0.0", "joints[0].gear_ratio: expected a number > 0"),
        ("servo_id = 2", "servo_id = 1", "joints[1].servo_id: servo ID 1 is already used"),
        ('name = "sim"\n', 'name = "sim"\nsize = 3\n', "rig.size: unknown key 'size'"),
        (
            "max_velocity_deg_s = 60.0",
            "max_velocity_deg_s = 400.0",
            "sample_yaw: max_velocity_deg_s 400 exceeds the servo's velocity limit",
        ),
    ],
)
def test_bad_rig_files_give_one_line_errors(
    tmp_path: Path, old: str, new: str, fragment: str
) -> None:
    assert fragment in rig_error(tmp_path, rig_text(old, new))


def test_joint_order_constant_matches_the_design() -> None:
    assert tuple(zip(ORDER, ("z", "y", "z", "y"), strict=True)) == JOINTS


@pytest.mark.parametrize(
    "pose",
    [
        {"sample_yaw": 0.0, "light_pitch": 0.3, "camera_yaw": 0.0, "camera_pitch": 0.0},
        {"sample_yaw": 0.7, "light_pitch": -0.4, "camera_yaw": 2.5, "camera_pitch": 1.2},
        {"sample_yaw": -2.0, "light_pitch": 1.0, "camera_yaw": -1.0, "camera_pitch": -0.8},
    ],
)
def test_the_camera_looks_at_the_sample_centre_with_a_level_image_x_axis(
    pose: dict[str, float],
) -> None:
    rotation, centre = RIG.camera_pose(pose)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(centre, RIG.forward(pose).camera_pos, atol=1e-12)
    # the optical axis points from the camera to the sample centre
    np.testing.assert_allclose(rotation[:, 2], -centre / np.linalg.norm(centre), atol=1e-12)
    assert rotation[2, 0] == pytest.approx(0.0, abs=1e-12)  # image x is level
