"""The nlopt driver: local searches in whitened coordinates, and global stages.

Algorithms (names as nlopt spells them, case-insensitive; short aliases in
parentheses):

================ =========== ===================================================
name             kind        what runs
================ =========== ===================================================
``LD_LBFGS``     local       limited-memory BFGS on the analytic gradient
``LD_SLSQP``     local       sequential quadratic programming, analytic gradient
``LN_BOBYQA``    local       Powell's derivative-free quadratic models
``GN_DIRECT_L``  global      DIRECT-L over the parameter box, then a local polish
``GN_CRS2_LM``   global      controlled random search, then a local polish
``G_MLSL_LDS``   global      multi-level single linkage with LD_LBFGS inside
================ =========== ===================================================

Decisions
---------
* Local searches run in *whitened* coordinates x, with u = u0 + M x, where
  M = V diag(lambda)^-1/2 comes from the eigendecomposition V diag(lambda) V^T
  of the Gauss-Newton matrix in u (:meth:`Problem.gauss_newton`, chained
  through the transform's slope) at the search's start. In x the objective is
  close to |x - x*|^2 + const near the start: correlated parameters (a diffuse
  and a specular albedo, a roughness and its Fresnel weight) are decorrelated
  and every direction has unit curvature, so a quasi-Newton method starts with
  an almost exact Hessian and a derivative-free one with well-shaped steps.
  Eigenvalues are floored at 1e-10 of the largest, so an unidentifiable
  direction (a lobe no sample sees) cannot make steps explode.
* Stopping: x-tolerance per eigen-direction equivalent to a change of
  ``xtol`` (default 1e-10) in u, i.e. a relative change of about 1e-10 in a
  log-scaled parameter; a relative objective tolerance of 1e-13, at which the
  parameters' remaining error is below 1e-4 of their statistical uncertainty
  for 1e5 residuals; an absolute one 28 orders below the starting objective
  (noiseless data, whose optimum is 0); and an evaluation budget.
* nlopt swallows a Python exception raised in the objective and reports a
  bare ``runtime_error``; the driver catches it, stops the search with
  ``force_stop`` and re-raises the original. The best point seen is kept by the
  driver, not taken from nlopt, so a ``RoundoffLimited`` ending (common on
  noiseless data, where the optimum is reached to rounding) loses nothing.
* Global stages search u in [-6, 6] per scalar (the logistic map's 0.25 % to
  99.75 % of each parameter's (log) range), on the subsample, unwhitened
  (DIRECT and CRS need a box); the best point found is then polished by the
  default local method.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import nlopt
import numpy as np

from gonio.errors import ModelError
from gonio.fit.problem import Problem

__all__ = [
    "ALGORITHMS",
    "DEFAULT_ALGORITHM",
    "GLOBAL_BOX",
    "Clock",
    "Search",
    "global_search",
    "local_search",
    "resolve_algorithm",
]

#: name -> (nlopt constant, kind) where kind is "local-gradient", "local-free" or "global".
ALGORITHMS: dict[str, tuple[int, str]] = {
    "LD_LBFGS": (nlopt.LD_LBFGS, "local-gradient"),
    "LD_SLSQP": (nlopt.LD_SLSQP, "local-gradient"),
    "LN_BOBYQA": (nlopt.LN_BOBYQA, "local-free"),
    "GN_DIRECT_L": (nlopt.GN_DIRECT_L, "global"),
    "GN_CRS2_LM": (nlopt.GN_CRS2_LM, "global"),
    "G_MLSL_LDS": (nlopt.G_MLSL_LDS, "global"),
}
_ALIASES = {
    "lbfgs": "LD_LBFGS",
    "slsqp": "LD_SLSQP",
    "bobyqa": "LN_BOBYQA",
    "direct-l": "GN_DIRECT_L",
    "crs2": "GN_CRS2_LM",
    "mlsl": "G_MLSL_LDS",
}
#: The default, chosen by ``gonio bench fit`` (see the README).
DEFAULT_ALGORITHM = "LD_LBFGS"
#: Global stages search u in [-GLOBAL_BOX, GLOBAL_BOX] per free scalar.
GLOBAL_BOX = 6.0

_FTOL_REL = 1e-13
_FTOL_ABS_DROP = 1e-28
_EIG_FLOOR = 1e-10


def resolve_algorithm(name: str) -> str:
    """The canonical algorithm name for ``name`` or an alias (ModelError if unknown)."""
    key = name.strip()
    canonical = _ALIASES.get(key.lower(), key.upper())
    if canonical not in ALGORITHMS:
        accepted = ", ".join(f"{k} ({a})" for a, k in _ALIASES.items())
        raise ModelError(f"unknown algorithm {name!r}; accepted: {accepted}")
    return canonical


@dataclass
class Clock:
    """The wall clock, trace and budget shared by every stage of one fit.

    ``monitor(t, theta)`` (optional) is called after every evaluation with the
    seconds since the fit began and the free scalars evaluated.
    """

    t0: float = field(default_factory=time.perf_counter)
    deadline: float | None = None
    monitor: Callable[[float, np.ndarray], None] | None = None
    trace: list[tuple[float, float]] = field(default_factory=list)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def record(self, m: float, theta: np.ndarray) -> None:
        t = self.elapsed()
        self.trace.append((t, m))
        if self.monitor is not None:
            self.monitor(t, theta)

    def expired(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline


@dataclass(frozen=True)
class Search:
    """The outcome of one search: best u and objective, and how it ended."""

    u: np.ndarray
    value: float
    status: str
    evaluations: int


class _Objective:
    """The nlopt callback: x -> u -> theta -> objective (and gradient), recording the best."""

    def __init__(
        self, problem: Problem, clock: Clock, u0: np.ndarray, basis: np.ndarray | None
    ) -> None:
        self.problem = problem
        self.layout = problem.layout
        self.clock = clock
        self.u0 = u0
        self.basis = basis
        self.best_u = u0.copy()
        self.best = math.inf
        self.calls = 0
        self.error: BaseException | None = None
        self.opt: nlopt.opt | None = None

    def u_of(self, x: np.ndarray) -> np.ndarray:
        return self.u0 + (self.basis @ x if self.basis is not None else x)

    def __call__(self, x: np.ndarray, grad: np.ndarray) -> float:
        try:
            u = self.u_of(x)
            theta = self.layout.to_theta(u)
            if grad.size:
                m, g_theta = self.problem.value_grad(theta)
                g_u = g_theta * self.layout.dtheta_du(u, theta)
                grad[:] = self.basis.T @ g_u if self.basis is not None else g_u
            else:
                m = self.problem.value(theta)
            if not math.isfinite(m):
                raise FloatingPointError(
                    f"{self.problem.model.label}: the objective is not finite at "
                    f"{dict(zip(self.layout.labels, theta.tolist(), strict=True))}"
                )
            self.calls += 1
            self.clock.record(m, theta)
            if m < self.best:
                self.best = m
                self.best_u = u
            if self.clock.expired() and self.opt is not None:
                self.opt.force_stop()
            return m
        except BaseException as exc:  # nlopt would hide it; re-raised after optimize()
            self.error = exc
            if self.opt is not None:
                self.opt.force_stop()
            return math.inf

    def run(self, opt: nlopt.opt, x0: np.ndarray) -> str:
        self.opt = opt
        opt.set_min_objective(self)
        try:
            opt.optimize(x0)
            status = _RESULTS.get(opt.last_optimize_result(), "stopped")
        except nlopt.RoundoffLimited:
            status = "roundoff-limited"
        except nlopt.ForcedStop:
            status = "time-limit"
        except nlopt.runtime_error:  # NLOPT_FAILURE: e.g. a line search that found no descent
            status = "failure"
        if self.error is not None:
            raise self.error
        if self.calls == 0:
            raise RuntimeError("nlopt returned without evaluating the objective")
        return status


_RESULTS = {
    nlopt.SUCCESS: "success",
    nlopt.STOPVAL_REACHED: "stopval",
    nlopt.FTOL_REACHED: "ftol",
    nlopt.XTOL_REACHED: "xtol",
    nlopt.MAXEVAL_REACHED: "max-evaluations",
    nlopt.MAXTIME_REACHED: "time-limit",
}


def _whitening(h_u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, sqrt(lambda)) with u = u0 + M x making h_u the identity in x."""
    h_u = 0.5 * (h_u + h_u.T)
    lam, vec = np.linalg.eigh(h_u)
    top = float(lam.max()) if lam.size else 0.0
    if not math.isfinite(top) or top <= 0.0:
        n = h_u.shape[0]
        return np.eye(n), np.ones(n)
    lam = np.maximum(lam, _EIG_FLOOR * top)
    root = np.sqrt(lam)
    return vec / root, root


def local_search(
    problem: Problem,
    u0: np.ndarray,
    algorithm: str,
    clock: Clock,
    *,
    maxeval: int,
    xtol: float = 1e-10,
    whiten: bool = True,
) -> Search:
    """Minimise the objective of ``problem`` from u0 with a local nlopt method.

    Parameters
    ----------
    problem:
        What to minimise.
    u0:
        Start, in the unbounded coordinates of :class:`~gonio.fit.transforms.Layout`.
    algorithm:
        A canonical name whose kind is local.
    clock:
        Shared clock, trace and deadline.
    maxeval:
        Objective evaluations allowed.
    xtol:
        Stop when a step changes u by less than this (per eigen-direction).
    whiten:
        Search in whitened coordinates (see the module docstring).
    """
    code, kind = ALGORITHMS[algorithm]
    if kind == "global":
        raise ValueError(f"{algorithm} is not a local method")
    layout = problem.layout
    size = len(layout)
    theta0 = layout.to_theta(u0)
    if whiten:
        m0, _, h, _ = problem.gauss_newton(theta0)
        d = layout.dtheta_du(u0, theta0)
        basis, scale = _whitening(h * d[:, None] * d[None, :])
    else:
        m0 = problem.value(theta0)
        basis, scale = None, np.ones(size)
    f = _Objective(problem, clock, u0, basis)
    f.best = m0 if math.isfinite(m0) else math.inf
    opt = nlopt.opt(code, size)
    opt.set_xtol_abs((xtol * scale).tolist())
    opt.set_ftol_rel(_FTOL_REL)
    opt.set_ftol_abs(max(m0, 1e-300) * _FTOL_ABS_DROP)
    opt.set_maxeval(max(1, int(maxeval)))
    if kind == "local-free":
        step = np.minimum(0.3 * scale, max(math.sqrt(max(m0, 0.0)), 1e-9))
        opt.set_initial_step(np.maximum(step, 1e-9 * scale).tolist())
    if clock.deadline is not None:
        opt.set_maxtime(max(clock.deadline - time.perf_counter(), 1e-3))
    status = f.run(opt, np.zeros(size))
    return Search(f.best_u, f.best, status, f.calls + 1)


def global_search(
    problem: Problem, algorithm: str, clock: Clock, *, maxeval: int, seed: int = 0
) -> Search:
    """Search u in [-GLOBAL_BOX, GLOBAL_BOX]^P with a global nlopt method."""
    code, kind = ALGORITHMS[algorithm]
    if kind != "global":
        raise ValueError(f"{algorithm} is not a global method")
    size = len(problem.layout)
    nlopt.srand(seed)
    f = _Objective(problem, clock, np.zeros(size), None)
    opt = nlopt.opt(code, size)
    opt.set_lower_bounds([-GLOBAL_BOX] * size)
    opt.set_upper_bounds([GLOBAL_BOX] * size)
    opt.set_maxeval(max(1, int(maxeval)))
    if algorithm == "G_MLSL_LDS":
        inner = nlopt.opt(nlopt.LD_LBFGS, size)
        inner.set_xtol_rel(1e-4)
        inner.set_ftol_rel(1e-8)
        opt.set_local_optimizer(inner)
    if clock.deadline is not None:
        opt.set_maxtime(max(clock.deadline - time.perf_counter(), 1e-3))
    status = f.run(opt, np.zeros(size))
    return Search(f.best_u, f.best, status, f.calls)
