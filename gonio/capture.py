"""Shutter budgeting: the shutter ledger, the exposure (bracket) planner, the scheduler.

A mechanical shutter is rated for 50k to 500k actuations and one material can
take thousands of photographs, so every actuation is a budgeted resource
(PHYSICS.md section 6).  Three pieces, all free of devices:

* :class:`ShutterLedger` counts every actuation of every camera body, durably,
  *before* the shutter is released.
* :class:`ExposurePlanner` chooses, for each pose, the smallest bracket of
  exposure times that measures every patch of the sample at a target
  signal-to-noise ratio.
* :class:`Scheduler` turns a plan, a camera body in the ledger and a budget into
  a :class:`Schedule` (a plain value) or refuses with the numbers.

The ledger: decisions
---------------------
* **Where.** :func:`ledger_path` resolves, in this order, an explicit path (the
  CLI's ``--ledger``), the environment variable :data:`LEDGER_ENV`
  (``GONIO_LEDGER``; empty counts as unset), and
  ``platformdirs.user_data_path("gonio", appauthor=False) /
  "shutter-ledger.sqlite"``.  Only the default folder is created when missing:
  an explicit path whose folder does not exist is a typo, and a ConfigError.
* **One SQLite file, WAL, ``synchronous = FULL``**: every commit is on disk
  (not only in the OS cache) when it returns, so neither a SIGKILL nor a power
  cut loses a counted actuation.  Several processes may share the file (a
  ``gonio shutter`` beside a running acquisition); writers wait up to 30 s.
  ``PRAGMA user_version`` is the schema version (:data:`SCHEMA_VERSION`); a
  database with other tables and no version is refused as "not a ledger".
* **Tables.**  ``bodies``: one row per camera body (serial, default shutter
  kind, rated life, when it was first registered, the count offset a user
  set).  ``actuations``: one row per shutter release (body, run id, pose index,
  frame index, shutter kind, unix time, whether its file arrived and which
  file).  ``adjustments``: every :meth:`ShutterLedger.set_count` (date, the
  reading, the ledger's count before it, the offset after, a note).  Nothing is
  ever deleted or rewritten except an actuation's ``arrived``/``file``.
* **Counted before release.** :meth:`ShutterLedger.record` inserts one row in
  its own transaction and returns its id only after the commit; the run loop
  passes :meth:`ShutterLedger.trigger` (a closure around it) as the camera's
  ``on_trigger``.  A shutter that fired is counted even if no file arrives;
  :meth:`ShutterLedger.mark_arrived` notes the file afterwards.  A repeated
  ``(run, pose, frame)`` is a retry and is a second actuation, never merged.
* **Wear.**  Each actuation carries its own shutter kind (a body may switch
  between its mechanical and electronic shutter; the default is the body's).
  Electronic actuations are recorded but do not wear: a body's count is
  ``offset + mechanical actuations recorded``; percent used is ``100 count /
  rated life``; remaining is ``rated life - count`` (negative past the rating).
* **A reading from the camera** (:meth:`ShutterLedger.set_count`) sets the
  offset so the count equals the reading at that moment, and is stored with its
  date as an adjustment: history is never deleted.  (Bodies differ in what their
  own counter includes; the user decides which reading to trust.)
* Calls are serialised by a lock, so a camera driver may call ``on_trigger``
  from its own thread.

The exposure planner: the formulas
----------------------------------
Units: a *rate* ``r`` is the normalised signal per second at the reference ISO
(camera units, :mod:`gonio.calibration`); a surface of BRDF ``f`` under
irradiance ``E`` has ``r = f E``.  At ISO ``iso`` and exposure ``t`` a frame
records the normalised signal ``s = r t k`` with ``k = iso / iso_reference``.

* Noise of one photosite in one frame, in electrons, with ``g`` =
  ``SensorModel.gain_at(iso)`` electrons per normalised unit and ``N = s g``:
  ``sigma^2 = N + R^2``, ``R^2 = read_noise_e^2 + (g q)^2 / 12`` (``q`` the
  optional quantisation step); ``SNR(s) = N / sqrt(N + R^2)``.  This is
  :meth:`SensorModel.variance` plus quantisation, as radiometry weights it.
* The signal that reaches the target ``T`` solves ``N^2 = T^2 (N + R^2)``:
  ``N_T = (T^2 / 2) (1 + sqrt(1 + 4 R^2 / T^2))``, ``s_T = N_T / g`` (no
  cancellation for any ``R``, ``T``).
* A frame is usable from ``s_T`` up to the usable top ``u`` (default 0.8 of full
  scale: headroom for the prior's error, the flat field and PRNU below the
  0.99 at which radiometry calls a photosite saturated).  One frame's usable
  range is ``D = u / s_T``, ``L = ln D``; ``D <= 1`` (the target is above what
  one frame can give at that ISO) is a ConfigError up front.  Frames are never
  stacked to reach the target: only brackets are planned.
* For a pose with expected rates ``r_j`` over the sample's patches and channels,
  the patches that matter are those with ``r_j > 0`` and ``r_j >= floor *
  max r`` (``relative_floor``, default 0: every lit patch).  With ``r_hi``,
  ``r_lo`` their largest and smallest rates, the exposure window in log space
  is ``A = ln(u / (k r_hi))`` (the longest exposure that saturates nothing) and
  ``B = ln(s_T / (k r_lo))`` (the shortest that brings the dimmest patch to the
  target), each clipped into ``[ln t_min, ln t_max]``.  With ``G = B - A``:

      ``n = 1 + max(0, ceil(G / L))``,

  i.e. ``n = ceil(ln(R_scene) / ln(D))`` frames for a scene range
  ``R_scene = r_hi / r_lo``, never fewer than one.  The frames are spaced evenly
  in ``ln t``: the slack ``s = (n - 1) L - G >= 0`` is split into ``n + 1``
  equal parts ``m``, one for each end and one for each overlap between
  neighbouring frames: ``ln t_1 = A - m``, ``ln t_(i+1) = ln t_i + L - m``.  So
  the brightest patch sits ``m`` below the top in the shortest frame, the
  dimmest ``m`` above the target in the longest, and a prior wrong by up to a
  factor ``e^m`` either way costs nothing.  One frame sits at the geometric
  middle of its window.  Each exposure is clipped into the limits afterwards
  (only an end frame moves, by less than ``m``: coverage is kept).
* Where ``n`` exceeds ``max_frames`` the bracket keeps the bright end (a
  saturated photosite is lost; a dim one is only noisy): ``max_frames`` frames
  from ``A`` spaced by exactly ``L``, and the dim end falls short.
* Every bracket is then *checked*, independently of how it was placed: each
  patch's best SNR over the frames where it is not saturated.  What falls short
  is stated in :attr:`Bracket.issues`, never silently: ``dark`` (nothing on the
  sample is expected to give signal: one frame at ``t_max`` measures an upper
  bound), ``saturated`` (some patch saturates even at ``t_min``),
  ``below-target`` (some patch stays below the target SNR, e.g. at ``t_max``)
  and ``frame-limit`` (the range needed more than ``max_frames``).
* Everything is computed in log space (rates from 1e-300 to 1e300, ranges of
  2^20 and more, zeros): no division by zero, no overflow, no NaN.
* The target is per photosite in one frame (conservative: a patch averages many
  photosites).  Exposure times are continuous; a camera uses the nearest it
  offers and reports it (``CaptureInfo.exposure_s``).
* Expected rates come from a prior (:class:`Prior`: a gonio.brdf model name,
  options and parameters, from the plan or from the live fit; or any object
  with ``eval(wi, wo) -> (N, C)``, the :class:`BRDFPrior` protocol) through
  :func:`expected_rates`: ``r = f(w_i, w_o) E_ref (d_ref / d)^2 cos theta_i``
  at each point of the sample with its own near-field directions
  (:meth:`gonio.rig.Rig.near_field`).  :func:`sample_points` spans the sample
  square edge to edge, so the extremes of every patch are seen.  The dark frame
  and the flat field's few percent are inside the usable top's headroom.

The scheduler: decisions
------------------------
* Cost = the sum of the brackets' frames (with no planner: the plan's
  ``frames_per_pose`` at its ``exposure_s``).  The limit is the smaller of
  ``budget - spent`` (``spent``: what a resumed run already used) and, for a
  mechanical shutter, the body's remaining rated life.  A cost above the limit
  is refused (:class:`~gonio.errors.BudgetError`, one line with the cost, the
  budget and the remaining life) unless the policy says otherwise:
* ``coarsen`` thins the plan evenly in its raster order (the plan's own nested
  loop, ``Plan.grid_index``): of the N poses it keeps the ``m`` at raster
  positions ``floor((j + 1/2) N / m)``, ``j = 0..m-1``, for the largest ``m``
  whose cost fits (a bisection that keeps "fits" at its lower end, so the
  result always fits, even where brackets differ in size).
* ``priority`` keeps the poses that matter most for a fit.  Each pose's score
  (:func:`priority_scores`) is the largest of three terms in [0, 1]:
  ``exp(-d_s^2 / (2 w_s^2))`` with ``d_s`` the angle between w_o and the mirror
  direction of w_i (specular peak), ``exp(-(d_r - gap)^2 / (2 w_r^2))`` with
  ``d_r`` the angle between w_o and w_i and ``gap`` the rig's closest approach to
  retroreflection (retro peak), and ``clip((theta_max - theta_g) / (90 deg -
  theta_g), 0, 1)`` with ``theta_max = max(theta_i, theta_o)`` (grazing);
  ``w_s = w_r = 10 deg``, ``theta_g = 60 deg``.  Poses are ranked by score (ties
  in raster order) and the longest prefix of the ranking that fits is kept: every
  kept pose scores at least as high as every dropped one.
* Either policy reports what it dropped (plan pose indices) and how it thinned;
  a policy that can keep no pose at all is refused like ``refuse``.
* Kept poses run in the plan's execution order; the moves between poses that
  were not neighbours are re-routed (:meth:`gonio.rig.Rig.routes`; where no clear
  route exists, the original path through the dropped poses is kept as
  via-points) and re-timed as the planner times them: the slowest joint's
  trapezoid plus ``settle_s`` per stop.  Duration = moves + settling + exposures
  + ``frame_overhead_s`` per frame.
"""

from __future__ import annotations

import math
import os
import sqlite3
import threading
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gonio import brdf
from gonio.calibration import Calibration, SensorModel
from gonio.errors import BudgetError, ConfigError, DataError, Unreachable
from gonio.plan import Plan
from gonio.rig import Rig, separation

__all__ = [
    "BRACKET_ISSUES",
    "LEDGER_ENV",
    "LEDGER_NAME",
    "POLICIES",
    "SCHEMA_VERSION",
    "Actuation",
    "Adjustment",
    "BRDFPrior",
    "Body",
    "Bracket",
    "ExposurePlanner",
    "Prior",
    "Schedule",
    "ScheduledPose",
    "Scheduler",
    "ShutterLedger",
    "Trigger",
    "expected_rates",
    "ledger_path",
    "priority_scores",
    "sample_points",
]

FloatArray = NDArray[np.float64]
ShutterKind = Literal["mechanical", "electronic"]
Policy = Literal["refuse", "coarsen", "priority"]

#: Environment variable naming the ledger file.
LEDGER_ENV = "GONIO_LEDGER"
#: File name of the default ledger in the user's data directory.
LEDGER_NAME = "shutter-ledger.sqlite"
#: The ledger's schema version (``PRAGMA user_version``).
SCHEMA_VERSION = 1
#: Over-budget policies.
POLICIES: tuple[str, ...] = ("refuse", "coarsen", "priority")
#: What a bracket can fall short on (see :class:`Bracket`).
BRACKET_ISSUES: tuple[str, ...] = ("dark", "saturated", "below-target", "frame-limit")
_SHUTTERS = ("mechanical", "electronic")
_BUSY_TIMEOUT_S = 30.0
# Log signals below this are clamped before exp(): SNR there is 0 to any precision,
# and exp() of it neither underflows nor loses the sign.
_LN_SIGNAL_FLOOR = -600.0
_SNR_TOLERANCE = 1e-9
_POSE_CHUNK = 2048


# =========================================================================== the ledger


def _default_ledger() -> Path:
    import platformdirs

    return platformdirs.user_data_path("gonio", appauthor=False) / LEDGER_NAME


def _resolve(explicit: str | os.PathLike[str] | None) -> tuple[Path, str, bool]:
    """(path, how it was chosen for messages, whether its folder may be created)."""
    if explicit is not None and str(explicit) != "":
        return Path(explicit), f"--ledger {explicit}", False
    env = os.environ.get(LEDGER_ENV, "")
    if env:
        return Path(env), f"{LEDGER_ENV}={env}", False
    path = _default_ledger()
    return path, f"shutter ledger {path}", True


def ledger_path(explicit: str | os.PathLike[str] | None = None) -> Path:
    """Where the shutter ledger is: ``explicit``, else ``$GONIO_LEDGER``, else the default.

    The default is ``shutter-ledger.sqlite`` in the user's data directory
    (``platformdirs.user_data_path("gonio", appauthor=False)``).
    """
    return _resolve(explicit)[0]


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Body:
    """One camera body as the ledger counts it.

    Attributes
    ----------
    serial:
        The body's serial number (the rig file's ``[camera] serial``).
    shutter:
        Its default shutter: ``"mechanical"`` or ``"electronic"``.
    rated_life:
        Rated mechanical actuations.
    registered:
        When the ledger first saw it (ISO 8601, UTC).
    offset:
        Count offset from the last :meth:`ShutterLedger.set_count` (0 before any).
    mechanical, electronic:
        Actuations recorded of each kind.
    """

    serial: str
    shutter: ShutterKind
    rated_life: int
    registered: str
    offset: int
    mechanical: int
    electronic: int

    @property
    def actuations(self) -> int:
        """The wear count: offset + mechanical actuations recorded."""
        return self.offset + self.mechanical

    @property
    def remaining(self) -> int:
        """Rated life left, actuations (negative past the rating)."""
        return self.rated_life - self.actuations

    @property
    def percent_used(self) -> float:
        """Share of the rated life used, percent."""
        return 100.0 * self.actuations / self.rated_life

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (the ``gonio shutter --json`` body)."""
        return {
            "serial": self.serial,
            "shutter": self.shutter,
            "actuations": self.actuations,
            "rated_life": self.rated_life,
            "percent_used": self.percent_used,
            "remaining": self.remaining,
            "offset": self.offset,
            "recorded_mechanical": self.mechanical,
            "recorded_electronic": self.electronic,
            "registered": self.registered,
        }


@dataclass(frozen=True)
class Actuation:
    """One recorded shutter release.

    Attributes
    ----------
    id:
        The ledger's id (never reused).
    serial, run_id, pose, frame:
        The body, and the run, pose index and frame index it served.
    shutter:
        The shutter that fired.
    time:
        When it was recorded, unix seconds.
    arrived:
        Whether its file arrived (:meth:`ShutterLedger.mark_arrived`).
    file:
        The file, when it arrived.
    """

    id: int
    serial: str
    run_id: str
    pose: int
    frame: int
    shutter: ShutterKind
    time: float
    arrived: bool
    file: str | None


@dataclass(frozen=True)
class Adjustment:
    """A count read from the camera and set by a user.

    Attributes
    ----------
    serial, date, note:
        The body, when (ISO 8601, UTC) and why.
    reading:
        The count the user set (the camera's reading).
    before:
        The ledger's count just before.
    offset:
        The offset after, so that the count then equalled ``reading``.
    """

    serial: str
    date: str
    reading: int
    before: int
    offset: int
    note: str


_SCHEMA = """
CREATE TABLE bodies (
    serial TEXT PRIMARY KEY,
    shutter TEXT NOT NULL CHECK (shutter IN ('mechanical', 'electronic')),
    rated_life INTEGER NOT NULL CHECK (rated_life > 0),
    registered TEXT NOT NULL,
    count_offset INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE actuations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    serial TEXT NOT NULL REFERENCES bodies(serial),
    run_id TEXT NOT NULL,
    pose INTEGER NOT NULL,
    frame INTEGER NOT NULL,
    shutter TEXT NOT NULL CHECK (shutter IN ('mechanical', 'electronic')),
    time REAL NOT NULL,
    arrived INTEGER NOT NULL DEFAULT 0,
    file TEXT
);
CREATE INDEX actuations_by_run ON actuations (run_id, pose);
CREATE INDEX actuations_by_body ON actuations (serial, shutter);
CREATE TABLE adjustments (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    serial TEXT NOT NULL REFERENCES bodies(serial),
    date TEXT NOT NULL,
    reading INTEGER NOT NULL,
    before INTEGER NOT NULL,
    count_offset INTEGER NOT NULL,
    note TEXT NOT NULL DEFAULT ''
);
"""

_BODY_SELECT = """
SELECT b.serial, b.shutter, b.rated_life, b.registered, b.count_offset,
    (SELECT COUNT(*) FROM actuations a WHERE a.serial = b.serial AND a.shutter = 'mechanical'),
    (SELECT COUNT(*) FROM actuations a WHERE a.serial = b.serial AND a.shutter = 'electronic')
FROM bodies b
"""
_ACTUATION_SELECT = (
    "SELECT id, serial, run_id, pose, frame, shutter, time, arrived, file FROM actuations"
)


def _check_serial(serial: object) -> str:
    if not isinstance(serial, str) or not serial.strip():
        raise ConfigError(f"camera serial: expected a non-empty string (got {serial!r})")
    return serial


def _check_shutter(shutter: object) -> ShutterKind:
    if shutter not in _SHUTTERS:
        raise ConfigError(f"shutter: accepted: 'mechanical' or 'electronic' (got {shutter!r})")
    return shutter  # type: ignore[return-value]


def _check_count(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum} (got {value!r})")
    return int(value)


class ShutterLedger:
    """Every shutter actuation of every camera body, in one durable SQLite file.

    Parameters
    ----------
    path:
        The ledger file; None resolves it by :func:`ledger_path`.  The file is
        created (with its schema) when missing.

    Raises
    ------
    ConfigError
        The folder does not exist, the file cannot be opened or written, or it
        is not a gonio shutter ledger (one line naming the path).
    """

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        resolved, label, create_folder = _resolve(path)
        self.path = resolved
        self._label = label
        self._lock = threading.Lock()
        if resolved.is_dir():
            raise ConfigError(f"{label}: is a folder; expected a ledger file path")
        folder = resolved.parent
        if not folder.is_dir():
            if not create_folder:
                raise ConfigError(f"{label}: folder {folder} does not exist")
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"{label}: cannot create {folder}: {exc.strerror}") from None
        try:
            self._db = sqlite3.connect(
                resolved, timeout=_BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as exc:
            raise ConfigError(f"{label}: cannot open: {exc}") from None
        try:
            self._setup()
        except sqlite3.Error as exc:
            self._db.close()
            raise ConfigError(f"{label}: not a usable gonio shutter ledger: {exc}") from None
        except ConfigError:
            self._db.close()
            raise

    # ----------------------------------------------------------------- connection

    def _setup(self) -> None:
        db = self._db
        mode = db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise ConfigError(
                f"{self._label}: the file system does not support SQLite's WAL mode "
                f"(got journal mode {mode}); put the ledger on a local disk"
            )
        db.execute("PRAGMA synchronous = FULL")
        db.execute("PRAGMA foreign_keys = ON")
        db.execute("BEGIN IMMEDIATE")
        try:
            version = db.execute("PRAGMA user_version").fetchone()[0]
            if version == 0:
                tables = db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0]
                if tables:
                    raise ConfigError(
                        f"{self._label}: is an SQLite database but not a gonio shutter ledger"
                    )
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        db.execute(statement)
                db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            elif version != SCHEMA_VERSION:
                raise ConfigError(
                    f"{self._label}: ledger schema version {version}; this gonio reads "
                    f"version {SCHEMA_VERSION}"
                )
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close the file (every recorded actuation is already committed)."""
        with self._lock:
            self._db.close()

    def __enter__(self) -> ShutterLedger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, statements: Any) -> Any:
        """Run ``statements(db)`` in one IMMEDIATE transaction, committed before returning."""
        with self._lock:
            db = self._db
            try:
                db.execute("BEGIN IMMEDIATE")
                try:
                    result = statements(db)
                    db.execute("COMMIT")
                except BaseException:
                    if db.in_transaction:
                        db.execute("ROLLBACK")
                    raise
            except sqlite3.Error as exc:
                raise ConfigError(f"{self._label}: cannot write: {exc}") from None
            return result

    def _read(self, sql: str, args: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            try:
                return self._db.execute(sql, tuple(args)).fetchall()
            except sqlite3.Error as exc:
                raise ConfigError(f"{self._label}: cannot read: {exc}") from None

    # ----------------------------------------------------------------- bodies

    @staticmethod
    def _body(row: tuple[Any, ...]) -> Body:
        return Body(row[0], row[1], int(row[2]), row[3], int(row[4]), int(row[5]), int(row[6]))

    def bodies(self) -> tuple[Body, ...]:
        """Every registered body, by serial."""
        return tuple(self._body(r) for r in self._read(_BODY_SELECT + " ORDER BY b.serial"))

    def find(self, serial: str) -> Body | None:
        """The body with this serial, or None."""
        rows = self._read(_BODY_SELECT + " WHERE b.serial = ?", (serial,))
        return self._body(rows[0]) if rows else None

    def body(self, serial: str) -> Body:
        """The body with this serial.

        Raises
        ------
        ConfigError
            It is not registered.
        """
        found = self.find(serial)
        if found is None:
            raise ConfigError(
                f"{self._label}: camera {serial!r} is not registered; register it with "
                f"'gonio shutter register {serial} --rated-life N'"
            )
        return found

    def register(self, serial: str, rated_life: int, shutter: ShutterKind = "mechanical") -> Body:
        """Register a body, or correct a registered body's rated life and default shutter.

        Parameters
        ----------
        serial:
            The body's serial number.
        rated_life:
            Rated mechanical actuations, > 0.
        shutter:
            Its default shutter kind.
        """
        serial = _check_serial(serial)
        rated_life = _check_count("rated life", rated_life, 1)
        shutter = _check_shutter(shutter)

        def write(db: sqlite3.Connection) -> None:
            db.execute(
                "INSERT INTO bodies (serial, shutter, rated_life, registered) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (serial) DO UPDATE SET shutter = excluded.shutter, "
                "rated_life = excluded.rated_life",
                (serial, shutter, rated_life, _now_iso()),
            )

        self._write(write)
        return self.body(serial)

    def ensure_body(
        self, serial: str, rated_life: int, shutter: ShutterKind = "mechanical"
    ) -> Body:
        """The body, registered with these values when first seen (a known body is kept as is)."""
        found = self.find(_check_serial(serial))
        return found if found is not None else self.register(serial, rated_life, shutter)

    def set_count(self, serial: str, count: int, note: str = "") -> Body:
        """Set a body's count to a reading from the camera (stored as a dated adjustment).

        Parameters
        ----------
        serial:
            A registered body.
        count:
            The camera's actuation count now, >= 0.
        note:
            Why, or where the reading came from.
        """
        count = _check_count("count", count, 0)
        self.body(serial)

        def write(db: sqlite3.Connection) -> None:
            (offset,) = db.execute(
                "SELECT count_offset FROM bodies WHERE serial = ?", (serial,)
            ).fetchone()
            (mechanical,) = db.execute(
                "SELECT COUNT(*) FROM actuations WHERE serial = ? AND shutter = 'mechanical'",
                (serial,),
            ).fetchone()
            new_offset = count - mechanical
            db.execute("UPDATE bodies SET count_offset = ? WHERE serial = ?", (new_offset, serial))
            db.execute(
                "INSERT INTO adjustments (serial, date, reading, before, count_offset, note) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (serial, _now_iso(), count, offset + mechanical, new_offset, str(note)),
            )

        self._write(write)
        return self.body(serial)

    def adjustments(self, serial: str) -> tuple[Adjustment, ...]:
        """Every count set on a body, oldest first."""
        rows = self._read(
            "SELECT serial, date, reading, before, count_offset, note FROM adjustments "
            "WHERE serial = ? ORDER BY id",
            (serial,),
        )
        return tuple(Adjustment(r[0], r[1], int(r[2]), int(r[3]), int(r[4]), r[5]) for r in rows)

    # ----------------------------------------------------------------- actuations

    def record(
        self, serial: str, run_id: str, pose: int, frame: int, shutter: ShutterKind | None = None
    ) -> int:
        """Count one actuation, durably, and return its id.

        Call it *before* the shutter is released (through :meth:`trigger` as the
        camera's ``on_trigger``): the row is committed to disk when this returns.

        Parameters
        ----------
        serial:
            A registered body.
        run_id, pose, frame:
            The run, the pose index (the plan's execution index) and the frame
            index within the pose's bracket.
        shutter:
            The shutter that fires; None for the body's default.
        """
        kind = None if shutter is None else _check_shutter(shutter)
        pose = _check_count("pose", pose, 0)
        frame = _check_count("frame", frame, 0)

        def write(db: sqlite3.Connection) -> int:
            row = db.execute("SELECT shutter FROM bodies WHERE serial = ?", (serial,)).fetchone()
            if row is None:
                raise ConfigError(
                    f"{self._label}: camera {serial!r} is not registered; register it with "
                    f"'gonio shutter register {serial} --rated-life N'"
                )
            cursor = db.execute(
                "INSERT INTO actuations (serial, run_id, pose, frame, shutter, time) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (serial, str(run_id), pose, frame, kind or row[0], time.time()),
            )
            return int(cursor.lastrowid or 0)

        return int(self._write(write))

    def trigger(
        self, serial: str, run_id: str, pose: int, frame: int, shutter: ShutterKind | None = None
    ) -> Trigger:
        """An ``on_trigger`` callback that records this frame's actuation when called."""
        return Trigger(self, serial, run_id, pose, frame, shutter)

    def mark_arrived(self, actuation_id: int, file: str | os.PathLike[str]) -> None:
        """Note that the capture of an actuation arrived, and its file.

        Raises
        ------
        DataError
            No actuation has this id.
        """

        def write(db: sqlite3.Connection) -> int:
            cursor = db.execute(
                "UPDATE actuations SET arrived = 1, file = ? WHERE id = ?",
                (str(file), int(actuation_id)),
            )
            return cursor.rowcount

        if self._write(write) != 1:
            raise DataError(f"{self._label}: no actuation {actuation_id} in the ledger")

    @staticmethod
    def _actuation(r: tuple[Any, ...]) -> Actuation:
        return Actuation(
            int(r[0]), r[1], r[2], int(r[3]), int(r[4]), r[5], float(r[6]), bool(r[7]), r[8]
        )

    def run_actuations(self, run_id: str) -> tuple[Actuation, ...]:
        """Every actuation a run spent (across resumes), in order."""
        rows = self._read(_ACTUATION_SELECT + " WHERE run_id = ? ORDER BY id", (str(run_id),))
        return tuple(self._actuation(r) for r in rows)

    def pose_actuations(self, run_id: str, pose: int) -> tuple[Actuation, ...]:
        """Every actuation spent on one pose of a run (a resume never re-shoots these)."""
        rows = self._read(
            _ACTUATION_SELECT + " WHERE run_id = ? AND pose = ? ORDER BY id",
            (str(run_id), int(pose)),
        )
        return tuple(self._actuation(r) for r in rows)


class Trigger:
    """The ``on_trigger`` of one frame: records its actuation when the camera calls it.

    Attributes
    ----------
    ids:
        The actuation ids recorded (one per call: a camera that fires twice
        counts twice).
    """

    def __init__(
        self,
        ledger: ShutterLedger,
        serial: str,
        run_id: str,
        pose: int,
        frame: int,
        shutter: ShutterKind | None = None,
    ) -> None:
        self._ledger = ledger
        self._args = (serial, run_id, pose, frame, shutter)
        self.ids: list[int] = []

    def __call__(self) -> None:
        self.ids.append(self._ledger.record(*self._args))

    @property
    def actuation_id(self) -> int | None:
        """The last actuation recorded, None before the camera called."""
        return self.ids[-1] if self.ids else None


# =========================================================================== expected signal


@runtime_checkable
class BRDFPrior(Protocol):
    """What the exposure planner needs of a prior: BRDF values at direction pairs."""

    def eval(self, wi: FloatArray, wo: FloatArray) -> FloatArray:
        """f_r in 1/sr, (N, C), for unit directions (N, 3) in the sample frame."""
        ...


@dataclass(frozen=True)
class Prior:
    """A BRDF prior: a gonio.brdf model with its options and parameters.

    The plan's guess of the material or the live fit's current result; both
    are a model and parameters.

    Attributes
    ----------
    model:
        A registered name (``"ggx"``, ``"lambert+ggx"``) or a built
        :class:`gonio.brdf.Model`.
    params:
        Parameter name -> float or per-channel sequence.
    options:
        Model options (``fresnel="conductor"``), used with a name.

    Raises
    ------
    ModelError
        An unknown model or option (at construction), bad parameters (at eval).
    """

    model: str | brdf.Model
    params: Mapping[str, Any]
    options: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _ = self.built

    @cached_property
    def built(self) -> brdf.Model:
        """The model object."""
        if isinstance(self.model, str):
            return brdf.get(self.model, **dict(self.options))
        return self.model

    def eval(self, wi: FloatArray, wo: FloatArray) -> FloatArray:
        """f_r in 1/sr, (N, C)."""
        return np.asarray(self.built.eval(wi, wo, self.params), dtype=np.float64)


def sample_points(size_m: float, n: int = 9) -> FloatArray:
    """An n x n grid over the sample square, edge to edge, (n*n, 2) in metres.

    Parameters
    ----------
    size_m:
        Side of the square sample [-s/2, s/2]^2, metres.
    n:
        Points per side (>= 1; 1 gives the centre).
    """
    if not (math.isfinite(size_m) and size_m > 0.0):
        raise ConfigError(f"sample size: expected a number > 0 metres (got {size_m!r})")
    if n < 1:
        raise ConfigError(f"sample points per side: expected an integer >= 1 (got {n!r})")
    g = np.zeros(1) if n == 1 else np.linspace(-0.5 * size_m, 0.5 * size_m, n)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel()], axis=-1)


def expected_rates(
    prior: BRDFPrior,
    calibration: Calibration,
    rig: Rig,
    joints: ArrayLike,
    points: ArrayLike,
) -> FloatArray:
    """Expected normalised signal rates at points of the sample, for one or many poses.

    ``r = f(w_i, w_o) E_ref (d_ref / d)^2 cos theta_i`` with each point's own
    near-field directions and light distance: normalised units per second at
    the reference ISO.

    Parameters
    ----------
    prior:
        BRDF values (a :class:`Prior` or anything with ``eval(wi, wo)``).
    calibration:
        Its light reference (E_ref per channel at d_ref).
    rig:
        The kinematics (where the light and camera are).
    joints : array_like, shape (4,) or (K, 4)
        The poses' joints, rad.
    points : array_like, shape (P, 2) or (P, 3)
        Points of the sample, metres (:func:`sample_points`).

    Returns
    -------
    ndarray, shape (P, C) for one pose or (K, P, C)
        C is the calibration's channel count (a one-channel prior is grey).

    Raises
    ------
    ConfigError
        The prior's channels do not match the calibration's.
    """
    q = np.asarray(rig.as_array(joints), dtype=np.float64)
    single = q.ndim == 1
    q = q.reshape(-1, 4)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (P, 2) or (P, 3), got {p.shape}")
    nf = rig.near_field(p[None, :, :], q[:, None, :])
    k, n_p = q.shape[0], p.shape[0]
    wi = nf.wi.reshape(-1, 3)
    wo = nf.wo.reshape(-1, 3)
    irradiance = calibration.light.irradiance(nf.light_distance.reshape(-1), wi[:, 2])
    f = np.asarray(prior.eval(wi, wo), dtype=np.float64)
    if f.ndim == 1:
        f = f[:, None]
    cf, ce = f.shape[1], irradiance.shape[1]
    if cf != ce and 1 not in (cf, ce):
        raise ConfigError(
            f"the prior has {cf} channels and the calibration {ce}; expected the same, or one"
        )
    rates = (f * irradiance).reshape(k, n_p, max(cf, ce))
    return rates[0] if single else rates


# =========================================================================== the planner


@dataclass(frozen=True)
class Bracket:
    """The exposures of one pose, and how well they are expected to measure it.

    Attributes
    ----------
    exposures:
        Exposure times, seconds, shortest first; one frame (one actuation) each.
    iso:
        The ISO of every frame.
    issues:
        What falls short, from :data:`BRACKET_ISSUES` (empty: every patch that
        matters reaches the target SNR unsaturated in some frame).
    frames_needed:
        Frames the expected range needed (above ``frames`` under ``frame-limit``).
    scene_stops:
        log2 of the expected range over the patches that matter (0 when dark);
        None for a bracket not planned from expected signal.
    worst_snr:
        Predicted SNR of the worst patch that matters in its best unsaturated
        frame (0 when none); None when not predicted.
    saturated:
        Fraction of the patches that matter expected to saturate in every frame.
    ignored:
        Patch-channels not targeted: expected dark, or below the relative floor.
    """

    exposures: tuple[float, ...]
    iso: int
    issues: tuple[str, ...] = ()
    frames_needed: int = 1
    scene_stops: float | None = None
    worst_snr: float | None = None
    saturated: float = 0.0
    ignored: int = 0

    @classmethod
    def fixed(cls, exposure_s: float, frames: int, iso: int) -> Bracket:
        """``frames`` frames of ``exposure_s`` each (a plan's fixed exposure)."""
        return cls((float(exposure_s),) * int(frames), int(iso), (), int(frames))

    @property
    def frames(self) -> int:
        """Frames, i.e. shutter actuations."""
        return len(self.exposures)

    @property
    def reached(self) -> bool:
        """True when the bracket is expected to meet its target everywhere."""
        return not self.issues

    @property
    def exposure_s(self) -> float:
        """Total exposure time, s."""
        return float(sum(self.exposures))

    def describe(self) -> str:
        """One line for people."""
        times = ", ".join(f"{t:.4g} s" for t in self.exposures)
        text = f"{self.frames} frame{'s' if self.frames != 1 else ''} at ISO {self.iso}: {times}"
        if self.worst_snr is not None:
            text += f"; worst SNR {self.worst_snr:.3g}"
        if self.issues:
            text += f" ({', '.join(self.issues)})"
        return text

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "exposures_s": list(self.exposures),
            "iso": self.iso,
            "frames": self.frames,
            "issues": list(self.issues),
            "frames_needed": self.frames_needed,
            "scene_stops": self.scene_stops,
            "worst_snr": self.worst_snr,
            "saturated": self.saturated,
            "ignored": self.ignored,
        }


def _finite_positive(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}: expected a number > 0 (got {value!r})")
    return float(value)


@dataclass(frozen=True)
class ExposurePlanner:
    """The smallest bracket per pose that measures the sample at a target SNR.

    See the module docstring for the formulas.

    Attributes
    ----------
    sensor:
        The calibration's sensor model (reference ISO, gain, read noise).
    iso:
        ISO of every frame; None for the sensor's reference ISO.
    target_snr:
        SNR the dimmest patch that matters must reach in one frame (per photosite).
    usable_top:
        Highest normalised signal a frame may be planned to (full scale = 1).
    exposure_min, exposure_max:
        Exposure limits, seconds.
    max_frames:
        Most frames per pose.
    relative_floor:
        Patches below this fraction of the pose's brightest do not matter.
    quantisation_step:
        Normalised quantisation step (1 / (white - black)); 0 to ignore it.

    Raises
    ------
    ConfigError
        A setting out of range, or a target one frame cannot reach at this ISO.
    """

    sensor: SensorModel
    iso: int | None = None
    target_snr: float = 50.0
    usable_top: float = 0.8
    exposure_min: float = 1.0 / 8000.0
    exposure_max: float = 30.0
    max_frames: int = 5
    relative_floor: float = 0.0
    quantisation_step: float = 0.0

    def __post_init__(self) -> None:
        iso = self.sensor.iso_reference if self.iso is None else self.iso
        _check_count("ISO", iso, 1)
        object.__setattr__(self, "iso", int(iso))
        _finite_positive("target SNR", self.target_snr)
        if not (math.isfinite(self.usable_top) and 0.0 < self.usable_top <= 1.0):
            raise ConfigError(f"usable top: expected a number in (0, 1] (got {self.usable_top!r})")
        lo = _finite_positive("exposure_min", self.exposure_min)
        hi = _finite_positive("exposure_max", self.exposure_max)
        if lo > hi:
            raise ConfigError(f"exposure limits: expected min <= max (got {lo:g} s > {hi:g} s)")
        _check_count("max frames", self.max_frames, 1)
        if not (math.isfinite(self.relative_floor) and 0.0 <= self.relative_floor < 1.0):
            raise ConfigError(
                f"relative floor: expected a number in [0, 1) (got {self.relative_floor!r})"
            )
        if not (math.isfinite(self.quantisation_step) and self.quantisation_step >= 0.0):
            raise ConfigError(
                f"quantisation step: expected a number >= 0 (got {self.quantisation_step!r})"
            )
        if self.frame_range <= 1.0:
            raise ConfigError(
                f"target SNR {self.target_snr:g} needs {self.min_signal:.3g} of full scale at ISO "
                f"{self.iso}, above the usable top {self.usable_top:g}; one frame gives at most "
                f"SNR {float(self.snr(self.usable_top)):.3g} there: lower the target or the ISO"
            )

    # ----------------------------------------------------------------- the noise model

    @property
    def _gain(self) -> float:
        return self.sensor.gain_at(float(self.iso or self.sensor.iso_reference))

    @property
    def _noise_floor_e2(self) -> float:
        """R^2: read noise plus quantisation, electrons^2."""
        gq = self._gain * self.quantisation_step
        return self.sensor.read_noise_e**2 + gq * gq / 12.0

    def snr(self, signal: ArrayLike) -> FloatArray:
        """SNR of a photosite's normalised signal in one frame (0 for no signal).

        ``N / sqrt(N + R^2)`` with ``N = signal * gain`` electrons.
        """
        n = np.maximum(np.asarray(signal, dtype=np.float64), 0.0) * self._gain
        denominator = np.sqrt(n + self._noise_floor_e2)
        return np.divide(n, denominator, out=np.zeros_like(n), where=denominator > 0.0)

    @property
    def min_signal(self) -> float:
        """s_T: the normalised signal that reaches the target SNR."""
        t = self.target_snr
        n_t = 0.5 * t * t * (1.0 + math.sqrt(1.0 + 4.0 * self._noise_floor_e2 / (t * t)))
        return n_t / self._gain

    @property
    def frame_range(self) -> float:
        """D = usable top / s_T: the range of rates one frame measures at the target."""
        return self.usable_top / self.min_signal

    @property
    def frame_stops(self) -> float:
        """log2 D."""
        return math.log2(self.usable_top) - math.log2(self.min_signal)

    # ----------------------------------------------------------------- brackets

    def plan(self, rates: ArrayLike) -> Bracket:
        """The bracket for one pose.

        Parameters
        ----------
        rates : array_like, shape (P,) or (P, C)
            Expected rates over the sample's patches (and channels), normalised
            units per second at the reference ISO, finite and >= 0.
        """
        r = np.asarray(rates, dtype=np.float64)
        return self.plan_many(r.reshape(1, -1))[0]

    def plan_many(self, rates: ArrayLike) -> tuple[Bracket, ...]:
        """Brackets for many poses, vectorised.

        Parameters
        ----------
        rates : array_like, shape (K, P) or (K, P, C)
            Expected rates of K poses (see :meth:`plan`).
        """
        r = np.asarray(rates, dtype=np.float64)
        if r.ndim < 2:
            raise ValueError(f"rates must have shape (K, P) or (K, P, C), got {r.shape}")
        r = r.reshape(r.shape[0], -1)
        if r.shape[1] == 0:
            raise ValueError("rates must cover at least one patch")
        if not np.all(np.isfinite(r)) or np.any(r < 0.0):
            raise ValueError("expected rates must be finite and >= 0")
        out: list[Bracket] = []
        for start in range(0, r.shape[0], _POSE_CHUNK):
            out.extend(self._plan_chunk(r[start : start + _POSE_CHUNK]))
        return tuple(out)

    def for_plan(
        self,
        plan: Plan,
        prior: BRDFPrior,
        calibration: Calibration,
        points: ArrayLike,
    ) -> tuple[Bracket, ...]:
        """Brackets for every pose of a plan, in execution order, from a prior.

        Parameters
        ----------
        plan:
            The plan (its rig and joints).
        prior:
            A :class:`Prior` (from the plan or the live fit) or any :class:`BRDFPrior`.
        calibration:
            Its light reference.
        points : array_like, shape (P, 2)
            Points of the sample (:func:`sample_points`), metres.
        """
        out: list[Bracket] = []
        for start in range(0, plan.poses, _POSE_CHUNK):
            joints = plan.joints[start : start + _POSE_CHUNK]
            out.extend(self.plan_many(expected_rates(prior, calibration, plan.rig, joints, points)))
        return tuple(out)

    def _plan_chunk(self, r: FloatArray) -> list[Bracket]:
        n_pose, n_patch = r.shape
        ln_u = math.log(self.usable_top)
        ln_st = math.log(self.min_signal)
        big_l = ln_u - ln_st
        ln_k = math.log(float(self.iso or 1)) - math.log(float(self.sensor.iso_reference))
        lo_t, hi_t = math.log(self.exposure_min), math.log(self.exposure_max)

        r_max = r.max(axis=1)
        matter = (r > 0.0) & (r >= self.relative_floor * r_max[:, None])
        lit = matter.any(axis=1)
        ln_r = np.log(np.where(matter, r, 1.0))
        ln_hi = np.where(lit, np.max(np.where(matter, ln_r, -np.inf), axis=1), 0.0)
        ln_lo = np.where(lit, np.min(np.where(matter, ln_r, np.inf), axis=1), 0.0)

        a = np.where(lit, np.clip(ln_u - ln_hi - ln_k, lo_t, hi_t), hi_t)
        b = np.where(lit, np.clip(ln_st - ln_lo - ln_k, lo_t, hi_t), hi_t)
        gap = b - a
        need = 1 + np.maximum(0, np.ceil(gap / big_l - _SNR_TOLERANCE)).astype(np.int64)
        capped = need > self.max_frames
        n = np.minimum(need, self.max_frames)
        slack = (n - 1) * big_l - gap
        m = np.where(capped, 0.0, slack / (n + 1))
        first = a - m
        step = big_l - m
        k = np.arange(self.max_frames)
        ln_t = np.clip(first[:, None] + k[None, :] * step[:, None], lo_t, hi_t)
        used = k[None, :] < n[:, None]

        # The check: each patch's best SNR over the frames where it is not saturated.
        ln_s = ln_r[:, :, None] + ln_k + ln_t[:, None, :]
        unsaturated = (ln_s <= ln_u + 1e-12) & used[:, None, :]
        signal = np.exp(np.clip(ln_s, _LN_SIGNAL_FLOOR, ln_u))
        snr = np.where(unsaturated, self.snr(signal), -1.0)
        best = snr.max(axis=2)
        lost = matter & (best < 0.0)
        short = matter & ~lost & (best < self.target_snr * (1.0 - _SNR_TOLERANCE))
        measured = matter & ~lost
        worst = np.where(
            measured.any(axis=1), np.min(np.where(measured, best, np.inf), axis=1), 0.0
        )
        counts = matter.sum(axis=1)
        saturated = np.divide(
            lost.sum(axis=1), counts, out=np.zeros(n_pose), where=counts > 0
        ).astype(np.float64)
        stops = (ln_hi - ln_lo) / math.log(2.0)
        exposures = np.exp(ln_t)

        brackets = []
        for i in range(n_pose):
            issues = []
            if not lit[i]:
                issues.append("dark")
            if lost[i].any():
                issues.append("saturated")
            if short[i].any():
                issues.append("below-target")
            if capped[i]:
                issues.append("frame-limit")
            brackets.append(
                Bracket(
                    exposures=tuple(float(t) for t in exposures[i, : n[i]]),
                    iso=int(self.iso or 1),
                    issues=tuple(issues),
                    frames_needed=int(need[i]),
                    scene_stops=float(stops[i]),
                    worst_snr=float(worst[i]),
                    saturated=float(saturated[i]),
                    ignored=int(n_patch - counts[i]),
                )
            )
        return brackets


# =========================================================================== the scheduler

_SPECULAR_WIDTH = math.radians(10.0)
_RETRO_WIDTH = math.radians(10.0)
_GRAZING_FROM = math.radians(60.0)


def priority_scores(
    wi: ArrayLike,
    wo: ArrayLike,
    *,
    retro_gap: float = 0.0,
    specular_width: float = _SPECULAR_WIDTH,
    retro_width: float = _RETRO_WIDTH,
    grazing_from: float = _GRAZING_FROM,
) -> FloatArray:
    """How much each pose matters for a fit, in [0, 1] (see the module docstring).

    Parameters
    ----------
    wi, wo : array_like, shape (N, 3)
        Unit directions in the sample frame.
    retro_gap:
        The rig's closest approach to retroreflection, rad (the retro term is 1 there).
    specular_width, retro_width:
        Widths of the specular and retro terms, rad.
    grazing_from:
        theta above which the grazing term rises from 0 (to 1 at 90 deg), rad.

    Returns
    -------
    ndarray, shape (N,)
        The largest of the specular, retro and grazing terms.
    """
    wi = np.asarray(wi, dtype=np.float64).reshape(-1, 3)
    wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
    mirror = wi * np.array([-1.0, -1.0, 1.0])
    d_s = separation(wo, mirror)
    d_r = np.maximum(separation(wo, wi) - retro_gap, 0.0)
    specular = np.exp(-0.5 * np.square(d_s / specular_width))
    retro = np.exp(-0.5 * np.square(d_r / retro_width))
    theta = np.arccos(np.clip(np.minimum(wi[:, 2], wo[:, 2]), -1.0, 1.0))  # max(theta_i, theta_o)
    grazing = np.clip((theta - grazing_from) / (0.5 * math.pi - grazing_from), 0.0, 1.0)
    return np.maximum(np.maximum(specular, retro), grazing)


@dataclass(frozen=True, eq=False)
class ScheduledPose:
    """One pose of a schedule.

    Attributes
    ----------
    index:
        The pose's index in the plan's execution order (the ledger's and the
        run store's pose number, kept when a policy drops others).
    grid_index:
        Its position in the plan's raster order.
    wi, wo : ndarray, shape (3,)
        Directions at the sample centre (sample frame).
    joints : ndarray, shape (4,)
        Joint solution, rad.
    vias : ndarray, shape (V, 4)
        Via-points on the way from the previous scheduled pose, rad.
    bracket:
        Its exposures.
    score:
        Its priority score (:func:`priority_scores`).
    """

    index: int
    grid_index: int
    wi: FloatArray
    wo: FloatArray
    joints: FloatArray
    vias: FloatArray
    bracket: Bracket
    score: float


@dataclass(frozen=True, eq=False)
class Schedule:
    """What a run will do and cost: a plain value, printable and testable.

    Attributes
    ----------
    plan:
        The plan it came from.
    poses:
        The poses to measure, in execution order.
    serial, shutter, rated_life:
        The camera body.
    actuations_before:
        The body's ledger count when scheduled.
    budget:
        The run's actuation budget (None: none given).
    spent:
        Actuations the run had already spent (a resume), counted against the budget.
    policy:
        The over-budget policy.
    planned_actuations:
        What the poses left to measure would cost without the policy.
    dropped:
        Plan pose indices the policy dropped.
    skipped:
        Plan pose indices already done (a resume), not scheduled.
    thinning:
        How the policy thinned the plan ("" when it did not).
    move_s, settle_s:
        Moving and settling time along the scheduled poses, s.
    frame_overhead:
        Seconds per frame beyond the exposure.
    """

    plan: Plan
    poses: tuple[ScheduledPose, ...]
    serial: str
    shutter: ShutterKind
    rated_life: int
    actuations_before: int
    budget: int | None
    spent: int
    policy: str
    planned_actuations: int
    dropped: tuple[int, ...]
    skipped: tuple[int, ...]
    thinning: str
    move_s: float
    settle_s: float
    frame_overhead: float

    @property
    def actuations(self) -> int:
        """Shutter actuations the schedule spends."""
        return sum(p.bracket.frames for p in self.poses)

    @property
    def wears(self) -> bool:
        """True when the actuations wear the shutter (mechanical)."""
        return self.shutter == "mechanical"

    @property
    def remaining_after(self) -> int:
        """The body's rated life left after the run, actuations."""
        used = self.actuations_before + (self.actuations if self.wears else 0)
        return self.rated_life - used

    @property
    def exposure_s(self) -> float:
        """Total exposure time, s."""
        return float(sum(p.bracket.exposure_s for p in self.poses))

    @property
    def overhead_s(self) -> float:
        """Total per-frame overhead, s."""
        return self.actuations * self.frame_overhead

    @property
    def duration_s(self) -> float:
        """Estimated duration: moves, settling, exposures and frame overheads, s."""
        return self.move_s + self.settle_s + self.exposure_s + self.overhead_s

    def short_brackets(self) -> dict[str, int]:
        """Poses whose bracket falls short, by issue (only issues that occur)."""
        counts: dict[str, int] = {}
        for p in self.poses:
            for issue in p.bracket.issues:
                counts[issue] = counts.get(issue, 0) + 1
        return {k: counts[k] for k in BRACKET_ISSUES if k in counts}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (without the per-pose directions and joints)."""
        return {
            "plan": self.plan.spec.name,
            "camera": {
                "serial": self.serial,
                "shutter": self.shutter,
                "rated_life": self.rated_life,
                "actuations_before": self.actuations_before,
                "remaining_after": self.remaining_after,
            },
            "poses": len(self.poses),
            "poses_in_plan": self.plan.poses,
            "actuations": self.actuations,
            "planned_actuations": self.planned_actuations,
            "budget": self.budget,
            "spent": self.spent,
            "policy": self.policy,
            "dropped": list(self.dropped),
            "skipped": list(self.skipped),
            "thinning": self.thinning,
            "short_brackets": self.short_brackets(),
            "time_s": {
                "move": self.move_s,
                "settle": self.settle_s,
                "exposure": self.exposure_s,
                "frame_overhead": self.overhead_s,
                "total": self.duration_s,
            },
            "frames": [p.bracket.frames for p in self.poses],
            "pose_index": [p.index for p in self.poses],
        }

    def summary(self) -> str:
        """A few lines for people: cost, camera life, duration, what was dropped."""
        frames: dict[int, int] = {}
        for p in self.poses:
            frames[p.bracket.frames] = frames.get(p.bracket.frames, 0) + 1
        per_pose = ", ".join(f"{k} ({v} poses)" for k, v in sorted(frames.items())) or "-"
        budget = "no budget" if self.budget is None else f"budget {self.budget:,}"
        if self.spent:
            budget += f", {self.spent:,} already spent by this run"
        lines = [
            f"Schedule of plan {self.plan.spec.name!r} on camera {self.serial} "
            f"({self.shutter} shutter)",
            f"  poses              {len(self.poses):,} of {self.plan.poses:,}"
            + (f" ({len(self.skipped):,} already done)" if self.skipped else ""),
            f"  frames per pose    {per_pose}",
            f"  shutter actuations {self.actuations:,} ({budget})",
        ]
        if self.wears:
            lines.append(
                f"  camera life        {self.actuations_before:,} of {self.rated_life:,} used "
                f"before; {self.remaining_after:,} left after "
                f"({100.0 * self.remaining_after / self.rated_life:.1f} %)"
            )
        else:
            lines.append("  camera life        electronic shutter: the run does not wear it")
        s = round(self.duration_s)
        lines.append(
            f"  duration           {s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d} "
            f"(moves {self.move_s:.1f} s, settling {self.settle_s:.1f} s, exposures "
            f"{self.exposure_s:.1f} s, frame overhead {self.overhead_s:.1f} s)"
        )
        if self.dropped:
            lines.append(
                f"  policy {self.policy:<11} dropped {len(self.dropped):,} poses "
                f"({self.planned_actuations:,} actuations planned): {self.thinning}"
            )
        short = self.short_brackets()
        if short:
            listed = ", ".join(f"{k}: {v}" for k, v in short.items())
            lines.append(f"  brackets short of target: {listed}")
        return "\n".join(lines)


def _thin(order: NDArray[np.intp], m: int) -> NDArray[np.intp]:
    """The m of ``order`` (plan rows in raster order) at positions floor((j + 1/2) N / m)."""
    if m == 0:
        return order[:0]
    positions = np.floor((np.arange(m) + 0.5) * (len(order) / m)).astype(np.intp)
    return order[positions]


@dataclass(frozen=True, eq=False)
class Scheduler:
    """Plan + ledger + camera body + budget -> :class:`Schedule`.

    Attributes
    ----------
    ledger:
        The shutter ledger (the body's count and rated life).
    serial:
        The camera body (registered in the ledger).
    budget:
        Most actuations the run may spend; None for no budget beyond the
        camera's rated life.
    policy:
        ``"refuse"``, ``"coarsen"`` or ``"priority"`` (see the module docstring).
    """

    ledger: ShutterLedger
    serial: str
    budget: int | None = None
    policy: str = "refuse"

    def __post_init__(self) -> None:
        if self.budget is not None:
            _check_count("budget", self.budget, 0)
        if self.policy not in POLICIES:
            raise ConfigError(
                f"over-budget policy: accepted: {', '.join(POLICIES)} (got {self.policy!r})"
            )

    def schedule(
        self,
        plan: Plan,
        brackets: Sequence[Bracket] | None = None,
        *,
        done: Collection[int] = (),
        spent: int = 0,
        iso: int = 100,
    ) -> Schedule:
        """Schedule a plan, or refuse it.

        Parameters
        ----------
        plan:
            The plan.
        brackets:
            One per plan pose in execution order (:meth:`ExposurePlanner.for_plan`);
            None for the plan's fixed ``frames_per_pose`` x ``exposure_s`` at ``iso``.
        done:
            Plan pose indices already committed (a resume): not scheduled, not costed.
        spent:
            Actuations this run already spent (a resume): counted against the budget.
        iso:
            ISO of the fixed brackets (ignored with ``brackets``).

        Raises
        ------
        BudgetError
            The cost exceeds the budget or the camera's remaining rated life and
            the policy is ``refuse``, or no pose at all fits.
        ConfigError
            The body is not registered, or the brackets do not match the plan.
        DataError
            A pose marked done is not in the plan.
        """
        body = self.ledger.body(self.serial)
        spent = _check_count("spent", spent, 0)
        if brackets is None:
            fixed = Bracket.fixed(plan.spec.exposure, plan.spec.frames_per_pose, iso)
            brackets = [fixed] * plan.poses
        if len(brackets) != plan.poses:
            raise ConfigError(
                f"{len(brackets)} brackets for a plan of {plan.poses} poses; expected one per pose"
            )
        done_set = {int(i) for i in done}
        stray = sorted(i for i in done_set if not 0 <= i < plan.poses)
        if stray:
            raise DataError(
                f"pose {stray[0]} is marked done but plan {plan.spec.name!r} has poses "
                f"0..{plan.poses - 1}; the run and the plan do not match"
            )
        todo = np.array([i for i in range(plan.poses) if i not in done_set], dtype=np.intp)
        skipped = tuple(sorted(done_set))
        frames = np.array([brackets[i].frames for i in todo], dtype=np.int64)
        cost = int(frames.sum())
        scores = priority_scores(plan.wi, plan.wo, retro_gap=plan.rig.min_retro_separation)

        budget_left = None if self.budget is None else self.budget - spent
        life_left = body.remaining if body.shutter == "mechanical" else None
        limits = [x for x in (budget_left, life_left) if x is not None]
        limit = min(limits) if limits else None

        keep = todo
        thinning = ""
        if limit is not None and cost > limit:
            refusal = self._refusal(body, plan, cost, len(todo), budget_left, spent)
            if self.policy == "refuse":
                raise BudgetError(refusal + "; choose the policy 'coarsen' or 'priority'")
            if self.policy == "coarsen":
                keep, thinning = self._coarsen(plan, todo, frames, limit)
            else:
                keep, thinning = self._priority(scores, plan, todo, frames, limit)
            if len(keep) == 0:
                raise BudgetError(refusal + f"; not one pose fits (policy {self.policy!r})")
        keep = np.sort(keep)
        kept = set(keep.tolist())
        dropped = tuple(int(i) for i in todo if int(i) not in kept)
        vias = self._vias(plan, keep)
        move_s, settle_s = self._timing(plan, keep, vias)
        poses = tuple(
            ScheduledPose(
                index=int(i),
                grid_index=int(plan.grid_index[i]),
                wi=plan.wi[i],
                wo=plan.wo[i],
                joints=plan.joints[i],
                vias=v,
                bracket=brackets[int(i)],
                score=float(scores[i]),
            )
            for i, v in zip(keep, vias, strict=True)
        )
        return Schedule(
            plan=plan,
            poses=poses,
            serial=body.serial,
            shutter=body.shutter,
            rated_life=body.rated_life,
            actuations_before=body.actuations,
            budget=self.budget,
            spent=spent,
            policy=self.policy,
            planned_actuations=cost,
            dropped=dropped,
            skipped=skipped,
            thinning=thinning,
            move_s=move_s,
            settle_s=settle_s,
            frame_overhead=plan.spec.frame_overhead,
        )

    # ----------------------------------------------------------------- policies

    @staticmethod
    def _refusal(
        body: Body, plan: Plan, cost: int, poses: int, budget_left: int | None, spent: int
    ) -> str:
        parts = [f"the run needs {cost:,} shutter actuations for {poses:,} poses of plan "]
        parts.append(f"{plan.spec.name!r}")
        if budget_left is not None:
            parts.append(f"; budget {budget_left + spent:,}")
            if spent:
                parts.append(f" ({spent:,} already spent by this run, {budget_left:,} left)")
        else:
            parts.append("; no budget given")
        if body.shutter == "mechanical":
            parts.append(
                f"; camera {body.serial} has {body.remaining:,} of {body.rated_life:,} rated "
                "actuations left"
            )
        else:
            parts.append(f"; camera {body.serial} has an electronic shutter (no wear)")
        return "".join(parts)

    @staticmethod
    def _coarsen(
        plan: Plan, todo: NDArray[np.intp], frames: NDArray[np.int64], limit: int
    ) -> tuple[NDArray[np.intp], str]:
        order_local = np.argsort(plan.grid_index[todo], kind="stable")
        raster = order_local  # positions in todo, in raster order

        def cost(m: int) -> int:
            return int(frames[_thin(raster, m)].sum())

        lo, hi = 0, len(todo)  # cost(lo) fits, cost(hi) does not
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if cost(mid) <= limit:
                lo = mid
            else:
                hi = mid
        keep = todo[_thin(raster, lo)]
        stride = len(todo) / lo if lo else math.inf
        how = (
            f"kept {lo:,} of {len(todo):,} poses, one every {stride:.3g} in the plan's raster order"
        )
        return keep, how

    @staticmethod
    def _priority(
        scores: FloatArray,
        plan: Plan,
        todo: NDArray[np.intp],
        frames: NDArray[np.int64],
        limit: int,
    ) -> tuple[NDArray[np.intp], str]:
        rank = np.lexsort((plan.grid_index[todo], -scores[todo]))
        total = np.cumsum(frames[rank])
        count = int(np.searchsorted(total, limit, side="right"))
        keep = todo[rank[:count]]
        floor = float(scores[keep].min()) if count else 1.0
        how = (
            f"kept the {count:,} of {len(todo):,} poses nearest the specular and retro peaks "
            f"and grazing angles (priority score >= {floor:.3g})"
        )
        return keep, how

    # ----------------------------------------------------------------- moves

    @staticmethod
    def _vias(plan: Plan, keep: NDArray[np.intp]) -> list[FloatArray]:
        """Via-points before each kept pose: the plan's where it was the next pose, else new."""
        rig = plan.rig
        out: list[FloatArray] = [np.zeros((0, 4)) for _ in keep]
        new = [k for k in range(1, len(keep)) if keep[k] != keep[k - 1] + 1]
        for k in range(1, len(keep)):
            if keep[k] == keep[k - 1] + 1:
                out[k] = plan.vias[int(keep[k])]
        if not new:
            return out
        q0 = plan.joints[keep[[k - 1 for k in new]]]
        q1 = plan.joints[keep[new]]
        try:
            routes = rig.routes(q0, q1)
        except Unreachable:
            routes = []
            for k in new:
                try:
                    routes.append(rig.via_points(plan.joints[keep[k - 1]], plan.joints[keep[k]]))
                except Unreachable:
                    routes.append(_original_path(plan, int(keep[k - 1]), int(keep[k])))
        for k, route in zip(new, routes, strict=True):
            out[k] = route
        return out

    @staticmethod
    def _timing(plan: Plan, keep: NDArray[np.intp], vias: list[FloatArray]) -> tuple[float, float]:
        if len(keep) == plan.poses:
            return plan.ordered.move, plan.ordered.settle
        stops: list[FloatArray] = []
        for k, i in enumerate(keep):
            if k:
                stops.extend(vias[k])
            stops.append(plan.joints[i])
        if len(stops) < 2:
            return 0.0, 0.0
        q = np.array(stops).reshape(-1, 4)
        move = float(np.sum(plan.rig.move_time(q[:-1], q[1:])))
        return move, (len(q) - 1) * plan.spec.settle


def _original_path(plan: Plan, start: int, end: int) -> FloatArray:
    """The plan's own path from pose ``start`` to pose ``end`` as via-points."""
    points: list[FloatArray] = []
    for j in range(start + 1, end + 1):
        points.extend(plan.vias[j])
        if j < end:
            points.append(plan.joints[j])
    return np.array(points).reshape(-1, 4)
