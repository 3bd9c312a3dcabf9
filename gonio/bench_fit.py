"""``gonio bench fit``: error against run time of every fitting algorithm.

The work-precision study of the fitter. For each simulated case (known truth,
noiseless values, sigma from a photometric noise model) it runs every nlopt
algorithm of :mod:`gonio.fit.driver` through :func:`gonio.fit.fit`, and two
peers a user would otherwise pick, ``scipy.optimize.least_squares`` on the
same objective (the same residuals, the same start, the same bounds):

* ``scipy-fd``: its default finite-difference Jacobian ('2-point');
* ``scipy-jac``: the analytic Jacobian gonio's models provide.

Every model evaluation is timed (``monitor`` for gonio, a wrapper around the
residual function for scipy). The error at time t is that of the *incumbent*,
the iterate with the lowest objective so far: the answer the method would give
if stopped at t. It prints, per algorithm and case, the final relative
parameter error (max over free scalars of |p - p_true| / |p_true|), the final
BRDF error (RMS over samples of (f - f_true) / f_true, the denominator
floored at 1e-3 of the channel's mean as in the ``relative`` objective), the wall time to reach
1e-3 and 1e-6 relative parameter error, the evaluations; and per case the
ratios of the scipy peers' time to 1e-6 over the default algorithm's.

Decisions
---------
* The cases are the fitter's stiff and extreme ones: near-mirror lobes
  (GGX alpha = 0.005, Phong n = 1e4), a grazing-dominated set, very dark and
  very bright channels, a two-lobe material, and a start far from the truth.
  Each starts from the model's defaults unless it says otherwise; the same
  start for every method.
* Samples: half uniform over pairs of hemispheres, half concentrated around
  the mirror direction (within a few lobe widths), as an adaptive plan takes
  them; the grazing case draws both directions at 70 to 89.5 degrees. Values
  are the model's own (noiseless), sigma = 1 % of the value + 1e-4 1/sr, and
  the objective is ``wls``, so 1e-6 is reachable and every method is judged on
  the same function.
* The scipy peers get a ready :class:`~gonio.fit.problem.Problem` (geometry
  cached, the same evaluation code), so their times exclude what gonio's
  include (checking the samples, building the geometry): the comparison errs
  in scipy's favour. They run with ``x_scale="jac"`` (column scaling, the
  documented remedy for parameters of very different magnitudes) and
  tolerances at the double-precision floor, so that neither stops before
  1e-6 by its own criteria.
* Times are wall-clock on a shared machine: best of ``repeat`` runs per
  method and case. A method that never reaches a threshold shows "-" and its
  ratio is not computed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gonio import brdf
from gonio.errors import DataError
from gonio.fit import fit
from gonio.fit.driver import ALGORITHMS, DEFAULT_ALGORITHM
from gonio.fit.problem import Problem
from gonio.fit.transforms import Layout
from gonio.geometry import spherical_to_cartesian
from gonio.samples import BRDFSamples

__all__ = [
    "CASES",
    "PEERS",
    "FitBench",
    "FitCase",
    "FitRun",
    "bench_fit",
    "make_samples",
    "write_curves_png",
]

#: Relative parameter errors whose first-reach time is reported.
THRESHOLDS = (1e-3, 1e-6)
PEERS = ("scipy-fd", "scipy-jac")
SIGMA_REL = 0.01
SIGMA_FLOOR = 1e-4


@dataclass(frozen=True)
class FitCase:
    """One simulated data set with known truth.

    Attributes
    ----------
    label:
        Short name in the table.
    model, options:
        What generated the values, and what is fitted.
    truth:
        The true parameters.
    width:
        Angular half-width of the specular lobe, rad (where to concentrate samples).
    grazing:
        Draw every direction at 70..89.5 degrees from the normal.
    start:
        The start every method uses (None: the model's defaults).
    single_lobe:
        Counts toward the 0.5 s target of single-lobe models.
    """

    label: str
    model: str
    truth: dict[str, Any]
    width: float
    options: dict[str, str] = field(default_factory=dict)
    grazing: bool = False
    start: dict[str, Any] | None = None
    single_lobe: bool = True

    def build(self) -> brdf.Model:
        return brdf.get(self.model, **self.options)


CASES: tuple[FitCase, ...] = (
    FitCase("ggx", "ggx", {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}, 0.2),
    FitCase(
        "ggx near-mirror a=0.005",
        "ggx",
        {"alpha": 0.005, "f0": [0.95, 0.9, 0.85]},
        0.005,
    ),
    FitCase(
        "phong near-mirror n=1e4",
        "phong",
        {"rho_d": [0.05, 0.1, 0.2], "rho_s": [0.6, 0.5, 0.4], "n": 1e4},
        0.01,
    ),
    FitCase(
        "blinn-phong n=200",
        "blinn-phong",
        {"rho_d": [0.2, 0.3, 0.4], "rho_s": [0.3, 0.3, 0.3], "n": 200.0},
        0.14,
    ),
    FitCase(
        "beckmann grazing",
        "beckmann",
        {"alpha": 0.15, "f0": [0.8, 0.5, 0.2]},
        0.15,
        grazing=True,
    ),
    FitCase(
        "lambert+ggx dark/bright",
        "lambert+ggx",
        {"rho": [0.001, 0.2, 0.95], "alpha": 0.08, "f0": [0.002, 0.04, 0.9]},
        0.08,
        single_lobe=False,
    ),
    FitCase(
        "two lobes ggx+beckmann",
        "ggx+beckmann",
        {"alpha": 0.03, "f0": [0.5, 0.4, 0.3], "beckmann.alpha": 0.35, "beckmann.f0": 0.15},
        0.03,
        single_lobe=False,
    ),
    FitCase(
        "distant start",
        "lambert+ggx",
        {"rho": [0.3, 0.2, 0.1], "alpha": 0.05, "f0": [0.05, 0.05, 0.05]},
        0.05,
        start={"rho": 1.0, "alpha": 0.9, "f0": 1.0},
        single_lobe=False,
    ),
)


def _rotate_about(v: np.ndarray, angle: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Each unit row of v tilted by ``angle`` (rad) toward a random perpendicular."""
    helper = np.where(np.abs(v[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(v, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(v, a)
    phi = rng.uniform(0.0, 2.0 * math.pi, len(v))
    perp = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    return np.cos(angle)[:, None] * v + np.sin(angle)[:, None] * perp


def _directions(case: FitCase, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if case.grazing:
        lo, hi = math.radians(70.0), math.radians(89.5)
        wi = spherical_to_cartesian(rng.uniform(lo, hi, n), rng.uniform(0, 2 * math.pi, n))
        wo = spherical_to_cartesian(rng.uniform(lo, hi, n), rng.uniform(0, 2 * math.pi, n))
    else:
        theta_i = np.arccos(rng.uniform(math.cos(math.radians(85.0)), 1.0, n))
        wi = spherical_to_cartesian(theta_i, rng.uniform(0, 2 * math.pi, n))
        theta_o = np.arccos(rng.uniform(1e-3, 1.0, n))
        wo = spherical_to_cartesian(theta_o, rng.uniform(0, 2 * math.pi, n))
    half = n // 2
    mirror = wi[:half] * np.array([-1.0, -1.0, 1.0])
    tilt = np.abs(rng.normal(0.0, 2.0 * case.width, half))
    near = _rotate_about(mirror, np.minimum(tilt, 1.2), rng)
    near[:, 2] = np.abs(near[:, 2])
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    wo[:half] = near
    return wi, wo


def make_samples(case: FitCase, n: int = 100_000, seed: int = 0) -> BRDFSamples:
    """The case's noiseless samples: values of the true model, 1 % sigma."""
    rng = np.random.default_rng(seed)
    wi, wo = _directions(case, n, rng)
    value = case.build().eval(wi, wo, case.truth)
    return BRDFSamples(wi, wo, value, sigma=SIGMA_REL * value + SIGMA_FLOOR)


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class FitRun:
    """One method on one case.

    Attributes
    ----------
    method, case:
        What ran on what.
    times:
        (K,) seconds since the start of every evaluation that improved the incumbent.
    param_error:
        (K,) the incumbent's relative parameter error at those times.
    brdf_error:
        (K,) its relative RMS BRDF error.
    wall_s:
        Seconds of the whole call.
    evaluations:
        Model evaluations (finite-difference ones included).
    """

    method: str
    case: str
    times: np.ndarray
    param_error: np.ndarray
    brdf_error: np.ndarray
    wall_s: float
    evaluations: int

    @property
    def final_param_error(self) -> float:
        return float(self.param_error[-1]) if self.param_error.size else math.inf

    @property
    def final_brdf_error(self) -> float:
        return float(self.brdf_error[-1]) if self.brdf_error.size else math.inf

    def time_to(self, threshold: float) -> float:
        """Seconds until the incumbent's parameter error first reached ``threshold`` (inf)."""
        hit = np.flatnonzero(self.param_error <= threshold)
        return float(self.times[hit[0]]) if hit.size else math.inf

    def as_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {
            "method": self.method,
            "case": self.case,
            "final_param_error": num(self.final_param_error),
            "final_brdf_error": num(self.final_brdf_error),
            "time_to_1e-3_s": num(self.time_to(1e-3)),
            "time_to_1e-6_s": num(self.time_to(1e-6)),
            "wall_s": self.wall_s,
            "evaluations": self.evaluations,
            "curve": [
                [float(t), float(e)] for t, e in zip(self.times, self.param_error, strict=True)
            ],
        }


class _Recorder:
    """Collects (t, objective, theta) and reduces them to the incumbent's errors."""

    def __init__(self, truth: np.ndarray) -> None:
        self.truth = truth
        self.rows: list[tuple[float, float, np.ndarray]] = []

    def add(self, t: float, m: float, theta: np.ndarray) -> None:
        self.rows.append((t, m, np.array(theta, dtype=np.float64)))

    def incumbents(self) -> list[tuple[float, np.ndarray]]:
        out = []
        best = math.inf
        for t, m, theta in self.rows:
            if m < best:
                best = m
                out.append((t, theta))
        return out


def _param_error(theta: np.ndarray, truth: np.ndarray) -> float:
    return float(np.max(np.abs(theta - truth) / np.abs(truth)))


def _brdf_error(problem: Problem, theta: np.ndarray, f_true: np.ndarray) -> float:
    """RMS of (f - f_true) / max(|f_true|, 1e-3 mean |f_true|) (the relative objective's floor)."""
    f = problem.values(theta)
    floor = 1e-3 * np.mean(np.abs(f_true), axis=1, keepdims=True)
    scale = np.maximum(np.abs(f_true), np.maximum(floor, 1e-300))
    return float(np.sqrt(np.mean(((f - f_true) / scale) ** 2)))


def _finish(
    method: str,
    case: FitCase,
    rec: _Recorder,
    check: Problem,
    f_true: np.ndarray,
    wall: float,
    evaluations: int,
) -> FitRun:
    inc = rec.incumbents()
    times = np.array([t for t, _ in inc])
    perr = np.array([_param_error(th, rec.truth) for _, th in inc])
    berr = np.array([_brdf_error(check, th, f_true) for _, th in inc])
    return FitRun(method, case.label, times, perr, berr, wall, evaluations)


def _run_gonio(
    case: FitCase, samples: BRDFSamples, algorithm: str, layout: Layout, check: Problem, f_true
) -> FitRun:
    model = case.build()
    rec = _Recorder(layout.vector(case.truth))
    thetas: list[np.ndarray] = []

    def monitor(t: float, theta: np.ndarray) -> None:
        thetas.append(theta.copy())

    t0 = time.perf_counter()
    result = fit(
        samples, model, objective="wls", algorithm=algorithm, start=case.start, monitor=monitor
    )
    wall = time.perf_counter() - t0
    # monitor and trace are called once per evaluation, in the same order
    for (t, m), theta in zip(result.trace, thetas, strict=True):
        rec.add(t, m, theta)
    return _finish(algorithm, case, rec, check, f_true, wall, result.evaluations)


def _run_scipy(
    case: FitCase, samples: BRDFSamples, analytic: bool, layout: Layout, check: Problem, f_true
) -> FitRun:
    from scipy.optimize import least_squares

    model = case.build()
    problem = Problem(model, samples, "wls", layout)
    truth = layout.vector(case.truth)
    rec = _Recorder(truth)
    lo = np.array([f.spec.lower for f in layout.frees])
    hi = np.array([f.spec.upper for f in layout.frees])
    x0 = np.clip(layout.theta0, lo, hi)
    t0 = time.perf_counter()

    def residuals(theta: np.ndarray) -> np.ndarray:
        theta = np.clip(theta, lo, hi)
        r = problem.residual_vector(theta)
        rec.add(time.perf_counter() - t0, float(r @ r), theta)
        return r

    def jacobian(theta: np.ndarray) -> np.ndarray:
        return problem.jacobian(np.clip(theta, lo, hi))[1]

    least_squares(
        residuals,
        x0,
        jac=jacobian if analytic else "2-point",
        bounds=(lo, hi),
        x_scale="jac",
        ftol=1e-15,
        xtol=1e-15,
        gtol=1e-15,
        max_nfev=200 * len(x0),
    )
    wall = time.perf_counter() - t0
    method = "scipy-jac" if analytic else "scipy-fd"
    return _finish(method, case, rec, check, f_true, wall, problem.evaluations)


# --------------------------------------------------------------------------- the study


@dataclass(frozen=True)
class FitBench:
    """Every run of the study, and the per-case ratios."""

    n: int
    repeat: int
    default: str
    runs: tuple[FitRun, ...]

    def run(self, method: str, case: str) -> FitRun | None:
        return next((r for r in self.runs if r.method == method and r.case == case), None)

    def ratio(self, peer: str, case: str, threshold: float = 1e-6) -> float:
        """peer's time to ``threshold`` over the default algorithm's (NaN if either missed)."""
        mine, theirs = self.run(self.default, case), self.run(peer, case)
        if mine is None or theirs is None:
            return math.nan
        a, b = mine.time_to(threshold), theirs.time_to(threshold)
        return b / a if math.isfinite(a) and math.isfinite(b) and a > 0 else math.nan

    def cases(self) -> list[str]:
        return list(dict.fromkeys(r.case for r in self.runs))

    def single_lobe(self) -> tuple[float, float] | None:
        """(max time to 1e-6, max wall time) of the default on the single-lobe cases."""
        labels = {c.label for c in CASES if c.single_lobe}
        runs = [r for r in self.runs if r.method == self.default and r.case in labels]
        if not runs:
            return None
        return max(r.time_to(1e-6) for r in runs), max(r.wall_s for r in runs)

    def as_dict(self) -> dict[str, Any]:
        ratios = []
        for case in self.cases():
            row: dict[str, Any] = {"case": case}
            for peer in PEERS:
                r = self.ratio(peer, case)
                row[f"{peer}_over_default"] = r if math.isfinite(r) else None
            ratios.append(row)
        single = self.single_lobe()
        return {
            "benchmark": "fit",
            "n_samples": self.n,
            "single_lobe_default": None
            if single is None
            else {
                "max_time_to_1e-6_s": single[0] if math.isfinite(single[0]) else None,
                "max_wall_s": single[1],
                "target_s": 0.5,
            },
            "repeat": self.repeat,
            "default_algorithm": self.default,
            "runs": [r.as_dict() for r in self.runs],
            "ratios_time_to_1e-6": ratios,
        }


def bench_fit(
    n: int = 100_000,
    repeat: int = 1,
    methods: Sequence[str] | None = None,
    cases: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> FitBench:
    """Run the study (see the module docstring).

    Parameters
    ----------
    n:
        Samples per case.
    repeat:
        Runs per method and case; the one with the least wall time is kept.
    methods:
        Algorithm names and/or peers (default: every algorithm and both peers).
    cases:
        Case labels (default: all).
    """
    methods = list(methods) if methods is not None else [*ALGORITHMS, *PEERS]
    for method in methods:
        if method not in ALGORITHMS and method not in PEERS:
            accepted = ", ".join([*ALGORITHMS, *PEERS])
            raise DataError(f"unknown method {method!r}; accepted: {accepted}")
    chosen = [c for c in CASES if cases is None or c.label in cases]
    if cases is not None and len(chosen) != len(set(cases)):
        raise DataError(
            f"unknown case in {list(cases)}; accepted: {', '.join(c.label for c in CASES)}"
        )
    runs = []
    for case in chosen:
        samples = make_samples(case, n)
        model = case.build()
        layout = Layout(model, samples.channels, case.start)
        rng = np.random.default_rng(1)
        check_idx = np.sort(rng.choice(n, min(n, 4096), replace=False))
        check = Problem(model, samples.filter(check_idx), "wls", layout)
        f_true = check.values(layout.vector(case.truth))
        for method in methods:
            if progress is not None:
                progress(f"{case.label}: {method}")
            best: FitRun | None = None
            for _ in range(max(1, repeat)):
                if method in PEERS:
                    run = _run_scipy(case, samples, method == "scipy-jac", layout, check, f_true)
                else:
                    run = _run_gonio(case, samples, method, layout, check, f_true)
                if best is None or run.wall_s < best.wall_s:
                    best = run
            assert best is not None
            runs.append(best)
    return FitBench(n, repeat, DEFAULT_ALGORITHM, tuple(runs))


# --------------------------------------------------------------------------- the plot

_COLOURS = (
    (180, 90, 20),
    (20, 120, 240),
    (40, 160, 40),
    (40, 40, 200),
    (160, 60, 160),
    (120, 120, 0),
    (0, 0, 0),
    (128, 128, 128),
)


def write_curves_png(bench: FitBench, path: str | Path, columns: int = 4) -> Path:
    """Draw relative parameter error against time, one panel per case, into a PNG."""
    import cv2  # imported here: only the plotting commands pay for it

    cases = bench.cases()
    methods = list(dict.fromkeys(r.method for r in bench.runs))
    panel_w, panel_h = 400, 300
    legend_h = 30 + 18 * len(methods)
    rows = math.ceil(len(cases) / columns)
    image = np.full((rows * panel_h + legend_h, columns * panel_w, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    runs = [r for r in bench.runs if r.times.size]
    t_min = max(
        min((float(r.times[r.times > 0].min()) for r in runs if (r.times > 0).any()), default=1e-4),
        1e-5,
    )
    t_max = max((r.wall_s for r in bench.runs), default=1.0)
    lt0, lt1 = math.log10(t_min), math.log10(max(t_max, t_min * 10))
    le0, le1 = -12.0, 1.0
    for k, case in enumerate(cases):
        x0, y0 = (k % columns) * panel_w, (k // columns) * panel_h
        left, right, top, bottom = x0 + 50, x0 + panel_w - 10, y0 + 30, y0 + panel_h - 30
        cv2.rectangle(image, (left, top), (right, bottom), (0, 0, 0), 1)
        for e in range(int(le0), int(le1) + 1, 3):
            y = int(bottom - (e - le0) / (le1 - le0) * (bottom - top))
            cv2.line(image, (left, y), (right, y), (225, 225, 225), 1)
            cv2.putText(image, f"1e{e}", (x0 + 5, y + 4), font, 0.35, (90, 90, 90), 1, cv2.LINE_AA)
        for threshold in THRESHOLDS:
            y = int(bottom - (math.log10(threshold) - le0) / (le1 - le0) * (bottom - top))
            cv2.line(image, (left, y), (right, y), (170, 170, 255), 1)
        for m_idx, method in enumerate(methods):
            run = bench.run(method, case)
            if run is None or not run.times.size:
                continue
            t = np.log10(np.maximum(run.times, t_min))
            e = np.log10(np.clip(run.param_error, 10.0**le0, 10.0**le1))
            # a step curve: the incumbent holds until the next improvement, up to the end
            tt = np.append(np.repeat(t, 2)[1:], math.log10(max(run.wall_s, t_min)))
            ee = np.repeat(e, 2)
            px = left + (tt - lt0) / (lt1 - lt0) * (right - left)
            py = bottom - (ee - le0) / (le1 - le0) * (bottom - top)
            pts = np.stack([px, py], axis=1).round().astype(np.int32)
            colour = _COLOURS[m_idx % len(_COLOURS)]
            cv2.polylines(
                image, [pts], False, colour, 2 if method == bench.default else 1, cv2.LINE_AA
            )
        cv2.putText(image, case, (left, y0 + 20), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for decade in range(math.ceil(lt0), math.floor(lt1) + 1):
            x = int(left + (decade - lt0) / (lt1 - lt0) * (right - left))
            cv2.line(image, (x, bottom), (x, bottom + 4), (0, 0, 0), 1)
            label = f"{10.0**decade:g} s"
            cv2.putText(
                image, label, (x - 12, bottom + 16), font, 0.35, (90, 90, 90), 1, cv2.LINE_AA
            )
    ly = rows * panel_h + 20
    cv2.putText(
        image,
        "relative parameter error of the incumbent against wall time; red lines: 1e-3, 1e-6",
        (10, ly),
        font,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    for m_idx, method in enumerate(methods):
        y = ly + 18 * (m_idx + 1)
        colour = _COLOURS[m_idx % len(_COLOURS)]
        cv2.line(image, (10, y - 4), (40, y - 4), colour, 2)
        name = f"{method} (default)" if method == bench.default else method
        cv2.putText(image, name, (48, y), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    if not cv2.imwrite(str(tmp), image):
        raise DataError(f"{path}: cannot write the plot (is the folder there and writable?)")
    tmp.replace(path)
    return path
