"""``gonio report RUN``: one HTML page with PNG plots from which a person understands a run.

:func:`write_report` reads a run folder (read-only), fits its samples, draws
the plots and writes ``report.html`` with a folder of PNGs beside it
(``RUN/report.html`` and ``RUN/report/*.png`` by default).  The page holds, in
this order: a few sentences saying what happened; the run at a glance (sample,
rig, plan, status, poses, samples, shutter actuations against the camera's
rated life, wall time); measured against fitted BRDF in the plane of incidence;
the coverage of the measured directions on the hemisphere; the normalised
residuals; the fit's error against its run time; the fitted parameters with
their uncertainties (and the simulation's truth when the run was simulated).

Decisions
---------
* **Which model.**  ``--model`` takes a name or a label as gonio prints it
  (``lambert+ggx``, ``ggx(fresnel=conductor)``; options in parentheses belong
  to their term).  Without one, a simulated run is fitted with its scene's own
  model family and options (the scene's ``[sample.brdf]``), anything else
  with ``lambert+ggx``.  ``--compare a,b,c`` fits each with
  :func:`gonio.fit.compare`, ranks them by BIC, and the page shows the best.
* **The truth is labelled as such.**  A simulated run's ``[sample.brdf]`` is
  drawn as a dashed curve and tabulated beside the fit, always under "the
  simulation's truth"; parameters are compared with it only when the fitted
  model is the scene's (same label).
* **The plane of incidence.**  Up to four incidences, taken from the run's
  done poses whose planned w_o lies in the plane of their w_i (at least two
  poses each; spread over the range when there are more).  A panel shows the
  samples with theta_i within :data:`THETA_I_TOL_DEG` of the panel's and w_o
  within :data:`PLANE_TOL_DEG` of the sample's own plane of incidence (the
  plane through the normal and w_i; near normal incidence, any w_o), against
  the signed view angle (positive on the mirror side), with one-sigma error
  bars, at most :data:`POINTS_PER_PANEL` per channel (a seeded uniform pick).
  The curves are drawn at the panel's theta_i in the plane of the panel's
  mean azimuth of w_i (which matters only for an anisotropic model).  The axis
  is logarithmic when the fitted curves span more than :data:`LOG_RANGE`
  (a lobe is bright); samples at or below zero cannot be shown there and
  their count is printed.
* **Coverage** is two polar projections (radius theta, angle phi, +x at
  0 deg): the camera directions w_o coloured by the measured f_r (mean over
  channels, logarithmic colour scale) and the light directions w_i coloured
  by the pose's place in the run, with the planned directions of unreachable
  pairs (by reason), failed and pending poses marked; at most
  :data:`COVERAGE_POINTS` samples are drawn (a seeded uniform pick).
* **Residuals** are z = (measured - fitted) / sigma per sample and channel:
  a histogram against the unit normal (what honest sigma and a right model
  give), and z against the half-vector angle theta_h (a misfit lobe shows
  there) and against theta_o (a grazing-angle problem shows there), with the
  binned mean and spread.  A run without sigma divides by the residuals' RMS
  instead and says so; samples with sigma <= 0 are left out and counted.  A
  misfit widens the axes (symmetric-log against angle) so its residuals stay
  in view.
* **The fit's error against run time** is the fit's own trace
  (:attr:`gonio.fit.FitResult.trace`): the objective after every evaluation
  and the best so far, against seconds since the fit began; with
  ``--compare``, one curve per model.
* **Shutter actuations** come from the shutter ledger the run names (or
  ``--ledger``), only when that file exists: a report never creates a ledger.
  Without it they are counted from the run's stored captures (a lower bound:
  an attempt whose file never arrived is not stored) and the page says so.
  Wall time is the time the run spent in ``running``, summed over resumes.
  The shutter is drawn on a logarithmic axis (this run, its plan, its budget,
  the body's count and its rated life differ by orders of magnitude), and
  "room for about N more runs like this one" is (rated life - the body's
  count) // this run's mechanical actuations, said only when the ledger gives
  the body's count.
* **The sentences at the top** are read off the numbers: the run's status and
  counts; what it cost; whether the fit explains the samples within their
  noise (chi^2 per degree of freedom below 1.5, for ``wls`` with sigma);
  against the truth, the largest relative deviation and how many parameters
  lie within 3 sigma.
* **Plots** are drawn with matplotlib on :class:`matplotlib.figure.Figure`
  with the Agg canvas, never through ``pyplot``: no global state, no GUI
  backend, nothing left open.  Colours follow the channel names (r, g, b;
  blue for one channel; the truth is always dashed black).
* **Nothing half-written.**  The PNGs and the page are written into a
  temporary folder beside the target; then an existing PNG folder is moved
  aside, the new one renamed into place, the page renamed over the old page,
  and the old folder removed.  A failure before that leaves the previous
  report as it was.  An existing PNG folder holding anything but PNGs is not
  touched: the report refuses with one line.
* **No NaN is shown.**  Every number on the page goes through one formatter:
  a non-finite value is written as a dash, an infinite uncertainty as
  "unconstrained".
"""

from __future__ import annotations

import contextlib
import datetime as dt
import html
import math
import os
import re
import shutil
import tomllib
import urllib.parse
import uuid
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from gonio import __version__, brdf
from gonio.brdf import Model
from gonio.capture import ShutterLedger
from gonio.errors import ConfigError, DataError, GonioError, ModelError
from gonio.fit import Comparison, FitResult, compare, fit
from gonio.samples import BRDFSamples
from gonio.store import PoseRecord, RunStore, StatusChange

__all__ = [
    "COVERAGE_POINTS",
    "DEFAULT_MODEL",
    "LOG_RANGE",
    "PLANE_TOL_DEG",
    "POINTS_PER_PANEL",
    "THETA_I_TOL_DEG",
    "Report",
    "RunFacts",
    "Truth",
    "parse_model",
    "read_facts",
    "split_models",
    "write_report",
]

#: The model fitted to a run that is not simulated, when no --model is given.
DEFAULT_MODEL = "lambert+ggx"
#: A plane-of-incidence panel shows samples with theta_i this close to its own, degrees.
THETA_I_TOL_DEG = 1.5
#: ... and with w_o this close to the sample's plane of incidence, degrees.
PLANE_TOL_DEG = 1.5
#: At most this many measured points per channel and panel.
POINTS_PER_PANEL = 300
#: A logarithmic f_r axis when the fitted curves span more than this ratio.
LOG_RANGE = 30.0
#: At most this many samples drawn on the coverage plot (a seeded uniform pick).
COVERAGE_POINTS = 60_000
#: Most incidences shown in the plane-of-incidence figure.
MAX_PANELS = 4

_DPI = 100
_CHANNEL_COLOURS = {"r": "tab:red", "g": "tab:green", "b": "tab:blue", "f": "tab:blue"}
_OTHER_COLOURS = ("tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
_STATUS_COLOURS = {
    "done": "tab:green",
    "failed": "tab:orange",
    "unreachable": "0.55",
    "pending": "0.85",
}
_DASH = "\u2014"


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class Truth:
    """A simulated run's ground truth: the scene's ``[sample.brdf]``.

    Attributes
    ----------
    model:
        The scene's model, built with the scene's options.
    params:
        Parameter name -> float, or a tuple with one value per channel.
    """

    model: Model
    params: Mapping[str, Any]


@dataclass(frozen=True)
class RunFacts:
    """What a run is and what it cost, read from its folder and its shutter ledger.

    Attributes
    ----------
    folder:
        The run folder.
    run_id, status, created, software_version:
        From the run store (``created`` is timezone-aware).
    sample, sample_description:
        The scene's name and description for a simulated run, else "not recorded".
    sample_size_mm:
        The sample's side, mm, when recorded.
    rig, rig_description, plan, plan_description:
        Names and descriptions from the rig and plan files as run.
    simulated:
        True when the run photographed a simulated scene.
    camera_serial, shutter, rated_life:
        The camera body, its shutter kind and its rated mechanical actuations
        (``rated_life`` 0 when unknown).
    poses, done, failed, unreachable, pending:
        Pose counts by status (``poses`` counts all, unreachable included).
    unreachable_by_reason, failed_by_reason:
        Reason -> count.
    samples, channels, captures:
        BRDF samples, their channels and the stored frames.
    actuations:
        Shutter actuations this run spent (every attempt, across resumes).
    actuations_mechanical:
        Of those, the ones of a mechanical shutter (the ones that wear).
    actuations_per_pose:
        Pose index -> actuations spent on it.
    actuations_planned:
        Actuations the schedule planned for the run, when recorded.
    budget:
        The run's actuation budget (``--budget``), when it had one.
    body_actuations:
        The body's wear count now (all runs), None without the ledger.
    actuations_source:
        Where the actuation counts come from: ``"ledger"`` or ``"captures"``.
    ledger, ledger_note:
        The ledger file consulted, and why it was not used (empty when it was).
    wall_s:
        Seconds the run spent in status ``running``, over all its resumes.
    notes:
        The run's own notes (calibration, exposure prior, ...).
    """

    folder: Path
    run_id: str
    status: str
    created: dt.datetime
    software_version: str
    sample: str
    sample_description: str
    sample_size_mm: float | None
    rig: str
    rig_description: str
    plan: str
    plan_description: str
    simulated: bool
    camera_serial: str
    shutter: str
    rated_life: int
    poses: int
    done: int
    failed: int
    unreachable: int
    pending: int
    unreachable_by_reason: Mapping[str, int]
    failed_by_reason: Mapping[str, int]
    samples: int
    channels: tuple[str, ...]
    captures: int
    actuations: int
    actuations_mechanical: int
    actuations_per_pose: Mapping[int, int]
    actuations_planned: int | None
    budget: int | None
    body_actuations: int | None
    actuations_source: str
    ledger: str
    ledger_note: str
    wall_s: float
    notes: tuple[str, ...] = ()

    @property
    def measurable(self) -> int:
        """Poses the rig can reach (all but the unreachable)."""
        return self.poses - self.unreachable

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "run": str(self.folder),
            "run_id": self.run_id,
            "status": self.status,
            "sample": self.sample,
            "rig": self.rig,
            "plan": self.plan,
            "simulated": self.simulated,
            "poses": self.poses,
            "done": self.done,
            "failed": self.failed,
            "unreachable": self.unreachable,
            "pending": self.pending,
            "samples": self.samples,
            "captures": self.captures,
            "actuations": self.actuations,
            "actuations_mechanical": self.actuations_mechanical,
            "actuations_source": self.actuations_source,
            "camera": self.camera_serial,
            "rated_life": self.rated_life,
            "body_actuations": self.body_actuations,
            "wall_s": self.wall_s,
        }


@dataclass(frozen=True)
class Report:
    """A written report.

    Attributes
    ----------
    html:
        The page.
    plots:
        The PNG files it links, in the page's order.
    fit:
        The fit shown (the best one with a comparison).
    comparison:
        The ranking, when several models were compared.
    facts:
        The run at a glance.
    truth:
        The simulation's truth, when known.
    """

    html: Path
    plots: tuple[Path, ...]
    fit: FitResult
    comparison: Comparison | None
    facts: RunFacts
    truth: Truth | None = None

    def as_dict(self) -> dict[str, Any]:
        """The ``gonio report --json`` object."""
        result = self.fit.as_dict()
        payload: dict[str, Any] = {
            "report": str(self.html),
            "plots": [str(p) for p in self.plots],
            "model": result["model"],
            "params": result["params"],
            "uncertainty": result["uncertainty"],
            "errors": result["errors"],
            "objective": result["objective"],
            "n_samples": result["n_samples"],
            "run": self.facts.as_dict(),
        }
        if self.comparison is not None:
            payload["ranking"] = [
                {
                    "rank": e.rank,
                    "model": e.result.model,
                    "bic": _finite_or_none(e.result.bic),
                    "delta_bic": _finite_or_none(e.delta_bic),
                    "objective": _finite_or_none(e.result.errors["objective"]),
                }
                for e in self.comparison.entries
            ]
        return payload


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


# --------------------------------------------------------------------------- models


def split_models(text: str, sep: str = ",") -> list[str]:
    """``text`` split at ``sep`` outside parentheses: ``"ggx(a=b,c=d),ward"`` is two models."""
    parts, depth, current = [], 0, []
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == sep and depth == 0:
            parts.append("".join(current))
            current = []
        else:
            current.append(ch)
    parts.append("".join(current))
    return parts


_TERM = re.compile(r"\s*([A-Za-z][A-Za-z0-9_-]*)\s*(?:\(([^()]*)\))?\s*")


def parse_model(text: str) -> Model:
    """A model from a name or a label: ``lambert+ggx``, ``ggx(fresnel=conductor)``.

    Options in parentheses belong to the term they follow; a bare option-less
    name takes the model's defaults.

    Raises
    ------
    ModelError
        An unknown name or option, or a malformed label (one line listing
        what is accepted).
    """
    terms = []
    for term in split_models(text, "+"):
        match = _TERM.fullmatch(term)
        if match is None:
            raise ModelError(
                f"model {text!r}: expected a name such as lambert+ggx or a label such as "
                "ggx(fresnel=conductor); see gonio models"
            )
        options: dict[str, str] = {}
        for item in (match.group(2) or "").split(","):
            if not item.strip():
                continue
            key, eq, value = item.partition("=")
            if not eq or not key.strip() or not value.strip():
                raise ModelError(
                    f"model {text!r}: option {item.strip()!r} should read name=value, "
                    "e.g. fresnel=conductor"
                )
            options[key.strip()] = value.strip()
        terms.append(brdf.get(match.group(1), **options))
    return terms[0] if len(terms) == 1 else brdf.Sum(terms)


def _truth(scene_text: str | None) -> tuple[Truth | None, str]:
    """(the scene's truth, a note when the scene holds none gonio can build)."""
    if scene_text is None:
        return None, ""
    try:
        table = tomllib.loads(scene_text)["sample"]["brdf"]
        options = {k: str(v) for k, v in table.items() if k not in ("model", "params")}
        model = brdf.get(str(table["model"]), **options)
        params = {
            str(k): tuple(float(x) for x in v) if isinstance(v, list) else float(v)
            for k, v in dict(table.get("params", {})).items()
        }
        model.eval(np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]), params)
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, GonioError) as exc:
        return None, f"the scene's [sample.brdf] could not be used as the truth ({exc})"
    return Truth(model, params), ""


# --------------------------------------------------------------------------- the run


def _toml(text: str | None) -> dict[str, Any]:
    if not text:
        return {}
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}


def _text(table: Mapping[str, Any], section: str, key: str, default: str = "") -> str:
    value = table.get(section, {})
    value = value.get(key, default) if isinstance(value, Mapping) else default
    return str(value) if value is not None else default


def _whole(value: Any) -> int | None:
    """An int from the run's meta, or None."""
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else None


def _running_seconds(history: Sequence[StatusChange], last_event: dt.datetime | None) -> float:
    """Seconds spent in status ``running``; a run still running counts up to ``last_event``."""
    total, since = 0.0, None
    for change in history:
        if change.status == "running":
            since = since or change.time
        elif since is not None:
            total += max(0.0, (change.time - since).total_seconds())
            since = None
    if since is not None and last_event is not None:
        total += max(0.0, (last_event - since).total_seconds())
    return total


def read_facts(
    store: RunStore, poses: Sequence[PoseRecord], ledger: str | os.PathLike[str] | None = None
) -> RunFacts:
    """The run at a glance, from an open store and its shutter ledger.

    Parameters
    ----------
    store:
        The run, open (read-only is enough).
    poses:
        ``store.poses()``.
    ledger:
        The shutter ledger to read instead of the one the run names.
    """
    meta = dict(store.meta)
    summary = store.summary()
    captures = store.captures()
    scene = _toml(store.scene_text)
    rig = _toml(store.rig_text)
    plan = _toml(store.plan_text)
    camera = rig.get("camera", {}) if isinstance(rig.get("camera"), Mapping) else {}
    try:
        rated_life = int(camera.get("rated_life", 0))
    except (TypeError, ValueError):
        rated_life = 0
    serial = str(meta.get("serial") or camera.get("serial") or "unknown")
    shutter = str(camera.get("shutter", "mechanical"))
    run_id = str(meta.get("run_id", ""))

    per_pose = Counter(c.pose for c in captures if c.pose is not None)
    actuations = len(captures)  # one stored frame, one actuation (the ledger knows better)
    mechanical = actuations if shutter == "mechanical" else 0
    body_actuations: int | None = None
    source, note = "captures", ""
    ledger_file = Path(ledger) if ledger is not None else Path(str(meta.get("ledger", "")))
    if not str(meta.get("ledger", "")) and ledger is None:
        note = "the run names no shutter ledger"
    elif not ledger_file.is_file():
        note = f"the shutter ledger {ledger_file} is not there"
    else:
        try:
            with ShutterLedger(ledger_file) as book:
                spent = book.run_actuations(run_id)
                body = book.find(serial)
        except ConfigError as exc:
            note = f"the shutter ledger could not be read ({exc})"
        else:
            source = "ledger"
            actuations = len(spent)
            mechanical = sum(1 for a in spent if a.shutter == "mechanical")
            per_pose = Counter(a.pose for a in spent)
            if body is not None:
                body_actuations = body.actuations
                rated_life = body.rated_life
                shutter = body.shutter

    times = [c.time for c in captures if c.time is not None]
    history = store.status_history()
    last = max([*times, *(h.time for h in history)], default=None)
    size_m = meta.get("sample_size_m")
    schedule = meta.get("schedule") if isinstance(meta.get("schedule"), Mapping) else {}
    unreachable = Counter(p.reason or "unknown" for p in poses if p.status == "unreachable")
    failed = Counter(p.reason or "unknown" for p in poses if p.status == "failed")
    return RunFacts(
        folder=store.folder,
        run_id=run_id,
        status=summary.status,
        created=store.created,
        software_version=store.software_version,
        sample=_text(scene, "scene", "name", "not recorded") if scene else "not recorded",
        sample_description=_text(scene, "scene", "description"),
        sample_size_mm=float(size_m) * 1e3 if isinstance(size_m, int | float) else None,
        rig=_text(rig, "rig", "name", "unnamed"),
        rig_description=_text(rig, "rig", "description"),
        plan=_text(plan, "plan", "name", "unnamed"),
        plan_description=_text(plan, "plan", "description"),
        simulated=bool(meta.get("simulated", store.scene_text is not None)),
        camera_serial=serial,
        shutter=shutter,
        rated_life=rated_life,
        poses=summary.poses,
        done=summary.done,
        failed=summary.failed,
        unreachable=summary.unreachable,
        pending=summary.pending,
        unreachable_by_reason=dict(sorted(unreachable.items())),
        failed_by_reason=dict(sorted(failed.items())),
        samples=summary.samples,
        channels=store.channels,
        captures=summary.captures,
        actuations=actuations,
        actuations_mechanical=mechanical,
        actuations_per_pose=dict(per_pose),
        actuations_planned=_whole(schedule.get("actuations")),
        budget=_whole(meta.get("budget")),
        body_actuations=body_actuations,
        actuations_source=source,
        ledger=str(ledger_file) if str(ledger_file) not in ("", ".") else "",
        ledger_note=note,
        wall_s=_running_seconds(history, last),
        notes=tuple(str(n) for n in meta.get("notes", ())),
    )


# --------------------------------------------------------------------------- numbers


def _num(x: Any, digits: int = 4) -> str:
    """A number for the page: ``digits`` significant figures, a dash when not finite."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return _DASH
    if not math.isfinite(v):
        return _DASH
    return f"{v:.{digits}g}"


def _int(n: int) -> str:
    return f"{n:,}"


def _count(n: int, noun: str) -> str:
    """``1 pose``, ``2 poses``."""
    return f"{n:,} {noun}" + ("" if n == 1 else "s")


def _nice(x: float) -> str:
    """A number for a sentence: ``0.912``, ``61,800``; a dash when not finite."""
    if not math.isfinite(x):
        return _DASH
    if 100.0 <= abs(x) < 1e9:
        return f"{float(f'{x:.3g}'):,.0f}"
    return f"{x:.3g}"


def _pm(value: float, sigma: float) -> str:
    """``value ± sigma`` with sigma to two significant figures and value to match."""
    if not math.isfinite(value):
        return _DASH
    if math.isinf(sigma):
        return f"{value:.4g} (unconstrained)"
    if not math.isfinite(sigma) or sigma <= 0.0:
        return f"{value:.6g}"
    if value == 0.0:
        return f"0 \u00b1 {sigma:.2g}"
    digits = math.floor(math.log10(abs(value))) - math.floor(math.log10(sigma)) + 2
    return f"{value:.{min(max(digits, 2), 12)}g} \u00b1 {sigma:.2g}"


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return _DASH
    if seconds < 120:
        return f"{seconds:.1f} s"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d} (h:mm:ss)"


def _percent(part: float, whole: float) -> str:
    if whole <= 0 or not math.isfinite(part):
        return _DASH
    p = 100.0 * part / whole
    return f"{p:.3g} %" if p < 10 else f"{p:.1f} %"


@dataclass(frozen=True)
class _Scalar:
    """One fitted scalar: ``f0[r]``, with its uncertainty and the truth when comparable."""

    label: str
    name: str
    unit: str
    value: float
    sigma: float
    truth: float | None


def _scalars(result: FitResult, model: Model, truth: Truth | None) -> list[_Scalar]:
    units = {s.name: s.unit for s in model.param_spec}
    comparable = truth is not None and truth.model.label == result.model
    out = []
    for name, value in result.params.items():
        values = value if isinstance(value, tuple) else (value,)
        sigmas = result.uncertainty.get(name, 0.0)
        sigmas = sigmas if isinstance(sigmas, tuple) else (sigmas,) * len(values)
        true: tuple[float | None, ...] = (None,) * len(values)
        if comparable and truth is not None and name in truth.params:
            t = truth.params[name]
            t = t if isinstance(t, tuple) else (t,) * len(values)
            if len(t) == len(values):
                true = tuple(float(x) for x in t)
        names = result.channels if len(result.channels) == len(values) else range(len(values))
        for k, (v, s, tv) in enumerate(zip(values, sigmas, true, strict=True)):
            label = name if len(values) == 1 else f"{name}[{list(names)[k]}]"
            out.append(_Scalar(label, name, units.get(name, ""), float(v), float(s), tv))
    return out


# --------------------------------------------------------------------------- geometry


def _theta_deg(w: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(w[..., 2], -1.0, 1.0)))


def _phi(w: np.ndarray) -> np.ndarray:
    return np.mod(np.arctan2(w[..., 1], w[..., 0]), 2.0 * math.pi)


def _out_of_plane(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Sine of the angle of w_o out of w_i's plane of incidence (0 near normal incidence)."""
    h = np.hypot(wi[:, 0], wi[:, 1])
    near_normal = h < math.sin(math.radians(0.5))
    safe = np.where(near_normal, 1.0, h)
    d = np.abs(-wi[:, 1] / safe * wo[:, 0] + wi[:, 0] / safe * wo[:, 1])
    return np.where(near_normal, 0.0, d)


def _signed_view(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """theta_o in degrees, positive on the mirror side of w_i (away from the light)."""
    toward_light = wi[:, 0] * wo[:, 0] + wi[:, 1] * wo[:, 1]
    return np.where(toward_light > 0.0, -1.0, 1.0) * _theta_deg(wo)


def _half_angle_deg(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    h = wi + wo
    n = np.linalg.norm(h, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_h = np.where(n > 1e-12, h[:, 2] / np.where(n > 1e-12, n, 1.0), 1.0)
    return np.degrees(np.arccos(np.clip(cos_h, -1.0, 1.0)))


def _incidences(poses: Sequence[PoseRecord]) -> list[float]:
    """Up to MAX_PANELS incidences (deg) of done in-plane poses, spread over their range."""
    done = [p for p in poses if p.status == "done"]
    if not done:
        return []
    wi = np.array([p.wi for p in done])
    wo = np.array([p.wo for p in done])
    theta = np.round(_theta_deg(wi)).astype(int)
    in_plane = _out_of_plane(wi, wo) < math.sin(math.radians(PLANE_TOL_DEG))
    counts = Counter(theta[in_plane].tolist())
    chosen = sorted(t for t, c in counts.items() if c >= 2)
    if not chosen:
        chosen = sorted(set(theta.tolist()))
    if len(chosen) > MAX_PANELS:
        picks = np.unique(np.round(np.linspace(0, len(chosen) - 1, MAX_PANELS)).astype(int))
        chosen = [chosen[k] for k in picks]
    return [float(t) for t in chosen]


def _plane_directions(theta_i_deg: float, phi_deg: float, signed_deg: np.ndarray) -> tuple:
    """(wi (3,), wo (M, 3)) in the plane of azimuth ``phi`` (the light's side)."""
    t, p = math.radians(theta_i_deg), math.radians(phi_deg)
    u = np.array([math.cos(p), math.sin(p), 0.0])
    wi = math.sin(t) * u + np.array([0.0, 0.0, math.cos(t)])
    s = np.radians(signed_deg)
    wo = -np.sin(s)[:, None] * u[None, :] + np.cos(s)[:, None] * np.array([0.0, 0.0, 1.0])
    return wi, wo


def _as_columns(f: np.ndarray, n_channels: int) -> np.ndarray:
    f = np.asarray(f, dtype=np.float64)
    if f.ndim == 1:
        f = f[:, None]
    return np.broadcast_to(f, (f.shape[0], n_channels)) if f.shape[1] == 1 else f


# --------------------------------------------------------------------------- figures


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, folder: Path, name: str) -> Path:
    path = folder / name
    fig.savefig(path, format="png", dpi=_DPI, metadata={"Software": f"gonio {__version__}"})
    fig.clear()
    return path


def _colours(channels: Sequence[str]) -> list[str]:
    out, k = [], 0
    for c in channels:
        if c in _CHANNEL_COLOURS and len(channels) in (1, 3):
            out.append(_CHANNEL_COLOURS[c])
        else:
            out.append(_OTHER_COLOURS[k % len(_OTHER_COLOURS)])
            k += 1
    return out


def _glance_png(facts: RunFacts, poses: Sequence[PoseRecord], folder: Path) -> Path:
    fig = _figure(10.5, 7.4)
    axes = fig.subplots(3, 1, height_ratios=[0.9, 1.6, 2.0])

    ax = axes[0]
    left = 0
    for status in ("done", "failed", "unreachable", "pending"):
        n = getattr(facts, status)
        if n:
            ax.barh(0, n, left=left, color=_STATUS_COLOURS[status], edgecolor="white")
            ax.text(left + n / 2, 0, f"{status} {_int(n)}", ha="center", va="center", fontsize=9)
            left += n
    ax.set_xlim(0, max(facts.poses, 1))
    ax.set_yticks([])
    ax.set_xlabel("poses (planned direction pairs)")
    ax.set_title(f"Poses: {_int(facts.done)} of {_int(facts.measurable)} reachable measured")

    ax = axes[1]
    bars = [("this run", facts.actuations_mechanical, "tab:red")]
    if facts.actuations_planned is not None:
        bars.append(("planned for this run", facts.actuations_planned, "tab:pink"))
    if facts.budget is not None:
        bars.append(("this run's budget", facts.budget, "tab:purple"))
    if facts.body_actuations is not None:
        bars.append(("camera body, all runs", facts.body_actuations, "0.45"))
    if facts.rated_life > 0:
        bars.append(("rated shutter life", facts.rated_life, "0.8"))
    y = np.arange(len(bars))[::-1]
    values = [max(v, 0) for _, v, _ in bars]
    ax.barh(y, [max(v, 0.8) for v in values], color=[c for _, _, c in bars], height=0.6)
    for yk, v in zip(y, values, strict=True):
        ax.text(max(v, 0.8) * 1.08, yk, _int(v), va="center", fontsize=9)
    ax.set_xscale("log")
    ax.set_xlim(0.7, max(max(values, default=1), 1) * 6.0)
    ax.set_yticks(y, labels=[name for name, _, _ in bars])
    ax.set_xlabel("mechanical shutter actuations (log scale)")
    title = f"Shutter of camera {facts.camera_serial}: this run {_int(facts.actuations_mechanical)}"
    if facts.rated_life > 0:
        title += f", {_percent(facts.actuations_mechanical, facts.rated_life)} of the rated life"
        runs_left = _runs_left(facts)
        if runs_left is not None:
            title += f"\nroom for about {_int(runs_left)} more runs like it before the rating"
    if facts.shutter != "mechanical":
        title += f" ({facts.shutter} shutter: no wear)"
    ax.set_title(title)
    ax.grid(True, axis="x", alpha=0.3)

    ax = axes[2]
    status_of = {p.index: p.status for p in poses}
    indices = sorted(set(facts.actuations_per_pose) | {p.index for p in poses if p.joints})
    heights = [facts.actuations_per_pose.get(i, 0) for i in indices]
    statuses = [status_of.get(i, "done") for i in indices]
    if indices:
        ax.bar(indices, heights, color=[_STATUS_COLOURS[s] for s in statuses], width=0.85)
    ax.set_xlabel("pose, in the order measured")
    ax.set_ylabel("actuations")
    ax.set_title(
        f"Shutter actuations per pose ({_int(facts.actuations)} in all, from the "
        f"{'shutter ledger' if facts.actuations_source == 'ledger' else 'stored captures'})"
    )
    ax.set_ylim(0, max(heights, default=1) * 1.3 + 0.1)
    present = [s for s in ("done", "failed", "pending") if s in statuses]
    handles = [Patch(color=_STATUS_COLOURS[s], label=s) for s in present]
    if handles:
        ax.legend(handles=handles, fontsize=8, loc="upper right")
    ax.yaxis.get_major_locator().set_params(integer=True)
    return _save(fig, folder, "glance.png")


def _runs_left(facts: RunFacts) -> int | None:
    """Runs like this one the body's rated life still allows (None when it cannot be said)."""
    if facts.rated_life <= 0 or facts.actuations_mechanical <= 0 or facts.body_actuations is None:
        return None
    return max(facts.rated_life - facts.body_actuations, 0) // facts.actuations_mechanical


@dataclass(frozen=True)
class _Panel:
    theta_i: float
    phi: float
    x: np.ndarray  # (M,) signed view angle, deg
    y: np.ndarray  # (M, C) measured, 1/sr
    s: np.ndarray | None  # (M, C) sigma
    curve_x: np.ndarray
    fitted: np.ndarray  # (K, C)
    truth: np.ndarray | None


def _panels(
    samples: BRDFSamples,
    poses: Sequence[PoseRecord],
    model: Model,
    params: Mapping[str, Any],
    truth: Truth | None,
) -> list[_Panel]:
    theta_i = _theta_deg(samples.wi)
    near_plane = _out_of_plane(samples.wi, samples.wo) <= math.sin(math.radians(PLANE_TOL_DEG))
    signed = _signed_view(samples.wi, samples.wo)
    phi_i = _phi(samples.wi)
    rng = np.random.default_rng(0)
    curve_x = np.linspace(-89.5, 89.5, 359)
    c = samples.n_channels
    out = []
    for t in _incidences(poses):
        chosen = np.flatnonzero(near_plane & (np.abs(theta_i - t) <= THETA_I_TOL_DEG))
        if len(chosen) > POINTS_PER_PANEL:
            chosen = np.sort(rng.choice(chosen, POINTS_PER_PANEL, replace=False))
        tilted = chosen[theta_i[chosen] > 1.0]
        phi = (
            math.degrees(math.atan2(np.sin(phi_i[tilted]).mean(), np.cos(phi_i[tilted]).mean()))
            if len(tilted)
            else 180.0
        )
        wi, wo = _plane_directions(t, phi, curve_x)
        wi_many = np.broadcast_to(wi, wo.shape)
        fitted = _as_columns(model.eval(wi_many, wo, params), c)
        true = None
        if truth is not None:
            true = _as_columns(truth.model.eval(wi_many, wo, truth.params), c)
        out.append(
            _Panel(
                theta_i=t,
                phi=phi,
                x=signed[chosen],
                y=samples.value[chosen],
                s=None if samples.sigma is None else samples.sigma[chosen],
                curve_x=curve_x,
                fitted=fitted,
                truth=true,
            )
        )
    return out


def _plane_png(
    samples: BRDFSamples,
    poses: Sequence[PoseRecord],
    result: FitResult,
    model: Model,
    truth: Truth | None,
    folder: Path,
) -> tuple[Path, str]:
    panels = _panels(samples, poses, model, result.params, truth)
    n = max(len(panels), 1)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = _figure(6.0 * cols, 4.2 * rows + 0.6)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharey=True, squeeze=False)).ravel()
    colours = _colours(samples.channels)
    curves = [p.fitted[np.abs(p.curve_x) <= 80.0] for p in panels] + [
        p.truth[np.abs(p.curve_x) <= 80.0] for p in panels if p.truth is not None
    ]
    positive = np.concatenate([c[c > 0] for c in curves]) if curves else np.zeros(0)
    data = np.concatenate([p.y.ravel() for p in panels]) if panels else np.zeros(0)
    data_pos = data[data > 0]
    log = bool(positive.size) and float(positive.max()) > LOG_RANGE * float(positive.min())
    hidden = 0
    if log:
        top = max(float(positive.max()), float(data_pos.max()) if data_pos.size else 0.0) * 2.0
        floor = float(np.min(np.concatenate([positive, data_pos]))) * 0.5
        limits = (max(floor, top * 1e-6), top)
    else:
        every = np.concatenate([*(c.ravel() for c in curves), data]) if panels else np.ones(1)
        low, high = min(0.0, float(every.min())), float(every.max())
        limits = (low - 0.04 * (high - low), high + 0.08 * (high - low)) if high > low else (0, 1)
    for ax, panel in zip(axes, panels, strict=False):
        for k, colour in enumerate(colours):
            y = panel.y[:, k]
            err = None if panel.s is None else panel.s[:, k].copy()
            keep = np.ones(len(y), bool)
            if log:
                keep = y > 0
                hidden += int(np.count_nonzero(~keep))
                if err is not None:
                    lower = np.minimum(err, 0.999 * y)
                    err = np.vstack([lower, err])
            if np.any(keep):
                yerr = None if err is None else err[..., keep]
                ax.errorbar(
                    panel.x[keep],
                    y[keep],
                    yerr=yerr,
                    fmt="o",
                    ms=2.5,
                    color=colour,
                    alpha=0.45,
                    elinewidth=0.6,
                    capsize=0,
                    zorder=2,
                )
            ax.plot(panel.curve_x, panel.fitted[:, k], "-", color=colour, lw=1.6, zorder=3)
            if panel.truth is not None:
                ax.plot(panel.curve_x, panel.truth[:, k], "--", color="black", lw=0.9, zorder=4)
        ax.axvline(panel.theta_i, color="0.6", lw=0.8, ls=":", zorder=1)
        ax.set_title(
            f"light at \u03b8i = {panel.theta_i:g}\u00b0: "
            f"{_int(len(panel.x))} samples within {THETA_I_TOL_DEG:g}\u00b0"
        )
        ax.set_xlabel(
            "view angle \u03b8o (deg), signed: + on the mirror side, \u2212 towards the light"
        )
        ax.set_xlim(-90, 90)
        if log:
            ax.set_yscale("log")
        ax.set_ylim(*limits)
        ax.grid(True, alpha=0.3)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
        if not panels:
            ax.text(0.5, 0.5, "no measured pose to draw", ha="center", va="center")
    for ax in axes[::cols]:
        ax.set_ylabel("BRDF f_r (1/sr)" + (", log scale" if log else ""))
    handles = [
        Line2D([], [], color=c, lw=1.6, label=f"fit, {ch}")
        for c, ch in zip(colours, samples.channels, strict=True)
    ]
    handles.append(
        Line2D([], [], color="0.4", marker="o", ls="none", ms=3, label="measured \u00b1 1\u03c3")
    )
    if truth is not None:
        handles.append(
            Line2D([], [], color="black", ls="--", lw=0.9, label="the simulation's truth")
        )
    handles.append(Line2D([], [], color="0.6", ls=":", label="mirror direction"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6))
    fig.suptitle(f"Measured against fitted ({result.model}) in the plane of incidence")
    path = _save(fig, folder, "plane.png")
    note = ""
    if hidden:
        note = f"{_int(hidden)} measured values at or below zero cannot be shown on the log axis."
    return path, note


def _coverage_png(samples: BRDFSamples, poses: Sequence[PoseRecord], folder: Path) -> Path:
    fig = _figure(11.0, 5.6)
    ax_o = fig.add_subplot(1, 2, 1, projection="polar")
    ax_i = fig.add_subplot(1, 2, 2, projection="polar")
    if len(samples) > COVERAGE_POINTS:
        pick = np.random.default_rng(2).choice(len(samples), COVERAGE_POINTS, replace=False)
        shown = samples.filter(np.sort(pick))
    else:
        shown = samples
    mean = shown.value.mean(axis=1)
    order = np.argsort(mean, kind="stable")  # brightest drawn last, on top
    positive = mean[mean > 0]
    if positive.size:
        lo = float(np.percentile(positive, 1.0))
        hi = float(positive.max())
        norm: Normalize = LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001), clip=True)
        colour_values = np.maximum(mean, lo)
    else:
        norm = Normalize(vmin=float(mean.min()), vmax=float(mean.max()) + 1e-12)
        colour_values = mean
    scatter = ax_o.scatter(
        _phi(shown.wo)[order],
        _theta_deg(shown.wo)[order],
        c=colour_values[order],
        norm=norm,
        cmap="viridis",
        s=3,
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(
        scatter, ax=ax_o, shrink=0.75, pad=0.1, label="measured f_r (1/sr, mean of channels)"
    )
    pose_index = shown.pose.astype(np.float64)
    done_order = sorted({p.index for p in poses if p.status == "done"}) or [0]
    by_pose = ax_i.scatter(
        _phi(shown.wi),
        _theta_deg(shown.wi),
        c=pose_index,
        cmap="plasma",
        vmin=min(done_order),
        vmax=max(max(done_order), min(done_order) + 1),
        s=3,
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(by_pose, ax=ax_i, shrink=0.75, pad=0.1, label="pose, in the order measured")

    handles = []
    markers = {"failed": ("X", "tab:orange"), "pending": ("o", "0.5")}
    reason_style = ("x", "+", "1", "4", "*")
    reasons = sorted({p.reason or "unknown" for p in poses if p.status == "unreachable"})
    for status, reason in [("unreachable", r) for r in reasons] + [
        ("failed", None),
        ("pending", None),
    ]:
        chosen = [
            p
            for p in poses
            if p.status == status and (reason is None or (p.reason or "unknown") == reason)
        ]
        if not chosen:
            continue
        if status == "unreachable":
            marker, colour = reason_style[reasons.index(reason) % len(reason_style)], "red"
            label = f"unreachable: {reason} ({len(chosen)})"
        else:
            marker, colour = markers[status]
            label = f"{status} ({len(chosen)})"
        wo = np.array([p.wo for p in chosen])
        wi = np.array([p.wi for p in chosen])
        style = {"marker": marker, "color": colour, "s": 40, "linewidths": 1.4, "zorder": 5}
        if marker == "o":
            style.update(facecolors="none", edgecolors=colour)
            style.pop("color")
        ax_o.scatter(_phi(wo), _theta_deg(wo), **style)
        ax_i.scatter(_phi(wi), _theta_deg(wi), **style)
        handles.append(
            Line2D([], [], marker=marker, color=colour, ls="none", ms=7, mfc="none", label=label)
        )
    for ax, title in (
        (ax_o, f"Camera directions w_o of {_int(len(samples))} samples, coloured by f_r"),
        (ax_i, "Light directions w_i, coloured by pose"),
    ):
        ax.set_ylim(0, 90)
        ax.set_yticks([30, 60, 90], labels=["\u03b8 30\u00b0", "60\u00b0", "90\u00b0"])
        ax.set_rlabel_position(112.5)
        ax.set_xticks(
            np.radians([0, 90, 180, 270]),
            labels=[
                "\u03c6 0\u00b0\n(+x)",
                "\u03c6 90\u00b0",
                "\u03c6 180\u00b0",
                "\u03c6 270\u00b0",
            ],
        )
        ax.set_title(title + "\nradius: polar angle \u03b8; around: azimuth \u03c6", fontsize=10)
        ax.grid(True, alpha=0.4)
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4))
    fig.suptitle("Where the run looked: the hemisphere of directions measured")
    return _save(fig, folder, "coverage.png")


def _binned(x: np.ndarray, z: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, ...]:
    """(bin centres, mean, std) of z in bins of x with at least 5 values."""
    idx = np.digitize(x, edges) - 1
    centres, means, stds = [], [], []
    for k in range(len(edges) - 1):
        zk = z[idx == k]
        if zk.size >= 5:
            centres.append(0.5 * (edges[k] + edges[k + 1]))
            means.append(float(zk.mean()))
            stds.append(float(zk.std()))
    return np.array(centres), np.array(means), np.array(stds)


def _residuals_png(
    samples: BRDFSamples, model: Model, result: FitResult, folder: Path
) -> tuple[Path, dict[str, float], str]:
    fitted = _as_columns(model.eval(samples.wi, samples.wo, result.params), samples.n_channels)
    r = samples.value - fitted
    note = ""
    if samples.sigma is not None:
        ok = samples.sigma > 0.0
        z = np.where(ok, r / np.where(ok, samples.sigma, 1.0), 0.0)
        dropped = int(np.count_nonzero(~ok))
        if dropped:
            note = f"{_int(dropped)} values with sigma <= 0 are left out."
        label = "z = (measured \u2212 fitted) / \u03c3"
    else:
        ok = np.ones(r.shape, bool)
        rms = float(np.sqrt(np.mean(r**2))) or 1.0
        z = r / rms
        note = "This run holds no sigma: residuals are divided by their RMS instead."
        label = "(measured \u2212 fitted) / RMS residual"
    theta_h = np.broadcast_to(_half_angle_deg(samples.wi, samples.wo)[:, None], z.shape)[ok]
    theta_o = np.broadcast_to(_theta_deg(samples.wo)[:, None], z.shape)[ok]
    zs = z[ok]
    stats = {
        "mean": float(zs.mean()) if zs.size else math.nan,
        "sd": float(zs.std()) if zs.size else math.nan,
        "beyond_3": float(np.mean(np.abs(zs) > 3.0)) if zs.size else math.nan,
    }
    fig = _figure(14.0, 4.6)
    ax_h, ax_a, ax_b = fig.subplots(1, 3, width_ratios=[1.0, 1.2, 1.2])
    # a misfit widens the axes so its residuals stay in view (the unit normal then a spike)
    big = float(np.percentile(np.abs(zs), 99.5)) if zs.size else 0.0
    span = 5.0 if big <= 5.0 else float(f"{min(big * 1.1, 1e9):.2g}")
    edges = np.linspace(-span, span, 61)
    outside = int(np.count_nonzero(np.abs(zs) > span))
    ax_h.hist(np.clip(zs, -span, span), bins=edges, density=True, color="tab:blue", alpha=0.6)
    grid = np.linspace(-span, span, 301)
    ax_h.plot(grid, np.exp(-0.5 * grid**2) / math.sqrt(2 * math.pi), "k-", lw=1.4)
    ax_h.set_xlabel(label)
    ax_h.set_ylabel("probability density")
    ax_h.set_title(
        f"Residuals against a unit normal\nmean {_nice(stats['mean'])}, "
        f"spread {_nice(stats['sd'])} (1 is honest)"
    )
    ax_h.legend(
        handles=[
            Patch(color="tab:blue", alpha=0.6, label=f"{_int(zs.size)} residuals"),
            Line2D([], [], color="black", label="unit normal"),
        ],
        fontsize=8,
        loc="upper right",
    )
    if outside:
        ax_h.text(
            0.02,
            0.97,
            f"{_int(outside)} beyond \u00b1{span:g}\n(in the end bins)",
            transform=ax_h.transAxes,
            va="top",
            fontsize=8,
        )
    rng = np.random.default_rng(1)
    show = np.arange(zs.size)
    if zs.size > 20000:
        show = rng.choice(zs.size, 20000, replace=False)
    limit = max(8.0, span * 1.2)
    for ax, x, name in (
        (ax_a, theta_h, "half-vector angle \u03b8h (deg): 0 at the mirror direction"),
        (ax_b, theta_o, "view angle \u03b8o (deg)"),
    ):
        ax.scatter(
            x[show],
            np.clip(zs[show], -limit, limit),
            s=2,
            alpha=0.25,
            color="tab:blue",
            rasterized=True,
        )
        centres, means, stds = _binned(x, zs, np.linspace(0.0, 90.0, 31))
        if centres.size:
            ax.errorbar(
                centres,
                np.clip(means, -limit, limit),
                yerr=stds,
                fmt="o",
                color="black",
                ms=3.5,
                capsize=2,
                lw=1.0,
                label="mean \u00b1 spread in 3\u00b0 bins",
            )
        for level, style in ((0, "-"), (1, ":"), (-1, ":"), (3, ":"), (-3, ":")):
            ax.axhline(level, color="0.5", lw=0.7, ls=style)
        ax.set_xlim(0, 90)
        if limit > 8.0:
            ax.set_yscale("symlog", linthresh=3.0)
        ax.set_ylim(-limit, limit)
        ax.set_xlabel(name)
        ax.set_ylabel(label)
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    ax_a.set_title("Residuals against the half-vector angle\n(a misfit lobe shows near 0)")
    ax_b.set_title("Residuals against the view angle\n(a grazing-angle problem shows near 90)")
    return _save(fig, folder, "residuals.png"), stats, note


def _trace_png(fits: Sequence[FitResult], best: FitResult, folder: Path) -> Path:
    fig = _figure(9.0, 4.8)
    ax = fig.subplots()
    colours = (*_OTHER_COLOURS, "tab:gray")
    positive_everywhere = True
    for k, result in enumerate(fits):
        trace = np.array(result.trace, dtype=np.float64).reshape(-1, 2)
        keep = np.isfinite(trace).all(axis=1)
        trace = trace[keep]
        if trace.size == 0:
            continue
        t, m = trace[:, 0], trace[:, 1]
        best_so_far = np.minimum.accumulate(m)
        positive_everywhere &= bool(np.all(m > 0))
        colour = "tab:blue" if result is best else colours[k % len(colours)]
        lw = 2.0 if result is best else 1.2
        ax.plot(t, m, ".", ms=2.5, color=colour, alpha=0.3)
        ax.step(
            t,
            best_so_far,
            where="post",
            color=colour,
            lw=lw,
            label=f"{result.model}: {_num(best_so_far[-1], 4)} after {_num(t[-1], 3)} s"
            + (" (shown)" if result is best and len(fits) > 1 else ""),
        )
    if positive_everywhere:
        ax.set_yscale("log")
    ax.set_xlabel("time since the fit began (s)")
    ax.set_ylabel(f"objective ({best.objective}), mean per residual")
    ax.set_title(
        "The fit's error against its run time: every evaluation (dots), best so far (line)"
    )
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return _save(fig, folder, "trace.png")


def _params_png(scalars: Sequence[_Scalar], result: FitResult, folder: Path) -> Path:
    with_truth = [s for s in scalars if s.truth is not None]
    n = len(scalars)
    fig = _figure(12.0 if with_truth else 7.5, 1.4 + 0.42 * max(n, 1))
    axes = fig.subplots(1, 2 if with_truth else 1, squeeze=False)[0]
    ax = axes[0]
    y = np.arange(n)[::-1]
    rel = []
    for s in scalars:
        if math.isinf(s.sigma):
            rel.append(math.inf)
        elif s.value != 0.0 and math.isfinite(s.sigma):
            rel.append(100.0 * s.sigma / abs(s.value))
        else:
            rel.append(math.nan)
    finite = [r for r in rel if math.isfinite(r) and r > 0]
    right = max(finite) * 3.0 if finite else 100.0
    left = min(finite) / 3.0 if finite else 1e-3
    for yk, r, s in zip(y, rel, scalars, strict=True):
        if math.isinf(r):
            ax.text(left, yk, "  unconstrained by these samples", va="center", color="tab:red")
        elif math.isfinite(r) and r > 0:
            ax.barh(yk, r - left, left=left, color="tab:blue", height=0.6)
            ax.text(r, yk, f" {_num(r, 2)} %", va="center", fontsize=8)
        else:
            ax.text(left, yk, "  exact (fixed)" if s.sigma == 0 else f"  {_DASH}", va="center")
    ax.set_xscale("log")
    ax.set_xlim(left, right * 3.0)
    ax.set_yticks(y, labels=[s.label for s in scalars])
    ax.set_xlabel("one-sigma uncertainty / |value| (%)")
    ax.set_title("How well each parameter is determined")
    ax.grid(True, axis="x", alpha=0.3)
    if with_truth:
        ax = axes[1]
        devs = []
        for yk, s in zip(y, scalars, strict=True):
            if s.truth is None or s.truth == 0.0:
                continue
            dev = 100.0 * (s.value - s.truth) / abs(s.truth)
            err = 100.0 * s.sigma / abs(s.truth) if math.isfinite(s.sigma) else 0.0
            devs.append(abs(dev) + err)
            ax.errorbar(dev, yk, xerr=err, fmt="o", color="tab:blue", capsize=3)
        ax.axvline(0.0, color="black", lw=1.0)
        limit = max(devs) * 1.3 if devs else 1.0
        limit = limit if limit > 0 else 1.0
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-0.5, n - 0.5)
        ax.set_yticks(y, labels=[s.label for s in scalars])
        ax.set_xlabel("(fitted \u2212 truth) / |truth| (%), bars: \u00b1 1\u03c3")
        ax.set_title("Fitted against the simulation's truth (0 = recovered)")
        ax.grid(True, axis="x", alpha=0.3)
    fig.suptitle(f"Fitted parameters of {result.model}")
    return _save(fig, folder, "params.png")


def _compare_png(comparison: Comparison, folder: Path) -> Path:
    entries = comparison.entries
    fig = _figure(8.0, 1.6 + 0.5 * len(entries))
    ax = fig.subplots()
    y = np.arange(len(entries))[::-1]
    deltas = [max(e.delta_bic, 0.0) if math.isfinite(e.delta_bic) else 0.0 for e in entries]
    colours = ["tab:green" if e.rank == 1 else "tab:gray" for e in entries]
    ax.barh(y, deltas, color=colours, height=0.6)
    for yk, e, d in zip(y, entries, deltas, strict=True):
        text = "best" if e.rank == 1 else f"+{_num(d, 3)}"
        ax.text(d, yk, f"  {text}", va="center", fontsize=9)
    ax.axvline(10.0, color="tab:red", ls=":", lw=1.0, label="10: decisively worse")
    if max(deltas, default=0.0) > 100.0:
        ax.set_xscale("symlog", linthresh=10.0)
    ax.set_xlim(0, max(max(deltas, default=0.0) * 1.6, 20.0))
    ax.set_yticks(y, labels=[e.result.model for e in entries])
    ax.set_xlabel("BIC above the best model's (lower is better)")
    ax.set_title(f"Models compared on the same samples ({comparison.objective} objective)")
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, folder, "compare.png")


# --------------------------------------------------------------------------- the page

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 76em; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { margin-top: 1.8em; border-bottom: 1px solid #ccc; }
.sub { color: #666; margin-top: 0; }
.verdict { background: #f4f7fb; border-left: 4px solid #4a7bd0; padding: 0.6em 1em; }
.verdict li { margin: 0.25em 0; }
table { border-collapse: collapse; margin: 0.8em 0; }
td, th { border-bottom: 1px solid #e2e2e2; padding: 0.25em 0.8em; text-align: left; }
td.n, th.n { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #444; font-size: 0.95em; margin-top: 0.3em; }
.note { color: #8a5300; }
footer { margin-top: 3em; color: #777; font-size: 0.85em; }
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _figure_html(href: str, alt: str, caption: str) -> str:
    return (
        f'<figure><img src="{_e(href)}" alt="{_e(alt)}"><figcaption>{caption}</figcaption></figure>'
    )


def _table(rows: Sequence[Sequence[str]], header: Sequence[str] | None = None) -> str:
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = []
        for k, cell in enumerate(row):
            cls = ' class="n"' if k > 0 and re.match(r"^[-+\u2212]?[\d.,]", cell) else ""
            cells.append(f"<td{cls}>{_e(cell)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _verdicts(
    facts: RunFacts,
    result: FitResult,
    scalars: Sequence[_Scalar],
    residual: Mapping[str, float],
    comparison: Comparison | None,
) -> list[str]:
    says = []
    if facts.status == "complete":
        first = f"The run is complete: {_count(facts.done, 'pose')} measured"
    elif facts.status == "running":
        first = (
            f"The run is still being measured: {_int(facts.done)} of "
            f"{_count(facts.measurable, 'pose')} so far (this report shows those)"
        )
    else:
        first = (
            f"The run is {_e(facts.status)}: {_int(facts.done)} of "
            f"{_count(facts.measurable, 'pose')} measured"
        )
    first += f", {_count(facts.samples, 'BRDF sample')}"
    if facts.failed:
        first += f"; {_count(facts.failed, 'pose')} failed"
    if facts.unreachable:
        first += f"; {_count(facts.unreachable, 'planned direction pair')} out of the rig's reach"
    first += "."
    if facts.status in ("interrupted", "failed"):
        first += f" <code>gonio acquire --resume {_e(facts.folder)}</code> carries on."
    says.append(first)
    spent = (
        f"Measuring took {_duration(facts.wall_s)} and {_int(facts.actuations)} shutter actuations"
    )
    if facts.rated_life > 0:
        spent += (
            f", {_percent(facts.actuations_mechanical, facts.rated_life)} of the camera's "
            f"rated {_int(facts.rated_life)}"
        )
        runs_left = _runs_left(facts)
        if facts.body_actuations is not None:
            spent += (
                f"; the body has now used {_percent(facts.body_actuations, facts.rated_life)} "
                "of its rated life"
            )
        if runs_left is not None:
            spent += f", room for about {_int(runs_left)} more runs like this one"
    if facts.shutter != "mechanical":
        spent += f" (an {_e(facts.shutter)} shutter, which does not wear)"
    says.append(spent + ".")
    chi2 = result.errors.get("chi2_red")
    if result.objective == "wls" and chi2 is not None and math.isfinite(chi2):
        if chi2 < 1.5:
            fit_says = (
                f"{_e(result.model)} explains the samples to within their noise "
                f"(\u03c7\u00b2 per degree of freedom {_num(chi2, 3)})"
            )
        else:
            fit_says = (
                f"{_e(result.model)} leaves residuals {_nice(math.sqrt(chi2))} times the "
                f"noise (\u03c7\u00b2 per degree of freedom {_nice(chi2)}): the model misses "
                "structure the measurement resolves"
            )
    else:
        fit_says = (
            f"{_e(result.model)} fits with a relative RMS error of "
            f"{_percent(result.errors.get('rel_rms', math.nan), 1.0)}"
        )
    if comparison is not None and len(comparison.entries) > 1:
        second = comparison.entries[1]
        fit_says += (
            f"; of the {len(comparison.entries)} models compared it has the lowest BIC, "
            f"{_num(second.delta_bic, 3)} below {_e(second.result.model)}"
        )
    says.append(fit_says + ".")
    compared = [s for s in scalars if s.truth is not None and s.truth != 0.0]
    if compared:
        worst = max(compared, key=lambda s: abs(s.value - s.truth) / abs(s.truth))  # type: ignore[operator]
        rel = abs(worst.value - worst.truth) / abs(worst.truth)  # type: ignore[operator]
        within = sum(
            1
            for s in compared
            if math.isfinite(s.sigma) and abs(s.value - s.truth) <= 3.0 * s.sigma  # type: ignore[operator]
        )
        says.append(
            f"It recovers the simulation's truth to within {_percent(rel, 1.0)} "
            f"(largest: {_e(worst.label)}); {within} of {len(compared)} parameters lie "
            "within 3\u03c3 of it."
        )
    loose = [s.label for s in scalars if math.isinf(s.sigma)]
    if loose:
        says.append("These samples do not constrain " + ", ".join(_e(x) for x in loose) + ".")
    sd = residual.get("sd", math.nan)
    if math.isfinite(sd) and facts.samples and residual.get("beyond_3", 0.0) > 0.01:
        says.append(
            f"{_percent(residual['beyond_3'], 1.0)} of the residuals lie beyond 3\u03c3 "
            "(a unit normal has 0.27 %)."
        )
    return says


def _render(
    facts: RunFacts,
    result: FitResult,
    truth: Truth | None,
    truth_note: str,
    comparison: Comparison | None,
    scalars: Sequence[_Scalar],
    residual: Mapping[str, float],
    plots: Mapping[str, str],
    notes: Mapping[str, str],
) -> str:
    title = f"Run {facts.folder.name}: {facts.sample} on {facts.rig}"
    glance = [
        (
            "sample",
            facts.sample + (f" ({facts.sample_description})" if facts.sample_description else ""),
        ),
        ("sample size", f"{_num(facts.sample_size_mm, 3)} mm" if facts.sample_size_mm else _DASH),
        ("rig", facts.rig + (f" ({facts.rig_description})" if facts.rig_description else "")),
        ("plan", facts.plan + (f" ({facts.plan_description})" if facts.plan_description else "")),
        ("status", facts.status),
        ("poses measured", f"{_int(facts.done)} of {_int(facts.measurable)} reachable"),
        (
            "poses failed",
            _int(facts.failed) + "".join(f"; {r}: {n}" for r, n in facts.failed_by_reason.items()),
        ),
        ("poses pending", _int(facts.pending)),
        (
            "pairs out of reach",
            _int(facts.unreachable)
            + "".join(f"; {r}: {n}" for r, n in facts.unreachable_by_reason.items()),
        ),
        (
            "BRDF samples",
            f"{_int(facts.samples)} in {len(facts.channels)} "
            + ("channel" if len(facts.channels) == 1 else "channels")
            + f" ({', '.join(facts.channels)})",
        ),
        ("frames stored", _int(facts.captures)),
        (
            "shutter actuations",
            _int(facts.actuations)
            + (
                f" (mechanical {_int(facts.actuations_mechanical)})"
                if facts.actuations_mechanical != facts.actuations
                else ""
            ),
        ),
        (
            "camera",
            f"{facts.camera_serial}, {facts.shutter} shutter, rated "
            + (_int(facts.rated_life) if facts.rated_life else "unknown"),
        ),
        ("wall time (measuring)", _duration(facts.wall_s)),
        ("gonio version of the run", facts.software_version),
        ("run id", facts.run_id or _DASH),
        ("started", facts.created.strftime("%Y-%m-%d %H:%M:%S UTC")),
    ]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title>",
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f'<p class="sub">{_e(facts.folder)} \u00b7 '
        + ("simulated" if facts.simulated else "measured")
        + f" \u00b7 fitted with {_e(result.model)}</p>",
        '<div class="verdict"><ul>'
        + "".join(f"<li>{s}</li>" for s in _verdicts(facts, result, scalars, residual, comparison))
        + "</ul></div>",
        "<h2>The run at a glance</h2>",
        _table([(k, v) for k, v in glance]),
    ]
    if facts.ledger_note:
        parts.append(
            f'<p class="note">Shutter actuations are counted from the stored captures: '
            f"{_e(facts.ledger_note)} (pass --ledger FILE).</p>"
        )
    if facts.notes:
        parts.append("<p>Notes of the run: " + "; ".join(_e(n) for n in facts.notes) + ".</p>")
    parts.append(
        _figure_html(
            plots["glance"],
            "poses by status, shutter life and actuations per pose",
            "Top: the plan's poses by outcome. Middle: the camera's rated shutter life, "
            "with what earlier runs and this run used. Bottom: actuations spent on each pose "
            "(an HDR bracket takes several; failed attempts count too).",
        )
    )
    truth_caption = (
        " The dashed black curve is the simulation's truth (the scene's BRDF)." if truth else ""
    )
    parts += [
        "<h2>Measured against fitted, in the plane of incidence</h2>",
        _figure_html(
            plots["plane"],
            "measured and fitted BRDF in the plane of incidence",
            f"One panel per incidence: measured samples (points, \u00b11\u03c3 bars) whose "
            f"\u03b8i lies within {THETA_I_TOL_DEG:g}\u00b0 of the panel's and whose view lies "
            f"within {PLANE_TOL_DEG:g}\u00b0 of the plane of incidence, and the fitted BRDF "
            f"(solid, one colour per channel).{truth_caption} The points should scatter "
            "around the curve by about their error bars."
            + (f' <span class="note">{_e(notes["plane"])}</span>' if notes.get("plane") else ""),
        ),
        "<h2>Coverage of the hemisphere</h2>",
        _figure_html(
            plots["coverage"],
            "measured directions on the hemisphere",
            "Left: where the camera looked from (every sample's w_o), coloured by the measured "
            "BRDF. Right: where the light shone from, coloured by the pose's place in the run. "
            "Red marks: planned pairs the rig cannot reach, by reason; orange: failed poses; "
            "grey rings: poses not yet measured. Empty regions are directions this run says "
            "nothing about.",
        ),
        "<h2>Residuals</h2>",
        _figure_html(
            plots["residuals"],
            "normalised residuals",
            "Left: the residuals divided by each sample's uncertainty, against a unit normal: "
            "a right model with honest uncertainties gives the black curve. Middle and right: "
            "the same residuals against angle; a trend away from 0 shows where the model "
            "misses."
            + (
                f' <span class="note">{_e(notes["residuals"])}</span>'
                if notes.get("residuals")
                else ""
            ),
        ),
        "<h2>The fit</h2>",
    ]
    if comparison is not None:
        rows = [
            (
                str(e.rank),
                e.result.model,
                str(e.result.n_params),
                _num(e.result.bic, 7),
                "best" if e.rank == 1 else _num(e.delta_bic, 4),
                _num(e.result.errors.get("objective", math.nan), 4),
                _num(e.result.errors.get("rmse", math.nan), 4),
            )
            for e in comparison.entries
        ]
        parts.append(
            _table(
                rows,
                (
                    "rank",
                    "model",
                    "free scalars",
                    "BIC",
                    "\u0394BIC",
                    comparison.objective,
                    "rmse (1/sr)",
                ),
            )
        )
        parts.append(
            _figure_html(
                plots["compare"],
                "models ranked by BIC",
                "Each model's BIC above the best one's: more than 10 is decisively worse. "
                "The rest of this page shows the best model.",
            )
        )
    errors = ", ".join(f"{k} {_num(v)}" for k, v in result.errors.items())
    parts += [
        _figure_html(
            plots["trace"],
            "the fit's objective against time",
            f"The objective after every model evaluation and the best so far, against seconds "
            f"since the fit began: {_int(result.evaluations)} evaluations in "
            f"{_num(result.wall_s, 3)} s with {_e(result.algorithm)}, ending on "
            f"{_e(result.status)}. Errors at the end: {_e(errors)}.",
        ),
        "<h2>Fitted parameters</h2>",
    ]
    has_truth = any(s.truth is not None for s in scalars)
    header = ["parameter", "unit", "fitted \u00b1 1\u03c3"]
    if has_truth:
        header += ["the simulation's truth", "(fitted \u2212 truth) / \u03c3"]
    rows = []
    for s in scalars:
        row = [s.label, s.unit or "none", _pm(s.value, s.sigma)]
        if has_truth:
            pull = (
                (s.value - s.truth) / s.sigma
                if s.truth is not None and math.isfinite(s.sigma) and s.sigma > 0
                else math.nan
            )
            row += [_num(s.truth, 6) if s.truth is not None else _DASH, _num(pull, 3)]
        rows.append(row)
    parts.append(_table(rows, header))
    if truth is not None and not has_truth:
        truth_rows = [
            (k, ", ".join(_num(x, 6) for x in (v if isinstance(v, tuple) else (v,))))
            for k, v in truth.params.items()
        ]
        parts.append(
            f"<p>The simulation's truth is {_e(truth.model.label)} (not the model fitted "
            "here), with:</p>" + _table(truth_rows, ("parameter", "value"))
        )
    if truth_note:
        parts.append(f'<p class="note">{_e(truth_note)}.</p>')
    parts.append(
        _figure_html(
            plots["params"],
            "fitted parameters",
            "Left: each parameter's one-sigma uncertainty relative to its value."
            + (
                " Right: how far each lies from the simulation's truth, with its uncertainty: "
                "a recovered parameter's bar crosses 0."
                if has_truth
                else ""
            ),
        )
    )
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts.append(
        f"<footer>Written by gonio {_e(__version__)} (<code>gonio report</code>) on {stamp}; "
        f"objective {_e(result.objective)}, {_int(result.n_samples)} samples, "
        f"{_int(result.n_params)} free scalars.</footer>"
    )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- writing


def _target(out: Path) -> tuple[Path, Path]:
    """(the page, its PNG folder), checked before any work is done."""
    if out.exists() and out.is_dir():
        raise DataError(f"--out {out}: is a folder; give the page's file name, e.g. report.html")
    if not out.parent.is_dir():
        raise DataError(f"--out {out}: the folder {out.parent} does not exist")
    if out.suffix.lower() not in (".html", ".htm"):
        raise DataError(f"--out {out}: expected a file name ending in .html")
    pngs = out.with_suffix("")
    if pngs.exists():
        if not pngs.is_dir():
            raise DataError(f"{pngs}: exists and is not a folder; the report's PNGs go there")
        other = [p.name for p in pngs.iterdir() if not (p.is_file() and p.suffix == ".png")]
        if other:
            raise DataError(
                f"{pngs}: holds files other than PNGs ({other[0]}, ...); the report would "
                "replace that folder: choose another --out"
            )
    return out, pngs


def _publish(stage: Path, page: Path, pngs: Path) -> None:
    """Move the staged page and PNG folder into place (see the module docstring)."""
    old = pngs.with_name(f".{pngs.name}.{uuid.uuid4().hex[:8]}.old")
    moved_old = False
    try:
        if pngs.exists():
            os.replace(pngs, old)
            moved_old = True
        os.replace(stage / "png", pngs)
        os.replace(stage / "page.html", page)
    except OSError as exc:
        if moved_old and not pngs.exists():
            with contextlib.suppress(OSError):
                os.replace(old, pngs)
        raise DataError(f"{page}: cannot write the report: {exc.strerror or exc}") from None
    if moved_old:
        shutil.rmtree(old, ignore_errors=True)


def write_report(
    run: str | os.PathLike[str],
    *,
    model: str | None = None,
    compare_models: Sequence[str] = (),
    out: str | os.PathLike[str] | None = None,
    ledger: str | os.PathLike[str] | None = None,
    progress: Callable[[str], None] = lambda _m: None,
) -> Report:
    """Fit a run's samples and write its report.

    Parameters
    ----------
    run:
        The run folder.
    model:
        The model to fit (a name or label, see :func:`parse_model`); default:
        a simulated run's scene model, else :data:`DEFAULT_MODEL`.
    compare_models:
        Models to fit besides ``model`` and rank by BIC; the best is shown.
    out:
        The page (default ``RUN/report.html``); the PNGs go into the folder of
        the same name without the suffix.
    ledger:
        The shutter ledger to read instead of the one the run names.
    progress:
        Called with a short message before each stage.

    Returns
    -------
    Report
        Where it was written and what it found.

    Raises
    ------
    DataError
        Not a run folder, a run without samples, an unusable ``out``.
    ModelError
        An unknown model or option.
    """
    folder = Path(run)
    names = [model] if model else []
    names += [n for n in compare_models if n not in names]
    built = [parse_model(n) for n in names]  # an unknown model fails before any work

    progress("reading the run")
    with RunStore.open(folder, readonly=True) as store:
        folder = store.folder
        page, pngs = _target(Path(out) if out is not None else folder / "report.html")
        samples = store.samples()
        poses = store.poses()
        facts = read_facts(store, poses, ledger)
        truth, truth_note = _truth(store.scene_text)
    if len(samples) == 0:
        raise DataError(
            f"{folder}: the run holds no BRDF samples yet ({facts.done} poses done, status "
            f"{facts.status}); nothing to report"
        )
    if not built:
        built = [truth.model if truth is not None else parse_model(DEFAULT_MODEL)]

    comparison: Comparison | None = None
    if len(built) == 1:
        progress(f"fitting {built[0].label} to {len(samples):,} samples")
        result = fit(samples, built[0])
        fits = [result]
        shown = built[0]
    else:
        progress(f"fitting and ranking {len(built)} models on {len(samples):,} samples")
        comparison = compare(samples, built)
        result = comparison.best
        fits = [e.result for e in comparison.entries]
        shown = next(m for m in built if m.label == result.model)
    scalars = _scalars(result, shown, truth)

    stage = page.parent / f".{page.stem}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        png_dir = stage / "png"
        png_dir.mkdir(parents=True)
        progress("drawing")
        notes: dict[str, str] = {}
        made: dict[str, Path] = {"glance": _glance_png(facts, poses, png_dir)}
        made["plane"], notes["plane"] = _plane_png(samples, poses, result, shown, truth, png_dir)
        made["coverage"] = _coverage_png(samples, poses, png_dir)
        made["residuals"], residual, notes["residuals"] = _residuals_png(
            samples, shown, result, png_dir
        )
        if comparison is not None:
            made["compare"] = _compare_png(comparison, png_dir)
        made["trace"] = _trace_png(fits, result, png_dir)
        made["params"] = _params_png(scalars, result, png_dir)
        hrefs = {
            k: f"{urllib.parse.quote(pngs.name)}/{urllib.parse.quote(p.name)}"
            for k, p in made.items()
        }
        text = _render(
            facts, result, truth, truth_note, comparison, scalars, residual, hrefs, notes
        )
        with open(stage / "page.html", "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        _publish(stage, page, pngs)
    except OSError as exc:
        raise DataError(f"{page}: cannot write the report: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    order = ("glance", "plane", "coverage", "residuals", "compare", "trace", "params")
    plots = tuple(pngs / made[k].name for k in order if k in made)
    return Report(page, plots, result, comparison, facts, truth)
