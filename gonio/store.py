"""The run store (one SQLite file per run) and dataset export/import (CSV, MERL).

A run folder holds one acquisition: ``run.sqlite`` (this module's
:class:`RunStore`), the capture files the store names relative to the folder,
and ``run.lock`` (held by the one process writing the run).  The store keeps
everything needed to re-fit or re-run the measurement years later: the rig,
scene, plan and calibration files *exactly as run* (their text), the software
version, the creation time, the run's status with its history, every planned
pose with its status, every capture (file, sha256, exposure, ISO, shutter-ledger
actuation) and the BRDF samples.  The same module writes the samples out as
the interchange CSV (DESIGN.md) and as a MERL ``.binary`` table, and reads both
back for fitting.

Schema (``PRAGMA user_version`` = :data:`SCHEMA_VERSION`, ``PRAGMA
application_id`` = :data:`APPLICATION_ID`, ASCII "goni")
--------------------------------------------------------------------------------
``run``
    one row: ``software_version``, ``created_utc``, ``status``
    (``running | interrupted | complete | failed``), ``channels`` (JSON list),
    ``with_sigma`` (0/1), ``meta`` (JSON object, free for the run loop).
``config``
    ``kind`` (``rig | scene | plan | calibration``) -> ``text``, as run.
``run_status``
    the history of status changes: ``seq``, ``status``, ``time_utc``, ``note``.
``pose``
    ``idx`` (position in execution order, 0..P-1), the planned ``wi``/``wo``
    (unit vectors, sample frame), ``joints`` (JSON: joint name -> rad),
    ``status`` (``pending | done | failed | unreachable``), ``reason`` (NULL
    exactly when pending or done), ``updated_utc``.
``capture``
    ``pose`` -> pose, ``frame`` (0-based within the pose), ``file`` (POSIX path
    relative to the run folder), ``sha256``, ``exposure_s``, ``iso``,
    ``actuation_id`` (the shutter ledger's id, or NULL), ``time_utc``; unique
    per (pose, frame), per file and per actuation.
``samples``
    one row per done pose: ``n`` samples and ``n_channels``, and the arrays
    ``wi (n, 3)``, ``wo (n, 3)``, ``value (n, C)``, ``sigma (n, C)`` (NULL when
    the run has no sigma) as little-endian float64 BLOBs in C order.  CHECK
    constraints tie every BLOB's length to ``n`` and ``n_channels``.

Decisions
---------
* **One row of samples per pose.**  A pose yields hundreds to thousands of
  samples; storing them as arrays makes a commit one INSERT and reading a run a
  concatenation, with no Python loop over samples.  Nothing in gonio queries
  single samples in SQL.  A done pose may hold zero samples (every patch was
  rejected): it was measured, and resuming must not spend actuations on it
  again.
* **A pose is committed whole or not at all.**  :meth:`RunStore.commit_pose`
  runs in one ``BEGIN IMMEDIATE`` transaction: captures, then samples, then
  ``status = done``; any exception (a constraint, a bad array, Ctrl-C) rolls
  it back.  A pose can be committed only while pending or failed.
* **Durability.**  WAL journal, ``synchronous = FULL``: every commit is on
  disk when :meth:`~RunStore.commit_pose` returns, so a committed pose survives
  a power cut, not only a killed process (NORMAL would survive SIGKILL but may
  lose the last commits to a power cut, and then a resume would photograph them
  again).  One fsync per pose costs milliseconds against seconds of capture.
  Foreign keys are on.  :meth:`RunStore.create` builds the database under a
  temporary name and renames it into place, so a run folder never holds a
  half-created store.
* **Concurrency: one writer, any number of readers.**  The writer holds an
  exclusive ``flock`` on ``run.lock`` (released by the kernel when the process
  dies, even by SIGKILL); a second writer gets a :class:`DataError` naming the
  process.  ``RunStore.open(folder, readonly=True)`` takes no lock, so a
  progress display, ``gonio export`` or a fitter can read a run while it is
  measured; each reading method sees one consistent snapshot.  (No ``fcntl``,
  e.g. on Windows: no lock, and the one-writer rule is the caller's.)
* **A run left "running" was interrupted.**  When a writer opens a store whose
  status is ``running``, no other writer holds the lock, so the last one died
  without closing it; the store records ``interrupted`` with a note saying so.
  Allowed changes: running -> interrupted | complete | failed; interrupted ->
  running | failed; failed -> running; complete only when no pose is pending.
* **Failed poses are still to do.**  :meth:`RunStore.pending` lists pending and
  failed poses (a failed capture holds no data, so a resume retries it);
  unreachable and done poses never come back.
* Times are UTC ISO 8601 text (readable in any SQLite browser).  The files'
  texts are stored as given, byte for byte once encoded as UTF-8.

MERL ``.binary`` conventions (Matusik et al. 2003, as read by MERL's
``BRDFRead.cpp``)
--------------------------------------------------------------------------------
* Little-endian.  Header: three int32, 90, 90, 180 (theta_h, theta_d, phi_d
  bins); then 3 x 1,458,000 float64, channel-major (all R, then G, then B);
  within a channel the flat index is ``i_p + 180 (i_d + 90 i_h)`` (as
  :func:`gonio.geometry.merl_index`).  Stored = value / scale, scale = (1,
  1.15, 1.66) / 1500 for R, G, B; value in 1/sr.  Only that standard table is
  read or written.
* Binning uses :func:`gonio.geometry.merl_index`: theta_h warped as
  ``90 sqrt(theta_h / (pi/2))``, phi_d reduced modulo pi (reciprocity), phi_h
  ignored (isotropy), so (wi, wo) and (wo, wi) share a cell exactly.  A cell's
  value is the plain mean of its samples, per channel (not weighted by sigma:
  with shot noise sigma grows with the value, and weighting would bias bright
  cells low).  Samples with either direction below the horizon (z < 0) are
  not binned; they are counted as ``dropped``.
* A cell with no sample is written as **-1.0 in all three channels**.  Reading,
  a cell is missing when *any* channel is negative (no BRDF is negative, and
  readers of MERL tables commonly take negative entries as "not measured").
  A measured cell whose mean is
  negative (noise on a dark sample) cannot be written as such: it is written
  as 0 and counted as ``clipped``.  Sigma is not part of the format and is not
  written.
* Samples need channels r, g, b (in any order), or one channel, written as
  grey in all three.  Reading gives channels ("r", "g", "b"), no sigma, pose 0.
* Reading places each valid cell at its **centre**: the midpoint of the bin's
  interval in theta_h, theta_d and phi_d (the mean of gonio's binned samples
  is best attributed there), with phi_h = 0; ``positions="tabulation"`` puts
  it at the bin's lower edge instead (:func:`gonio.geometry.merl_angles`,
  where MERL's own tables are often taken to be sampled).  Cells whose wi or
  wo at that position lies below the horizon are left out.  A NaN or infinite
  value, a wrong header, a negative dimension or a file of the wrong size is a
  :class:`DataError` naming the file.
* Every export writes a temporary file in the target's folder, fsyncs it and
  renames it over the target.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sqlite3
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from gonio import __version__
from gonio.errors import UNREACHABLE_REASONS, DataError
from gonio.geometry import MERL_SHAPE, directions_from_half_diff, merl_angles, merl_index
from gonio.samples import BRDFSamples, read_csv, write_csv

try:  # POSIX: the single-writer lock
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "APPLICATION_ID",
    "CONFIG_KINDS",
    "EXPORT_FORMATS",
    "LOCK_NAME",
    "MERL_MISSING",
    "MERL_SCALE",
    "POSE_STATUSES",
    "RUN_STATUSES",
    "SCHEMA_VERSION",
    "STORE_NAME",
    "CaptureRecord",
    "ExportResult",
    "PoseRecord",
    "RunStatus",
    "RunStore",
    "RunSummary",
    "StatusChange",
    "export_csv",
    "export_merl",
    "import_csv",
    "import_merl",
]

STORE_NAME = "run.sqlite"
"""The store's file name inside a run folder."""
LOCK_NAME = "run.lock"
"""The writer's lock file inside a run folder."""
APPLICATION_ID = 0x676F6E69
"""``PRAGMA application_id`` of a gonio run store: ASCII "goni"."""
SCHEMA_VERSION = 1
"""``PRAGMA user_version`` of the schema this module writes and reads."""

RunStatus = Literal["running", "interrupted", "complete", "failed"]
PoseStatus = Literal["pending", "done", "failed", "unreachable"]

RUN_STATUSES: tuple[str, ...] = ("running", "interrupted", "complete", "failed")
POSE_STATUSES: tuple[str, ...] = ("pending", "done", "failed", "unreachable")
CONFIG_KINDS: tuple[str, ...] = ("rig", "scene", "plan", "calibration")
EXPORT_FORMATS: tuple[str, ...] = ("csv", "merl")

MERL_SCALE: tuple[float, float, float] = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)
"""MERL's per-channel scale (R, G, B): value in 1/sr = stored * scale."""
MERL_MISSING = -1.0
"""Stored value gonio writes (in all three channels) for a cell with no sample."""

_TRANSITIONS: dict[str, frozenset[str]] = {
    "running": frozenset({"interrupted", "complete", "failed"}),
    "interrupted": frozenset({"running", "failed"}),
    "failed": frozenset({"running"}),
    "complete": frozenset(),
}
_UNIT_TOLERANCE = 1e-6
_SQL_CHUNK = 500  # pose indices per "IN (...)" query
_HEX = frozenset("0123456789abcdef")

_SCHEMA = """
CREATE TABLE run (
    id               INTEGER PRIMARY KEY CHECK (id = 1),
    software_version TEXT    NOT NULL,
    created_utc      TEXT    NOT NULL,
    status           TEXT    NOT NULL
                     CHECK (status IN ('running', 'interrupted', 'complete', 'failed')),
    channels         TEXT    NOT NULL,
    with_sigma       INTEGER NOT NULL CHECK (with_sigma IN (0, 1)),
    meta             TEXT    NOT NULL
);
CREATE TABLE config (
    kind TEXT PRIMARY KEY CHECK (kind IN ('rig', 'scene', 'plan', 'calibration')),
    text TEXT NOT NULL
);
CREATE TABLE run_status (
    seq      INTEGER PRIMARY KEY,
    status   TEXT NOT NULL
             CHECK (status IN ('running', 'interrupted', 'complete', 'failed')),
    time_utc TEXT NOT NULL,
    note     TEXT
);
CREATE TABLE pose (
    idx         INTEGER PRIMARY KEY CHECK (typeof(idx) = 'integer' AND idx >= 0),
    wi_x REAL NOT NULL, wi_y REAL NOT NULL, wi_z REAL NOT NULL,
    wo_x REAL NOT NULL, wo_y REAL NOT NULL, wo_z REAL NOT NULL,
    joints      TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('pending', 'done', 'failed', 'unreachable')),
    reason      TEXT,
    updated_utc TEXT NOT NULL,
    CHECK ((status IN ('pending', 'done')) = (reason IS NULL))
);
CREATE TABLE capture (
    id           INTEGER PRIMARY KEY,
    pose         INTEGER NOT NULL REFERENCES pose (idx),
    frame        INTEGER NOT NULL CHECK (typeof(frame) = 'integer' AND frame >= 0),
    file         TEXT    NOT NULL UNIQUE,
    sha256       TEXT    NOT NULL CHECK (length(sha256) = 64),
    exposure_s   REAL    NOT NULL CHECK (exposure_s > 0),
    iso          INTEGER NOT NULL CHECK (typeof(iso) = 'integer' AND iso > 0),
    actuation_id INTEGER UNIQUE,
    time_utc     TEXT    NOT NULL,
    UNIQUE (pose, frame)
);
CREATE TABLE samples (
    pose       INTEGER PRIMARY KEY REFERENCES pose (idx),
    n          INTEGER NOT NULL CHECK (typeof(n) = 'integer' AND n >= 0),
    n_channels INTEGER NOT NULL CHECK (typeof(n_channels) = 'integer' AND n_channels >= 1),
    wi         BLOB    NOT NULL CHECK (length(wi) = 24 * n),
    wo         BLOB    NOT NULL CHECK (length(wo) = 24 * n),
    value      BLOB    NOT NULL CHECK (length(value) = 8 * n * n_channels),
    sigma      BLOB    CHECK (sigma IS NULL OR length(sigma) = 8 * n * n_channels)
);
"""


# --------------------------------------------------------------------------- small helpers


def _now() -> datetime:
    return datetime.now(UTC)


def _iso(time: datetime) -> str:
    return time.astimezone(UTC).isoformat(timespec="microseconds")


def _parse_time(text: str) -> datetime:
    return datetime.fromisoformat(text)


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _unit_vector(name: str, value: Any) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise DataError(f"{name}: expected three numbers (got {value!r})") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise DataError(f"{name}: expected three finite numbers (got {value!r})")
    length = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if abs(length - 1.0) > _UNIT_TOLERANCE:
        raise DataError(
            f"{name}: length {length:.9g}; a direction must be a unit vector "
            f"(length 1 within {_UNIT_TOLERANCE:g})"
        )
    return v  # type: ignore[return-value]


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every platform can)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_atomically(path: Path, chunks: Iterable[bytes], what: str) -> None:
    """Write ``chunks`` to a temporary file beside ``path``, fsync, rename over ``path``."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with open(fd, "wb") as out:
            for chunk in chunks:
                out.write(chunk)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise DataError(f"{path}: cannot write {what}: {exc.strerror or exc}") from None
        raise
    _fsync_dir(path.parent)


def _sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _f8(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _empty_samples(channels: tuple[str, ...], with_sigma: bool) -> BRDFSamples:
    c = len(channels)
    return BRDFSamples(
        wi=np.zeros((0, 3)),
        wo=np.zeros((0, 3)),
        value=np.zeros((0, c)),
        sigma=np.zeros((0, c)) if with_sigma else None,
        pose=np.zeros(0, dtype=np.int64),
        channels=channels,
    )


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class PoseRecord:
    """One planned pose of a run.

    Attributes
    ----------
    index:
        Position in execution order, 0-based; a run's poses are 0..P-1.
    wi, wo:
        Planned unit directions towards the light and the camera, sample frame.
    joints:
        Joint name -> goal angle in rad (empty for an unreachable pose).
    status:
        ``pending``, ``done``, ``failed`` or ``unreachable``.
    reason:
        Why the pose failed or is unreachable (for ``unreachable`` one of
        :data:`gonio.errors.UNREACHABLE_REASONS`); None when pending or done.
    """

    index: int
    wi: tuple[float, float, float]
    wo: tuple[float, float, float]
    joints: Mapping[str, float] = field(default_factory=dict)
    status: PoseStatus = "pending"
    reason: str | None = None

    def __post_init__(self) -> None:
        if not _is_int(self.index) or self.index < 0:
            raise DataError(f"pose index {self.index!r}: expected an integer >= 0")
        object.__setattr__(self, "index", int(self.index))
        object.__setattr__(self, "wi", _unit_vector(f"pose {self.index} wi", self.wi))
        object.__setattr__(self, "wo", _unit_vector(f"pose {self.index} wo", self.wo))
        joints: dict[str, float] = {}
        for name, angle in dict(self.joints).items():
            if not isinstance(name, str) or not name:
                raise DataError(f"pose {self.index} joints: names must be strings (got {name!r})")
            try:
                value = float(angle)
            except (TypeError, ValueError):
                value = math.nan
            if not math.isfinite(value):
                raise DataError(
                    f"pose {self.index} joint {name!r}: expected a finite angle in rad "
                    f"(got {angle!r})"
                )
            joints[name] = value
        object.__setattr__(self, "joints", MappingProxyType(joints))
        if self.status not in POSE_STATUSES:
            raise DataError(
                f"pose {self.index} status {self.status!r}; accepted: {', '.join(POSE_STATUSES)}"
            )
        _check_reason(self.index, self.status, self.reason)

    def __hash__(self) -> int:
        return hash((self.index, self.wi, self.wo, tuple(self.joints.items()), self.status))


def _check_reason(index: int, status: str, reason: str | None) -> None:
    if status in ("pending", "done"):
        if reason is not None:
            raise DataError(f"pose {index} is {status}: it takes no reason (got {reason!r})")
        return
    if not isinstance(reason, str) or not reason.strip():
        raise DataError(f"pose {index} is {status}: a reason is required")
    if status == "unreachable" and reason not in UNREACHABLE_REASONS:
        raise DataError(
            f"pose {index} unreachable reason {reason!r}; accepted: "
            f"{', '.join(UNREACHABLE_REASONS)}"
        )


@dataclass(frozen=True)
class CaptureRecord:
    """One photograph of a pose.

    Attributes
    ----------
    frame:
        0-based number of the frame within the pose (its place in the bracket).
    file:
        POSIX path of the file relative to the run folder, e.g.
        ``"frames/p000012-f0.dng"``.
    sha256:
        Hex SHA-256 of the file's bytes (stored lower case).
    exposure_s:
        Exposure time actually used, s (> 0).
    iso:
        ISO actually used (> 0).
    actuation_id:
        The shutter ledger's id of the actuation that took it, or None.
    time:
        When it was taken (timezone-aware); None means the time of the commit.
    pose:
        The pose it belongs to: None on input (``commit_pose`` supplies it),
        always set on records read from a store.
    """

    frame: int
    file: str
    sha256: str
    exposure_s: float
    iso: int
    actuation_id: int | None = None
    time: datetime | None = None
    pose: int | None = None

    def __post_init__(self) -> None:
        if not _is_int(self.frame) or self.frame < 0:
            raise DataError(f"capture frame {self.frame!r}: expected an integer >= 0")
        object.__setattr__(self, "frame", int(self.frame))
        object.__setattr__(self, "file", _relative_file(self.file))
        sha = self.sha256.lower() if isinstance(self.sha256, str) else ""
        if len(sha) != 64 or not set(sha) <= _HEX:
            raise DataError(
                f"capture {self.file}: sha256 {self.sha256!r}; expected 64 hexadecimal digits"
            )
        object.__setattr__(self, "sha256", sha)
        try:
            exposure = float(self.exposure_s)
        except (TypeError, ValueError):
            exposure = math.nan
        if not (math.isfinite(exposure) and exposure > 0.0):
            raise DataError(
                f"capture {self.file}: exposure_s {self.exposure_s!r}; expected seconds > 0"
            )
        object.__setattr__(self, "exposure_s", exposure)
        if not _is_int(self.iso) or self.iso <= 0:
            raise DataError(f"capture {self.file}: iso {self.iso!r}; expected an integer > 0")
        object.__setattr__(self, "iso", int(self.iso))
        if self.actuation_id is not None:
            if not _is_int(self.actuation_id) or self.actuation_id < 0:
                raise DataError(
                    f"capture {self.file}: actuation_id {self.actuation_id!r}; expected an "
                    "integer >= 0 (the ledger's id) or None"
                )
            object.__setattr__(self, "actuation_id", int(self.actuation_id))
        if self.time is not None and (
            not isinstance(self.time, datetime) or self.time.utcoffset() is None
        ):
            raise DataError(
                f"capture {self.file}: time {self.time!r}; expected a timezone-aware datetime"
            )
        if self.pose is not None and (not _is_int(self.pose) or self.pose < 0):
            raise DataError(f"capture {self.file}: pose {self.pose!r}; expected an integer >= 0")

    @classmethod
    def from_file(
        cls,
        folder: str | os.PathLike[str],
        path: str | os.PathLike[str],
        *,
        frame: int,
        exposure_s: float,
        iso: int,
        actuation_id: int | None = None,
        time: datetime | None = None,
    ) -> CaptureRecord:
        """The record of a capture file inside a run folder, hashing the file.

        Parameters
        ----------
        folder:
            The run folder.
        path:
            The capture file: absolute, or relative to the current directory;
            it must lie inside ``folder``.
        frame, exposure_s, iso, actuation_id, time:
            As in :class:`CaptureRecord` (exposure in s).

        Raises
        ------
        DataError
            The file is outside the folder or cannot be read.
        """
        folder_abs = Path(folder).resolve()
        file_abs = Path(path).resolve()
        try:
            relative = file_abs.relative_to(folder_abs)
        except ValueError:
            raise DataError(
                f"{path}: a capture file must lie inside its run folder {folder}"
            ) from None
        try:
            sha = _sha256_of(file_abs)
        except OSError as exc:
            raise DataError(
                f"{path}: cannot read the capture file: {exc.strerror or exc}"
            ) from None
        return cls(
            frame=frame,
            file=relative.as_posix(),
            sha256=sha,
            exposure_s=exposure_s,
            iso=iso,
            actuation_id=actuation_id,
            time=time,
        )


def _relative_file(file: Any) -> str:
    if isinstance(file, os.PathLike):
        file = Path(file).as_posix()
    if not isinstance(file, str) or not file or "\\" in file or "\x00" in file:
        raise DataError(
            f"capture file {file!r}: expected a POSIX path relative to the run folder, "
            "e.g. 'frames/p000012-f0.dng'"
        )
    posix = PurePosixPath(file)
    if posix.is_absolute() or ".." in posix.parts or str(posix) in ("", "."):
        raise DataError(
            f"capture file {file!r}: expected a path relative to the run folder and inside "
            "it (no leading '/', no '..')"
        )
    return str(posix)


@dataclass(frozen=True)
class StatusChange:
    """One entry of a run's status history."""

    status: RunStatus
    time: datetime
    note: str | None = None


@dataclass(frozen=True)
class RunSummary:
    """Counts of a run's poses, captures and samples, at one instant."""

    status: RunStatus
    poses: int
    pending: int
    done: int
    failed: int
    unreachable: int
    captures: int
    samples: int

    def as_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return {
            "status": self.status,
            "poses": self.poses,
            "pending": self.pending,
            "done": self.done,
            "failed": self.failed,
            "unreachable": self.unreachable,
            "captures": self.captures,
            "samples": self.samples,
        }


# --------------------------------------------------------------------------- the store


def _store_path(folder: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(run folder, store file) of a run folder, or of a store file given directly."""
    given = Path(folder)
    if given.is_dir():
        return given, given / STORE_NAME
    if given.is_file():
        return given.parent, given
    raise DataError(f"{given}: no such run folder")


def _lock_writer(folder: Path) -> int | None:
    """Take the run's exclusive writer lock; the kernel releases it when the process ends."""
    if fcntl is None:  # pragma: no cover - Windows
        return None
    path = folder / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise DataError(f"{path}: cannot open the run's lock file: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        except OSError:  # pragma: no cover - the file was just opened
            holder = ""
        os.close(fd)
        by = f" (process {holder})" if holder.isdigit() else ""
        raise DataError(
            f"{folder}: the run is open for writing by another process{by}; wait for it to "
            "end, or open the run read-only"
        ) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
    except OSError:  # the pid is only a courtesy for the message above
        pass
    return fd


def _release(lock_fd: int | None) -> None:
    if lock_fd is not None:
        with contextlib.suppress(OSError):
            os.close(lock_fd)


def _identity(conn: sqlite3.Connection, path: Path) -> None:
    """Raise DataError unless ``conn`` is a gonio run store of this schema version."""
    try:
        app_id = conn.execute("PRAGMA application_id").fetchone()[0]
        version = conn.execute("PRAGMA user_version").fetchone()[0]
    except sqlite3.DatabaseError as exc:
        raise DataError(f"{path}: not a gonio run store ({exc})") from None
    if app_id != APPLICATION_ID:
        raise DataError(
            f"{path}: not a gonio run store (SQLite application_id {app_id:#x}, a gonio run "
            f"has {APPLICATION_ID:#x})"
        )
    if version != SCHEMA_VERSION:
        raise DataError(
            f"{path}: run store schema version {version}; gonio {__version__} reads version "
            f"{SCHEMA_VERSION}"
        )


class RunStore:
    """One run's SQLite store; create with :meth:`create`, open with :meth:`open`.

    A store is a context manager (``with RunStore.open(folder) as store:``) and
    must be closed; it is not shared between threads.

    Attributes
    ----------
    folder:
        The run folder (as given).
    path:
        The store file, ``folder / "run.sqlite"``.
    readonly:
        True for a reader (no lock, no writes).
    software_version, created, channels, with_sigma, meta:
        The run's fixed facts, read once when opened.
    """

    def __init__(
        self,
        conn: sqlite3.Connection,
        folder: Path,
        path: Path,
        readonly: bool,
        lock_fd: int | None,
    ) -> None:
        # Use create() or open(); this only assembles an opened, checked connection.
        self._conn: sqlite3.Connection | None = conn
        self._lock_fd = lock_fd
        self.folder = folder
        self.path = path
        self.readonly = readonly
        row = conn.execute(
            "SELECT software_version, created_utc, channels, with_sigma, meta FROM run WHERE id = 1"
        ).fetchone()
        if row is None:
            raise DataError(f"{path}: the run store has no run record")
        self.software_version: str = row[0]
        self.created: datetime = _parse_time(row[1])
        self.channels: tuple[str, ...] = tuple(json.loads(row[2]))
        self.with_sigma: bool = bool(row[3])
        self.meta: Mapping[str, Any] = MappingProxyType(json.loads(row[4]))
        self._texts: dict[str, str] = dict(conn.execute("SELECT kind, text FROM config"))

    # ------------------------------------------------------------------ opening

    @classmethod
    def create(
        cls,
        folder: str | os.PathLike[str],
        *,
        rig_text: str,
        plan_text: str,
        scene_text: str | None = None,
        calibration_text: str | None = None,
        poses: Sequence[PoseRecord] = (),
        channels: Sequence[str] = ("r", "g", "b"),
        with_sigma: bool = True,
        meta: Mapping[str, Any] | None = None,
    ) -> RunStore:
        """Create a run folder and its store, and open it for writing.

        The store starts with status ``running``.

        Parameters
        ----------
        folder:
            The run folder: must not exist, or be an empty folder.
        rig_text, plan_text, scene_text, calibration_text:
            The files' contents exactly as run (scene and calibration optional).
        poses:
            Every pose of the plan, with indices 0..P-1 in execution order,
            each ``pending`` or ``unreachable``.
        channels:
            The samples' channel names.
        with_sigma:
            Whether every committed sample carries its uncertainty.
        meta:
            Free JSON-serialisable facts about the run (ledger, budget, camera...).

        Returns
        -------
        RunStore
            Open for writing, holding the writer lock.

        Raises
        ------
        DataError
            The folder exists and is not empty, or an argument is invalid; the
            file system is then as it was.
        """
        texts = {"rig": rig_text, "plan": plan_text}
        if scene_text is not None:
            texts["scene"] = scene_text
        if calibration_text is not None:
            texts["calibration"] = calibration_text
        for kind, text in texts.items():
            if not isinstance(text, str):
                raise DataError(
                    f"{kind}_text: expected the file's text (got {type(text).__name__})"
                )
        poses = list(poses)
        for position, pose in enumerate(poses):
            if not isinstance(pose, PoseRecord):
                raise DataError(f"poses[{position}]: expected a PoseRecord")
            if pose.index != position:
                raise DataError(
                    f"poses[{position}] has index {pose.index}; poses are numbered 0..P-1 in "
                    "execution order"
                )
            if pose.status not in ("pending", "unreachable"):
                raise DataError(
                    f"pose {pose.index} is {pose.status}; a new run's poses are pending or "
                    "unreachable"
                )
        channels = _empty_samples(tuple(channels), False).channels  # validates the names
        try:
            meta_json = json.dumps(dict(meta or {}), allow_nan=False, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise DataError(f"meta: expected a JSON-serialisable mapping ({exc})") from None

        folder = Path(folder)
        created_folder = False
        if folder.exists():
            if not folder.is_dir():
                raise DataError(f"{folder}: exists and is not a folder; a run needs a new folder")
            if any(folder.iterdir()):
                raise DataError(
                    f"{folder}: the run folder exists and is not empty; a run needs a new or "
                    "empty folder"
                )
        else:
            try:
                folder.mkdir(parents=True)
            except OSError as exc:
                raise DataError(
                    f"{folder}: cannot create the run folder: {exc.strerror or exc}"
                ) from None
            created_folder = True
        lock_fd = _lock_writer(folder)
        tmp = folder / f".{STORE_NAME}.{uuid.uuid4().hex[:12]}.tmp"
        path = folder / STORE_NAME
        try:
            now = _iso(_now())
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                conn.execute("BEGIN IMMEDIATE")  # (executescript would commit on its own)
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(
                    "INSERT INTO run VALUES (1, ?, ?, 'running', ?, ?, ?)",
                    (
                        __version__,
                        now,
                        json.dumps(list(channels)),
                        int(bool(with_sigma)),
                        meta_json,
                    ),
                )
                conn.executemany("INSERT INTO config VALUES (?, ?)", texts.items())
                conn.execute(
                    "INSERT INTO run_status (status, time_utc, note) VALUES ('running', ?, ?)",
                    (now, "created"),
                )
                conn.executemany(
                    "INSERT INTO pose VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        (
                            p.index,
                            *p.wi,
                            *p.wo,
                            json.dumps(dict(p.joints)),
                            p.status,
                            p.reason,
                            now,
                        )
                        for p in poses
                    ),
                )
                conn.execute("COMMIT")
            finally:
                conn.close()
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, path)
            _fsync_dir(folder)
            return cls._connect(folder, path, readonly=False, lock_fd=lock_fd, fresh=True)
        except BaseException as exc:
            for leftover in (tmp, tmp.with_name(tmp.name + "-journal")):
                with contextlib.suppress(OSError):
                    leftover.unlink(missing_ok=True)
            if not path.exists():
                _release(lock_fd)
                with contextlib.suppress(OSError):
                    (folder / LOCK_NAME).unlink(missing_ok=True)
                if created_folder:
                    with contextlib.suppress(OSError):
                        folder.rmdir()
            else:
                _release(lock_fd)
            if isinstance(exc, OSError | sqlite3.Error):
                reason = exc.strerror if isinstance(exc, OSError) else str(exc)
                raise DataError(f"{folder}: cannot create the run store: {reason}") from None
            raise

    @classmethod
    def open(cls, folder: str | os.PathLike[str], *, readonly: bool = False) -> RunStore:
        """Open an existing run.

        Parameters
        ----------
        folder:
            The run folder (or its ``run.sqlite`` file).
        readonly:
            Open as a reader: no lock is taken, so this works while the run is
            being written; every writing method raises :class:`DataError`.

        Raises
        ------
        DataError
            No such folder, no store in it, a file that is not a gonio run
            store (or of another schema version), or (writing) another process
            holds the run open for writing.
        """
        folder_path, path = _store_path(folder)
        if not path.is_file():
            raise DataError(f"{folder_path}: not a gonio run folder (it holds no {STORE_NAME})")
        if not readonly:  # make sure it is a run before leaving a lock file in its folder
            cls._connect(folder_path, path, readonly=True, lock_fd=None).close()
        lock_fd = None if readonly else _lock_writer(folder_path)
        try:
            return cls._connect(folder_path, path, readonly=readonly, lock_fd=lock_fd)
        except BaseException:
            _release(lock_fd)
            raise

    @classmethod
    def _connect(
        cls, folder: Path, path: Path, *, readonly: bool, lock_fd: int | None, fresh: bool = False
    ) -> RunStore:
        uri = path.resolve().as_uri() + ("?mode=ro" if readonly else "?mode=rw")
        try:
            conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=10.0)
        except sqlite3.Error as exc:
            raise DataError(f"{path}: cannot open the run store ({exc})") from None
        try:
            _identity(conn, path)  # before anything could change a foreign file
            if not readonly:
                mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if str(mode).lower() != "wal":
                    raise DataError(
                        f"{path}: cannot put the run store in WAL mode (SQLite says {mode!r}); "
                        "keep run folders on a local disk"
                    )
                conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA foreign_keys = ON")
            store = cls(conn, folder, path, readonly, lock_fd)
        except sqlite3.Error as exc:
            conn.close()
            raise DataError(f"{path}: not a readable gonio run store ({exc})") from None
        except BaseException:
            conn.close()
            raise
        if not (readonly or fresh):
            try:
                if store.status == "running":
                    store._change_status(
                        "interrupted",
                        "found 'running' with no writer: the last process ended without "
                        "closing the run",
                    )
            except BaseException:
                conn.close()
                raise
        return store

    def close(self) -> None:
        """Close the database and release the writer lock (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        _release(self._lock_fd)
        self._lock_fd = None

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._conn is None else ("read-only" if self.readonly else "writer")
        return f"<RunStore {self.folder} ({state})>"

    # ------------------------------------------------------------------ transactions

    @property
    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise DataError(f"{self.path}: the run store is closed")
        return self._conn

    @contextlib.contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """A read transaction: one consistent snapshot for several queries."""
        db = self._db
        try:
            db.execute("BEGIN")
            try:
                yield db
            finally:
                db.execute("ROLLBACK")
        except sqlite3.Error as exc:
            raise DataError(f"{self.path}: cannot read the run store: {exc}") from None

    @contextlib.contextmanager
    def _write(self, what: str) -> Iterator[sqlite3.Connection]:
        """A write transaction: everything inside commits together or not at all."""
        if self.readonly:
            raise DataError(f"{self.path}: opened read-only; cannot {what}")
        db = self._db
        try:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise
        except sqlite3.Error as exc:
            raise DataError(f"{self.path}: cannot {what}: {exc}") from None

    # ------------------------------------------------------------------ run status

    @property
    def rig_text(self) -> str:
        """The rig file's text, as run."""
        return self._texts["rig"]

    @property
    def plan_text(self) -> str:
        """The plan file's text, as run."""
        return self._texts["plan"]

    @property
    def scene_text(self) -> str | None:
        """The scene file's text, as run, or None (no scene: real hardware)."""
        return self._texts.get("scene")

    @property
    def calibration_text(self) -> str | None:
        """The calibration file's text, as run, or None."""
        return self._texts.get("calibration")

    @property
    def status(self) -> RunStatus:
        """The run's current status."""
        with self._read() as db:
            return db.execute("SELECT status FROM run WHERE id = 1").fetchone()[0]

    def status_history(self) -> list[StatusChange]:
        """Every status the run has had, oldest first."""
        with self._read() as db:
            rows = db.execute(
                "SELECT status, time_utc, note FROM run_status ORDER BY seq"
            ).fetchall()
        return [StatusChange(s, _parse_time(t), n) for s, t, n in rows]

    def set_status(self, status: RunStatus, note: str | None = None) -> None:
        """Change the run's status and record it in the history.

        Parameters
        ----------
        status:
            ``running``, ``interrupted``, ``complete`` or ``failed``.  Allowed:
            running -> interrupted | complete | failed; interrupted -> running |
            failed; failed -> running.  ``complete`` needs every pose done,
            failed or unreachable (none pending).
        note:
            Why, in a few words (e.g. ``"Ctrl-C"``, ``"servo 3 overload"``).

        Raises
        ------
        DataError
            An unknown status or a change that is not allowed.
        """
        if status not in RUN_STATUSES:
            raise DataError(f"run status {status!r}; accepted: {', '.join(RUN_STATUSES)}")
        self._change_status(status, note)

    def _change_status(self, status: str, note: str | None) -> None:
        with self._write(f"set the run status to {status}") as db:
            current = db.execute("SELECT status FROM run WHERE id = 1").fetchone()[0]
            if status not in _TRANSITIONS[current]:
                allowed = ", ".join(sorted(_TRANSITIONS[current])) or "none (it is final)"
                raise DataError(
                    f"{self.path}: the run is {current}; it cannot become {status} "
                    f"(allowed: {allowed})"
                )
            if status == "complete":
                pending = db.execute("SELECT count(*) FROM pose WHERE status = 'pending'")
                left = pending.fetchone()[0]
                if left:
                    raise DataError(
                        f"{self.path}: {left} poses are still pending; a run is complete only "
                        "when none is"
                    )
            db.execute("UPDATE run SET status = ? WHERE id = 1", (status,))
            db.execute(
                "INSERT INTO run_status (status, time_utc, note) VALUES (?, ?, ?)",
                (status, _iso(_now()), note),
            )

    # ------------------------------------------------------------------ poses

    def _pose_status(self, db: sqlite3.Connection, index: Any) -> str:
        if not _is_int(index):
            raise DataError(f"{self.path}: pose index {index!r}; expected an integer")
        row = db.execute("SELECT status FROM pose WHERE idx = ?", (int(index),)).fetchone()
        if row is None:
            count = db.execute("SELECT count(*) FROM pose").fetchone()[0]
            raise DataError(
                f"{self.path}: no pose {index}; the run has poses 0..{count - 1}"
                if count
                else f"{self.path}: no pose {index}; the run has no poses"
            )
        return row[0]

    def commit_pose(
        self, index: int, captures: Sequence[CaptureRecord], samples: BRDFSamples
    ) -> None:
        """Store a measured pose: its captures and samples, and mark it done, atomically.

        Everything happens in one transaction: if anything fails (a bad
        record, a duplicate frame, file or actuation, samples of the wrong
        channels, an interrupt) nothing of the pose is stored and it keeps its
        status.

        Parameters
        ----------
        index:
            The pose, which must be pending or failed.
        captures:
            At least one capture; their ``pose`` must be None or ``index``.
        samples:
            The pose's BRDF samples (possibly none), with the run's channels,
            sigma if and only if the run has it, and ``pose`` equal to
            ``index`` for every sample.

        Raises
        ------
        DataError
            Any of the above; the store is unchanged.
        """
        with self._write(f"commit pose {index}") as db:
            status = self._pose_status(db, index)
            if status not in ("pending", "failed"):
                raise DataError(
                    f"{self.path}: pose {index} is {status}; only a pending or failed pose can "
                    "be committed"
                )
            captures = list(captures)
            if not captures:
                raise DataError(
                    f"{self.path}: pose {index}: a done pose needs at least one capture"
                )
            now = _now()
            for capture in captures:
                if not isinstance(capture, CaptureRecord):
                    raise DataError(
                        f"{self.path}: pose {index}: expected CaptureRecords "
                        f"(got {type(capture).__name__})"
                    )
                if capture.pose is not None and capture.pose != index:
                    raise DataError(
                        f"{self.path}: capture {capture.file} belongs to pose {capture.pose}, "
                        f"not {index}"
                    )
                try:
                    db.execute(
                        "INSERT INTO capture (pose, frame, file, sha256, exposure_s, iso, "
                        "actuation_id, time_utc) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (
                            int(index),
                            capture.frame,
                            capture.file,
                            capture.sha256,
                            capture.exposure_s,
                            capture.iso,
                            capture.actuation_id,
                            _iso(capture.time or now),
                        ),
                    )
                except sqlite3.IntegrityError as exc:
                    raise DataError(
                        f"{self.path}: pose {index}: capture {capture.file} (frame "
                        f"{capture.frame}, actuation {capture.actuation_id}) is already "
                        f"stored ({exc})"
                    ) from None
            db.execute(
                "INSERT INTO samples VALUES (?, ?, ?, ?, ?, ?, ?)",
                (int(index), *self._block(int(index), samples)),
            )
            db.execute(
                "UPDATE pose SET status = 'done', reason = NULL, updated_utc = ? WHERE idx = ?",
                (_iso(now), int(index)),
            )

    def _block(self, index: int, samples: BRDFSamples) -> tuple[Any, ...]:
        """The samples row (n, n_channels, wi, wo, value, sigma) of a pose, checked."""
        if not isinstance(samples, BRDFSamples):
            raise DataError(
                f"{self.path}: pose {index}: expected BRDFSamples (got {type(samples).__name__})"
            )
        if samples.channels != self.channels:
            raise DataError(
                f"{self.path}: pose {index}: samples have channels {samples.channels!r}; the run "
                f"stores {self.channels!r}"
            )
        if samples.has_sigma != self.with_sigma:
            need = "with" if self.with_sigma else "without"
            raise DataError(f"{self.path}: pose {index}: the run stores samples {need} sigma")
        if len(samples) and not bool(np.all(samples.pose == index)):
            other = int(samples.pose[samples.pose != index][0])
            raise DataError(
                f"{self.path}: pose {index}: a sample says it came from pose {other}; every "
                f"sample of pose {index} must have pose = {index}"
            )
        return (
            len(samples),
            samples.n_channels,
            _f8(samples.wi),
            _f8(samples.wo),
            _f8(samples.value),
            None if samples.sigma is None else _f8(samples.sigma),
        )

    def mark_failed(self, index: int, reason: str) -> None:
        """Record that a pending (or failed) pose could not be measured this time.

        A failed pose holds no captures or samples and stays in
        :meth:`pending`, so a resume tries it again.

        Raises
        ------
        DataError
            No such pose, an empty reason, or the pose is done or unreachable.
        """
        self._mark(index, "failed", reason)

    def mark_unreachable(self, index: int, reason: str) -> None:
        """Record that a pending (or failed) pose cannot be reached by the rig.

        Parameters
        ----------
        reason:
            One of :data:`gonio.errors.UNREACHABLE_REASONS` (an
            :class:`~gonio.errors.Unreachable`'s ``.reason``).
        """
        self._mark(index, "unreachable", reason)

    def _mark(self, index: int, status: str, reason: str) -> None:
        _check_reason(index, status, reason)
        with self._write(f"mark pose {index} {status}") as db:
            current = self._pose_status(db, index)
            if current not in ("pending", "failed"):
                raise DataError(
                    f"{self.path}: pose {index} is {current}; only a pending or failed pose can "
                    f"be marked {status}"
                )
            db.execute(
                "UPDATE pose SET status = ?, reason = ?, updated_utc = ? WHERE idx = ?",
                (status, reason, _iso(_now()), int(index)),
            )

    def pending(self, *, retry_failed: bool = True) -> list[int]:
        """Indices of the poses still to measure, in execution order.

        Parameters
        ----------
        retry_failed:
            Include failed poses (the default: a resume retries them).
        """
        wanted = "('pending', 'failed')" if retry_failed else "('pending')"
        with self._read() as db:
            rows = db.execute(f"SELECT idx FROM pose WHERE status IN {wanted} ORDER BY idx")
            return [r[0] for r in rows]

    def poses(self) -> list[PoseRecord]:
        """Every pose of the run, in execution order."""
        with self._read() as db:
            rows = db.execute(
                "SELECT idx, wi_x, wi_y, wi_z, wo_x, wo_y, wo_z, joints, status, reason "
                "FROM pose ORDER BY idx"
            ).fetchall()
        return [self._pose_record(row) for row in rows]

    def pose(self, index: int) -> PoseRecord:
        """One pose of the run (DataError if there is no such pose)."""
        with self._read() as db:
            self._pose_status(db, index)
            row = db.execute(
                "SELECT idx, wi_x, wi_y, wi_z, wo_x, wo_y, wo_z, joints, status, reason "
                "FROM pose WHERE idx = ?",
                (int(index),),
            ).fetchone()
        return self._pose_record(row)

    def _pose_record(self, row: Sequence[Any]) -> PoseRecord:
        try:
            return PoseRecord(
                index=row[0],
                wi=row[1:4],
                wo=row[4:7],
                joints=json.loads(row[7]),
                status=row[8],
                reason=row[9],
            )
        except (DataError, ValueError) as exc:
            raise DataError(f"{self.path}: pose {row[0]} is corrupt: {exc}") from None

    # ------------------------------------------------------------------ captures and samples

    def _selected(self, poses: int | Iterable[int] | None) -> list[int] | None:
        if poses is None:
            return None
        wanted = [poses] if _is_int(poses) else list(poses)  # type: ignore[list-item, arg-type]
        for index in wanted:
            if not _is_int(index):
                raise DataError(f"{self.path}: pose index {index!r}; expected an integer")
        return [int(i) for i in wanted]

    def _rows(
        self, db: sqlite3.Connection, sql: str, where: str, poses: list[int] | None, order: str
    ) -> list[Any]:
        """Rows of ``sql``, for all poses or those listed (in chunks, SQLite's limit)."""
        if poses is None:
            return db.execute(f"{sql} {order}").fetchall()
        known = set()
        for start in range(0, len(poses), _SQL_CHUNK):
            chunk = poses[start : start + _SQL_CHUNK]
            marks = ",".join("?" * len(chunk))
            known.update(
                r[0] for r in db.execute(f"SELECT idx FROM pose WHERE idx IN ({marks})", chunk)
            )
        missing = [i for i in poses if i not in known]
        if missing:
            count = db.execute("SELECT count(*) FROM pose").fetchone()[0]
            raise DataError(f"{self.path}: no pose {missing[0]}; the run has poses 0..{count - 1}")
        rows: list[Any] = []
        for start in range(0, len(poses), _SQL_CHUNK):
            chunk = poses[start : start + _SQL_CHUNK]
            marks = ",".join("?" * len(chunk))
            rows.extend(db.execute(f"{sql} WHERE {where} IN ({marks}) {order}", chunk))
        return rows

    def captures(self, poses: int | Iterable[int] | None = None) -> list[CaptureRecord]:
        """The captures of every pose, or of the poses given, by pose then frame."""
        selected = self._selected(poses)
        with self._read() as db:
            rows = self._rows(
                db,
                "SELECT pose, frame, file, sha256, exposure_s, iso, actuation_id, time_utc "
                "FROM capture",
                "pose",
                selected,
                "ORDER BY pose, frame",
            )
        rows.sort(key=lambda r: (r[0], r[1]))
        return [
            CaptureRecord(
                frame=r[1],
                file=r[2],
                sha256=r[3],
                exposure_s=r[4],
                iso=r[5],
                actuation_id=r[6],
                time=_parse_time(r[7]),
                pose=r[0],
            )
            for r in rows
        ]

    def samples(self, poses: int | Iterable[int] | None = None) -> BRDFSamples:
        """The BRDF samples of every done pose, or of the poses given, by pose.

        Returns
        -------
        BRDFSamples
            ``pose`` holds each sample's pose index; empty (with the run's
            channels) when nothing is committed.
        """
        selected = self._selected(poses)
        with self._read() as db:
            rows = self._rows(
                db,
                "SELECT pose, n, n_channels, wi, wo, value, sigma FROM samples",
                "pose",
                selected,
                "ORDER BY pose",
            )
        rows.sort(key=lambda r: r[0])
        if not rows:
            return _empty_samples(self.channels, self.with_sigma)
        return self._decode(rows)

    def _decode(self, rows: Sequence[Any]) -> BRDFSamples:
        c = len(self.channels)
        for pose, _n, n_channels, *_ in rows:
            if n_channels != c:
                raise DataError(
                    f"{self.path}: the samples of pose {pose} have {n_channels} channels; the run "
                    f"has {c}"
                )
        for pose, *_, sigma in rows:
            if (sigma is not None) != self.with_sigma:
                has = "has" if sigma is not None else "lacks"
                raise DataError(
                    f"{self.path}: the samples of pose {pose} {has} sigma; the run stores samples "
                    f"{'with' if self.with_sigma else 'without'} sigma"
                )

        def arrays(column: int, width: int) -> np.ndarray:
            return np.concatenate(
                [np.frombuffer(r[column], dtype="<f8").reshape(r[1], width) for r in rows]
            )

        try:
            return BRDFSamples(
                wi=arrays(3, 3),
                wo=arrays(4, 3),
                value=arrays(5, c),
                sigma=arrays(6, c) if self.with_sigma else None,
                pose=np.repeat([r[0] for r in rows], [r[1] for r in rows]),
                channels=self.channels,
            )
        except (DataError, ValueError) as exc:
            poses = f"pose {rows[0][0]}" if len(rows) == 1 else "a pose"
            raise DataError(f"{self.path}: the samples of {poses} are corrupt: {exc}") from None

    def summary(self) -> RunSummary:
        """Counts of poses by status, captures and samples, from one snapshot."""
        with self._read() as db:
            status = db.execute("SELECT status FROM run WHERE id = 1").fetchone()[0]
            by_status = dict(db.execute("SELECT status, count(*) FROM pose GROUP BY status"))
            captures = db.execute("SELECT count(*) FROM capture").fetchone()[0]
            samples = db.execute("SELECT coalesce(sum(n), 0) FROM samples").fetchone()[0]
        return RunSummary(
            status=status,
            poses=sum(by_status.values()),
            pending=by_status.get("pending", 0),
            done=by_status.get("done", 0),
            failed=by_status.get("failed", 0),
            unreachable=by_status.get("unreachable", 0),
            captures=captures,
            samples=samples,
        )

    # ------------------------------------------------------------------ integrity

    def integrity_check(self, *, verify_files: bool = False) -> list[str]:
        """Everything wrong with the store, one line each (an empty list: all is well).

        Checks SQLite's own ``integrity_check`` and ``foreign_key_check``; that
        every done pose has at least one capture and its samples; that no
        pose that is not done has captures or samples; that no two captures
        share a (pose, frame), a file, an actuation or a sha256; that every
        pose and every sample block decodes to valid values with the run's
        channels and sigma; that the status history ends at the current
        status, and that a complete run has no pending pose.

        Parameters
        ----------
        verify_files:
            Also check that every capture file exists in the run folder with
            the recorded sha256 (reads every file).
        """
        problems: list[str] = []
        with self._read() as db:
            verdict = [r[0] for r in db.execute("PRAGMA integrity_check")]
            if verdict != ["ok"]:
                problems.extend(f"SQLite integrity check: {line}" for line in verdict)
            for table, rowid, parent, _ in db.execute("PRAGMA foreign_key_check"):
                problems.append(f"{table} row {rowid} refers to a {parent} that does not exist")
            for (idx,) in db.execute(
                "SELECT idx FROM pose WHERE status = 'done' AND NOT EXISTS "
                "(SELECT 1 FROM capture WHERE capture.pose = pose.idx) ORDER BY idx"
            ):
                problems.append(f"pose {idx} is done but has no capture")
            for (idx,) in db.execute(
                "SELECT idx FROM pose WHERE status = 'done' AND NOT EXISTS "
                "(SELECT 1 FROM samples WHERE samples.pose = pose.idx) ORDER BY idx"
            ):
                problems.append(f"pose {idx} is done but has no samples")
            for idx, status, count in db.execute(
                "SELECT pose.idx, pose.status, count(*) FROM capture JOIN pose "
                "ON capture.pose = pose.idx WHERE pose.status != 'done' GROUP BY pose.idx"
            ):
                problems.append(f"pose {idx} is {status} but has {count} capture(s)")
            for idx, status in db.execute(
                "SELECT pose.idx, pose.status FROM samples JOIN pose ON samples.pose = pose.idx "
                "WHERE pose.status != 'done' ORDER BY pose.idx"
            ):
                problems.append(f"pose {idx} is {status} but has samples")
            for columns, label in (
                ("pose, frame", "pose and frame"),
                ("file", "file"),
                ("actuation_id", "actuation"),
                ("sha256", "sha256 (the same image stored twice)"),
            ):
                for row in db.execute(
                    f"SELECT {columns}, count(*) FROM capture WHERE {columns.split(',')[0]} "
                    f"IS NOT NULL GROUP BY {columns} HAVING count(*) > 1"
                ):
                    key = ", ".join(str(v) for v in row[:-1])
                    problems.append(f"{row[-1]} captures share the {label} {key}")
            for row in db.execute(
                "SELECT idx, wi_x, wi_y, wi_z, wo_x, wo_y, wo_z, joints, status, reason "
                "FROM pose ORDER BY idx"
            ):
                try:
                    self._pose_record(row)
                except DataError as exc:
                    problems.append(str(exc).removeprefix(f"{self.path}: "))
            for row in db.execute(
                "SELECT pose, n, n_channels, wi, wo, value, sigma FROM samples ORDER BY pose"
            ):
                try:
                    block = self._decode([row])
                except DataError as exc:
                    problems.append(str(exc).removeprefix(f"{self.path}: "))
                    continue
                if len(block) != row[1]:  # pragma: no cover - the CHECKs make this impossible
                    problems.append(f"the samples of pose {row[0]} are corrupt: wrong count")
            status = db.execute("SELECT status FROM run WHERE id = 1").fetchone()[0]
            last = db.execute("SELECT status FROM run_status ORDER BY seq DESC LIMIT 1").fetchone()
            if last is None or last[0] != status:
                problems.append(
                    f"the run is {status} but its status history ends with "
                    f"{last[0] if last else 'nothing'}"
                )
            if status == "complete":
                left = db.execute("SELECT count(*) FROM pose WHERE status = 'pending'").fetchone()
                if left[0]:
                    problems.append(f"the run is complete but {left[0]} poses are pending")
            files = db.execute(
                "SELECT pose, frame, file, sha256 FROM capture ORDER BY pose, frame"
            ).fetchall()
        if verify_files:
            for pose, frame, file, sha in files:
                path = self.folder / file
                try:
                    actual = _sha256_of(path)
                except OSError as exc:
                    problems.append(
                        f"capture file {file} (pose {pose}, frame {frame}) cannot be read: "
                        f"{exc.strerror or exc}"
                    )
                    continue
                if actual != sha:
                    problems.append(
                        f"capture file {file} (pose {pose}, frame {frame}) has sha256 {actual}; "
                        f"the store recorded {sha}"
                    )
        return problems


# --------------------------------------------------------------------------- exports


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote.

    Attributes
    ----------
    path:
        The file written.
    format:
        ``"csv"`` or ``"merl"``.
    samples:
        Samples written (CSV) or binned into the table (MERL).
    cells:
        MERL: cells holding at least one sample; None for CSV.
    dropped:
        MERL: samples not binned because wi or wo is below the horizon.
    clipped:
        MERL: cell channels whose mean was negative, written as 0.
    """

    path: Path
    format: Literal["csv", "merl"]
    samples: int
    cells: int | None = None
    dropped: int = 0
    clipped: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The result as a JSON-ready dict."""
        return {
            "out": str(self.path),
            "format": self.format,
            "samples": self.samples,
            "cells": self.cells,
            "dropped": self.dropped,
            "clipped": self.clipped,
        }


def _source_samples(source: RunStore | BRDFSamples) -> BRDFSamples:
    if isinstance(source, RunStore):
        return source.samples()
    if isinstance(source, BRDFSamples):
        return source
    raise TypeError(f"expected a RunStore or BRDFSamples (got {type(source).__name__})")


def export_csv(source: RunStore | BRDFSamples, path: str | os.PathLike[str]) -> ExportResult:
    """Write samples (a run's, or given) as the interchange CSV, atomically.

    The file is :func:`gonio.samples.write_csv`'s: angles in degrees, values
    and sigmas in 1/sr, a ``pose`` column.

    Raises
    ------
    DataError
        The file cannot be written (the message names it).
    """
    samples = _source_samples(source)
    write_csv(samples, path)
    return ExportResult(path=Path(path), format="csv", samples=len(samples))


def import_csv(path: str | os.PathLike[str]) -> BRDFSamples:
    """Read an interchange CSV (see :func:`gonio.samples.read_csv`)."""
    return read_csv(path)


_MERL_CELLS = MERL_SHAPE[0] * MERL_SHAPE[1] * MERL_SHAPE[2]
_MERL_HEADER = 12
_MERL_SIZE = _MERL_HEADER + 3 * 8 * _MERL_CELLS
_MERL_LAYOUT = (
    "a MERL .binary is three little-endian int32 dims 90, 90, 180, then 3 x 1,458,000 "
    f"float64 ({_MERL_SIZE:,} bytes)"
)


def _merl_rgb(samples: BRDFSamples) -> np.ndarray:
    """(N, 3) values in R, G, B order; one channel becomes grey."""
    if samples.n_channels == 1:
        return np.repeat(samples.value, 3, axis=1)
    if samples.n_channels == 3 and set(samples.channels) == {"r", "g", "b"}:
        return samples.select_channels(("r", "g", "b")).value
    raise DataError(
        f"MERL .binary holds R, G, B: the samples have channels {samples.channels!r}; "
        "accepted: r, g, b (in any order) or a single channel (written as grey)"
    )


def export_merl(source: RunStore | BRDFSamples, path: str | os.PathLike[str]) -> ExportResult:
    """Bin samples into the MERL table and write it as a MERL ``.binary``, atomically.

    Each cell holds the mean of its samples per channel (see the module
    docstring for the conventions); empty cells hold :data:`MERL_MISSING`.

    Parameters
    ----------
    source:
        A run (its samples) or samples, with channels r, g, b or one channel.
    path:
        The file to write (replaced if it exists).

    Returns
    -------
    ExportResult
        Samples binned, cells filled, samples dropped (below the horizon),
        cell channels clipped from negative to 0.

    Raises
    ------
    DataError
        Channels MERL cannot hold, or the file cannot be written.
    """
    path = Path(path)
    samples = _source_samples(source)
    try:
        rgb = _merl_rgb(samples)
    except DataError as exc:
        raise DataError(f"{path}: {exc}") from None
    above = (samples.wi[:, 2] >= 0.0) & (samples.wo[:, 2] >= 0.0)
    cell = merl_index(samples.wi[above], samples.wo[above])
    counts = np.bincount(cell, minlength=_MERL_CELLS)
    filled = counts > 0
    sums = np.stack(
        [np.bincount(cell, weights=rgb[above, c], minlength=_MERL_CELLS) for c in range(3)]
    )
    mean = np.zeros_like(sums)
    np.divide(sums, counts, out=mean, where=filled)
    negative = (mean < 0.0) & filled
    stored = np.where(filled, np.maximum(mean, 0.0) / np.asarray(MERL_SCALE)[:, None], MERL_MISSING)
    header = np.asarray(MERL_SHAPE, dtype="<i4").tobytes()
    _write_atomically(path, (header, _f8(stored)), "MERL table")
    return ExportResult(
        path=path,
        format="merl",
        samples=int(above.sum()),
        cells=int(filled.sum()),
        dropped=int(len(samples) - above.sum()),
        clipped=int(negative.sum()),
    )


def _merl_cell_angles(
    flat: np.ndarray, positions: Literal["centre", "tabulation"]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_h, theta_d, phi_d) in rad of flat MERL cell indices."""
    _, n_d, n_p = MERL_SHAPE
    i_h, rest = np.divmod(flat, n_d * n_p)
    i_d, i_p = np.divmod(rest, n_p)
    lower = merl_angles(i_h, i_d, i_p)
    if positions == "tabulation":
        return lower
    upper_h = merl_angles(i_h + 1, 0, 0)[0]  # (90 / 90)^2 pi/2 = pi/2 for the last bin
    return (
        0.5 * (lower[0] + upper_h),
        (i_d + 0.5) / n_d * (0.5 * np.pi),
        (i_p + 0.5) / n_p * np.pi,
    )


def import_merl(
    path: str | os.PathLike[str], *, positions: Literal["centre", "tabulation"] = "centre"
) -> BRDFSamples:
    """Read a MERL ``.binary`` table as samples, one per valid cell.

    Parameters
    ----------
    path:
        The file.
    positions:
        Where a cell's sample is placed: ``"centre"`` (the midpoint of the
        bin in theta_h, theta_d and phi_d) or ``"tabulation"`` (the bin's
        lower edge, :func:`gonio.geometry.merl_angles`); phi_h = 0.

    Returns
    -------
    BRDFSamples
        Channels ("r", "g", "b"), values in 1/sr (stored * scale), no sigma,
        pose 0, in flat cell order; cells with a negative value in any
        channel, or with wi or wo below the horizon, are left out.

    Raises
    ------
    DataError
        The file cannot be read, its header is not 90, 90, 180 (or a dim is
        negative), its size is not that of the table, or a value is not finite.
    """
    path = Path(path)
    if positions not in ("centre", "tabulation"):
        raise DataError(f"positions {positions!r}; accepted: centre, tabulation")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read MERL table: {exc.strerror or exc}") from None
    if len(raw) < _MERL_HEADER:
        raise DataError(f"{path}: {len(raw)} bytes, too short for a header; {_MERL_LAYOUT}")
    dims = tuple(int(d) for d in np.frombuffer(raw, dtype="<i4", count=3))
    if min(dims) <= 0:
        raise DataError(f"{path}: header dims {dims} are not all positive; {_MERL_LAYOUT}")
    if dims != MERL_SHAPE:
        raise DataError(
            f"{path}: header dims {dims}; gonio reads the standard MERL table "
            f"{MERL_SHAPE} (theta_h, theta_d, phi_d)"
        )
    if len(raw) != _MERL_SIZE:
        kind = "truncated" if len(raw) < _MERL_SIZE else "has trailing bytes"
        raise DataError(f"{path}: {len(raw):,} bytes, {kind}; {_MERL_LAYOUT}")
    stored = np.frombuffer(raw, dtype="<f8", offset=_MERL_HEADER).reshape(3, _MERL_CELLS)
    bad = ~np.isfinite(stored)
    if bad.any():
        channel, flat = (int(v) for v in np.argwhere(bad)[0])
        i_h, rest = divmod(flat, MERL_SHAPE[1] * MERL_SHAPE[2])
        i_d, i_p = divmod(rest, MERL_SHAPE[2])
        raise DataError(
            f"{path}: cell (theta_h {i_h}, theta_d {i_d}, phi_d {i_p}) of channel "
            f"{'RGB'[channel]} is {stored[channel, flat]!r}; values must be finite "
            "(a negative value marks a missing cell)"
        )
    flat = np.flatnonzero(np.all(stored >= 0.0, axis=0))
    theta_h, theta_d, phi_d = _merl_cell_angles(flat, positions)
    wi, wo = directions_from_half_diff(theta_h, 0.0, theta_d, phi_d)
    above = (wi[:, 2] >= 0.0) & (wo[:, 2] >= 0.0)
    value = stored[:, flat[above]].T * np.asarray(MERL_SCALE)
    return BRDFSamples(wi=wi[above], wo=wo[above], value=value, channels=("r", "g", "b"))
