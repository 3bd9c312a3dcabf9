"""Acquisition end to end on the simulated rig: real driver, emulator, camera, LibRaw, SQLite."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.cli import gonio

from gonio import acquire
from gonio.capture import Bracket, ExposurePlanner, Prior, ShutterLedger, sample_points
from gonio.errors import BudgetError, ServoHardwareError
from gonio.plan import build_plan, load_plan
from gonio.rig import Rig
from gonio.store import RunStore
from sim.scene import load_scene, true_calibration

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "configs" / "scenes"
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"

PLAN = """
[plan]
name = "small"
[sampling]
scheme = "list"
pairs_deg = [
    [30.0, 0.0, 30.0, 180.0],
    [30.0, 0.0, 50.0, 180.0],
    [45.0, 0.0, 20.0, 180.0],
    [45.0, 0.0, 45.0, 90.0],
    [60.0, 0.0, 60.0, 180.0],
    [20.0, 0.0, 40.0, 150.0],
    [0.0, 0.0, 0.0, 0.0],
]
[timing]
settle_s = 0.1
exposure_s = 0.001
frames_per_pose = 1
frame_overhead_s = 0.1
"""


def rig_file(
    tmp_path: Path, servo_faults: str = "", camera_faults: str = "", time_scale: float = 40.0
) -> Path:
    text = SIM_RIG.read_text().replace("time_scale = 10.0", f"time_scale = {time_scale}")
    assert f"time_scale = {time_scale}" in text
    if servo_faults:
        text = text.replace(
            '[servos]\nkind = "sim"', f'[servos]\nkind = "sim"\nfaults = {servo_faults}'
        )
    if camera_faults:
        text = text.replace(
            '[camera]\nkind = "sim"', f'[camera]\nkind = "sim"\nfaults = {camera_faults}'
        )
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def plan_file(tmp_path: Path, text: str = PLAN) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return path


def start(tmp_path: Path, rig: Path | None = None, **kw: object) -> acquire.RunOutcome:
    return acquire.start(
        rig_path=rig or rig_file(tmp_path),
        plan_path=kw.pop("plan", None) or plan_file(tmp_path),  # type: ignore[arg-type]
        out=tmp_path / "run",
        scene_path=kw.pop("scene", SCENES / "plastic.toml"),  # type: ignore[arg-type]
        ledger=tmp_path / "ledger.sqlite",
        **kw,  # type: ignore[arg-type]
    )


def test_a_small_plan_measures_the_scene_brdf_with_honest_sigma(tmp_path: Path) -> None:
    outcome = start(tmp_path, prior="scene")
    assert outcome.status == "complete"
    assert outcome.poses_unreachable == 1  # exact retroreflection at the pole
    assert outcome.poses_done == outcome.poses_total == 6
    with RunStore.open(outcome.run, readonly=True) as store:
        samples = store.samples()
        captures = store.captures()
        assert store.integrity_check(verify_files=True) == []
    scene = load_scene(SCENES / "plastic.toml")
    truth = scene.model.eval(samples.wi, samples.wo, scene.params)
    z = (samples.value - truth) / samples.sigma
    assert abs(float(z.mean())) < 0.1
    assert 0.8 < float(np.sqrt(np.mean(z**2))) < 1.25
    # every actuation the ledger holds for this run is a stored frame, and only those
    with ShutterLedger(tmp_path / "ledger.sqlite") as ledger:
        with RunStore.open(outcome.run, readonly=True) as store:
            run_id = store.meta["run_id"]
        assert outcome.actuations_run == len(ledger.run_actuations(run_id)) == len(captures)
        assert ledger.body("SIM-0001").actuations == len(captures)


def test_the_run_folder_holds_what_a_resume_needs(tmp_path: Path) -> None:
    outcome = start(tmp_path)
    run = outcome.run
    assert (run / "inputs" / "rig.toml").read_text() == (tmp_path / "rig.toml").read_text()
    assert (run / "inputs" / "scene.toml").read_text() == (SCENES / "plastic.toml").read_text()
    assert (run / "calibration" / "calibration.toml").exists()
    with RunStore.open(run, readonly=True) as store:
        assert store.scene_text == (SCENES / "plastic.toml").read_text()
        assert "true (simulator)" in (store.calibration_text or "")


def test_an_over_budget_run_is_refused_with_the_numbers(tmp_path: Path) -> None:
    with pytest.raises(BudgetError) as err:
        start(tmp_path, budget=3)
    message = str(err.value)
    assert "6" in message
    assert "3" in message
    assert not (tmp_path / "run").exists()  # nothing half-made is left


@pytest.mark.parametrize("policy", ["coarsen", "priority"])
def test_each_budget_policy_keeps_within_the_budget(tmp_path: Path, policy: str) -> None:
    outcome = start(tmp_path, budget=4, over_budget=policy, prior="scene")
    assert outcome.status == "complete"
    assert outcome.actuations_run <= 4
    assert outcome.poses_done == outcome.poses_total <= 4


def test_a_servo_hardware_error_stops_the_run_cleanly_naming_the_joint(tmp_path: Path) -> None:
    rig = rig_file(tmp_path, servo_faults='[{ kind = "hardware", servo = 4, after = 3 }]')
    with pytest.raises(ServoHardwareError, match=r"servo 4 \(joint camera_pitch\)"):
        start(tmp_path, rig=rig)
    with RunStore.open(tmp_path / "run", readonly=True) as store:
        assert store.status == "failed"
        assert store.integrity_check(verify_files=True) == []
        done = store.summary().done
        assert 0 < done < 6
    # a resume (a fresh emulator: the fault is the rig file's, so allow it this time)
    outcome = acquire.resume(tmp_path / "run", ledger=tmp_path / "ledger.sqlite")
    assert outcome.poses_done == 6


def test_transient_bus_faults_are_retried_and_the_run_completes(tmp_path: Path) -> None:
    faults = '[{ kind = "drop", probability = 0.05, count = 20 }, { kind = "garbage", count = 20 }]'
    outcome = start(tmp_path, rig=rig_file(tmp_path, servo_faults=faults))
    assert outcome.status == "complete"
    assert outcome.poses_done == 6


def test_a_frame_that_never_arrives_is_captured_again_and_both_count(tmp_path: Path) -> None:
    rig = rig_file(tmp_path, camera_faults='[{ kind = "no_file", after = 2 }]')
    outcome = start(tmp_path, rig=rig)  # [camera] retries defaults to 1
    assert outcome.status == "complete"
    assert outcome.poses_done == 6
    assert outcome.actuations_run == outcome.captures_stored + 1  # the lost frame is counted
    assert any("captured again" in note for note in outcome.notes)


def test_a_frame_that_never_arrives_still_counts_and_the_pose_is_retried(tmp_path: Path) -> None:
    text = rig_file(tmp_path, camera_faults='[{ kind = "no_file", after = 2 }]').read_text()
    rig = tmp_path / "rig-no-retry.toml"
    rig.write_text(text.replace('[camera]\nkind = "sim"', '[camera]\nkind = "sim"\nretries = 0'))
    assert "retries = 0" in rig.read_text()
    outcome = start(tmp_path, rig=rig)
    assert outcome.poses_failed == 1
    assert outcome.status == "interrupted"  # a failed pose is left for a resume
    assert outcome.actuations_run == outcome.captures_stored + 1  # the lost frame is counted
    again = acquire.resume(outcome.run, ledger=tmp_path / "ledger.sqlite")
    assert again.status == "complete"
    assert again.poses_done == 6
    assert again.actuations_run == again.captures_stored + 1


def test_a_truncated_file_fails_its_pose_with_the_reason(tmp_path: Path) -> None:
    rig = rig_file(tmp_path, camera_faults='[{ kind = "corrupt_file", after = 1 }]')
    outcome = start(tmp_path, rig=rig)
    assert outcome.poses_failed == 1
    with RunStore.open(outcome.run, readonly=True) as store:
        failed = [p for p in store.poses() if p.status == "failed"]
        assert len(failed) == 1
        assert "pose-00001-0.dng" in (failed[0].reason or "")


def _acquire_cli(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gonio.cli", "acquire", *args, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


def test_resuming_a_complete_run_does_nothing_and_says_so(tmp_path: Path) -> None:
    first = start(tmp_path)
    again = acquire.resume(first.run, ledger=tmp_path / "ledger.sqlite")
    assert again.status == "complete"
    assert again.actuations_run == first.actuations_run
    assert "already complete" in again.notes[0]


def test_resume_after_sigkill_never_loses_repeats_or_respends(tmp_path: Path) -> None:
    rig = rig_file(tmp_path, time_scale=20.0)
    plan = REPO / "configs" / "plans" / "quick.toml"  # 35 poses: long enough to be cut short
    run = tmp_path / "run"
    ledger = tmp_path / "ledger.sqlite"
    env = {**os.environ, "GONIO_LEDGER": str(ledger)}
    rng = random.Random(5)
    args = [
        "--rig",
        str(rig),
        "--plan",
        str(plan),
        "--scene",
        str(SCENES / "plastic.toml"),
        "--out",
        str(run),
    ]
    for attempt in range(3):
        proc = _acquire_cli(args if attempt == 0 else ["--resume", str(run)], env)
        time.sleep(rng.uniform(1.0, 3.0))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
        if not run.exists():  # killed before the store existed: start again
            continue
        with RunStore.open(run, readonly=True) as store:
            assert store.integrity_check(verify_files=True) == []
    proc = _acquire_cli(["--resume", str(run)], env) if run.exists() else _acquire_cli(args, env)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)
    assert result["poses_done"] == result["poses_total"] == 35
    with RunStore.open(run, readonly=True) as store:
        assert store.integrity_check(verify_files=True) == []
        captures = store.captures()
        run_id = store.meta["run_id"]
        poses = {c.pose for c in captures}
        assert poses == set(range(35))  # no pose lost, none stored twice
        assert len(captures) == 3 * 35  # the plan's three frames per pose, each stored once
    # no actuation spent twice on the same frame of the same pose: every frame was shot
    # once, or again only after an attempt whose file never arrived (killed mid-pose)
    with ShutterLedger(ledger) as book:
        spent = book.run_actuations(run_id)
    per_frame: dict[tuple[int, int], list[bool]] = {}
    for a in spent:
        per_frame.setdefault((a.pose, a.frame), []).append(a.arrived)
    for key, arrivals in per_frame.items():
        assert arrivals.count(True) == 1, key  # shot again only if the earlier file never came
        assert arrivals[-1], key
    rows = [(p, f, len(v)) for (p, f), v in per_frame.items()]
    assert result["actuations_run"] == sum(count for _, _, count in rows)


def test_the_exposure_planner_uses_one_frame_on_matte_and_more_only_near_the_gold_peak(
    tmp_path: Path,
) -> None:
    rig = Rig.from_toml(SIM_RIG)
    plan = build_plan(rig, load_plan(REPO / "configs" / "plans" / "quick.toml"), bound=False)

    def brackets(name: str) -> tuple[Bracket, ...]:
        scene = load_scene(SCENES / f"{name}.toml")
        calibration = true_calibration(scene, rig.config.arms.light.distance, tmp_path / name)
        planner = ExposurePlanner(calibration.sensor, iso=100)
        prior = Prior(scene.model_name, dict(scene.params), dict(scene.options))
        return planner.for_plan(plan, prior, calibration, sample_points(scene.sample_size_m))

    assert {b.frames for b in brackets("matte")} == {1}
    gold = brackets("gold")
    mirror = plan.wi * np.array([-1.0, -1.0, 1.0])
    from_mirror = np.degrees(np.arccos(np.clip(np.sum(mirror * plan.wo, axis=1), -1.0, 1.0)))
    frames = np.array([b.frames for b in gold])
    assert frames.max() > 1
    assert from_mirror[frames > 1].max() < 45.0  # extra frames only around the lobe
    assert np.all(frames[from_mirror > 60.0] == 1)


def test_bench_acquire_splits_the_time_per_pose_by_stage(tmp_path: Path) -> None:
    run = gonio(
        "bench",
        "acquire",
        "--json",
        "--rig",
        str(rig_file(tmp_path)),
        "--plan",
        str(plan_file(tmp_path)),
        "--scene",
        str(SCENES / "plastic.toml"),
    )
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["poses"] == 6
    stages = payload["per_pose_s"]
    assert set(stages) == {"move", "capture", "radiometry", "commit"}
    assert all(v > 0 for v in stages.values())
    assert sum(stages.values()) * payload["poses"] <= payload["wall_s"]
    assert payload["actuations_per_sample"] == pytest.approx(
        payload["actuations"] / payload["samples"]
    )


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("--plan", "x.toml", "--out", "r"), "needs --rig"),
        (("--rig", "a", "--plan", "b", "--out", "c", "--over-budget", "maybe"), "--over-budget"),
        (("--resume", "r", "--rig", "a"), "--resume takes the run's own"),
        (("--resume", "no-such-run"), "no-such-run"),
    ],
)
def test_bad_acquire_arguments_are_one_line_and_exit_2(
    tmp_path: Path, args: tuple[str, ...], expected: str
) -> None:
    run = gonio("acquire", *args, env={**os.environ, "GONIO_LEDGER": str(tmp_path / "l.sqlite")})
    assert run.returncode == 2
    assert expected in run.stderr
    assert run.stderr.count("\n") == 1


def test_a_live_fit_that_converges_stops_the_run_early_and_saves_actuations(
    tmp_path: Path,
) -> None:
    from gonio import brdf
    from gonio.fit import LiveFitter

    # a looser target than the default, so that it converges within the plan
    live = LiveFitter(
        brdf.get("lambert+ggx"), every_samples=1, every_s=0.01, target=0.05, stable=0.01
    )
    plan = REPO / "configs" / "plans" / "quick.toml"
    rig = rig_file(tmp_path, time_scale=10.0)  # poses slow enough for the refits to keep up
    outcome = start(
        tmp_path, rig=rig, plan=plan, consumers=[live], stop_when_converged=True, prior="scene"
    )
    assert outcome.status == "interrupted"
    assert any("live fit converged" in note for note in outcome.notes)
    assert 0 < outcome.poses_done < outcome.poses_total
    assert outcome.actuations_run < 3 * outcome.poses_total  # the rest was never shot
    assert live.result is not None
    scene = load_scene(SCENES / "plastic.toml")
    assert live.result.params["alpha"] == pytest.approx(scene.params["alpha"], rel=0.05)


def test_demo_measures_gold_and_recovers_its_parameters(tmp_path: Path) -> None:
    run = gonio(
        "demo",
        "--json",
        "--out",
        str(tmp_path / "demo"),
        "--ledger",
        str(tmp_path / "l.sqlite"),
        cwd=REPO,
    )
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["status"] == "complete"
    assert payload["actuations_run"] == payload["captures_stored"]
    fit, truth = payload["fit"], payload["truth"]
    assert fit["params"]["alpha"] == pytest.approx(truth["alpha"], rel=0.01)
    for name in ("eta", "k"):
        assert fit["params"][name] == pytest.approx(truth[name], rel=0.02)


def test_a_pose_whose_frames_hold_no_usable_patch_fails_and_says_why(tmp_path: Path) -> None:
    # the plan's fixed 0.5 s frames saturate the whole sample
    long = PLAN.replace("exposure_s = 0.001", "exposure_s = 0.5")
    assert long != PLAN
    outcome = start(tmp_path, plan=plan_file(tmp_path, long))
    assert outcome.poses_done == 0
    assert outcome.poses_failed == 6
    with RunStore.open(outcome.run, readonly=True) as store:
        reasons = {p.reason for p in store.poses() if p.status == "failed"}
    assert len(reasons) == 1
    assert "no usable patch" in reasons.pop()
