"""Specification of gonio.geometry: directions, frames, refraction, half/diff and MERL bins.

Expected values are hand-worked or come from independent formulas (arccos, explicit
rotation matrices, numpy's own norms) at angles where those are accurate.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gonio import geometry as g

Z = np.array([0.0, 0.0, 1.0])
DEG = math.pi / 180.0
props = settings(deadline=None, max_examples=200)


@pytest.fixture(autouse=True)
def _strict_floats():
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        yield


def test_floating_point_errors_raise_inside_these_tests():
    with pytest.raises(FloatingPointError):
        _ = np.float64(0.0) / np.float64(0.0)


# ---- strategies and independent references -------------------------------------------------

_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw, upper=False):
    v = np.array([draw(_coord), draw(_coord), draw(_coord)])
    r = np.sqrt(np.sum(v * v))
    assume(r > 1e-3)
    v = v / r
    if upper:
        v[2] = abs(v[2])
    return v


upper_unit_vectors = unit_vectors(upper=True)
etas = st.floats(0.25, 4.0)


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reference_half_diff(wi, wo):
    """Textbook arccos/matrix version; accurate away from poles and degeneracies."""
    h = (wi + wo) / np.linalg.norm(wi + wo)
    theta_h, phi_h = math.acos(h[2]), math.atan2(h[1], h[0]) % (2 * math.pi)
    d = rot_y(-theta_h) @ rot_z(-phi_h) @ wi
    return theta_h, phi_h, math.acos(min(d[2], 1.0)), math.atan2(d[1], d[0]) % (2 * math.pi)


def angle_gap(a, b):
    """Distance between two azimuths, rad, modulo 2 pi."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


# ---- spherical coordinates -------------------------------------------------------------------


def test_spherical_to_cartesian_matches_hand_worked_values():
    w = g.spherical_to_cartesian([0.0, math.pi / 3, math.pi / 2], [1.0, math.pi / 4, math.pi])
    expected = [[0, 0, 1], [math.sqrt(6) / 4, math.sqrt(6) / 4, 0.5], [-1, 0, 0]]
    np.testing.assert_allclose(w, expected, atol=1e-15)


@pytest.mark.parametrize(
    ("w", "theta", "phi"),
    [
        ((0, 0, 1), 0.0, 0.0),
        ((0, 0, -1), math.pi, 0.0),
        ((1, 0, 0), math.pi / 2, 0.0),
        ((0, -1, 0), math.pi / 2, 1.5 * math.pi),
        ((-1, -0.0, 0), math.pi / 2, math.pi),
        ((-0.0, -0.0, 2), 0.0, 0.0),
        ((1, 1, math.sqrt(2)), math.pi / 4, math.pi / 4),
    ],
)
def test_cartesian_to_spherical_matches_hand_worked_values(w, theta, phi):
    t, p = g.cartesian_to_spherical(w)
    assert t == pytest.approx(theta, abs=1e-15)
    assert p == pytest.approx(phi, abs=1e-15)
    assert not np.signbit(p)


def test_azimuth_just_below_two_pi_wraps_to_zero_not_to_two_pi():
    _, phi = g.cartesian_to_spherical([1.0, -1e-300, 0.0])
    assert 0.0 <= phi < 2 * math.pi


@props
@given(st.lists(st.floats(-1e300, 1e300), min_size=3, max_size=3))
def test_spherical_angles_stay_in_range_for_any_finite_vector(v):
    theta, phi = g.cartesian_to_spherical(v)
    assert 0.0 <= theta <= math.pi
    assert 0.0 <= phi < 2 * math.pi


@props
@given(unit_vectors())
def test_spherical_round_trip_reproduces_the_direction(w):
    np.testing.assert_allclose(
        g.spherical_to_cartesian(*g.cartesian_to_spherical(w)), w, atol=1e-15
    )
    theta, _ = g.cartesian_to_spherical(w)
    if abs(w[2]) < 0.9:  # where arccos is accurate
        assert theta == pytest.approx(math.acos(w[2]), abs=1e-14)


# ---- normalize, dot, cos_theta ---------------------------------------------------------------


def test_normalize_scales_to_unit_length_without_overflow_or_underflow():
    v = np.array([[3.0, 4.0, 0.0], [1e308, 1e308, 1e308], [5e-324, 0.0, 0.0], [0, -2e-310, 0]])
    s = 1 / math.sqrt(3)
    np.testing.assert_allclose(g.normalize(v), [[0.6, 0.8, 0], [s, s, s], [1, 0, 0], [0, -1, 0]])


@pytest.mark.parametrize("v", [[0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [0.0, -0.0, 0.0]]])
def test_normalize_refuses_a_zero_vector(v):
    with pytest.raises(ValueError, match="zero"):
        g.normalize(v)


def test_vector_functions_refuse_arrays_that_are_not_3_vectors():
    with pytest.raises(ValueError, match="shape"):
        g.normalize([1.0, 2.0])


def test_dot_and_cos_theta_work_along_the_last_axis():
    a = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(g.dot(a, [1.0, 2.0, 3.0]), [8, 26, 44, 62])
    np.testing.assert_array_equal(g.cos_theta(a), [2, 5, 8, 11])


# ---- tangent frames --------------------------------------------------------------------------


def assert_right_handed_orthonormal(n):
    t, b = g.frame_from_normal(n)
    for u in (t, b):
        assert np.sum(u * u) == pytest.approx(1.0, abs=1e-14)
        assert np.sum(u * n) == pytest.approx(0.0, abs=1e-14)
    assert np.sum(t * b) == pytest.approx(0.0, abs=1e-14)
    np.testing.assert_allclose(np.cross(t, b), n, atol=1e-14)


@pytest.mark.parametrize(
    "n",
    [
        (0, 0, 1),
        (0, 0, -1),
        (1, 0, -0.0),
        (0, 1, 0),
        (1e-9, 0, -1),
        (1e-9, -1e-9, -1),
        (1e-300, 1e-300, -1),
        (0.6, 0, -0.8),
    ],
)
def test_frame_is_orthonormal_and_right_handed_for_special_normals(n):
    assert_right_handed_orthonormal(g.normalize(n))


@props
@given(unit_vectors())
def test_frame_is_orthonormal_and_right_handed_for_any_normal(n):
    assert_right_handed_orthonormal(n)


def test_frame_of_plus_z_is_x_and_y_and_of_minus_z_flips_y():
    np.testing.assert_array_equal(np.array(g.frame_from_normal(Z)), [[1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(np.array(g.frame_from_normal(-Z)), [[1, 0, 0], [0, -1, 0]])


@props
@given(unit_vectors(), unit_vectors())
def test_to_local_puts_n_on_z_keeps_dot_products_and_to_world_undoes_it(v, n):
    local = g.to_local(v, n)
    np.testing.assert_allclose(g.to_local(n, n), Z, atol=1e-14)
    assert local[2] == pytest.approx(float(np.sum(v * n)), abs=1e-15)
    assert np.sum(local * local) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(g.to_world(local, n), v, atol=1e-14)


def test_frames_broadcast_over_leading_axes():
    n = g.normalize(np.random.default_rng(1).normal(size=(4, 5, 3)))
    v = np.array([0.3, -0.2, 0.9])
    assert g.to_local(v, n).shape == (4, 5, 3)
    np.testing.assert_allclose(g.to_world(g.to_local(v, n), n), np.broadcast_to(v, (4, 5, 3)))


# ---- reflection ------------------------------------------------------------------------------


def test_reflect_obeys_the_law_of_reflection():
    w = g.spherical_to_cartesian(40 * DEG, 30 * DEG)
    np.testing.assert_allclose(g.reflect(w, Z), g.spherical_to_cartesian(40 * DEG, 210 * DEG))
    np.testing.assert_array_equal(g.reflect([1.0, 0.0, 0.0], Z), [-1, 0, 0])  # grazing
    np.testing.assert_array_equal(g.reflect(Z, Z), Z)


@props
@given(unit_vectors(), unit_vectors())
def test_reflect_is_an_involution_that_preserves_the_angle_to_n(w, n):
    r = g.reflect(w, n)
    np.testing.assert_allclose(g.reflect(r, n), w, atol=1e-14)
    assert np.sum(r * n) == pytest.approx(float(np.sum(w * n)), abs=1e-14)
    assert np.sum(r * r) == pytest.approx(1.0, abs=1e-14)


# ---- refraction ------------------------------------------------------------------------------


def test_refract_into_glass_at_45_degrees_matches_hand_worked_snell():
    s = math.sqrt(0.5)
    sin_t = s / 1.5  # 0.4714..., cos_t = sqrt(7/9)
    out = g.refract([s, 0.0, s], Z, 1.5)
    np.testing.assert_allclose(out.direction, [-sin_t, 0, -math.sqrt(7 / 9)], atol=1e-15)
    assert not out.tir
    below = g.refract([s, 0.0, -s], Z, 1.5)  # w below the surface: uses -n
    np.testing.assert_allclose(below.direction, [-sin_t, 0, math.sqrt(7 / 9)], atol=1e-15)


def test_refract_at_normal_incidence_goes_straight_through():
    np.testing.assert_allclose(g.refract(Z, Z, 1.5).direction, -Z, atol=1e-16)


@pytest.mark.parametrize("eta", [1.0, 1.0 + 1e-12, 1.0 - 1e-12])
def test_refract_with_eta_near_one_does_not_bend(eta):
    w = g.spherical_to_cartesian(60 * DEG, 1.0)
    out = g.refract(w, Z, eta)
    np.testing.assert_allclose(out.direction, -w, atol=1e-11)
    assert not out.tir


@pytest.mark.parametrize(("sin_i", "eta"), [(0.5, 0.5), (0.6, 0.6), (1.0, 1.0)])
def test_refract_flags_tir_exactly_at_the_critical_angle(sin_i, eta):
    w = np.array([sin_i, 0.0, math.sqrt((1 - sin_i) * (1 + sin_i))])
    out = g.refract(w, Z, eta)
    assert out.tir
    np.testing.assert_array_equal(out.direction, [0, 0, 0])


@pytest.mark.parametrize("eta", [1 / 1.5, 1 / 1.33, 0.1, 0.999])
def test_refract_flags_tir_just_past_the_critical_angle_and_not_just_before(eta):
    theta_c = math.asin(eta)
    past = g.refract(
        g.spherical_to_cartesian([theta_c + 1e-9, 89.999 * DEG, 90 * DEG], 0.3), Z, eta
    )
    assert past.tir.all()
    np.testing.assert_array_equal(past.direction, np.zeros((3, 3)))
    before = g.refract(g.spherical_to_cartesian(theta_c - 1e-7, 0.3), Z, eta)
    assert not before.tir
    assert np.sum(before.direction**2) == pytest.approx(1.0, abs=1e-12)
    sin_t = math.sin(theta_c - 1e-7) / eta  # leaves nearly grazing, on the far side
    assert before.direction[2] == pytest.approx(-math.sqrt((1 - sin_t) * (1 + sin_t)), rel=1e-6)
    assert before.direction[2] > -2e-3


def test_refract_at_grazing_into_a_denser_medium_leaves_at_the_critical_angle():
    for theta in (90 * DEG, 89.999 * DEG):
        out = g.refract(g.spherical_to_cartesian(theta, 0.0), Z, 1.5)
        assert not out.tir
        sin_t = math.sin(theta) / 1.5
        np.testing.assert_allclose(out.direction, [-sin_t, 0, -math.sqrt(1 - sin_t**2)])


def test_refract_stays_finite_for_extreme_eta():
    w = g.spherical_to_cartesian([0.0, 1e-200, 0.3, 89.999 * DEG, 90 * DEG], 0.0)
    for eta in (5e-324, 1e-300, 1e300, 1.7e308):
        out = g.refract(w, Z, eta)
        assert np.isfinite(out.direction).all()
        lengths = np.sum(out.direction**2, axis=-1)
        np.testing.assert_allclose(lengths[~out.tir], 1.0)


def test_refract_broadcasts_eta_against_directions():
    out = g.refract(g.spherical_to_cartesian(50 * DEG, 0.0), Z, [0.5, 1.0, 1.5])
    assert out.direction.shape == (3, 3)
    np.testing.assert_array_equal(out.tir, [True, False, False])


@pytest.mark.parametrize("eta", [0.0, -1.5, [1.5, -0.0], float("nan")])
def test_refract_refuses_a_non_positive_eta(eta):
    with pytest.raises(ValueError, match="eta"):
        g.refract(Z, Z, eta)


@props
@given(unit_vectors(), unit_vectors(), etas)
def test_refract_obeys_snell_and_flags_exactly_the_tir_cases(w, n, eta):
    out = g.refract(w, n, eta)
    sin_i = np.linalg.norm(np.cross(w, n))
    if out.tir:
        assert sin_i >= eta * (1 - 1e-12)
        np.testing.assert_array_equal(out.direction, [0, 0, 0])
        return
    wt = out.direction
    assert sin_i <= eta * (1 + 1e-12)
    assert np.sum(wt * wt) == pytest.approx(1.0, abs=1e-12)
    assert eta * np.linalg.norm(np.cross(wt, n)) == pytest.approx(sin_i, abs=1e-12)
    assert np.dot(np.cross(w, n), wt) == pytest.approx(0.0, abs=1e-12)  # plane of incidence
    assert np.dot(wt, n) * np.dot(w, n) <= 0.0  # far side
    assert np.dot(wt - np.dot(wt, n) * n, w - np.dot(w, n) * n) <= 1e-15  # tangent flips


@props
@given(unit_vectors(), unit_vectors(), etas)
def test_refracting_back_with_the_inverse_eta_returns_the_original_direction(w, n, eta):
    out = g.refract(w, n, eta)
    assume(not out.tir)
    assume(abs(np.dot(w, n)) > 1e-3 and abs(np.dot(out.direction, n)) > 1e-3)
    back = g.refract(out.direction, n, 1.0 / eta)
    assert not back.tir
    np.testing.assert_allclose(back.direction, w, atol=1e-10)


def test_critical_angle_matches_hand_worked_values():
    eta = [0.5, 1 / 1.5, 1.0, 1.5, 1e300]
    expected = [math.pi / 6, math.asin(2 / 3), math.pi / 2, math.pi / 2, math.pi / 2]
    np.testing.assert_allclose(g.critical_angle(eta), expected, rtol=1e-15)


@pytest.mark.parametrize("eta", [0.0, -0.5, [0.5, -1.0]])
def test_critical_angle_refuses_a_non_positive_eta(eta):
    with pytest.raises(ValueError, match="eta"):
        g.critical_angle(eta)


# ---- half/difference coordinates -------------------------------------------------------------


@props
@given(upper_unit_vectors, upper_unit_vectors)
def test_half_diff_matches_the_textbook_rotation_at_safe_angles(wi, wo):
    h = wi + wo
    assume(np.linalg.norm(h) > 0.1 and np.hypot(h[0], h[1]) > 0.1 * np.linalg.norm(h))
    assume(0.05 < h[2] / np.linalg.norm(h) < 0.99)
    ref = reference_half_diff(wi, wo)
    assume(0.05 < ref[2] < 1.5)
    got = g.half_diff_from_directions(wi, wo)
    assert got[0] == pytest.approx(ref[0], abs=1e-12)
    assert got[2] == pytest.approx(ref[2], abs=1e-12)
    assert angle_gap(got[1], ref[1]) < 1e-12
    assert angle_gap(got[3], ref[3]) < 1e-12


@props
@given(upper_unit_vectors, upper_unit_vectors)
def test_half_diff_round_trip_reproduces_both_directions(wi, wo):
    # h is ill-conditioned as wi -> -wo: errors grow like 1e-16 / |wi + wo|.
    gap = np.linalg.norm(wi + wo)
    tol = max(1e-12, 1e-15 / gap) if gap > 0 else 1e-12
    angles = g.half_diff_from_directions(wi, wo)
    assert 0.0 <= angles[1] < 2 * math.pi
    assert 0.0 <= angles[3] < 2 * math.pi
    back_i, back_o = g.directions_from_half_diff(*angles)
    np.testing.assert_allclose(back_i, wi, atol=tol)
    np.testing.assert_allclose(back_o, wo, atol=tol)


@props
@given(st.floats(0.01, 1.5), st.floats(0.0, 6.28), st.floats(0.01, 1.5), st.floats(0.0, 6.28))
def test_directions_from_half_diff_round_trip_reproduces_the_angles(th, ph, td, pd):
    got = g.half_diff_from_directions(*g.directions_from_half_diff(th, ph, td, pd))
    assert got[0] == pytest.approx(th, abs=1e-12)
    assert got[2] == pytest.approx(td, abs=1e-12)
    assert angle_gap(got[1], ph) < 1e-11
    assert angle_gap(got[3], pd) < 1e-11


def test_half_diff_of_the_exact_mirror_configuration_has_theta_h_zero():
    wi = g.spherical_to_cartesian(40 * DEG, 30 * DEG)
    theta_h, phi_h, theta_d, _ = g.half_diff_from_directions(wi, g.reflect(wi, Z))
    assert (theta_h, phi_h) == (0.0, 0.0)
    assert theta_d == pytest.approx(40 * DEG, abs=1e-15)


def test_half_diff_of_identical_directions_has_theta_d_zero_and_h_on_them():
    wi = g.spherical_to_cartesian(70 * DEG, 100 * DEG)
    theta_h, phi_h, theta_d, phi_d = g.half_diff_from_directions(wi, wi)
    assert (theta_d, phi_d) == (0.0, 0.0)
    assert theta_h == pytest.approx(70 * DEG, abs=1e-15)
    assert phi_h == pytest.approx(100 * DEG, abs=1e-15)


@pytest.mark.parametrize(
    ("wi", "wo", "theta_d"),
    [
        ((1, 0, 0), (-1, 0, 0), math.pi / 2),
        ((1, 0, -0.0), (-1, 0, -0.0), math.pi / 2),  # sum is (0, 0, -0.0): still +z
        ((0.6, 0, 0.8), (-0.6, 0, -0.8), math.acos(0.8)),
    ],
)
def test_half_diff_of_opposite_directions_takes_h_as_plus_z(wi, wo, theta_d):
    angles = g.half_diff_from_directions(wi, wo)
    np.testing.assert_allclose(angles, [0.0, 0.0, theta_d, 0.0], atol=1e-15)
    np.testing.assert_allclose(g.directions_from_half_diff(*angles)[0], wi, atol=1e-15)


@pytest.mark.parametrize("theta", [90 * DEG, 89.999 * DEG])
def test_half_diff_handles_grazing_directions(theta):
    wi = g.spherical_to_cartesian(theta, [0.0, 0.0, 0.0, 1.0])
    wo = g.spherical_to_cartesian(theta, [0.0, math.pi, math.pi / 2, 4.0])
    angles = g.half_diff_from_directions(wi, wo)
    assert all(np.isfinite(a).all() for a in angles)
    back_i, back_o = g.directions_from_half_diff(*angles)
    np.testing.assert_allclose(back_i, wi, atol=1e-12)
    np.testing.assert_allclose(back_o, wo, atol=1e-12)


def test_half_diff_is_vectorised_over_leading_axes():
    rng = np.random.default_rng(7)
    wi, wo = (g.normalize(np.abs(rng.normal(size=(6, 5, 3)))) for _ in range(2))
    angles = g.half_diff_from_directions(wi, wo)
    assert all(a.shape == (6, 5) for a in angles)
    assert angles[0][2, 3] == pytest.approx(g.half_diff_from_directions(wi[2, 3], wo[2, 3])[0])
    np.testing.assert_allclose(g.directions_from_half_diff(*angles), [wi, wo], atol=1e-12)


# ---- MERL table ------------------------------------------------------------------------------


def test_merl_table_has_the_matusik_layout():
    assert g.MERL_SHAPE == (90, 90, 180)


def test_merl_indices_match_hand_worked_bins():
    theta_h = [math.pi / 4, -0.1, math.pi / 2, 2.0, 12 * DEG]
    theta_d = [math.pi / 4, 0.0, math.pi / 2, 2.0, 44.5 * DEG]
    phi_d = [1.5 * math.pi, math.pi, -0.1, 1e300, 0.0]
    i_h, i_d, i_p = g.merl_indices(theta_h, theta_d, phi_d)
    np.testing.assert_array_equal(i_h, [63, 0, 89, 89, 32])  # 90 sqrt(1/2) = 63.6
    np.testing.assert_array_equal(i_d, [45, 0, 89, 89, 44])
    assert i_p[:3].tolist() == [90, 0, 174]  # (pi - 0.1) / pi 180 = 174.3
    assert 0 <= i_p[3] < 180


def test_merl_angles_are_the_tabulation_points():
    got = g.merl_angles([0, 45, 89], [0, 45, 89], [0, 90, 179])
    np.testing.assert_allclose(got[0], [0.0, math.pi / 8, (89 / 90) ** 2 * math.pi / 2])
    np.testing.assert_allclose(got[1], [0.0, math.pi / 4, 89 / 90 * math.pi / 2])
    np.testing.assert_allclose(got[2], [0.0, math.pi / 2, 179 / 180 * math.pi])


def test_merl_angles_map_back_to_their_own_bin_for_every_entry():
    i = np.indices(g.MERL_SHAPE)
    for got, want in zip(g.merl_indices(*g.merl_angles(*i)), i, strict=True):
        np.testing.assert_array_equal(got, want)


def test_merl_bin_centres_fall_in_their_bin():
    k90, k180 = np.arange(90) + 0.5, np.arange(180) + 0.5
    i_h, i_d, _ = g.merl_indices((k90 / 90) ** 2 * math.pi / 2, k90 / 90 * math.pi / 2, 0.0)
    np.testing.assert_array_equal(i_h, np.arange(90))
    np.testing.assert_array_equal(i_d, np.arange(90))
    phi = k180 / 180 * math.pi
    for shifted in (phi, phi + math.pi, phi - math.pi):  # phi_d and phi_d +- pi: one entry
        np.testing.assert_array_equal(g.merl_indices(0.0, 0.0, shifted)[2], np.arange(180))


def test_merl_indices_refuse_non_finite_angles():
    with pytest.raises(ValueError, match="finite"):
        g.merl_indices(0.1, float("inf"), 0.0)


def test_merl_index_of_a_hand_worked_in_plane_configuration():
    # h at 12 deg toward +x; wi 44.5 deg beyond it, wo 44.5 deg back across the normal.
    wi = np.array([math.sin(56.5 * DEG), 0.0, math.cos(56.5 * DEG)])
    wo = np.array([-math.sin(32.5 * DEG), 0.0, math.cos(32.5 * DEG)])
    assert g.merl_index(wi, wo) == 0 + 180 * (44 + 90 * 32)
    assert g.merl_index(Z, Z) == 0
    assert g.merl_index([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]) // (90 * 180) == 89  # theta_h = 90


@props
@given(upper_unit_vectors, upper_unit_vectors)
def test_merl_index_is_unchanged_when_wi_and_wo_are_swapped(wi, wo):
    index = g.merl_index(wi, wo)
    assert index == g.merl_index(wo, wi)
    assert 0 <= index < 90 * 90 * 180


def test_merl_index_reciprocity_holds_for_mirror_symmetric_pairs():
    # Pairs mirrored in a coordinate plane put phi_d on a bin edge (0, pi/2, pi) up to
    # rounding; binning the two orders independently would split some of them.
    v = np.random.default_rng(3).normal(size=(20000, 3)) * [1.0, 1.0, 0.0]
    v[:, 2] = np.abs(np.random.default_rng(4).normal(size=20000))
    wi = v / np.linalg.norm(v, axis=-1, keepdims=True)
    for flip in ([-1, 1, 1], [1, -1, 1], [-1, -1, 1]):
        wo = wi * flip
        wo = wo / np.linalg.norm(wo, axis=-1, keepdims=True)  # as built by a caller: ulps off
        np.testing.assert_array_equal(g.merl_index(wi, wo), g.merl_index(wo, wi))


@props
@given(upper_unit_vectors, upper_unit_vectors)
def test_merl_index_is_the_bin_of_the_textbook_half_diff_angles(wi, wo):
    h = wi + wo
    assume(np.linalg.norm(h) > 0.1 and 0.05 < h[2] / np.linalg.norm(h) < 0.99)
    theta_h, _, theta_d, phi_d = reference_half_diff(wi, wo)
    assume(0.05 < theta_d < 1.5)
    i_h, i_d, i_p = np.unravel_index(g.merl_index(wi, wo), (90, 90, 180))
    tol = 1e-9  # the reference is accurate to about this; closer to an edge either bin will do
    edges_h = (np.arange(91) / 90) ** 2 * math.pi / 2
    assert edges_h[i_h] - tol <= theta_h < edges_h[i_h + 1] + tol
    assert i_d / 90 * math.pi / 2 - tol <= theta_d < (i_d + 1) / 90 * math.pi / 2 + tol
    offset = (phi_d - i_p / 180 * math.pi) % math.pi  # reciprocity: phi_d counts modulo pi
    assert offset < math.pi / 180 + tol or offset > math.pi - tol


def test_merl_index_is_vectorised_and_finite_at_the_extremes():
    wi = g.spherical_to_cartesian([0.0, 89.999 * DEG, 90 * DEG, 90 * DEG], [0.0, 1.0, 2.0, 0.0])
    wo = g.spherical_to_cartesian([0.0, 89.999 * DEG, 90 * DEG, 90 * DEG], [0.0, 1.0, 2.0, math.pi])
    index = g.merl_index(wi[:, None], wo[None, :])
    assert index.shape == (4, 4)
    assert ((index >= 0) & (index < 90 * 90 * 180)).all()
