"""``fit(samples, model, ...) -> FitResult``: an analytic BRDF fitted to samples.

What one call does, in order:

1. Checks the inputs: enough samples for the model (a DataError saying how
   many are needed), a usable sigma for ``wls`` (NaN or <= 0 rejected with the
   count), a start and fixed values inside the model's bounds.
2. On a random subsample of ``subsample`` samples (when there are more than
   twice as many), runs the local method from the start and from the best
   ``starts - 1`` of a scrambled Sobol set of candidate starts (u in [-3, 3]
   per scalar, see :mod:`gonio.fit.transforms`); or, for a global algorithm,
   runs the global search there instead.
3. Polishes the best point on all samples with the local method (whitened
   afresh there, see :mod:`gonio.fit.driver`).
4. Reports the parameters, every error metric, per-parameter uncertainties,
   BIC, the evaluation count, the wall time and the trace.

Decisions
---------
* The subsample stage is where the search happens, cheaply: on noiseless
  data its optimum is already the truth, on noisy data it lands within a few
  statistical sigmas of the full optimum, so the polish needs a handful of
  full evaluations. The subsample is uniform at random (seeded), so it
  carries no selection bias into the polish's start.
* The default objective is ``"auto"``: ``wls`` when the samples carry sigma,
  the cosine-weighted ``log`` metric otherwise (unweighted least squares would
  let the few samples on a specular peak outweigh all the others).
* Uncertainties are square roots of the diagonal of a covariance of the free
  scalars at the optimum, from J = d g(f) / d theta over all samples and
  A = J^T W J. For ``wls`` with known sigma it is max(1, chi2_red) A^-1: the
  sigmas are trusted unless the model fits worse than they explain (then the
  Birge ratio inflates them). Otherwise the weights are not inverse variances
  (``log`` weights by sin theta_i, ``relative`` by 1/f^2, ``wls`` without sigma
  by 1), and the covariance is the sandwich n/(n-P) A^-1 B A^-1 with
  B = sum (w e g')^2 J_k J_k^T (Huber-White, HC1), right for independent
  residuals of any variance: with photometric noise the plain
  s^2 A^-1 understates the log metric's uncertainty about threefold. A
  direction the data do not constrain (eigenvalue below 1e-12 of the largest,
  after scaling by the diagonal) gives an infinite uncertainty to every
  parameter it involves.
* BIC = chi^2 + P ln n for ``wls`` with known sigma (the Gaussian likelihood
  with known variances), else n ln(sum w e^2 / n) + P ln n (unknown common
  variance, profiled out); n is the number of residuals with positive weight,
  P the number of free scalars. Only differences between fits to the same
  samples under the same objective mean anything.
* Candidates are ranked after two Gauss-Newton steps on their linear-scale
  scalars (reflectances and other weights), taken on a screening subsample of
  ``SCREEN_SAMPLES`` samples; a step that would leave the bounds goes 90 % of
  the way to the bound, never onto it. A candidate is so judged by the shape
  of its lobes, not by how far its albedos happen to be from the data's:
  without this, a candidate with a lobe too narrow to see ranks well (it
  looks like the diffuse part alone) and its local search switches the lobe
  off. The start itself is always searched from, after the same two steps
  (on the search stage's samples): a start far too bright or too dark is
  otherwise left fastest by driving every reflectance to 0, where the logistic
  map's slope vanishes and the search cannot come back.
* The trace holds (seconds since the call began, objective) for every
  evaluation, on the subsample before the polish and on all samples after it;
  both are means over residuals, so they are on one scale.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import qmc

from gonio.brdf.base import Model
from gonio.errors import DataError, ModelError
from gonio.fit import objectives
from gonio.fit.driver import (
    ALGORITHMS,
    DEFAULT_ALGORITHM,
    Clock,
    Search,
    global_search,
    local_search,
    resolve_algorithm,
)
from gonio.fit.problem import Problem
from gonio.fit.transforms import Layout
from gonio.samples import BRDFSamples

__all__ = ["DEFAULT_SUBSAMPLE", "FitResult", "fit", "resolve_objective"]

#: Samples in the search stage's subsample.
DEFAULT_SUBSAMPLE = 4096
#: Candidate starts are drawn with u in [-CANDIDATE_BOX, CANDIDATE_BOX] per scalar.
CANDIDATE_BOX = 3.0
#: Samples on which candidate starts are refined and ranked.
SCREEN_SAMPLES = 1024
_NULL_EIGEN = 1e-12

ParamOut = float | tuple[float, ...]


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted model.

    Attributes
    ----------
    model:
        The model's label, e.g. ``ggx(fresnel=schlick)``.
    params:
        Parameter name -> float, or a tuple with one value per channel;
        ready for ``Model.eval`` (fixed parameters included).
    uncertainty:
        One-sigma uncertainty in the parameter's unit, shaped like ``params``;
        ``math.inf`` where the samples do not constrain it, 0 for fixed ones.
    objective:
        The objective minimised (``wls``, ``log`` or ``relative``).
    errors:
        ``objective`` (its value), ``rmse`` (1/sr), ``rel_rms``, ``log_rms``
        (the square roots of the other objectives' values) and, with known
        sigma, ``chi2_red``.
    bic:
        Bayesian information criterion (see the module docstring).
    n_samples, n_channels:
        The samples fitted.
    n_residuals:
        Residuals with a positive weight.
    n_params:
        Free scalars fitted.
    labels:
        The free scalars' labels (``f0[r]``), in ``covariance`` order.
    covariance:
        (P, P) covariance of the free scalars (read-only); inf rows and columns
        where unconstrained.
    evaluations:
        Model evaluations (with or without derivatives, any sample count).
    wall_s:
        Wall-clock seconds of the whole call.
    trace:
        (seconds since the call began, objective) after every evaluation.
    algorithm:
        The algorithm named by the call.
    status:
        How the last search ended (``xtol``, ``ftol``, ``roundoff-limited``,
        ``max-evaluations``, ``time-limit``, ...).
    """

    model: str
    params: dict[str, ParamOut]
    uncertainty: dict[str, ParamOut]
    objective: str
    errors: dict[str, float]
    bic: float
    n_samples: int
    n_channels: int
    n_residuals: int
    n_params: int
    labels: tuple[str, ...]
    covariance: np.ndarray
    evaluations: int
    wall_s: float
    trace: tuple[tuple[float, float], ...]
    algorithm: str
    status: str
    channels: tuple[str, ...] = field(default=())

    @property
    def converged(self) -> bool:
        """True when the last search stopped on a tolerance, not on a budget."""
        return self.status in {"success", "ftol", "xtol", "roundoff-limited", "stopval"}

    def relative_uncertainty(self) -> dict[str, float]:
        """Largest uncertainty / |value| per parameter (inf where the value is 0)."""
        out = {}
        for name, value in self.params.items():
            v = np.atleast_1d(np.asarray(value, dtype=np.float64))
            s = np.atleast_1d(np.asarray(self.uncertainty[name], dtype=np.float64))
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.where(s == 0.0, 0.0, s / np.abs(v))
            out[name] = float(np.max(np.nan_to_num(r, nan=math.inf)))
        return out

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (lists for per-channel values, None for an infinite uncertainty)."""

        def clean(x: Any) -> Any:
            if isinstance(x, tuple):
                return [clean(v) for v in x]
            return float(x) if math.isfinite(x) else None

        return {
            "model": self.model,
            "params": {k: clean(v) for k, v in self.params.items()},
            "uncertainty": {k: clean(v) for k, v in self.uncertainty.items()},
            "objective": self.objective,
            "errors": {k: clean(v) for k, v in self.errors.items()},
            "bic": clean(self.bic),
            "n_samples": self.n_samples,
            "n_channels": self.n_channels,
            "channels": list(self.channels),
            "n_residuals": self.n_residuals,
            "n_params": self.n_params,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "algorithm": self.algorithm,
            "status": self.status,
            "converged": self.converged,
            "trace": [[t, clean(m)] for t, m in self.trace],
        }


def resolve_objective(objective: str, samples: BRDFSamples) -> str:
    """The objective ``objective`` means for these samples (``auto`` -> wls or log)."""
    if objective == "auto":
        return "wls" if samples.has_sigma else "log"
    objectives.describe(objective)  # DataError listing the names if unknown
    return objective


def _check_count(model: Model, layout: Layout, problem: Problem, objective: str) -> None:
    weight = np.broadcast_to(problem.residuals.weight, (problem.n_channels, len(problem)))
    usable = int(np.count_nonzero((weight > 0.0).any(axis=0)))
    needed = layout.n_per_channel + 1
    if usable < needed:
        names = ", ".join(layout.names)
        where = " with sin(theta_i) > 0 (the log objective's weight)" if objective == "log" else ""
        raise DataError(
            f"{model.label} needs at least {needed} samples to fit {layout.n_per_channel} "
            f"parameters per channel ({names}) and estimate the residual scatter; "
            f"got {usable}{where}"
        )


def _candidates(layout: Layout, count: int, seed: int) -> np.ndarray:
    size = len(layout)
    m = max(1, math.ceil(math.log2(max(count, 2))))
    points = qmc.Sobol(d=size, scramble=True, seed=seed).random_base2(m)
    return CANDIDATE_BOX * (2.0 * points - 1.0)


def _refine_linear(problem: Problem, theta: np.ndarray, steps: int = 2) -> tuple[np.ndarray, float]:
    """theta after ``steps`` Gauss-Newton steps on its linear-scale scalars, and its objective."""
    layout = problem.layout
    lin = np.array([f.spec.scale == "linear" for f in layout.frees])
    lo = np.array([f.spec.lower for f in layout.frees])
    hi = np.array([f.spec.upper for f in layout.frees])
    theta = theta.copy()
    if lin.any():
        for _ in range(steps):
            _, g, h, _ = problem.gauss_newton(theta)
            h_ll = h[np.ix_(lin, lin)]
            reg = 1e-9 * np.diag(h_ll).max() + 1e-300
            try:
                step = np.linalg.solve(h_ll + reg * np.eye(len(h_ll)), -0.5 * g[lin])
            except np.linalg.LinAlgError:
                break
            old, new = theta[lin], theta[lin] + step
            # fraction to the boundary: a step that would leave the bounds goes 90 % of the way
            new = np.where(new < lo[lin], lo[lin] + 0.1 * (old - lo[lin]), new)
            new = np.where(new > hi[lin], hi[lin] - 0.1 * (hi[lin] - old), new)
            theta[lin] = new
    return theta, problem.value(theta)


def _inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pseudo-inverse of a symmetric A, mask of scalars it does not constrain)."""
    size = a.shape[0]
    diag = np.diag(a).copy()
    inv = np.zeros((size, size))
    loose = ~(diag > 0.0)
    seen = ~loose
    if not seen.any():
        return inv, loose
    d = 1.0 / np.sqrt(diag[seen])
    scaled = a[np.ix_(seen, seen)] * d[:, None] * d[None, :]
    lam, vec = np.linalg.eigh(0.5 * (scaled + scaled.T))
    keep = lam > _NULL_EIGEN * max(float(lam.max()), 0.0)
    inv[np.ix_(seen, seen)] = ((vec[:, keep] / lam[keep]) @ vec[:, keep].T) * d[:, None] * d
    if (~keep).any():
        loose[np.flatnonzero(seen)[(np.abs(vec[:, ~keep]) > 1e-6).any(axis=1)]] = True
    return inv, loose


def _pick(n: int, k: int, seed: int) -> np.ndarray:
    """k of n indices, uniformly at random without replacement, sorted."""
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


def _screen(problem: Problem, clock: Clock, keep: int, count: int, seed: int) -> list[np.ndarray]:
    """The ``keep`` best of ``count`` Sobol candidates (u), refined and ranked on ``problem``."""
    layout = problem.layout
    pool, values = [], []
    for u in _candidates(layout, count, seed):
        theta, m = _refine_linear(problem, layout.to_theta(u))
        clock.record(m, theta)
        pool.append(layout.to_u(theta))
        values.append(m if math.isfinite(m) else math.inf)
    return [pool[k] for k in np.argsort(values, kind="stable")[:keep]]


def _covariance(a: np.ndarray, b: np.ndarray | None, scale: float) -> np.ndarray:
    """scale A^-1 (b None) or scale A^-1 B A^-1, with inf for unconstrained scalars."""
    inv, loose = _inverse(a)
    cov = scale * (inv if b is None else inv @ b @ inv)
    cov[loose, :] = math.inf
    cov[:, loose] = math.inf
    return cov


def _errors(
    samples: BRDFSamples, f: np.ndarray, objective_value: float, n_params: int
) -> dict[str, float]:
    out = {"objective": objective_value}
    y = samples.value.T
    out["rmse"] = math.sqrt(float(np.mean((f - y) ** 2)))
    out["rel_rms"] = math.sqrt(objectives.prepare("relative", samples).value(f))
    with contextlib.suppress(DataError):  # values below -1/cos(theta_i): log is undefined
        out["log_rms"] = math.sqrt(objectives.prepare("log", samples).value(f))
    if samples.sigma is not None and bool(np.all(samples.sigma > 0.0)):
        chi2 = objectives.prepare("wls", samples).sum_squares(f)
        out["chi2_red"] = chi2 / max(f.size - n_params, 1)
    return out


def fit(
    samples: BRDFSamples,
    model: Model,
    *,
    objective: str = "auto",
    algorithm: str = DEFAULT_ALGORITHM,
    starts: int = 3,
    start: Mapping[str, Any] | None = None,
    fixed: Mapping[str, Any] | None = None,
    subsample: int | None = DEFAULT_SUBSAMPLE,
    maxeval: int | None = None,
    maxtime: float | None = None,
    xtol: float = 1e-10,
    seed: int = 0,
    monitor: Callable[[float, np.ndarray], None] | None = None,
) -> FitResult:
    """Fit ``model`` to ``samples``.

    Parameters
    ----------
    samples:
        The measured BRDF samples (values in 1/sr).
    model:
        A model from :func:`gonio.brdf.get`; its options (Fresnel form, ...)
        are the model's own.
    objective:
        ``"auto"`` (``wls`` with sigma, else ``log``), ``"wls"``, ``"log"`` or
        ``"relative"``; see :mod:`gonio.fit.objectives`.
    algorithm:
        An nlopt method (see :mod:`gonio.fit.driver`): local ``LD_LBFGS``
        (default), ``LD_SLSQP``, ``LN_BOBYQA``; global ``GN_DIRECT_L``,
        ``GN_CRS2_LM``, ``G_MLSL_LDS``.
    starts:
        Local searches from the best of the candidate starts; 1 searches from
        ``start`` alone (a warm start).
    start:
        Starting values by name (float or per channel); the model's defaults
        for the rest.
    fixed:
        Parameters held at these values.
    subsample:
        Samples in the search stage (None or 0: search on all samples).
    maxeval:
        Evaluations allowed per search (default 200 + 100 P for a local one,
        300 P for a global one).
    maxtime:
        Wall-clock budget in seconds for the whole call (the best point so far
        is returned when it runs out).
    xtol:
        Stop a local search when its steps change u by less than this.
    seed:
        Seeds the subsample and the candidate starts.
    monitor:
        Called with (seconds since the call began, free scalars) after every
        evaluation; the benchmark records error against time with it.

    Raises
    ------
    DataError
        Too few samples, a bad sigma for ``wls``, an unusable value for ``log``.
    ModelError
        An unknown algorithm; a start or fixed value outside the bounds.
    """
    clock = Clock(monitor=monitor)
    if maxtime is not None:
        clock.deadline = clock.t0 + float(maxtime)
    if not isinstance(samples, BRDFSamples):
        raise TypeError(f"fit: samples must be BRDFSamples, not {type(samples).__name__}")
    if not isinstance(model, Model):
        raise TypeError(f"fit: model must be a gonio.brdf Model, not {type(model).__name__}")
    if int(starts) < 1:
        raise ModelError(f"fit: starts must be at least 1, got {starts}")
    name = resolve_algorithm(algorithm)
    kind = ALGORITHMS[name][1]
    local = name if kind != "global" else DEFAULT_ALGORITHM
    objective = resolve_objective(objective, samples)
    layout = Layout(model, samples.channels, start, fixed)
    full = Problem(model, samples, objective, layout)
    _check_count(model, layout, full, objective)
    size = len(layout)
    local_budget = maxeval or 200 + 100 * size

    n = len(samples)
    problems = [full]
    stage = full
    if subsample and n > 2 * int(subsample):
        stage = full.subset(_pick(n, int(subsample), seed))
        problems.append(stage)

    searches: list[Search] = []
    if kind == "global":
        found = global_search(stage, name, clock, maxeval=maxeval or 300 * size, seed=seed)
        searches.append(local_search(stage, found.u, local, clock, maxeval=local_budget, xtol=xtol))
    else:
        first, _ = _refine_linear(stage, layout.theta0)
        chosen = [layout.to_u(first)]
        if starts > 1:
            screen = stage
            if len(stage) > 2 * SCREEN_SAMPLES:
                screen = stage.subset(_pick(len(stage), SCREEN_SAMPLES, seed + 1))
                problems.append(screen)
            chosen += _screen(screen, clock, int(starts) - 1, max(4 * size, 2 * starts), seed)
        for u in chosen:
            if searches and clock.expired():  # the first search always runs, within the budget
                break
            searches.append(local_search(stage, u, local, clock, maxeval=local_budget, xtol=xtol))
    best = min(searches, key=lambda s: s.value)
    if stage is not full and not clock.expired():
        best = local_search(full, best.u, local, clock, maxeval=local_budget, xtol=xtol)

    theta = layout.to_theta(best.u)
    a, b, f = full.covariance_parts(theta)
    res = full.residuals
    m = res.value(f)
    n_res = res.n_used
    dof = max(n_res - size, 1)
    ss = res.sum_squares(f)
    if res.known_sigma:
        cov = _covariance(a, None, max(1.0, ss / dof))
        bic = ss + size * math.log(n_res)
    else:
        cov = _covariance(a, b, n_res / dof)
        bic = n_res * math.log(max(ss / n_res, 1e-300)) + size * math.log(n_res)
    cov.setflags(write=False)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))  # rounding may leave -0 or -1e-30
    params = layout.params(theta)
    spread = layout.params(sd)
    uncertainty: dict[str, ParamOut] = {}
    out_params: dict[str, ParamOut] = {}
    for spec in model.param_spec:
        if spec.name not in params:
            continue
        value = params[spec.name]
        if isinstance(value, list | tuple | np.ndarray):
            out_params[spec.name] = tuple(float(v) for v in value)
        else:
            out_params[spec.name] = float(value)
        if spec.name in spread and spec.name not in layout.fixed:
            u = spread[spec.name]
            uncertainty[spec.name] = tuple(float(v) for v in u) if isinstance(u, list) else float(u)
        else:
            fixed_value = out_params[spec.name]
            uncertainty[spec.name] = (
                tuple(0.0 for _ in fixed_value) if isinstance(fixed_value, tuple) else 0.0
            )
    evaluations = sum(p.evaluations for p in problems)
    wall = time.perf_counter() - clock.t0
    return FitResult(
        model=model.label,
        params=out_params,
        uncertainty=uncertainty,
        objective=objective,
        errors=_errors(samples, f, m, size),
        bic=bic,
        n_samples=n,
        n_channels=samples.n_channels,
        n_residuals=n_res,
        n_params=size,
        labels=layout.labels,
        covariance=cov,
        evaluations=evaluations,
        wall_s=wall,
        trace=tuple(clock.trace),
        algorithm=name,
        status=best.status,
        channels=samples.channels,
    )
