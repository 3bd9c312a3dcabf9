"""Shutter budgeting: the ledger, the exposure planner and the scheduler, as specifications.

The planner is checked against an independent computation: SNR from
``SensorModel.variance`` itself (not the planner's electron formula), the
signal that reaches the target found by bisection, and the smallest number of
frames from the definition (one frame measures rates within a factor D at the
target, so n frames cover at most D^n).
"""

from __future__ import annotations

import math
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from support.rig_check import PLANS, SIM_RIG

from gonio import capture
from gonio.calibration import Calibration, Intrinsics, LightReference, SensorModel
from gonio.capture import (
    Bracket,
    ExposurePlanner,
    Prior,
    Scheduler,
    ShutterLedger,
    expected_rates,
    ledger_path,
    priority_scores,
    sample_points,
)
from gonio.errors import BudgetError, CaptureError, ConfigError, DataError
from gonio.plan import PlanSpec, build_plan, plan_from_files
from gonio.rig import Rig, separation

# The simulated scenes' sensor: 1.8 e/DN over 16383 - 512 DN of full scale, 3 e read noise.
SENSOR = SensorModel(iso_reference=100, gain_e=1.8 * (16383 - 512), read_noise_e=3.0)
# Their light: responsivity x intensity / d^2 / (gain x full scale), about 280 /s per 1/sr.
E_RGB = (280.0, 308.0, 252.0)
GOLD = Prior(
    "ggx",
    {"alpha": 0.2, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
    {"fresnel": "conductor"},
)
MATTE = Prior("oren-nayar", {"rho": 0.8, "roughness": 0.5})


def calibration(e_ref: tuple[float, ...] = E_RGB) -> Calibration:
    return Calibration(
        intrinsics=Intrinsics(640, 480, 5833.0, 5833.0, 320.0, 240.0),
        light=LightReference(e_ref, 0.5),
        sensor=SENSOR,
    )


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.from_toml(SIM_RIG)


@pytest.fixture
def ledger(tmp_path: Path) -> ShutterLedger:
    book = ShutterLedger(tmp_path / "ledger.sqlite")
    yield book
    book.close()


# =========================================================================== the ledger


def test_ledger_path_is_explicit_then_environment_then_the_user_data_folder(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import platformdirs

    monkeypatch.delenv(capture.LEDGER_ENV, raising=False)
    default = platformdirs.user_data_path("gonio", appauthor=False) / "shutter-ledger.sqlite"
    assert ledger_path() == default
    monkeypatch.setenv(capture.LEDGER_ENV, str(tmp_path / "env.sqlite"))
    assert ledger_path() == tmp_path / "env.sqlite"
    assert ledger_path(tmp_path / "cli.sqlite") == tmp_path / "cli.sqlite"
    monkeypatch.setenv(capture.LEDGER_ENV, "")
    assert ledger_path() == default


def test_only_the_default_ledger_folder_is_created(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv(capture.LEDGER_ENV, raising=False)
    default = tmp_path / "data" / "gonio" / "shutter-ledger.sqlite"
    monkeypatch.setattr(capture, "_default_ledger", lambda: default)
    ShutterLedger().close()
    assert default.is_file()
    with pytest.raises(ConfigError, match=r"--ledger .*missing.*: folder .* does not exist"):
        ShutterLedger(tmp_path / "missing" / "ledger.sqlite")
    monkeypatch.setenv(capture.LEDGER_ENV, str(tmp_path / "typo" / "l.sqlite"))
    with pytest.raises(ConfigError, match=r"GONIO_LEDGER=.*does not exist"):
        ShutterLedger()


def test_ledger_is_a_durable_wal_database(tmp_path: Path) -> None:
    path = tmp_path / "ledger.sqlite"
    with ShutterLedger(path) as ledger:
        # FULL: a commit is on disk, not only in the OS cache, before record() returns.
        assert ledger._db.execute("PRAGMA synchronous").fetchone()[0] == 2
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA user_version").fetchone()[0] == capture.SCHEMA_VERSION
    db.close()


def test_mechanical_actuations_count_against_rated_life(ledger: ShutterLedger) -> None:
    ledger.register("CAM-1", 1000)
    for frame in range(5):
        ledger.record("CAM-1", "run-a", 0, frame)
    body = ledger.body("CAM-1")
    assert (body.actuations, body.remaining) == (5, 995)
    assert body.percent_used == pytest.approx(0.5)
    assert body.as_dict()["actuations"] == 5


def test_electronic_shutters_are_recorded_but_do_not_wear(ledger: ShutterLedger) -> None:
    ledger.register("MIRRORLESS", 1000, "electronic")
    ledger.register("DSLR", 1000, "mechanical")
    for frame in range(3):
        ledger.record("MIRRORLESS", "run-e", 0, frame)
    ledger.record("DSLR", "run-e", 1, 0, shutter="electronic")  # its silent mode
    ledger.record("DSLR", "run-e", 1, 1)
    mirrorless, dslr = ledger.body("MIRRORLESS"), ledger.body("DSLR")
    assert (mirrorless.actuations, mirrorless.electronic, mirrorless.remaining) == (0, 3, 1000)
    assert (dslr.actuations, dslr.electronic, dslr.mechanical) == (1, 1, 1)
    assert len(ledger.run_actuations("run-e")) == 5


def test_set_count_is_a_dated_adjustment_that_keeps_the_history(ledger: ShutterLedger) -> None:
    ledger.register("CAM-1", 150_000)
    ledger.record("CAM-1", "run-a", 0, 0)
    ledger.record("CAM-1", "run-a", 0, 1)
    body = ledger.set_count("CAM-1", 12_000, "read from the camera's menu")
    assert body.actuations == 12_000
    ledger.record("CAM-1", "run-b", 0, 0)
    assert ledger.body("CAM-1").actuations == 12_001
    ledger.set_count("CAM-1", 11_990)
    first, second = ledger.adjustments("CAM-1")
    assert (first.reading, first.before, first.note) == (12_000, 2, "read from the camera's menu")
    assert (second.reading, second.before) == (11_990, 12_001)
    assert first.date.endswith("Z")
    assert ledger.body("CAM-1").actuations == 11_990
    assert len(ledger.run_actuations("run-a")) == 2, "history is never deleted"


def test_register_twice_corrects_the_body_and_keeps_its_count(ledger: ShutterLedger) -> None:
    first = ledger.register("CAM-1", 100_000)
    ledger.record("CAM-1", "run-a", 0, 0)
    again = ledger.register("CAM-1", 200_000, "electronic")
    assert (again.rated_life, again.shutter, again.mechanical) == (200_000, "electronic", 1)
    assert again.registered == first.registered
    assert ledger.ensure_body("CAM-1", 5, "mechanical").rated_life == 200_000
    assert ledger.ensure_body("NEW", 5, "mechanical").rated_life == 5


def test_run_and_pose_queries_and_arrivals(ledger: ShutterLedger) -> None:
    ledger.register("CAM-1", 1000)
    ids = {(p, f): ledger.record("CAM-1", "run-a", p, f) for p in range(3) for f in range(2)}
    other = ledger.record("CAM-1", "run-b", 0, 0)
    ledger.mark_arrived(ids[(1, 0)], "run-a/pose-1-0.dng")
    pose = ledger.pose_actuations("run-a", 1)
    assert [(a.pose, a.frame) for a in pose] == [(1, 0), (1, 1)]
    assert [(a.arrived, a.file) for a in pose] == [(True, "run-a/pose-1-0.dng"), (False, None)]
    assert [a.id for a in ledger.run_actuations("run-a")] == sorted(ids.values())
    assert [a.id for a in ledger.run_actuations("run-b")] == [other]
    assert ledger.pose_actuations("run-a", 7) == ()
    with pytest.raises(DataError, match="no actuation"):
        ledger.mark_arrived(other + 100, "x.dng")


def test_a_trigger_is_committed_before_the_shutter_is_released(
    ledger: ShutterLedger, tmp_path: Path
) -> None:
    """A camera that fires and then delivers no file still costs an actuation."""
    ledger.register("CAM-1", 1000)
    seen: list[int] = []

    class CameraThatLosesTheFile:
        serial = "CAM-1"
        shutter = "mechanical"

        def capture(self, exposure_s, iso, path, on_trigger):  # type: ignore[no-untyped-def]
            on_trigger()
            # A second connection, as another process would, sees the row already on disk.
            with ShutterLedger(ledger.path) as reader:
                seen.extend(a.id for a in reader.run_actuations("run-a"))
            raise CaptureError("the file never arrived")

    trigger = ledger.trigger("CAM-1", "run-a", 4, 0)
    with pytest.raises(CaptureError):
        CameraThatLosesTheFile().capture(0.01, 100, tmp_path / "x.dng", trigger)
    assert seen == [trigger.actuation_id]
    (actuation,) = ledger.pose_actuations("run-a", 4)
    assert (actuation.arrived, actuation.shutter) == (False, "mechanical")
    assert ledger.body("CAM-1").actuations == 1


def test_unknown_bodies_and_bad_values_are_refused(ledger: ShutterLedger) -> None:
    with pytest.raises(ConfigError, match="'GHOST' is not registered"):
        ledger.record("GHOST", "run", 0, 0)
    with pytest.raises(ConfigError, match="rated life"):
        ledger.register("CAM-1", 0)
    with pytest.raises(ConfigError, match="shutter"):
        ledger.register("CAM-1", 10, "rolling")  # type: ignore[arg-type]
    ledger.register("CAM-1", 10)
    with pytest.raises(ConfigError, match="count"):
        ledger.set_count("CAM-1", -1)
    assert ledger.run_actuations("run") == ()


def test_a_file_that_is_not_a_ledger_is_refused(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"this is not a database" * 100)
    with pytest.raises(ConfigError, match="not a usable gonio shutter ledger"):
        ShutterLedger(garbage)
    other = tmp_path / "other.sqlite"
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE runs (id INTEGER)")
    db.commit()
    db.close()
    with pytest.raises(ConfigError, match="not a gonio shutter ledger"):
        ShutterLedger(other)
    with pytest.raises(ConfigError, match="is a folder"):
        ShutterLedger(tmp_path)


_RECORD_FOREVER = """
import sys
from gonio.capture import ShutterLedger
ledger = ShutterLedger(sys.argv[1])
ledger.register("KILL-1", 100000)
frame = 0
while True:
    print(ledger.record("KILL-1", "run-k", frame // 3, frame % 3), flush=True)
    frame += 1
"""


def test_every_returned_actuation_survives_sigkill(tmp_path: Path) -> None:
    path = tmp_path / "ledger.sqlite"
    returned: list[int] = []
    for kill_after in (3, 17):
        with subprocess.Popen(
            [sys.executable, "-c", _RECORD_FOREVER, str(path)],
            stdout=subprocess.PIPE,
            text=True,
        ) as proc:
            guard = threading.Timer(60.0, proc.kill)  # a hung child fails the test, never hangs it
            guard.start()
            try:
                assert proc.stdout is not None
                for mine, line in enumerate(proc.stdout, start=1):
                    returned.append(int(line))
                    if mine == kill_after:
                        proc.send_signal(signal.SIGKILL)
                        break
                proc.wait(timeout=60)
                returned.extend(int(x) for x in proc.stdout.read().split())
            finally:
                guard.cancel()
        assert proc.returncode == -signal.SIGKILL
    with ShutterLedger(path) as ledger:
        stored = {a.id for a in ledger.run_actuations("run-k")}
        assert set(returned) <= stored
        assert len(stored) - len(returned) <= 2, "at most one unreported commit per kill"
        assert ledger.body("KILL-1").actuations == len(stored)
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()


# =========================================================================== the planner


def independent_snr(signal_: np.ndarray, iso: float) -> np.ndarray:
    """SNR straight from the calibration's noise model."""
    s = np.asarray(signal_, dtype=np.float64)
    return s / np.sqrt(SENSOR.variance(s, iso))


def independent_target_signal(target: float, iso: float) -> float:
    """The normalised signal whose SNR is ``target``, by bisection in log space."""
    lo, hi = -40.0, 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if independent_snr(np.array(math.exp(mid)), iso) < target:
            lo = mid
        else:
            hi = mid
    return math.exp(hi)


def assert_bracket_covers(
    bracket: Bracket, rates: np.ndarray, *, top: float = 0.8, target: float = 50.0
) -> None:
    """Every lit patch-channel is unsaturated and at the target SNR in some frame."""
    r = np.asarray(rates, dtype=np.float64).reshape(-1)
    r = r[r > 0]
    k = bracket.iso / SENSOR.iso_reference
    s = r[:, None] * np.array(bracket.exposures)[None, :] * k
    ok = (s <= top) & (independent_snr(s, bracket.iso) >= target * (1 - 1e-9))
    assert ok.any(axis=1).all(), bracket.describe()


def fewest_frames(rates: np.ndarray, *, top: float = 0.8, target: float = 50.0, iso=100) -> int:
    """n from the definition: one frame spans a factor D = top / s_T of rates at the target."""
    r = np.asarray(rates).reshape(-1)
    r = r[r > 0]
    frame_range = top / independent_target_signal(target, iso)
    return max(1, math.ceil(math.log(r.max() / r.min()) / math.log(frame_range) - 1e-9))


def sweep_plan(rig: Rig, theta_i_deg: float) -> object:
    """Plane of incidence: light at theta_i, camera from -80 to 80 deg in 5 deg steps."""
    theta_o = np.radians(np.arange(-80.0, 80.1, 5.0))
    t = math.radians(theta_i_deg)
    wi = np.tile([math.sin(t), 0.0, math.cos(t)], (len(theta_o), 1))
    wo = np.stack([np.sin(theta_o), np.zeros_like(theta_o), np.cos(theta_o)], axis=-1)
    return build_plan(rig, PlanSpec("sweep", "plane", wi, wo, order="raster"), bound=False)


def mirror_deviation_deg(plan) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.degrees(separation(plan.wo, plan.wi * np.array([-1.0, -1.0, 1.0])))


def test_the_planner_signal_model_matches_the_calibration_noise_model() -> None:
    for iso in (100, 400):
        planner = ExposurePlanner(SENSOR, iso=iso)
        s = np.geomspace(1e-6, 1.0, 13)
        np.testing.assert_allclose(planner.snr(s), independent_snr(s, iso), rtol=1e-12)
        assert planner.min_signal == pytest.approx(independent_target_signal(50.0, iso), rel=1e-9)
    assert ExposurePlanner(SENSOR).frame_range == pytest.approx(9.109, rel=1e-3)
    step = 1.0 / (16383 - 512)
    quantised = ExposurePlanner(SENSOR, quantisation_step=step)
    s = np.geomspace(1e-5, 1.0, 7)
    variance = SENSOR.variance(s, 100) + step * step / 12.0
    np.testing.assert_allclose(quantised.snr(s), s / np.sqrt(variance), rtol=1e-12)


def test_a_matte_sample_takes_one_frame_at_every_pose(rig: Rig) -> None:
    planner = ExposurePlanner(SENSOR)
    for theta_i in (0.0, 45.0, 70.0):
        plan = sweep_plan(rig, theta_i)
        for size in (0.03, 0.08):
            points = sample_points(size)
            brackets = planner.for_plan(plan, MATTE, calibration((280.0,)), points)
            assert [b.frames for b in brackets] == [1] * plan.poses
            rates = expected_rates(MATTE, calibration((280.0,)), rig, plan.joints, points)
            for bracket, r in zip(brackets, rates, strict=True):
                assert bracket.reached, bracket.describe()
                assert_bracket_covers(bracket, r)


def test_a_gold_lobe_takes_more_frames_only_around_its_specular_peak(rig: Rig) -> None:
    """Gold-like GGX (alpha 0.2, conductor Fresnel), RGB, in the plane of incidence.

    Extra frames go where the lobe's range *across the sample* exceeds one
    frame's usable range: on its steep flank.  That needs a sample wide against
    the lobe: at 80 mm (about +-4.6 deg seen from the arms) it happens; at the
    shipped scenes' 30 mm the lobe is wider than the sample, the range within a
    pose stays below 5 (mostly the ratio between channels) and one frame
    suffices everywhere.
    """
    planner = ExposurePlanner(SENSOR)
    cal = calibration()
    plan = sweep_plan(rig, 45.0)
    deviation = mirror_deviation_deg(plan)
    wide = sample_points(0.08)
    brackets = planner.for_plan(plan, GOLD, cal, wide)
    frames = np.array([b.frames for b in brackets])
    assert frames.max() >= 2
    assert np.all(deviation[frames > 1] < 50.0), "more frames only around the lobe"
    assert np.all(frames[deviation > 50.0] == 1)
    rates = expected_rates(GOLD, cal, rig, plan.joints, wide)
    for bracket, r in zip(brackets, rates, strict=True):
        assert bracket.reached, bracket.describe()
        assert_bracket_covers(bracket, r)
        assert bracket.frames == fewest_frames(r), "the smallest bracket that covers"
    narrow = planner.for_plan(plan, GOLD, cal, sample_points(0.03))
    assert [b.frames for b in narrow] == [1] * plan.poses


def test_brackets_cover_wide_ranges_with_the_fewest_frames() -> None:
    planner = ExposurePlanner(SENSOR, max_frames=12, exposure_max=120.0)
    with np.errstate(all="raise"):
        for low, high in ((1e-2, 1e3), (2.0**-10, 2.0**10), (5.0, 5.0 * 9.0), (5.0, 5.0 * 9.2)):
            rates = np.geomspace(low, high, 97)
            bracket = planner.plan(rates)
            assert bracket.reached, bracket.describe()
            assert bracket.frames == fewest_frames(rates)
            assert_bracket_covers(bracket, rates)
            assert list(bracket.exposures) == sorted(bracket.exposures)
            assert bracket.scene_stops == pytest.approx(math.log2(high / low))


def test_higher_iso_narrows_a_frame_and_still_covers() -> None:
    planner = ExposurePlanner(SENSOR, iso=400)
    rates = np.geomspace(1.0, 30.0, 25)
    bracket = planner.plan(rates)
    assert bracket.iso == 400
    assert (
        bracket.frames == fewest_frames(rates, iso=400) > ExposurePlanner(SENSOR).plan(rates).frames
    )
    assert_bracket_covers(bracket, rates)


def test_a_range_beyond_the_frame_limit_keeps_the_bright_end_and_says_so() -> None:
    planner = ExposurePlanner(SENSOR, max_frames=2)
    with np.errstate(all="raise"):
        rates = np.geomspace(1e-2, 1e3, 50)
        bracket = planner.plan(rates)
    assert bracket.frames == 2
    assert bracket.frames_needed == fewest_frames(rates) == 6
    assert set(bracket.issues) == {"frame-limit", "below-target"}
    assert bracket.saturated == 0.0, "nothing is lost to saturation"
    assert 0.0 < bracket.worst_snr < 50.0


@pytest.mark.parametrize(
    "rates",
    [np.zeros(81), np.zeros((81, 3)), np.array([0.0, 0.0, 0.0, 0.0])],
    ids=["black sample", "nothing lit, RGB", "four dark patches"],
)
def test_a_dark_pose_gets_one_long_frame_and_is_flagged(rates: np.ndarray) -> None:
    planner = ExposurePlanner(SENSOR, exposure_max=2.0)
    with np.errstate(all="raise"):
        bracket = planner.plan(rates)
    assert bracket.exposures == (2.0,)
    assert bracket.issues == ("dark",)
    assert (bracket.worst_snr, bracket.scene_stops, bracket.ignored) == (0.0, 0.0, rates.size)


def test_a_black_prior_through_the_rig_is_dark(rig: Rig) -> None:
    plan = sweep_plan(rig, 30.0)
    black = Prior("lambert", {"rho": 0.0})
    with np.errstate(all="raise"):
        brackets = ExposurePlanner(SENSOR).for_plan(
            plan, black, calibration((280.0,)), sample_points(0.03)
        )
    assert {b.issues for b in brackets} == {("dark",)}


def test_limits_that_make_the_target_unreachable_are_reported_not_hidden() -> None:
    planner = ExposurePlanner(SENSOR, exposure_min=1e-3, exposure_max=0.1)
    with np.errstate(all="raise"):
        too_bright = planner.plan(np.array([1e4, 2e4]))
        too_dim = planner.plan(np.array([1e-2, 2e-2]))
        both = planner.plan(np.array([1e-300, 1.0, 1e300]))
    assert too_bright.issues == ("saturated",)
    assert too_bright.exposures == (pytest.approx(1e-3),)
    assert too_bright.saturated == 1.0
    assert too_dim.issues == ("below-target",)
    assert too_dim.exposures == (pytest.approx(0.1),)
    assert 0 < too_dim.worst_snr < 50
    assert {"saturated", "below-target"} <= set(both.issues)
    assert all(1e-3 - 1e-15 <= t <= 0.1 + 1e-15 for t in both.exposures)
    assert all(math.isfinite(x) for x in (both.worst_snr, both.scene_stops, both.saturated))


def test_a_relative_floor_ignores_patches_that_do_not_matter() -> None:
    rates = np.concatenate([np.full(10, 50.0), np.full(3, 1e-4)])
    assert ExposurePlanner(SENSOR).plan(rates).frames > 1
    bracket = ExposurePlanner(SENSOR, relative_floor=1e-3).plan(rates)
    assert (bracket.frames, bracket.ignored, bracket.issues) == (1, 3, ())


def test_bad_planner_settings_and_rates_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"one frame gives at most SNR 1\d\d"):
        ExposurePlanner(SENSOR, target_snr=500.0)
    with pytest.raises(ConfigError, match="exposure limits"):
        ExposurePlanner(SENSOR, exposure_min=2.0, exposure_max=1.0)
    with pytest.raises(ConfigError, match="usable top"):
        ExposurePlanner(SENSOR, usable_top=1.5)
    planner = ExposurePlanner(SENSOR)
    for bad in (np.array([1.0, np.nan]), np.array([1.0, -1.0]), np.array([np.inf])):
        with pytest.raises(ValueError, match="finite and >= 0"):
            planner.plan(bad)


def test_prior_channels_must_match_the_calibration(rig: Rig) -> None:
    plan = sweep_plan(rig, 30.0)
    with pytest.raises(ConfigError, match="3 channels and the calibration 2"):
        expected_rates(GOLD, calibration((1.0, 2.0)), rig, plan.joints[:2], sample_points(0.03))
    grey = expected_rates(MATTE, calibration(), rig, plan.joints[0], sample_points(0.03, 3))
    assert grey.shape == (9, 3)
    np.testing.assert_allclose(grey[:, 1] / grey[:, 0], 308.0 / 280.0)


def test_any_object_with_eval_is_a_prior(rig: Rig) -> None:
    class LiveFitSnapshot:
        def eval(self, wi, wo):  # type: ignore[no-untyped-def]
            return np.full((len(wi), 1), 0.1)

    plan = sweep_plan(rig, 30.0)
    rates = expected_rates(LiveFitSnapshot(), calibration((280.0,)), rig, plan.joints[3], [[0, 0]])
    nf = rig.near_field(np.zeros((1, 2)), plan.joints[3])
    expected = 0.1 * 280.0 * (0.5 / nf.light_distance[0]) ** 2 * nf.wi[0, 2]
    assert rates[0, 0] == pytest.approx(expected)


# =========================================================================== the scheduler


@pytest.fixture(scope="module")
def quick():  # type: ignore[no-untyped-def]
    return plan_from_files(SIM_RIG, PLANS / "quick.toml", bound=False)


@pytest.fixture
def body(ledger: ShutterLedger) -> ShutterLedger:
    ledger.register("SIM-0001", 100_000)
    return ledger


def test_a_schedule_within_budget_states_cost_life_and_duration(body, quick) -> None:  # type: ignore[no-untyped-def]
    body.set_count("SIM-0001", 1_000)
    schedule = Scheduler(body, "SIM-0001", budget=10_000).schedule(quick)
    assert schedule.actuations == quick.actuations == 3 * quick.poses
    assert schedule.remaining_after == 100_000 - 1_000 - quick.actuations
    assert schedule.duration_s == pytest.approx(quick.total_s)
    assert [p.index for p in schedule.poses] == list(range(quick.poses))
    assert schedule.dropped == ()
    text = schedule.summary()
    for fragment in (f"{quick.actuations:,}", "budget 10,000", f"{schedule.remaining_after:,}"):
        assert fragment in text


def test_an_over_budget_run_is_refused_with_the_numbers(body, quick) -> None:  # type: ignore[no-untyped-def]
    cost = quick.actuations
    with pytest.raises(BudgetError) as info:
        Scheduler(body, "SIM-0001", budget=cost - 1).schedule(quick)
    message = str(info.value)
    assert f"needs {cost:,} shutter actuations" in message
    assert f"budget {cost - 1:,}" in message
    assert "100,000 of 100,000 rated actuations left" in message
    assert "\n" not in message


def test_the_remaining_rated_life_limits_only_a_mechanical_shutter(ledger, quick) -> None:  # type: ignore[no-untyped-def]
    ledger.register("WORN", 100_000)
    ledger.set_count("WORN", 100_000 - 50)
    with pytest.raises(BudgetError, match="has 50 of 100,000 rated actuations left"):
        Scheduler(ledger, "WORN").schedule(quick)
    ledger.register("SILENT", 100_000, "electronic")
    ledger.set_count("SILENT", 100_000 - 50)
    schedule = Scheduler(ledger, "SILENT").schedule(quick)
    assert schedule.actuations == quick.actuations
    assert schedule.remaining_after == 50
    assert "does not wear" in schedule.summary()


def variable_brackets(n: int, seed: int = 0) -> list[Bracket]:
    frames = np.random.default_rng(seed).integers(1, 5, n)
    return [Bracket.fixed(0.01, int(f), 100) for f in frames]


@pytest.mark.parametrize("policy", ["coarsen", "priority"])
def test_each_policy_keeps_within_budget_and_reports_what_it_dropped(body, quick, policy) -> None:  # type: ignore[no-untyped-def]
    brackets = variable_brackets(quick.poses)
    cost = sum(b.frames for b in brackets)
    for budget in (4, 9, 23, cost // 2, cost - 1):
        schedule = Scheduler(body, "SIM-0001", budget=budget, policy=policy).schedule(
            quick, brackets
        )
        assert 0 < schedule.actuations <= budget
        kept = [p.index for p in schedule.poses]
        assert kept == sorted(kept), "kept poses run in the plan's execution order"
        assert sorted(kept + list(schedule.dropped)) == list(range(quick.poses))
        assert schedule.planned_actuations == cost
        assert schedule.thinning
        assert f"dropped {len(schedule.dropped):,} poses" in schedule.summary()
        assert all(p.bracket is brackets[p.index] for p in schedule.poses)


def test_a_policy_that_can_keep_no_pose_refuses(body, quick) -> None:  # type: ignore[no-untyped-def]
    brackets = [Bracket.fixed(0.01, 3, 100)] * quick.poses
    with pytest.raises(BudgetError, match="not one pose fits"):
        Scheduler(body, "SIM-0001", budget=2, policy="coarsen").schedule(quick, brackets)


def test_coarsen_thins_evenly_in_raster_order(body, quick) -> None:  # type: ignore[no-untyped-def]
    brackets = [Bracket.fixed(0.01, 1, 100)] * quick.poses
    raster_rank = np.argsort(np.argsort(quick.grid_index))
    for budget in (5, 11, 17):
        schedule = Scheduler(body, "SIM-0001", budget=budget, policy="coarsen").schedule(
            quick, brackets
        )
        assert schedule.actuations == budget, "the largest even thinning that fits"
        ranks = np.sort(raster_rank[[p.index for p in schedule.poses]])
        gaps = np.diff(ranks)
        assert gaps.max() - gaps.min() <= 1


def test_dropping_poses_reroutes_and_retimes_the_moves(body, quick) -> None:  # type: ignore[no-untyped-def]
    schedule = Scheduler(body, "SIM-0001", budget=30, policy="coarsen").schedule(quick)
    rig = quick.rig
    stops = [schedule.poses[0].joints]
    for pose in schedule.poses[1:]:
        stops.extend(pose.vias)
        stops.append(pose.joints)
    q = np.array(stops)
    assert rig.path_clear(q[:-1], q[1:]).clear.all()
    assert schedule.move_s == pytest.approx(float(np.sum(rig.move_time(q[:-1], q[1:]))))
    assert schedule.settle_s == pytest.approx((len(q) - 1) * quick.spec.settle)
    assert schedule.move_s < quick.ordered.move


def test_priority_keeps_specular_retro_and_grazing_poses_over_mid_range_ones(
    body: ShutterLedger, rig: Rig
) -> None:
    def direction(theta_deg: float, phi_deg: float) -> list[float]:
        t, p = math.radians(theta_deg), math.radians(phi_deg)
        return [math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)]

    special = [
        (30, 0, 30, 180),  # specular
        (50, 0, 48, 180),  # near specular
        (40, 0, 53, 0),  # 13 deg from retroreflection, the rig's closest is 12
        (20, 0, 82, 90),  # grazing view
        (84, 0, 30, 90),  # grazing light
    ]
    mid = [(30, 0, 30, 90), (20, 0, 40, 60), (40, 0, 20, 120), (35, 0, 45, 90), (10, 0, 50, 45)]
    pairs = mid[:2] + special[:2] + mid[2:] + special[2:]
    wi = np.array([direction(a, b) for a, b, _, _ in pairs])
    wo = np.array([direction(c, d) for _, _, c, d in pairs])
    plan = build_plan(rig, PlanSpec("priority", "list", wi, wo, order="raster"), bound=False)
    assert plan.poses == len(pairs)
    scores = priority_scores(plan.wi, plan.wo, retro_gap=rig.min_retro_separation)
    is_special = np.isin(plan.grid_index, [2, 3, 7, 8, 9])
    assert scores[is_special].min() > 0.5 > scores[~is_special].max()
    brackets = [Bracket.fixed(0.01, 2, 100)] * plan.poses
    schedule = Scheduler(body, "SIM-0001", budget=10, policy="priority").schedule(plan, brackets)
    kept = {p.index for p in schedule.poses}
    assert kept == set(np.flatnonzero(is_special).tolist())
    assert schedule.actuations == 10
    kept_scores = [p.score for p in schedule.poses]
    assert min(kept_scores) >= max(scores[list(schedule.dropped)])


def test_a_resume_schedules_what_is_left_and_counts_what_was_spent(body, quick) -> None:  # type: ignore[no-untyped-def]
    done = range(10)
    budget = quick.actuations
    schedule = Scheduler(body, "SIM-0001", budget=budget).schedule(quick, done=done, spent=30)
    assert [p.index for p in schedule.poses] == list(range(10, quick.poses))
    assert schedule.skipped == tuple(range(10))
    assert schedule.actuations == budget - 30
    with pytest.raises(BudgetError, match="31 already spent by this run"):
        Scheduler(body, "SIM-0001", budget=budget).schedule(quick, done=done, spent=31)


def test_scheduler_settings_are_checked(body, quick) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(
        ConfigError, match="over-budget policy: accepted: refuse, coarsen, priority"
    ):
        Scheduler(body, "SIM-0001", policy="random")
    with pytest.raises(ConfigError, match="budget"):
        Scheduler(body, "SIM-0001", budget=-1)
    with pytest.raises(ConfigError, match="'OTHER' is not registered"):
        Scheduler(body, "OTHER").schedule(quick)
    with pytest.raises(ConfigError, match="one per pose"):
        Scheduler(body, "SIM-0001").schedule(quick, [Bracket.fixed(0.01, 1, 100)])
    with pytest.raises(DataError, match="pose 99 is marked done"):
        Scheduler(body, "SIM-0001").schedule(quick, done=[99])


def test_planned_brackets_flow_into_the_schedule(body, quick) -> None:  # type: ignore[no-untyped-def]
    brackets = ExposurePlanner(SENSOR).for_plan(quick, GOLD, calibration(), sample_points(0.03))
    schedule = Scheduler(body, "SIM-0001").schedule(quick, brackets)
    assert schedule.actuations == sum(b.frames for b in brackets) == quick.poses
    assert schedule.exposure_s == pytest.approx(sum(sum(b.exposures) for b in brackets))
    assert schedule.as_dict()["frames"] == [1] * quick.poses
