"""The planner: schemes, reductions, ordering, bounds, estimates and bad plan files."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from support.rig_check import (
    ORDER,
    PLANS,
    SIM_RIG,
    angle_deg,
    min_path_separation,
    move_seconds,
    read_rig,
    sample_directions,
    within_limits,
)

from gonio import tour
from gonio.errors import UNREACHABLE_REASONS, ConfigError
from gonio.geometry import half_diff_from_directions, spherical_to_cartesian
from gonio.plan import REDUCTIONS, Plan, build_plan, load_plan, plan_from_files
from gonio.rig import Rig

RIG = Rig.from_toml(SIM_RIG)
NUMBERS = read_rig(SIM_RIG)
QUICK = PLANS / "quick.toml"
FULL = PLANS / "full.toml"


@pytest.fixture(scope="module")
def full_plan() -> Plan:
    return plan_from_files(SIM_RIG, FULL, bound=False)


@pytest.fixture(scope="module")
def quick_plan() -> Plan:
    return plan_from_files(SIM_RIG, QUICK)


def plan_file(tmp_path: Path, body: str, name: str = "plan.toml") -> Path:
    path = tmp_path / name
    path.write_text('[plan]\nname = "test"\n\n' + body, encoding="utf-8")
    return path


def grid(*axes: str, symmetry: str = "") -> str:
    lines = ",\n".join(f"    {{ {a} }}" for a in axes)
    return f'[sampling]\nscheme = "grid"\naxes = [\n{lines},\n]\n\n[symmetry]\n{symmetry}\n'


def stops_deg(plan: Plan) -> list[np.ndarray]:
    """Every stop of the executed route (vias included), in order, degrees."""
    out = []
    for k in range(plan.poses):
        out.extend(np.degrees(plan.vias[k]))
        out.append(np.degrees(plan.joints[k]))
    return out


# --------------------------------------------------------------------------- reductions


def canonical(t: tuple[int, int, int], mirror: bool) -> tuple[int, int, int]:
    """(theta_i, theta_o, dphi) of an isotropic pair, integers in degrees; poles have dphi 0."""
    a, b, d = t
    d = 0 if a == 0 or b == 0 else d % 360
    forms = [(a, b, d), (b, a, 0 if a == 0 or b == 0 else -d % 360)]
    if mirror:
        forms += [(x, y, -z % 360) for x, y, z in forms]
    return min(forms)


def test_full_plan_reductions_count_exactly(full_plan: Plan) -> None:
    thetas, phis = range(0, 81, 5), range(0, 351, 10)
    raw = [(a, b, p) for a in thetas for b in thetas for p in phis]
    same = {(a, b, 0 if b == 0 else p) for a, b, p in raw}  # phi_o is lost at theta_o = 0
    iso = {(a, b, 0 if a == 0 or b == 0 else p) for a, b, p in raw}
    rec = {canonical(t, mirror=False) for t in iso}
    mir = {canonical(t, mirror=True) for t in iso}
    assert full_plan.raw == len(raw) == 17 * 17 * 36
    assert full_plan.removed == {
        "duplicate": len(raw) - len(same),
        "isotropic": len(same) - len(iso),
        "reciprocal": len(iso) - len(rec),
        "mirror": len(rec) - len(mir),
    }
    assert full_plan.removed["duplicate"] == 17 * 35  # every phi_o at theta_o = 0
    assert full_plan.removed["isotropic"] == 16 * 35  # every phi_o at theta_i = 0
    assert full_plan.poses + len(full_plan.unreachable_reason) == len(mir)
    assert len(
        set(full_plan.grid_index.tolist()) | set(full_plan.unreachable_index.tolist())
    ) == len(mir)
    assert 1000 <= full_plan.poses <= 5000


def test_quick_plan_is_the_plane_of_incidence_with_its_isotropic_reduction(
    quick_plan: Plan,
) -> None:
    assert quick_plan.raw == 3 * 17
    # At normal incidence theta_o and -theta_o are one measurement: 8 pairs merge.
    assert quick_plan.removed == {"duplicate": 0, "isotropic": 8, "reciprocal": 0, "mirror": 0}
    assert 24 <= quick_plan.poses <= 60
    assert np.all(np.abs(quick_plan.wi[:, 1]) < 1e-15)  # all in the x-z plane
    assert np.all(np.abs(quick_plan.wo[:, 1]) < 1e-15)


def test_isotropy_drops_phi_i_from_a_4d_grid(tmp_path: Path) -> None:
    text = grid(
        'name = "theta_i", values_deg = [20.0, 40.0]',
        'name = "phi_i", start_deg = 0.0, stop_deg = 270.0, step_deg = 90.0',
        'name = "theta_o", values_deg = [30.0, 60.0]',
        'name = "phi_o", start_deg = 0.0, stop_deg = 270.0, step_deg = 90.0',
        symmetry="isotropic = true",
    )
    plan = build_plan(RIG, load_plan(plan_file(tmp_path, text)), bound=False)
    # 2 x 4 x 2 x 4 pairs; only phi_o - phi_i (4 values) matters: 2 x 2 x 4 remain.
    assert plan.raw == 64
    assert plan.removed == {"duplicate": 0, "isotropic": 48, "reciprocal": 0, "mirror": 0}
    assert plan.poses + len(plan.unreachable_reason) == 16


def test_reciprocity_merges_swapped_pairs_and_mirror_flips_phi(tmp_path: Path) -> None:
    text = grid(
        'name = "theta_i", values_deg = [20.0, 40.0]',
        'name = "phi_i", values_deg = [0.0, 90.0]',
        'name = "theta_o", values_deg = [20.0, 40.0]',
        'name = "phi_o", values_deg = [0.0, 90.0, 270.0]',
        symmetry="reciprocal = true\nmirror = true",
    )
    plan = build_plan(RIG, load_plan(plan_file(tmp_path, text)), bound=False)
    # Count the classes by hand: a pair is (theta_i, phi_i, theta_o, phi_o) in degrees.
    raw = list(itertools.product((20, 40), (0, 90), (20, 40), (0, 90, 270)))

    def forms(t, mirror):
        a, p, b, q = t
        out = [(a, p % 360, b, q % 360), (b, q % 360, a, p % 360)]
        if mirror:
            out += [(w, -x % 360, y, -z % 360) for w, x, y, z in out]
        return min(out)

    rec = {forms(t, False) for t in raw}
    mir = {forms(t, True) for t in raw}
    assert plan.removed == {
        "duplicate": 0,
        "isotropic": 0,
        "reciprocal": len(raw) - len(rec),
        "mirror": len(rec) - len(mir),
    }
    assert plan.removed["reciprocal"] > 0
    assert plan.removed["mirror"] > 0


def test_a_merged_class_is_measured_at_a_reachable_member(tmp_path: Path) -> None:
    # (10, 0, 85, 180) is within reach; its reciprocal partner (85 deg incidence) too,
    # but (88, 0, 10, 180) is beyond the light's limit while its partner is not.
    body = (
        '[sampling]\nscheme = "list"\npairs_deg = [[88.0, 0.0, 10.0, 180.0], '
        "[10.0, 180.0, 88.0, 0.0]]\n\n[symmetry]\nreciprocal = true\n"
    )
    plan = build_plan(RIG, load_plan(plan_file(tmp_path, body)), bound=False)
    assert plan.removed["reciprocal"] == 1
    assert plan.poses == 0
    assert plan.unreachable_reason == ("joint-limit",)
    body = body.replace("88.0, 0.0, 10.0", "80.0, 0.0, 10.0")
    plan = build_plan(RIG, load_plan(plan_file(tmp_path, body)), bound=False)
    assert plan.poses == 1
    assert plan.grid_index.tolist() == [0]


# --------------------------------------------------------------------------- shipped plans


@pytest.mark.parametrize("name", ["quick", "full"])
def test_every_pose_of_a_shipped_plan_is_inside_limits_and_clear(
    name: str, quick_plan: Plan, full_plan: Plan
) -> None:
    plan = quick_plan if name == "quick" else full_plan
    limit = NUMBERS.retro_limit
    joints = np.degrees(plan.joints)
    assert within_limits(NUMBERS, joints)
    wi, wo = sample_directions(joints)
    np.testing.assert_allclose(wi, plan.wi, atol=1e-9)
    np.testing.assert_allclose(wo, plan.wo, atol=1e-9)
    assert np.all(angle_deg(plan.wi, plan.wo) >= limit - 1e-9)
    stops = stops_deg(plan)
    assert within_limits(NUMBERS, np.array(stops))
    for a, b in itertools.pairwise(stops):
        assert min_path_separation(NUMBERS, a, b, samples=200) >= limit - 1e-9


def test_quick_plan_lists_exactly_the_pairs_next_to_retroreflection(quick_plan: Plan) -> None:
    gamma = angle_deg(quick_plan.unreachable_wi, quick_plan.unreachable_wo)
    assert np.all(gamma < NUMBERS.retro_limit)
    expected = ["light-hides-camera" if g < 9.5 else "arms-collide" for g in gamma]
    assert list(quick_plan.unreachable_reason) == expected
    # theta_o = theta_i (3), and theta_o = theta_i +- 10 (2 + 2, one of them merged at 0).
    assert quick_plan.unreachable_counts() == {
        "below-horizon": 0,
        "joint-limit": 0,
        "camera-blocks-light": 0,
        "light-hides-camera": 3,
        "arms-collide": 5,
    }


def test_unreachable_pairs_are_listed_with_their_reason_never_dropped(tmp_path: Path) -> None:
    body = (
        '[sampling]\nscheme = "list"\npairs_deg = [[30.0, 0.0, 40.0, 180.0], '
        "[30.0, 0.0, 100.0, 90.0], [88.0, 0.0, 30.0, 90.0], [30.0, 0.0, 30.0, 0.0], "
        "[30.0, 0.0, 41.0, 0.0]]\n"
    )
    plan = build_plan(RIG, load_plan(plan_file(tmp_path, body)), bound=False)
    assert plan.poses == 1
    assert plan.unreachable_reason == (
        "below-horizon",
        "joint-limit",
        "light-hides-camera",
        "arms-collide",
    )
    assert plan.unreachable_index.tolist() == [1, 2, 3, 4]
    assert set(plan.unreachable_reason) <= set(UNREACHABLE_REASONS)


# --------------------------------------------------------------------------- time


def test_ordered_time_is_the_servo_formula_summed_over_every_leg(quick_plan: Plan) -> None:
    settle = load_plan(QUICK).settle
    stops = np.array(stops_deg(quick_plan))
    legs = move_seconds(NUMBERS, stops[:-1], stops[1:])
    assert quick_plan.ordered.move == pytest.approx(float(legs.sum()), rel=1e-12)
    assert quick_plan.ordered.settle == pytest.approx(settle * len(legs), rel=1e-12)
    assert quick_plan.ordered.time == pytest.approx(float(legs.sum()) + settle * len(legs))


def test_ordering_beats_raster_and_respects_the_lower_bound(quick_plan: Plan) -> None:
    assert quick_plan.bound is not None
    assert quick_plan.bound.method == "held-karp"
    assert quick_plan.bound.value <= quick_plan.ordered.time * (1 + 1e-9)
    assert quick_plan.ordered.time < quick_plan.raster.time
    assert quick_plan.raster.index.tolist() == list(range(quick_plan.poses))


def test_full_plan_order_is_much_shorter_than_raster(full_plan: Plan) -> None:
    assert full_plan.ordered.time < 0.8 * full_plan.raster.time


def test_estimates_add_up(quick_plan: Plan) -> None:
    spec = load_plan(QUICK)
    assert quick_plan.actuations == quick_plan.poses * spec.frames_per_pose == quick_plan.poses * 3
    assert quick_plan.exposure_s == pytest.approx(quick_plan.actuations * 0.001)
    assert quick_plan.overhead_s == pytest.approx(quick_plan.actuations * 1.0)
    assert quick_plan.total_s == pytest.approx(
        quick_plan.ordered.time + quick_plan.exposure_s + quick_plan.overhead_s
    )


def test_raster_order_can_be_chosen_in_the_plan_file(tmp_path: Path) -> None:
    text = QUICK.read_text(encoding="utf-8") + '\n[ordering]\norder = "raster"\n'
    path = tmp_path / "raster.toml"
    path.write_text(text, encoding="utf-8")
    plan = plan_from_files(SIM_RIG, path, bound=False)
    assert plan.ordered == plan.raster
    assert np.all(np.diff(plan.grid_index) > 0)


# --------------------------------------------------------------------------- tours and bounds


def random_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.radians(rng.uniform([-170, -80, -170, -80], [170, 80, 170, 80], size=(n, 4)))
    return RIG.scaled(q)


def brute_force(x: np.ndarray, metric: tour.Metric) -> float:
    best = math.inf
    for perm in itertools.permutations(range(len(x))):
        if perm[0] < perm[-1]:  # a path and its reverse cost the same
            best = min(best, metric.path(x[list(perm)]))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_heuristic_and_bounds_bracket_the_brute_force_optimum(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    metric = tour.Metric(RIG.motion_ramp, 0.3)
    x = random_points(7, seed)
    best = brute_force(x, metric)
    found = tour.order(x, metric, neighbours=4)
    assert sorted(found) == list(range(7))
    assert metric.path(x[found]) >= best - 1e-9
    held_karp = tour.lower_bound(x, metric, upper=metric.path(x[found]))
    assert held_karp.method == "held-karp"
    assert held_karp.value <= best + 1e-9
    monkeypatch.setattr(tour, "HELD_KARP_MAX", 5)
    cheap = tour.lower_bound(x, metric)
    assert cheap.method == "nearest-neighbour"
    assert 0.0 < cheap.value <= best + 1e-9


def test_held_karp_is_exact_where_the_best_tree_is_a_path() -> None:
    metric = tour.Metric(np.array([0.5, 0.5]), 0.2)
    x = np.stack([np.array([0.0, 0.3, 1.0, 1.1, 2.5, 4.0]), np.zeros(6)], axis=1)
    best = brute_force(x, metric)
    assert tour.lower_bound(x, metric, upper=best).value == pytest.approx(best, rel=1e-12)


def test_configuration_choice_is_the_best_over_all_combinations() -> None:
    rng = np.random.default_rng(2)
    metric = tour.Metric(np.array([0.4, 0.6, 0.5]), 0.1)
    configs = rng.uniform(0, 3, size=(5, 3, 3))
    valid = np.ones((5, 3), dtype=bool)
    valid[1, 2] = valid[3, 0] = False
    choice, cost = tour.choose_configurations(configs, valid, metric)
    best = math.inf
    for combo in itertools.product(range(3), repeat=5):
        if all(valid[k, c] for k, c in enumerate(combo)):
            best = min(best, metric.path(configs[np.arange(5), combo]))
    assert cost == pytest.approx(best)
    assert metric.path(configs[np.arange(5), choice]) == pytest.approx(best)


def test_a_larger_tour_is_a_permutation_and_not_worse_than_nearest_order() -> None:
    metric = tour.Metric(RIG.motion_ramp, 0.3)
    x = random_points(400, 9)
    found = tour.order(x, metric)
    assert sorted(found) == list(range(400))
    assert metric.path(x[found]) < metric.path(x)
    bound = tour.lower_bound(x, metric, upper=metric.path(x[found]), iterations=10)
    assert bound.value <= metric.path(x[found])


# --------------------------------------------------------------------------- schemes


def test_half_diff_scheme_spaces_theta_h_like_merl(tmp_path: Path) -> None:
    body = (
        '[sampling]\nscheme = "half-diff"\naxes = [\n'
        '  { name = "theta_h", start_deg = 0.0, stop_deg = 80.0, count = 5, spacing = "merl" },\n'
        '  { name = "theta_d", values_deg = [10.0, 30.0] },\n'
        '  { name = "phi_d", values_deg = [90.0] },\n]\n'
    )
    spec = load_plan(plan_file(tmp_path, body))
    th, _, td, pd = half_diff_from_directions(spec.wi, spec.wo)
    expected = 80.0 * (np.arange(5) / 4) ** 2
    np.testing.assert_allclose(np.degrees(th[::2]), expected, atol=1e-9)
    np.testing.assert_allclose(np.degrees(td), np.tile([10.0, 30.0], 5), atol=1e-9)
    np.testing.assert_allclose(np.degrees(pd), 90.0, atol=1e-9)


def test_list_and_grid_schemes_give_the_directions_asked_for(tmp_path: Path) -> None:
    body = '[sampling]\nscheme = "list"\npairs_deg = [[30.0, 45.0, 60.0, 200.0]]\n'
    spec = load_plan(plan_file(tmp_path, body))
    np.testing.assert_allclose(spec.wi[0], spherical_to_cartesian(*np.radians([30.0, 45.0])))
    np.testing.assert_allclose(spec.wo[0], spherical_to_cartesian(*np.radians([60.0, 200.0])))
    text = grid(
        'name = "theta_o", values_deg = [10.0, 20.0]',
        'name = "theta_i", count = 3, start_deg = 0.0, stop_deg = 40.0',
    )
    spec = load_plan(plan_file(tmp_path, text))
    # Outer axis first: theta_o varies slowest.
    theta_o = np.degrees(np.arccos(np.clip(spec.wo[:, 2], -1, 1)))
    theta_i = np.degrees(np.arccos(np.clip(spec.wi[:, 2], -1, 1)))
    np.testing.assert_allclose(theta_o, [10, 10, 10, 20, 20, 20], atol=1e-6)
    np.testing.assert_allclose(theta_i, [0, 20, 40, 0, 20, 40], atol=1e-6)


# --------------------------------------------------------------------------- bad plan files


def plan_error(path: Path) -> str:
    with pytest.raises(ConfigError) as caught:
        load_plan(path)
    message = str(caught.value)
    assert "\n" not in message, "a ConfigError is one line"
    assert message.startswith(f"{path}: "), "a ConfigError names the file first"
    return message


AXIS_I = 'name = "theta_i", values_deg = [0.0, 30.0]'
AXIS_O = 'name = "theta_o", start_deg = 0.0, stop_deg = 80.0, step_deg = 10.0'


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        (grid(AXIS_I, AXIS_O) + "colour = 1\n", "symmetry.colour: unknown key 'colour'; accepted"),
        (grid(AXIS_I), "sampling.axes: missing axis theta_o; a grid needs theta_i, theta_o"),
        (grid(AXIS_I, AXIS_I, AXIS_O), "sampling.axes[1].name: axis 'theta_i' is already"),
        (
            grid('name = "theta_x", values_deg = [1.0]', AXIS_O),
            "sampling.axes[0].name: expected 'theta_i', 'phi_i', 'theta_o' or 'phi_o'",
        ),
        (
            grid('name = "theta_i", values_deg = [0.0, 200.0]', AXIS_O),
            "sampling.axes[0]: theta_i values must lie within [0, 180] degrees (got 200.0)",
        ),
        (
            grid(AXIS_I, 'name = "theta_o", start_deg = 50.0, stop_deg = 10.0, step_deg = 5.0'),
            "sampling.axes[1].stop_deg: stop_deg 10 is below start_deg 50",
        ),
        (
            grid(
                AXIS_I,
                'name = "theta_o", start_deg = 0.0, stop_deg = 10.0, step_deg = 5.0, count = 3',
            ),
            "give exactly one of step_deg and count",
        ),
        (
            grid(
                AXIS_I,
                'name = "theta_o", start_deg = 0.0, stop_deg = 10.0, step_deg = 5.0, '
                'spacing = "merl"',
            ),
            "spacing = 'merl' needs count",
        ),
        (
            grid(AXIS_I, 'name = "theta_o", start_deg = 0.0, stop_deg = 80.0, step_deg = 0.0'),
            "sampling.axes[1].step_deg: expected a number > 0",
        ),
        (
            grid(
                AXIS_I,
                'name = "theta_o", start_deg = 0.0, stop_deg = 80.0, count = 3000',
                'name = "phi_o", start_deg = 0.0, stop_deg = 359.0, count = 3000',
            ),
            "the axes make 18000000 direction pairs; accepted: at most 2000000",
        ),
        ('[sampling]\nscheme = "spiral"\n', "sampling.scheme: unknown scheme 'spiral'; accepted:"),
        (
            '[sampling]\nscheme = "list"\npairs_deg = [[10.0, 0.0, 20.0]]\n',
            "sampling.pairs_deg[0]: expected",
        ),
        (
            '[sampling]\nscheme = "list"\npairs_deg = [[10.0, 0.0, 200.0, 0.0]]\n',
            "sampling.pairs_deg[0][2]: theta_o must lie within [0, 180] degrees (got 200.0)",
        ),
        (
            grid(AXIS_I, AXIS_O) + "[timing]\nframes_per_pose = 0\n",
            "timing.frames_per_pose: expected an integer 1..100",
        ),
        (
            grid(AXIS_I, AXIS_O) + "[timing]\nsettle_s = -1\n",
            "timing.settle_s: expected a number in [0, 60]",
        ),
        (
            grid(AXIS_I, AXIS_O) + '[ordering]\norder = "random"\n',
            "ordering.order: expected 'optimised' (shortest move time found) or 'raster'",
        ),
    ],
)
def test_bad_plan_files_give_one_line_errors(tmp_path: Path, body: str, fragment: str) -> None:
    assert fragment in plan_error(plan_file(tmp_path, body))


def test_shipped_plan_files_document_their_keys() -> None:
    readme = (PLANS / "README.md").read_text(encoding="utf-8")
    for key in (
        "scheme", "axes", "start_deg", "stop_deg", "step_deg", "count", "spacing", "values_deg",
        "pairs_deg", "isotropic", "reciprocal", "mirror", "settle_s", "exposure_s",
        "frames_per_pose", "frame_overhead_s", "order", "neighbours", "bound_iterations",
    ):  # fmt: skip
        assert f"`{key}`" in readme, key
    for reduction in REDUCTIONS:
        assert reduction in readme
    for plan in ("quick.toml", "full.toml"):
        assert load_plan(PLANS / plan).name == plan.removesuffix(".toml")


def test_joint_order_of_the_reference_matches_the_rig() -> None:
    assert RIG.joint_names == ORDER
