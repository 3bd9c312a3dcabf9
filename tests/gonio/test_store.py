"""The run store: what a run folder keeps, atomic pose commits, crashes, readers, CSV export."""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import itertools
import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

import gonio
from gonio.errors import UNREACHABLE_REASONS, DataError
from gonio.samples import BRDFSamples, read_csv
from gonio.store import (
    APPLICATION_ID,
    LOCK_NAME,
    SCHEMA_VERSION,
    STORE_NAME,
    CaptureRecord,
    PoseRecord,
    RunStore,
    export_csv,
    import_csv,
)

RIG_TEXT = '# rig\r\n[servos]\nkind = "sim"   \n\n# ünïcødé, tabs\t and trailing blank lines\n\n\n'
PLAN_TEXT = "[plan]\nname = 'tiny'\n"
SCENE_TEXT = "[sample]\nmodel = 'lambert'\n"


def pose_samples(index: int, n: int = 32) -> BRDFSamples:
    """Deterministic samples of one pose (also run by the SIGKILL test's child process)."""
    import numpy as np

    from gonio.samples import BRDFSamples

    rng = np.random.default_rng(7000 + index)
    wi = rng.normal(size=(n, 3))
    wo = rng.normal(size=(n, 3))
    wi[:, 2] = np.abs(wi[:, 2])
    wo[:, 2] = np.abs(wo[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    value = rng.normal(0.3, 0.2, size=(n, 3))  # some negative, as noise on dark samples gives
    return BRDFSamples(
        wi=wi,
        wo=wo,
        value=value,
        sigma=np.abs(value) * 0.05 + 1e-3,
        pose=np.full(n, index),
        channels=("r", "g", "b"),
    )


def frame_bytes(index: int, frame: int) -> bytes:
    """Deterministic contents of a capture file (also run by the SIGKILL test's child)."""
    import numpy as np

    return np.random.default_rng(10 * index + frame).bytes(4096)


def plan_poses(n: int) -> list[PoseRecord]:
    poses = []
    for k in range(n):
        t_i, t_o = math.radians(10 + 5 * k), math.radians(60 - 3 * k)
        poses.append(
            PoseRecord(
                index=k,
                wi=(math.sin(t_i), 0.0, math.cos(t_i)),
                wo=(-math.sin(t_o), 0.0, math.cos(t_o)),
                joints={"light_pitch": t_i, "camera_pitch": t_o, "sample_yaw": 0.01 * k},
            )
        )
    return poses


def new_store(folder: Path, n: int = 6, **kwargs) -> RunStore:
    return RunStore.create(
        folder,
        rig_text=RIG_TEXT,
        plan_text=PLAN_TEXT,
        scene_text=SCENE_TEXT,
        poses=plan_poses(n),
        **kwargs,
    )


def capture(folder: Path, index: int, frame: int, actuation: int | None = None) -> CaptureRecord:
    path = folder / "frames" / f"p{index:05d}-f{frame}.raw"
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(frame_bytes(index, frame))
    return CaptureRecord.from_file(
        folder,
        path,
        frame=frame,
        exposure_s=0.01 * (frame + 1),
        iso=100,
        actuation_id=10 * index + frame if actuation is None else actuation,
    )


def commit(store: RunStore, index: int, frames: int = 2) -> None:
    store.commit_pose(
        index, [capture(store.folder, index, f) for f in range(frames)], pose_samples(index)
    )


def nothing_stored_for(store: RunStore, index: int) -> bool:
    return (
        store.pose(index).status == "pending"
        and store.captures(index) == []
        and len(store.samples(index)) == 0
    )


# --------------------------------------------------------------------------- creating, opening


def test_a_run_keeps_its_files_exactly_as_run_with_the_version_and_creation_time(tmp_path):
    before = datetime.now(UTC)
    with new_store(tmp_path / "run", meta={"budget": 500, "camera": "sim-0001"}):
        pass
    after = datetime.now(UTC)
    with RunStore.open(tmp_path / "run", readonly=True) as store:
        assert store.rig_text == RIG_TEXT
        assert store.plan_text == PLAN_TEXT
        assert store.scene_text == SCENE_TEXT
        assert store.calibration_text is None
        assert store.software_version == gonio.__version__
        assert before - timedelta(seconds=1) <= store.created <= after
        assert store.channels == ("r", "g", "b")
        assert store.with_sigma is True
        assert dict(store.meta) == {"budget": 500, "camera": "sim-0001"}
        assert store.path == tmp_path / "run" / STORE_NAME
        assert [c.status for c in store.status_history()] == ["running"]


def test_the_store_is_sqlite_in_wal_mode_with_gonios_identity(tmp_path):
    with new_store(tmp_path / "run"):
        conn = sqlite3.connect(tmp_path / "run" / STORE_NAME)
        try:
            assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            assert conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
            assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        finally:
            conn.close()


def test_create_refuses_a_folder_that_is_not_empty_and_names_it(tmp_path):
    folder = tmp_path / "old-run"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match=r"old-run: the run folder exists and is not empty"):
        new_store(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def test_create_accepts_an_empty_existing_folder(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    with new_store(folder) as store:
        assert store.pending() == list(range(6))


def test_a_rejected_create_leaves_no_folder_behind(tmp_path):
    shuffled = plan_poses(3)
    shuffled[1], shuffled[2] = shuffled[2], shuffled[1]
    with pytest.raises(DataError, match=r"poses\[1\] has index 2"):
        RunStore.create(tmp_path / "run", rig_text="r", plan_text="p", poses=shuffled)
    with pytest.raises(DataError, match="meta"):
        RunStore.create(tmp_path / "run", rig_text="r", plan_text="p", meta={"x": math.nan})
    with pytest.raises(DataError, match="channels"):
        RunStore.create(tmp_path / "run", rig_text="r", plan_text="p", channels=("r", "r"))
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        ("missing", "no such run folder"),
        ("empty", "not a gonio run folder"),
        ("garbage", "not a gonio run store"),
        ("foreign", "not a gonio run store"),
        ("newer", "schema version 99"),
    ],
)
def test_open_refuses_what_is_not_a_gonio_run_and_names_it(tmp_path, setup, message):
    folder = tmp_path / "thing"
    if setup != "missing":
        folder.mkdir()
    store_file = folder / STORE_NAME
    if setup == "garbage":
        store_file.write_bytes(b"this is not a database at all, just some bytes" * 100)
    elif setup in ("foreign", "newer"):
        conn = sqlite3.connect(store_file)
        conn.execute("CREATE TABLE photos (name TEXT)")
        if setup == "newer":
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            conn.execute("PRAGMA user_version = 99")
        conn.commit()
        conn.close()
    before = store_file.read_bytes() if store_file.exists() else None
    listing = sorted(folder.iterdir()) if folder.exists() else None
    for readonly in (False, True):
        with pytest.raises(DataError, match=message) as caught:
            RunStore.open(folder, readonly=readonly)
        assert "thing" in str(caught.value)
        assert "\n" not in str(caught.value)
    if before is not None:  # a file that is not ours is not touched (not even put in WAL mode)
        assert store_file.read_bytes() == before
    if listing is not None:  # and no lock file is left in a folder that is not a run
        assert sorted(folder.iterdir()) == listing


def test_a_store_file_can_be_opened_directly(tmp_path):
    with new_store(tmp_path / "run"):
        pass
    with RunStore.open(tmp_path / "run" / STORE_NAME, readonly=True) as store:
        assert store.folder == tmp_path / "run"


# --------------------------------------------------------------------------- poses


def test_poses_come_back_in_execution_order_with_their_joints_and_reasons(tmp_path):
    poses = plan_poses(4)
    poses[2] = PoseRecord(
        index=2, wi=poses[2].wi, wo=poses[2].wo, status="unreachable", reason="arms-collide"
    )
    with RunStore.create(tmp_path / "run", rig_text="r", plan_text="p", poses=poses) as store:
        assert store.poses() == poses
        assert store.pose(1).joints["camera_pitch"] == poses[1].joints["camera_pitch"]
        assert store.pending() == [0, 1, 3]


def test_a_committed_pose_gives_back_its_captures_and_samples_exactly(tmp_path):
    with new_store(tmp_path / "run") as store:
        commit(store, 0)
        commit(store, 3, frames=1)
        stored = store.captures(0)
        assert [(c.pose, c.frame, c.file) for c in stored] == [
            (0, 0, "frames/p00000-f0.raw"),
            (0, 1, "frames/p00000-f1.raw"),
        ]
        assert stored[1].sha256 == hashlib.sha256(frame_bytes(0, 1)).hexdigest()
        assert stored[1].exposure_s == 0.02
        assert stored[1].iso == 100
        assert stored[1].actuation_id == 1
        assert stored[1].time.tzinfo is not None
        assert store.samples(0) == pose_samples(0)
        assert store.samples(3) == pose_samples(3)
        assert store.samples() == BRDFSamples.concat(pose_samples(0), pose_samples(3))
        assert store.samples([3, 0]) == store.samples()
        assert len(store.samples(1)) == 0
        assert [p.status for p in store.poses()] == ["done", "pending", "pending", "done"] + [
            "pending"
        ] * 2
        assert store.pending() == [1, 2, 4, 5]


def test_a_pose_is_committed_whole_or_not_at_all(tmp_path):
    """Each attempt fails part-way (captures go in before the samples are checked)."""
    with new_store(tmp_path / "run") as store:
        folder = store.folder
        commit(store, 0)
        good = [capture(folder, 1, 0), capture(folder, 1, 1)]
        right = pose_samples(1)
        unknown_sigma = BRDFSamples(right.wi, right.wo, right.value, pose=right.pose)
        attempts = {
            "a frame twice": ([good[0], replace(good[1], frame=0)], right),
            "a file of pose 0": (
                [good[0], replace(good[1], file=store.captures(0)[0].file)],
                right,
            ),
            "an actuation of pose 0": ([good[0], replace(good[1], actuation_id=0)], right),
            "samples of the wrong channels": (good, right.select_channels(["r", "g"])),
            "samples without sigma": (good, unknown_sigma),
            "samples of another pose": (good, pose_samples(2)),
            "no capture at all": ([], right),
        }
        for what, (captures, samples) in attempts.items():
            with pytest.raises(DataError, match="pose 1"):
                store.commit_pose(1, captures, samples)
            assert nothing_stored_for(store, 1), what
            assert store.summary().captures == 2, what
        store.commit_pose(1, good, right)  # nothing left over blocks the real commit
        assert store.samples(1) == right
        assert store.integrity_check(verify_files=True) == []


def test_a_done_pose_is_never_committed_or_marked_again(tmp_path):
    with new_store(tmp_path / "run") as store:
        commit(store, 0)
        with pytest.raises(DataError, match="pose 0 is done"):
            store.commit_pose(0, [capture(store.folder, 0, 5, actuation=500)], pose_samples(0))
        with pytest.raises(DataError, match="pose 0 is done"):
            store.mark_failed(0, "camera timeout")
        with pytest.raises(DataError, match="pose 0 is done"):
            store.mark_unreachable(0, "joint-limit")
        with pytest.raises(DataError, match=r"no pose 6; the run has poses 0\.\.5"):
            store.mark_failed(6, "camera timeout")
        assert len(store.captures(0)) == 2


def test_failed_poses_stay_to_do_and_unreachable_ones_do_not(tmp_path):
    with new_store(tmp_path / "run") as store:
        store.mark_failed(1, "capture: no file after 3 tries")
        store.mark_unreachable(2, "camera-blocks-light")
        store.mark_failed(3, "servo timeout")
        store.mark_unreachable(3, "joint-limit")  # a failed pose found unreachable on retry
        assert store.pending() == [0, 1, 4, 5]
        assert store.pending(retry_failed=False) == [0, 4, 5]
        assert store.pose(1).reason == "capture: no file after 3 tries"
        commit(store, 1)  # a failed pose is measured on the next try
        assert store.pose(1).status == "done"
        assert store.pose(1).reason is None
        summary = store.summary()
        assert (summary.pending, summary.done, summary.failed, summary.unreachable) == (3, 1, 0, 2)
        assert (summary.captures, summary.samples) == (2, 32)


def test_unreachable_takes_only_the_rigs_reasons(tmp_path):
    with new_store(tmp_path / "run") as store:
        with pytest.raises(DataError, match="accepted: below-horizon") as caught:
            store.mark_unreachable(0, "too far")
        for reason in UNREACHABLE_REASONS:
            assert reason in str(caught.value)
        with pytest.raises(DataError, match="a reason is required"):
            store.mark_failed(0, "  ")
        assert store.pose(0).status == "pending"


def test_a_capture_outside_the_run_folder_is_refused(tmp_path):
    (tmp_path / "elsewhere.raw").write_bytes(b"x")
    with pytest.raises(DataError, match="must lie inside its run folder"):
        CaptureRecord.from_file(
            tmp_path / "run", tmp_path / "elsewhere.raw", frame=0, exposure_s=0.01, iso=100
        )
    with pytest.raises(DataError, match=r"no '\.\.'"):
        CaptureRecord(frame=0, file="../x.raw", sha256="0" * 64, exposure_s=0.01, iso=100)
    with pytest.raises(DataError, match="64 hexadecimal digits"):
        CaptureRecord(frame=0, file="x.raw", sha256="xyz", exposure_s=0.01, iso=100)
    with pytest.raises(DataError, match="seconds > 0"):
        CaptureRecord(frame=0, file="x.raw", sha256="0" * 64, exposure_s=math.nan, iso=100)


# --------------------------------------------------------------------------- run status


def test_status_changes_are_checked_and_kept_in_the_history(tmp_path):
    with new_store(tmp_path / "run", n=2) as store:
        store.set_status("interrupted", "Ctrl-C")
        with pytest.raises(DataError, match="the run is interrupted; it cannot become complete"):
            store.set_status("complete")
        store.set_status("running", "resumed")
        with pytest.raises(DataError, match="2 poses are still pending"):
            store.set_status("complete")
        commit(store, 0)
        store.mark_unreachable(1, "arms-collide")
        store.set_status("complete")
        with pytest.raises(DataError, match=r"allowed: none"):
            store.set_status("running")
        with pytest.raises(DataError, match="accepted: running, interrupted, complete, failed"):
            store.set_status("paused")  # type: ignore[arg-type]
        history = store.status_history()
        assert [(h.status, h.note) for h in history] == [
            ("running", "created"),
            ("interrupted", "Ctrl-C"),
            ("running", "resumed"),
            ("complete", None),
        ]
        assert all(a.time <= b.time for a, b in itertools.pairwise(history))
        assert store.status == "complete"


def test_a_run_left_running_is_marked_interrupted_when_a_writer_reopens_it(tmp_path):
    with new_store(tmp_path / "run"):
        pass  # the writer ends without saying how the run ended
    with RunStore.open(tmp_path / "run", readonly=True) as reader:
        assert reader.status == "running"  # a reader changes nothing
    with RunStore.open(tmp_path / "run") as store:
        assert store.status == "interrupted"
        assert "ended without closing" in store.status_history()[-1].note
        store.set_status("running", "resumed")


# --------------------------------------------------------------------------- concurrency


def test_one_writer_at_a_time_while_readers_follow_the_run(tmp_path):
    with new_store(tmp_path / "run") as writer:
        with pytest.raises(DataError, match=r"open for writing by another process \(process \d+\)"):
            RunStore.open(tmp_path / "run")
        with RunStore.open(tmp_path / "run", readonly=True) as reader:
            assert reader.summary().done == 0
            commit(writer, 0)
            assert reader.summary().done == 1
            assert reader.samples() == pose_samples(0)
            commit(writer, 1)
            assert reader.pending() == [2, 3, 4, 5]
            with pytest.raises(DataError, match="read-only"):
                reader.mark_failed(2, "nope")
            with pytest.raises(DataError, match="read-only"):
                reader.commit_pose(2, [capture(tmp_path / "run", 2, 0)], pose_samples(2))
    with RunStore.open(tmp_path / "run") as writer:  # the lock went with the first writer
        assert writer.summary().done == 2


def test_a_closed_store_says_so(tmp_path):
    store = new_store(tmp_path / "run")
    store.close()
    store.close()
    with pytest.raises(DataError, match="closed"):
        store.pending()


# --------------------------------------------------------------------------- integrity


def tamper(folder: Path, *statements: str, params: tuple = ()) -> None:
    conn = sqlite3.connect(folder / STORE_NAME, isolation_level=None)
    try:
        conn.execute("PRAGMA foreign_keys = OFF")
        for statement in statements:
            conn.execute(statement, params if "?" in statement else ())
    finally:
        conn.close()


def test_a_good_store_passes_the_integrity_check(tmp_path):
    with new_store(tmp_path / "run") as store:
        for index in range(3):
            commit(store, index)
        store.mark_failed(3, "timeout")
        store.mark_unreachable(4, "joint-limit")
        assert store.integrity_check(verify_files=True) == []


def test_the_integrity_check_names_every_kind_of_damage(tmp_path):
    folder = tmp_path / "run"
    with new_store(folder, n=8) as store:
        for index in range(6):
            commit(store, index)
    nan_block = np.full((32, 3), math.nan).astype("<f8").tobytes()
    tamper(
        folder,
        "DELETE FROM capture WHERE pose = 0",
        "DELETE FROM samples WHERE pose = 1",
        "UPDATE capture SET sha256 = (SELECT sha256 FROM capture WHERE pose = 3 AND frame = 0) "
        "WHERE pose = 2 AND frame = 1",
        "INSERT INTO capture (pose, frame, file, sha256, exposure_s, iso, time_utc) "
        f"VALUES (99, 0, 'ghost.raw', '{'a' * 64}', 0.01, 100, '2024-01-01T00:00:00+00:00')",
        "INSERT INTO samples SELECT 6, n, n_channels, wi, wo, value, sigma FROM samples "
        "WHERE pose = 5",
    )
    tamper(folder, "UPDATE samples SET value = ? WHERE pose = 4", params=(nan_block,))
    (folder / "frames" / "p00005-f1.raw").write_bytes(b"edited")
    (folder / "frames" / "p00003-f1.raw").unlink()
    with RunStore.open(folder, readonly=True) as store:
        quick = store.integrity_check()
        full = store.integrity_check(verify_files=True)
    expected = [
        "capture row",  # foreign key to the missing pose 99
        "pose 0 is done but has no capture",
        "pose 1 is done but has no samples",
        "pose 6 is pending but has samples",
        "share the sha256 (the same image stored twice)",
        "the samples of pose 4 are corrupt",
    ]
    for text in expected:
        assert sum(text in line for line in quick) == 1, (text, quick)
    assert len(quick) == len(expected), quick
    extra = [line for line in full if line not in quick]
    for text in (
        "p00005-f1.raw (pose 5, frame 1) has sha256",  # edited after the commit
        "p00002-f1.raw (pose 2, frame 1) has sha256",  # its recorded sha256 was changed
        "p00003-f1.raw (pose 3, frame 1) cannot be read",  # deleted
        "ghost.raw (pose 99, frame 0) cannot be read",  # never existed
    ):
        assert sum(text in line for line in extra) == 1, (text, extra)
    assert len(extra) == 4, extra
    assert all("\n" not in line for line in full)


# --------------------------------------------------------------------------- SIGKILL

CHILD = """
from __future__ import annotations

import os, sys
from pathlib import Path

from gonio.store import CaptureRecord, RunStore

{functions}

folder = Path(sys.argv[1])
with RunStore.open(folder) as store:
    store.set_status("running", "resumed by the test")
    print("ready", flush=True)
    for index in store.pending():
        captures = []
        for frame in range(2):
            path = folder / "frames" / f"p{{index:05d}}-f{{frame}}.raw"
            path.parent.mkdir(exist_ok=True)
            with open(path, "wb") as f:
                f.write(frame_bytes(index, frame))
                f.flush()
                os.fsync(f.fileno())
            captures.append(
                CaptureRecord.from_file(
                    folder, path, frame=frame, exposure_s=0.01, iso=100,
                    actuation_id=10 * index + frame,
                )
            )
        store.commit_pose(index, captures, pose_samples(index, n=2000))
        print(index, flush=True)
"""


def test_sigkill_never_leaves_a_half_pose(tmp_path):
    """A writer killed at random moments leaves exactly the poses it committed, whole.

    Four child processes in turn resume the run and commit poses as fast as they
    can (two fsynced capture files and 2000 samples each), each killed with
    SIGKILL after a random, seeded delay.  After each kill the store must open,
    pass the integrity check (files included) and hold a prefix of the poses:
    every pose the child reported committed, plus at most the one whose report
    the kill cut off, each with exactly the child's captures and samples.
    """
    folder = tmp_path / "run"
    n_poses = 5000  # more than a child commits before it is killed
    poses = [PoseRecord(index=k, wi=(0.0, 0.0, 1.0), wo=(0.0, 0.0, 1.0)) for k in range(n_poses)]
    RunStore.create(folder, rig_text="r", plan_text="p", poses=poses).close()
    functions = (
        textwrap.dedent(inspect.getsource(pose_samples))
        + "\n"
        + textwrap.dedent(inspect.getsource(frame_bytes))
    )
    code = CHILD.format(functions=functions)
    rng = np.random.default_rng(20240613)
    reported: list[int] = []
    kills = 4
    for _ in range(kills):
        child = subprocess.Popen(
            [sys.executable, "-c", code, str(folder)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            first = child.stdout.readline()
            assert first == "ready\n", child.stderr.read()
            with contextlib.suppress(subprocess.TimeoutExpired):  # a child that ends early fails
                child.wait(timeout=float(rng.uniform(0.02, 0.4)))
            assert child.poll() is None, child.stderr.read()  # still committing when killed
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=30)
            reported += [int(line) for line in child.stdout.read().split()]
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            child.stdout.close()
            child.stderr.close()
        assert child.returncode == -signal.SIGKILL

        with RunStore.open(folder, readonly=True) as store:
            assert store.integrity_check(verify_files=True) == []
            done = [p.index for p in store.poses() if p.status == "done"]
            assert done == list(range(len(done)))
            assert reported == list(range(len(reported)))
            assert len(done) - len(reported) in (0, 1)
            assert store.pending() == list(range(len(done), n_poses))
            if done:
                expected = BRDFSamples.concat([pose_samples(i, n=2000) for i in done])
                assert store.samples() == expected
            else:
                assert len(store.samples()) == 0
            shas = [c.sha256 for c in store.captures()]
            assert shas == [
                hashlib.sha256(frame_bytes(i, f)).hexdigest() for i in done for f in range(2)
            ]
        reported = done  # the next child resumes after the last committed pose
    with RunStore.open(folder, readonly=True) as store:
        statuses = [h.status for h in store.status_history()]
    assert statuses == ["running"] + ["interrupted", "running"] * kills
    assert reported, "no child committed anything before it was killed"


# --------------------------------------------------------------------------- CSV export


def test_export_csv_writes_the_runs_samples_as_the_interchange_csv(tmp_path):
    with new_store(tmp_path / "run") as store:
        commit(store, 0)
        commit(store, 2)
        result = export_csv(store, tmp_path / "out.csv")
    assert (result.format, result.samples, result.cells) == ("csv", 64, None)
    expected = BRDFSamples.concat(pose_samples(0), pose_samples(2))
    header = (tmp_path / "out.csv").read_text().splitlines()[0]
    assert header == ("theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b,pose")
    for back in (read_csv(tmp_path / "out.csv"), import_csv(tmp_path / "out.csv")):
        np.testing.assert_array_equal(back.value, expected.value)
        np.testing.assert_array_equal(back.sigma, expected.sigma)
        np.testing.assert_array_equal(back.pose, expected.pose)
        np.testing.assert_allclose(back.wi, expected.wi, rtol=0, atol=1e-13)
        np.testing.assert_allclose(back.wo, expected.wo, rtol=0, atol=1e-13)


def test_export_csv_into_a_missing_folder_names_it_and_leaves_nothing(tmp_path):
    with pytest.raises(DataError, match="nowhere"):
        export_csv(pose_samples(0), tmp_path / "nowhere" / "out.csv")
    assert list(tmp_path.iterdir()) == []


def test_the_writer_lock_file_names_the_writing_process(tmp_path):
    with new_store(tmp_path / "run"):
        assert (tmp_path / "run" / LOCK_NAME).read_text().strip() == str(os.getpid())
