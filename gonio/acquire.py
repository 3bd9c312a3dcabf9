"""The run loop: plan -> move -> capture -> convert -> store -> consumers.

This is the one place that touches hardware.  :func:`start` turns a rig, a
plan and (for a simulated rig) a scene into a run folder and measures it;
:func:`resume` carries on with an interrupted or killed run from what its
folder holds.  Both go through :func:`run`, a short synchronous loop::

    for each pending pose:  move (via-points first) -> wait until settled
                            capture the bracket (each actuation in the ledger
                            *before* the shutter is released)
                            decode -> HDR merge -> patches -> BRDF samples
                            commit the pose (one transaction)
                            consumers.on_samples(...)
    finally: park the arms, torque off, light off

Decisions
---------
* The run folder holds everything needed to resume years later:
  ``inputs/`` (the rig, plan and scene files as run), ``calibration/`` (the
  calibration used, with its dark, flat and hot-pixel references), ``frames/`` (the
  DNGs) and ``run.sqlite`` (the store: the same texts, each pose's joints,
  via-points and bracket, captures with sha256, samples).  A resume reads all
  of it from the folder, not from the original files.
* Shutter: every frame is a :class:`gonio.capture.Trigger` passed as the
  camera's ``on_trigger``, so the ledger holds the actuation before the
  shutter fires.  A resumed pose reuses the frames of an earlier attempt
  whose files arrived (the DNG writer renames into place, so an existing file
  is whole) and shoots only the missing ones: no actuation is spent twice on
  the same frame of the same pose, and none on a committed pose.  A frame is
  asked for as ``frames/pose-NNNNN-F.dng``; a real camera keeps its own
  extension (``.cr2``, ``.nef``, ...) and the path it returns is what is
  recorded (ledger, store) and decoded, and what a resume looks for.  The
  exposure time and ISO recorded are the ones the camera reports having set
  (for a reused frame, the ``nearest_settings`` of a camera that has them).
* A real camera's own shutter counter, where it reports one, is compared with
  the ledger's count at the start of every run and a disagreement noted
  (never adopted); each actuation is counted with the shutter the camera says
  fires (the simulated camera's is the body's default in the ledger).
* Exposure: with a prior BRDF (``prior``), each pose gets the smallest bracket
  :class:`gonio.capture.ExposurePlanner` finds; without one, the plan's fixed
  ``frames_per_pose`` x ``exposure_s``.  For a simulated rig ``prior="scene"``
  uses the scene's own BRDF and says so (an oracle no lab has).
* Geometry for radiometry comes from the joints the *servos report* after
  settling (a real instrument knows nothing better), through the rig's
  kinematics; the simulated camera renders from the emulator's true shafts.
* Ctrl-C: the first asks the loop to stop after the pose in hand, the second
  stops at once; either way the committed poses stay valid and the run is
  marked ``interrupted``.  A servo hardware error or a bus failure stops the
  run (``failed``) with the joint named; a frame the camera fails to deliver is
  captured again up to ``[camera] retries`` times (each attempt an actuation in
  the ledger); a pose whose frames cannot be turned
  into samples (all saturated, all dark, unreadable) is marked ``failed``
  with the reason, its actuations counted, and the run goes on.
* Consumers are plain objects with ``on_start(info)``, ``on_samples(samples)``
  and ``on_stop(status)``; a consumer that raises is reported, not allowed to
  lose the run's data.  With ``stop_when_converged``, a consumer whose
  ``should_stop()`` is true (the live fitter, once its parameters are stable
  and their uncertainty under target) ends the run before the next pose:
  ``interrupted``, resumable, the actuations of the remaining poses saved.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from gonio import __version__, radiometry
from gonio.calibration import Calibration, load_calibration, save_calibration
from gonio.capture import (
    Bracket,
    ExposurePlanner,
    Prior,
    Schedule,
    Scheduler,
    ShutterLedger,
    ledger_path,
    sample_points,
)
from gonio.connect import Devices, open_devices
from gonio.errors import CaptureError, ConfigError, DataError, GonioError
from gonio.plan import build_plan, load_plan
from gonio.rig import Rig
from gonio.samples import BRDFSamples
from gonio.store import CaptureRecord, PoseRecord, RunStore

__all__ = [
    "Consumer",
    "RunInfo",
    "RunOutcome",
    "StopRequest",
    "resume",
    "run",
    "start",
]

#: Default patch side, metres: small enough that a glossy lobe's curvature across a
#: patch stays below the patch's noise (a patch's value is the mean of f over its pixels).
PATCH_M = 0.0015
#: Extra seconds a move may take beyond its planned time before it counts as stuck.
SETTLE_MARGIN_S = 10.0


class Consumer(Protocol):
    """What the loop notifies: a progress display, a live fitter, a logger."""

    def on_start(self, info: RunInfo) -> None: ...

    def on_samples(self, samples: BRDFSamples) -> None: ...

    def on_stop(self, status: str) -> None: ...


@dataclass(frozen=True)
class RunInfo:
    """What a consumer is told at the start of a run."""

    folder: Path
    run_id: str
    poses_total: int
    poses_done: int
    channels: tuple[str, ...]
    actuations_planned: int
    budget: int | None
    simulated: bool
    ledger: Path


@dataclass(frozen=True)
class RunOutcome:
    """The result of :func:`start` or :func:`resume` (JSON-ready with :meth:`as_dict`)."""

    run: Path
    status: str
    poses_total: int
    poses_done: int
    poses_failed: int
    poses_unreachable: int
    actuations_run: int
    captures_stored: int
    samples: int
    wall_s: float
    calibration: str
    notes: tuple[str, ...] = ()
    timings: dict[str, float] = field(default_factory=dict)
    poses_measured: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "run": str(self.run),
            "status": self.status,
            "poses_total": self.poses_total,
            "poses_done": self.poses_done,
            "poses_failed": self.poses_failed,
            "poses_unreachable": self.poses_unreachable,
            "actuations_run": self.actuations_run,
            "captures_stored": self.captures_stored,
            "samples": self.samples,
            "wall_s": self.wall_s,
            "calibration": self.calibration,
            "notes": list(self.notes),
            "timings_s": dict(self.timings),
            "poses_measured": self.poses_measured,
        }


class StopRequest:
    """Ctrl-C handling: the first press asks to stop after the pose, the second stops now."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def __enter__(self) -> StopRequest:
        try:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread: no signal handling, Ctrl-C behaves as usual
            self._previous = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


@dataclass
class _Context:
    """Everything one run needs, opened."""

    folder: Path
    store: RunStore
    rig: Rig
    devices: Devices
    ledger: ShutterLedger
    calibration: Calibration
    run_id: str
    serial: str
    sample_size_m: float
    patches: int
    brackets: dict[int, Bracket]
    vias: dict[int, list[list[float]]]
    budget: int | None
    notes: list[str] = field(default_factory=list)
    #: Wall-clock seconds spent per stage (move, capture, radiometry, commit), and the
    #: moves' planned seconds in emulator time scaled to the wall clock ("planned_move").
    timings: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(
            ("move", "capture", "radiometry", "commit", "planned_move"), 0.0
        )
    )
    poses_measured: int = 0
    stop_when_converged: bool = False


# ------------------------------------------------------------------------ starting a run


def _prior_for(prior: str | None, scene: Any) -> Prior | None:
    """``None``, ``"scene"`` (the simulated scene's BRDF) or ``"MODEL:name=value,..."``."""
    if prior is None:
        return None
    if prior == "scene":
        if scene is None:
            raise ConfigError("--prior scene: only a simulated rig has a scene to take it from")
        return Prior(scene.model_name, dict(scene.params), dict(scene.options))
    name, _, rest = prior.partition(":")
    params: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        try:
            if not eq:
                raise ValueError
            params[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(
                f"--prior: {item!r} is not name=number; expected e.g. "
                "'lambert+ggx:rho=0.5,alpha=0.2,f0=0.04' or 'scene'"
            ) from None
    return Prior(name.strip(), params)


def start(
    *,
    rig_path: Path,
    plan_path: Path,
    out: Path,
    scene_path: Path | None = None,
    calibration_path: Path | None = None,
    ledger: Path | None = None,
    budget: int | None = None,
    over_budget: str = "refuse",
    prior: str | None = None,
    patches: int | None = None,
    sample_size_mm: float | None = None,
    consumers: Sequence[Consumer] = (),
    say: Callable[[str], None] = lambda _m: None,
    stop_when_converged: bool = False,
) -> RunOutcome:
    """Plan, schedule and measure a new run into the folder ``out`` (see the module docstring).

    Raises
    ------
    ConfigError, BudgetError, DataError, CommError, ServoHardwareError
        One line each; nothing half-written is left behind (a refused run
        leaves no folder).
    """
    t0 = time.monotonic()
    if out.exists() and any(out.iterdir()):
        raise DataError(f"{out}: the run folder exists and is not empty; choose a new --out")
    rig = Rig.from_toml(rig_path)
    spec = load_plan(plan_path)
    plan = build_plan(rig, spec, bound=False)
    if plan.poses == 0:
        raise ConfigError(f"{plan_path}: the rig can reach none of the plan's poses")
    stage = out.with_name(f".{out.name}.staging")
    shutil.rmtree(stage, ignore_errors=True)
    (stage / "inputs").mkdir(parents=True)
    made_folder = not out.exists()
    store = None
    devices = open_devices(rig, scene_path, stage / "calibration")
    try:
        notes: list[str] = []
        if calibration_path is not None:
            calibration = load_calibration(calibration_path)
        elif devices.true_calibration is not None:
            calibration = devices.true_calibration
            notes.append("calibration: the simulated scene's true calibration (no --calib)")
        else:
            raise ConfigError("--calib: a real rig needs a calibration file (gonio calib)")
        _copy_calibration(calibration, stage / "calibration")
        size_m = _sample_size(sample_size_mm, devices)
        if patches is None:
            patches = max(1, min(256, round(size_m / PATCH_M)))
        camera_cfg = rig.config.camera
        the_ledger = ShutterLedger(ledger_path(ledger))
        the_ledger.ensure_body(camera_cfg.serial, camera_cfg.rated_life, camera_cfg.shutter)
        the_prior = _prior_for(prior, devices.scene)
        brackets = None
        if the_prior is not None:
            planner = ExposurePlanner(calibration.sensor, iso=100)
            brackets = planner.for_plan(plan, the_prior, calibration, sample_points(size_m))
            notes.append(
                "exposures planned from "
                + ("the scene's true BRDF (simulation only)" if prior == "scene" else prior)
            )
        schedule = Scheduler(
            the_ledger, camera_cfg.serial, budget=budget, policy=over_budget
        ).schedule(plan, brackets)
        say(schedule.summary())
        texts = {
            "rig": rig_path.read_text(encoding="utf-8"),
            "plan": plan_path.read_text(encoding="utf-8"),
            "scene": scene_path.read_text(encoding="utf-8") if scene_path else None,
        }
        for kind, text in texts.items():
            if text is not None:
                (stage / "inputs" / f"{kind}.toml").write_text(text, encoding="utf-8")
        run_id = uuid.uuid4().hex
        poses, meta = _records(schedule, plan, rig)
        meta.update(
            run_id=run_id,
            ledger=str(the_ledger.path),
            serial=camera_cfg.serial,
            sample_size_m=size_m,
            patches=patches,
            budget=budget,
            simulated=devices.simulated,
            notes=notes,
        )
        store = RunStore.create(
            out,
            rig_text=texts["rig"],
            plan_text=texts["plan"],
            scene_text=texts["scene"],
            calibration_text=(stage / "calibration" / "calibration.toml").read_text("utf-8"),
            poses=poses,
            channels=tuple(devices_channels(calibration)),
            meta=meta,
        )
        for item in stage.iterdir():
            os.replace(item, out / item.name)
        stage.rmdir()
        ctx = _context(out, store, rig, devices, the_ledger, meta, notes, stop_when_converged)
    except BaseException:
        devices.close()
        if store is not None:
            store.close()
        shutil.rmtree(stage, ignore_errors=True)
        if store is not None:  # the store was made: take back what this call put there
            if made_folder:
                shutil.rmtree(out, ignore_errors=True)
            else:
                for item in list(out.iterdir()):  # the folder was the user's, empty
                    if item.is_dir():
                        shutil.rmtree(item, ignore_errors=True)
                    else:
                        item.unlink()
        raise
    return _measure(ctx, consumers, t0)


def devices_channels(calibration: Calibration) -> list[str]:
    """The sample channels: r, g, b for a colour camera, f for a monochrome one."""
    return ["r", "g", "b"] if len(calibration.light.e_ref) == 3 else ["f"]


def _sample_size(sample_size_mm: float | None, devices: Devices) -> float:
    if sample_size_mm is not None:
        if not (math.isfinite(sample_size_mm) and sample_size_mm > 0):
            raise ConfigError(f"--sample-mm: expected a size in mm > 0 (got {sample_size_mm})")
        return sample_size_mm * 1e-3
    if devices.scene is not None:
        return float(devices.scene.sample_size_m)
    raise ConfigError("--sample-mm: a real rig needs the sample's size (the square's side, mm)")


def _copy_calibration(calibration: Calibration, folder: Path) -> Calibration:
    """The calibration written into the run folder, its references copied beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    changes: dict[str, Path] = {}
    for name in ("dark", "flat", "hot_pixels"):
        source = getattr(calibration, name)
        if source is None:
            continue
        target = folder / Path(source).name
        if Path(source).resolve() != target.resolve():
            shutil.copyfile(source, target)
        changes[name] = target
    copied = calibration.with_(**changes)
    save_calibration(copied, folder / "calibration.toml")
    return copied


def _records(schedule: Schedule, plan: Any, rig: Rig) -> tuple[list[PoseRecord], dict[str, Any]]:
    """The store's poses (scheduled, then unreachable) and the schedule's data for resuming."""
    poses: list[PoseRecord] = []
    brackets: dict[str, Any] = {}
    vias: dict[str, list[list[float]]] = {}
    for k, pose in enumerate(schedule.poses):
        joints = dict(zip(rig.joint_names, map(float, pose.joints), strict=True))
        poses.append(PoseRecord(k, tuple(map(float, pose.wi)), tuple(map(float, pose.wo)), joints))
        brackets[str(k)] = {"exposures": list(pose.bracket.exposures), "iso": pose.bracket.iso}
        vias[str(k)] = [list(map(float, v)) for v in np.asarray(pose.vias).reshape(-1, 4)]
    n = len(poses)
    for j, reason in enumerate(plan.unreachable_reason):
        poses.append(
            PoseRecord(
                n + j,
                tuple(map(float, plan.unreachable_wi[j])),
                tuple(map(float, plan.unreachable_wo[j])),
                {},
                "unreachable",
                reason,
            )
        )
    meta = {
        "brackets": brackets,
        "vias": vias,
        "schedule": {
            "actuations": schedule.actuations,
            "duration_s": schedule.duration_s,
            "dropped": len(schedule.dropped),
            "policy": schedule.policy,
        },
        "software_version": __version__,
    }
    return poses, meta


def _context(
    folder: Path,
    store: RunStore,
    rig: Rig,
    devices: Devices,
    ledger: ShutterLedger,
    meta: Any,
    notes: list[str],
    stop_when_converged: bool,
) -> _Context:
    """A run's context from its folder and its store's meta: the same for start and resume."""
    return _Context(
        folder=folder,
        store=store,
        rig=rig,
        devices=devices,
        ledger=ledger,
        calibration=load_calibration(folder / "calibration" / "calibration.toml"),
        run_id=str(meta["run_id"]),
        serial=str(meta["serial"]),
        sample_size_m=float(meta["sample_size_m"]),
        patches=int(meta["patches"]),
        brackets=_brackets_from_meta(meta),
        vias={int(k): v for k, v in meta["vias"].items()},
        budget=meta.get("budget"),
        notes=notes,
        stop_when_converged=stop_when_converged,
    )


def _brackets_from_meta(meta: dict[str, Any]) -> dict[int, Bracket]:
    return {
        int(k): Bracket(tuple(float(t) for t in v["exposures"]), int(v["iso"]))
        for k, v in meta["brackets"].items()
    }


# ------------------------------------------------------------------------ resuming


def resume(
    folder: Path,
    *,
    ledger: Path | None = None,
    consumers: Sequence[Consumer] = (),
    say: Callable[[str], None] = lambda _m: None,
    stop_when_converged: bool = False,
) -> RunOutcome:
    """Carry on with the run in ``folder`` from what the folder holds.

    Raises
    ------
    DataError
        ``folder`` is not a gonio run, or its inputs are missing.
    """
    t0 = time.monotonic()
    store = RunStore.open(folder)
    if store.status == "complete":
        try:
            say(f"{folder}: the run is complete; nothing to resume")
            return _finished_outcome(store, folder, ledger, t0)
        finally:
            store.close()
    try:
        meta = store.meta
        inputs = folder / "inputs"
        for kind, text in (("rig", store.rig_text), ("plan", store.plan_text)):
            _restore(inputs / f"{kind}.toml", text)
        scene_path = None
        if store.scene_text is not None:
            scene_path = inputs / "scene.toml"
            _restore(scene_path, store.scene_text)
        calibration_file = folder / "calibration" / "calibration.toml"
        if store.calibration_text is not None:
            _restore(calibration_file, store.calibration_text)
        rig = Rig.from_toml(inputs / "rig.toml")
        store.set_status("running", "resumed")
        devices = open_devices(rig, scene_path, folder / "calibration")
    except BaseException:
        store.close()
        raise
    try:
        the_ledger = ShutterLedger(ledger_path(ledger if ledger is not None else meta["ledger"]))
        camera_cfg = rig.config.camera
        the_ledger.ensure_body(camera_cfg.serial, camera_cfg.rated_life, camera_cfg.shutter)
        ctx = _context(
            folder,
            store,
            rig,
            devices,
            the_ledger,
            meta,
            [*meta.get("notes", []), "resumed"],
            stop_when_converged,
        )
    except BaseException:
        devices.close()
        store.close()
        raise
    say(f"resuming {folder}: {len(store.pending())} poses to measure")
    return _measure(ctx, consumers, t0)


def _finished_outcome(store: RunStore, folder: Path, ledger: Path | None, t0: float) -> RunOutcome:
    """The outcome of a run that is already complete (a resume with nothing to do)."""
    meta = store.meta
    with ShutterLedger(ledger_path(ledger if ledger is not None else meta["ledger"])) as book:
        spent = len(book.run_actuations(str(meta["run_id"])))
    summary = store.summary()
    return RunOutcome(
        run=folder,
        status="complete",
        poses_total=summary.poses - summary.unreachable,
        poses_done=summary.done,
        poses_failed=summary.failed,
        poses_unreachable=summary.unreachable,
        actuations_run=spent,
        captures_stored=summary.captures,
        samples=summary.samples,
        wall_s=time.monotonic() - t0,
        calibration=str(folder / "calibration"),
        notes=("the run was already complete",),
    )


def _restore(path: Path, text: str) -> None:
    """Make ``path`` hold ``text`` (the store's copy is the authority)."""
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)


# ------------------------------------------------------------------------ the loop


def _measure(ctx: _Context, consumers: Sequence[Consumer], t0: float) -> RunOutcome:
    status = "interrupted"
    try:
        with StopRequest() as stop:
            status = run(ctx, consumers, stop)
    except KeyboardInterrupt:
        status = "interrupted"
        _set_status(ctx.store, "interrupted", "stopped by Ctrl-C")
    except GonioError as exc:
        status = "failed"
        _set_status(ctx.store, "failed", str(exc))
        _notify_stop(consumers, status)
        _finish(ctx)
        raise
    except BaseException as exc:
        _set_status(ctx.store, "failed", f"{type(exc).__name__}: {exc}")
        _notify_stop(consumers, "failed")
        _finish(ctx)
        raise
    _notify_stop(consumers, status)
    outcome = _outcome(ctx, status, time.monotonic() - t0)
    _finish(ctx)
    return outcome


def _set_status(store: RunStore, status: str, note: str) -> None:
    with contextlib.suppress(GonioError):
        store.set_status(status, note)  # type: ignore[arg-type]


def _notify_stop(consumers: Sequence[Consumer], status: str) -> None:
    for consumer in consumers:
        with contextlib.suppress(Exception):
            consumer.on_stop(status)


def run(ctx: _Context, consumers: Sequence[Consumer], stop: StopRequest) -> str:
    """Measure every pending pose of ``ctx``; the run's final status.

    ``complete`` when no pose is left pending, ``interrupted`` when a stop
    was requested.
    """
    store, devices = ctx.store, ctx.devices
    pending = store.pending()
    info = RunInfo(
        folder=ctx.folder,
        run_id=ctx.run_id,
        poses_total=len([p for p in store.poses() if p.status != "unreachable"]),
        poses_done=store.summary().done,
        channels=tuple(store.channels),
        actuations_planned=sum(len(ctx.brackets[i].exposures) for i in pending),
        budget=ctx.budget,
        simulated=devices.simulated,
        ledger=ctx.ledger.path,
    )
    note = _counter_note(devices.camera, ctx.ledger, ctx.serial)
    if note is not None:
        ctx.notes.append(note)
    for consumer in consumers:
        consumer.on_start(info)
    devices.bus.torque(True)
    devices.light.set(True)
    for index in pending:
        if stop.requested:
            store.set_status("interrupted", "stopped after the pose in hand (Ctrl-C)")
            return "interrupted"
        if ctx.stop_when_converged and any(_converged(c) for c in consumers):
            note = "stopped early: the live fit converged; resume to measure the rest"
            ctx.notes.append(note)
            store.set_status("interrupted", note)
            return "interrupted"
        samples = _pose(ctx, index)
        if samples is None:
            continue
        for consumer in consumers:
            try:
                consumer.on_samples(samples)
            except Exception as exc:  # a consumer's failure must not lose the run
                ctx.notes.append(f"consumer {type(consumer).__name__} failed: {exc}")
    left = store.pending(retry_failed=False)
    if left:
        store.set_status("interrupted", f"{len(left)} poses left")
        return "interrupted"
    if store.pending():
        store.set_status("interrupted", "some poses failed; resume to try them again")
        return "interrupted"
    store.set_status("complete")
    return "complete"


def _counter_note(camera: Any, ledger: ShutterLedger, serial: str) -> str | None:
    """The body's own shutter counter against the ledger's, for a camera that reports one.

    Only said, never adopted: the ledger stays the authority (``gonio shutter
    set-count`` is how a user adopts a reading).
    """
    counter_note = getattr(camera, "counter_note", None)
    if not callable(counter_note):
        return None
    note = counter_note(ledger.body(serial).actuations)
    return None if note is None else str(note)


def _converged(consumer: Consumer) -> bool:
    """Whether a consumer (a live fitter) says the measurement can stop."""
    should_stop = getattr(consumer, "should_stop", None)
    return bool(should_stop()) if callable(should_stop) else False


def _pose(ctx: _Context, index: int) -> BRDFSamples | None:
    """Measure one pose and commit it; its samples, or None when it failed."""
    store, rig, devices = ctx.store, ctx.rig, ctx.devices
    record = store.pose(index)
    bracket = ctx.brackets[index]
    goals = {name: float(record.joints[name]) for name in rig.joint_names}
    clock = time.perf_counter()
    for via in ctx.vias.get(index, []):
        _move(ctx, dict(zip(rig.joint_names, via, strict=True)))
    state = _move(ctx, goals)
    clock = _lap(ctx, "move", clock)
    # once per pose: idempotent, and a light controller that reset since the last
    # pose is found (and put back) before any frame is taken in the dark
    devices.light.set(True)
    frames_dir = ctx.folder / "frames"
    frames_dir.mkdir(exist_ok=True)
    earlier = {a.frame: a for a in ctx.ledger.pose_actuations(ctx.run_id, index) if a.arrived}
    captures: list[CaptureRecord] = []
    infos: list[Any] = []
    # a real body says which shutter fires; the simulated camera's is the ledger's default
    shutter = None if devices.simulated else getattr(devices.camera, "shutter", None)
    for frame, exposure in enumerate(bracket.exposures):
        path = frames_dir / f"pose-{index:05d}-{frame}.dng"
        reuse = earlier.get(frame)
        if reuse is not None and reuse.file:
            path = path.with_suffix(Path(reuse.file).suffix)  # the camera's own extension
        if reuse is not None and path.exists():
            used_s, used_iso = _settings_used(devices.camera, exposure, bracket.iso)
            infos.append(_Shot(path, used_s, used_iso))
            captures.append(
                CaptureRecord.from_file(
                    ctx.folder,
                    path,
                    frame=frame,
                    exposure_s=used_s,
                    iso=used_iso,
                    actuation_id=reuse.id,
                )
            )
            continue
        path = path.with_suffix(".dng")
        attempts = 1 + int(getattr(rig.config.camera, "retries", 0))
        for attempt in range(attempts):
            trigger = ctx.ledger.trigger(ctx.serial, ctx.run_id, index, frame, shutter)
            try:
                shot = devices.camera.capture(exposure, bracket.iso, path, trigger)
                break
            except CaptureError as exc:
                if attempt + 1 < attempts:
                    ctx.notes.append(f"pose {index} frame {frame}: {exc}; captured again")
                    continue
                store.mark_failed(index, f"capture of frame {frame} failed: {exc}")
                return None
        if trigger.actuation_id is None:
            raise CaptureError(
                f"camera {ctx.serial}: a frame arrived without its trigger being recorded"
            )
        ctx.ledger.mark_arrived(trigger.actuation_id, shot.path)
        infos.append(shot)
        captures.append(
            CaptureRecord.from_file(
                ctx.folder,
                shot.path,
                frame=frame,
                exposure_s=shot.exposure_s,
                iso=shot.iso,
                actuation_id=trigger.actuation_id,
            )
        )
    clock = _lap(ctx, "capture", clock)
    try:
        radiance = radiometry.radiance_from_captures(infos, ctx.calibration)
        q = {name: st.position for name, st in state.items()}
        rotation, centre = rig.camera_pose(q)
        rotation = ctx.calibration.camera_axes(rotation)
        patches = radiometry.sample_patches(
            radiance,
            ctx.calibration,
            rotation,
            centre,
            rig.forward(q).light_pos,
            ctx.sample_size_m,
            (ctx.patches, ctx.patches),
            pose=index,
        )
    except (CaptureError, DataError) as exc:
        store.mark_failed(index, str(exc))
        return None
    samples = patches.samples
    if len(samples) == 0:
        nx, ny = patches.grid
        store.mark_failed(
            index,
            f"no usable patch on the sample ({patches.empty} of {nx * ny} patches empty): "
            "it was saturated or dark in every frame, or out of view; check the exposure "
            "(--prior sizes brackets to the sample)",
        )
        return None
    clock = _lap(ctx, "radiometry", clock)
    store.commit_pose(index, captures, samples)
    _lap(ctx, "commit", clock)
    ctx.poses_measured += 1
    return samples


def _lap(ctx: _Context, stage: str, since: float) -> float:
    now = time.perf_counter()
    ctx.timings[stage] += now - since
    return now


def _settings_used(camera: Any, exposure_s: float, iso: int) -> tuple[float, int]:
    """The exposure (s) and ISO a frame asked with these got: a real body's nearest offer."""
    nearest = getattr(camera, "nearest_settings", None)
    if not callable(nearest):
        return exposure_s, iso
    used_s, used_iso = nearest(exposure_s, iso)
    return float(used_s), int(used_iso)


@dataclass(frozen=True)
class _Shot:
    """A frame of an earlier attempt at this pose, reused (what radiometry needs of it)."""

    path: Path
    exposure_s: float
    iso: int


def _move(ctx: _Context, goals: dict[str, float]) -> Any:
    bus, rig = ctx.devices.bus, ctx.rig
    before = bus.state()
    q0 = rig.as_array({n: st.position for n, st in before.items()})
    q1 = rig.as_array(goals)
    planned = float(rig.move_time(q0, q1))
    bus.move(goals)
    scale = float(getattr(rig.config.servos, "time_scale", 1.0))  # the emulator runs faster
    ctx.timings["planned_move"] += planned / scale
    timeout = planned / scale * 2.0 + SETTLE_MARGIN_S
    return bus.wait_settled(timeout_s=timeout)


def _finish(ctx: _Context) -> None:
    """Park the arms, torque off, light off, close everything: whatever ended the run."""
    devices = ctx.devices
    with contextlib.suppress(GonioError, OSError):
        park = {}
        for joint in ctx.rig.joints:
            lo, hi = joint.limits
            park[joint.name] = min(max(0.0, lo), hi)
        devices.bus.move(park)
        devices.bus.wait_settled(timeout_s=60.0)
    with contextlib.suppress(GonioError, OSError):
        devices.bus.torque(False)
    with contextlib.suppress(Exception):
        devices.light.set(False)
    with contextlib.suppress(Exception):
        devices.close()
    with contextlib.suppress(Exception):
        ctx.ledger.close()
    with contextlib.suppress(Exception):
        ctx.store.close()


def _outcome(ctx: _Context, status: str, wall_s: float) -> RunOutcome:
    summary = ctx.store.summary()
    return RunOutcome(
        run=ctx.folder,
        status=status,
        poses_total=summary.poses - summary.unreachable,
        poses_done=summary.done,
        poses_failed=summary.failed,
        poses_unreachable=summary.unreachable,
        actuations_run=len(ctx.ledger.run_actuations(ctx.run_id)),
        captures_stored=summary.captures,
        samples=summary.samples,
        wall_s=wall_s,
        calibration=ctx.calibration.source or str(ctx.folder / "calibration"),
        notes=tuple(ctx.notes),
        timings=dict(ctx.timings),
        poses_measured=ctx.poses_measured,
    )
