"""Ordering poses for the least total move time, and a lower bound to judge the order by.

The planner's travelling-salesman problem: visit every pose once, on an open
path (the run starts wherever the rig is and ends at the last pose), where the
cost of a move is the slowest joint's rest-to-rest time plus a settle time.
This module knows nothing of rigs: poses are points ``x (n, J)`` in *scaled
coordinates* (seconds at cruise speed per joint, ``x = q * pulses_per_rad / v``)
with a per-joint ramp ``c = v / a`` (seconds to reach cruise), and a move of
``d = |dx|`` takes ``d + c`` (trapezoid) when ``d >= c`` and ``2 sqrt(c d)``
(triangle) otherwise.  This is exactly the servo profile arithmetic of
:func:`gonio.servo_table.move_time`, rewritten so that scalar code is cheap.

Decisions
---------
* The open path is a cycle through a dummy node at zero cost from every pose;
  the heuristics and the bound both work on that cycle.
* Heuristic: nearest neighbour over candidate lists (the k nearest poses by
  move time, found with a k-d tree in the Chebyshev metric on scaled
  coordinates, a lower bound of the move time, and refined exactly), then
  2-opt and Or-opt (segments of 1 to 3 poses, either orientation) over the same
  candidate lists with a queue of "don't look" bits, first improvement.
  Deterministic: no randomness, no time limits, so a plan is reproducible.
* Branches: each pose may have several joint solutions.  The tour is built on
  one per pose, then :func:`choose_configurations` picks, by dynamic
  programming along the order, the solution of every pose that minimises the
  path's total time (never worse than before).
* Lower bound: the Held-Karp 1-tree bound (the dummy is the 1-tree's special
  node), tightened by subgradient optimisation of node penalties with
  Polyak steps toward the heuristic's cost.  Each 1-tree is a Prim minimum
  spanning tree over the complete graph with move times computed on the fly,
  O(n) memory and O(n^2) time.  It is a valid bound at *every* iteration, and
  the best one seen is returned.  Above :data:`HELD_KARP_MAX` poses it is
  replaced by the cheaper degree bound (every pose but the two ends of the
  path has two path edges, each at least as long as its nearest and second
  nearest neighbour move), labelled ``"nearest-neighbour"``.
* Both bounds are over all orders of the poses at the configurations given,
  not over the choice of configuration.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

__all__ = [
    "HELD_KARP_MAX",
    "Bound",
    "Metric",
    "choose_configurations",
    "improve",
    "lower_bound",
    "order",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Largest number of poses the Held-Karp bound is computed for.
HELD_KARP_MAX = 10_000
_EPS = 1e-9


@dataclass(frozen=True)
class Metric:
    """Move time between points in scaled coordinates.

    Attributes
    ----------
    ramp : ndarray, shape (J,)
        Seconds each joint takes to reach cruise speed (> 0).
    settle:
        Seconds added to every move (>= 0).
    """

    ramp: FloatArray
    settle: float

    def times(self, a: ArrayLike, b: ArrayLike) -> FloatArray:
        """Move times (s) between points ``a`` and ``b`` (..., J), broadcast, settle included."""
        d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
        c = self.ramp
        g = np.where(d >= c, d + c, 2.0 * np.sqrt(c * d))
        return np.max(g, axis=-1) + self.settle

    def path(self, x: ArrayLike) -> float:
        """Total time (s) of visiting the points ``x (n, J)`` in the given order."""
        x = np.asarray(x, dtype=np.float64)
        if len(x) < 2:
            return 0.0
        return float(np.sum(self.times(x[:-1], x[1:])))

    def scalar(self, points: FloatArray) -> Callable[[int, int], float]:
        """A fast Python function ``(i, j) -> time`` over the rows of ``points``.

        Index ``len(points)`` is the dummy node: zero time to and from anything.
        """
        pts = [tuple(row) for row in np.asarray(points, dtype=np.float64).tolist()]
        dummy = len(pts)
        settle = float(self.settle)
        ramp = [float(c) for c in self.ramp]
        k = [2.0 * math.sqrt(c) for c in ramp]
        sqrt = math.sqrt
        if len(ramp) == 4:
            c0, c1, c2, c3 = ramp
            k0, k1, k2, k3 = k

            def dist4(i: int, j: int) -> float:
                if i == dummy or j == dummy:
                    return 0.0
                p = pts[i]
                q = pts[j]
                d = abs(p[0] - q[0])
                t = d + c0 if d >= c0 else k0 * sqrt(d)
                d = abs(p[1] - q[1])
                u = d + c1 if d >= c1 else k1 * sqrt(d)
                if u > t:
                    t = u
                d = abs(p[2] - q[2])
                u = d + c2 if d >= c2 else k2 * sqrt(d)
                if u > t:
                    t = u
                d = abs(p[3] - q[3])
                u = d + c3 if d >= c3 else k3 * sqrt(d)
                if u > t:
                    t = u
                return t + settle

            return dist4
        pairs = list(zip(ramp, k, strict=True))

        def dist(i: int, j: int) -> float:
            if i == dummy or j == dummy:
                return 0.0
            t = 0.0
            for a, b, (c, kc) in zip(pts[i], pts[j], pairs, strict=True):
                d = abs(a - b)
                u = d + c if d >= c else kc * sqrt(d)
                if u > t:
                    t = u
            return t + settle

        return dist


# --------------------------------------------------------------------------- candidates


def _candidates(x: FloatArray, metric: Metric, k: int) -> tuple[IntArray, FloatArray]:
    """The k nearest other points of each point by move time, nearest first."""
    n = len(x)
    k = min(k, n - 1)
    if k <= 0:
        return np.zeros((n, 0), dtype=np.intp), np.zeros((n, 0))
    tree = cKDTree(x)
    query = min(n, 3 * k + 1)
    _, idx = tree.query(x, k=query, p=np.inf)
    idx = np.asarray(idx, dtype=np.intp).reshape(n, query)
    times = metric.times(x[:, None, :], x[idx])
    times[idx == np.arange(n)[:, None]] = np.inf
    best = np.argsort(times, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(idx, best, axis=1), np.take_along_axis(times, best, axis=1)


def _nearest_neighbour(x: FloatArray, metric: Metric, cand: IntArray, start: int) -> list[int]:
    """A nearest-neighbour path from ``start``: candidate lists first, a k-d tree otherwise."""
    n = len(x)
    visited = np.zeros(n, dtype=bool)
    path = [start]
    visited[start] = True
    cand_list = cand.tolist()
    remaining = np.flatnonzero(~visited)
    tree = cKDTree(x[remaining]) if len(remaining) else None
    stale = 0
    cur = start
    for _ in range(n - 1):
        nxt = -1
        for c in cand_list[cur]:
            if not visited[c]:
                nxt = c
                break
        if nxt < 0:
            # Nearest unvisited by the Chebyshev lower bound, refined exactly.
            while True:
                assert tree is not None
                kq = min(len(remaining), 16 + stale)
                _, pos = tree.query(x[cur], k=kq, p=np.inf)
                pos = np.atleast_1d(pos)
                pos = pos[pos < len(remaining)]
                found = remaining[pos]
                fresh = found[~visited[found]]
                if len(fresh):
                    t = metric.times(x[cur], x[fresh])
                    nxt = int(fresh[int(np.argmin(t))])
                    break
                remaining = np.flatnonzero(~visited)
                tree = cKDTree(x[remaining])
                stale = 0
            stale += 1
            if stale > 64:
                remaining = np.flatnonzero(~visited)
                tree = cKDTree(x[remaining])
                stale = 0
        visited[nxt] = True
        path.append(nxt)
        cur = nxt
    return path


# --------------------------------------------------------------------------- local search


def _improve(
    x: FloatArray, metric: Metric, path: list[int], cand: IntArray, cand_t: FloatArray
) -> list[int]:
    """2-opt and Or-opt over candidate lists on the cycle path + dummy."""
    n = len(path)
    if n < 3:
        return path
    dummy = n
    m = n + 1
    dist = metric.scalar(x)
    tour = [*path, dummy]
    pos = [0] * m
    for i, v in enumerate(tour):
        pos[v] = i
    # Every pose also has the dummy as its nearest candidate (making it an end).
    neigh = [
        [(dummy, 0.0), *zip(c, t, strict=True)]
        for c, t in zip(cand.tolist(), cand_t.tolist(), strict=True)
    ]
    queue = deque(range(n))
    queued = bytearray([1] * n + [0])
    budget = 200 * n  # improving moves; never reached in practice, bounds the worst case

    def push(*nodes: int) -> None:
        for v in nodes:
            if v != dummy and not queued[v]:
                queued[v] = 1
                queue.append(v)

    def reverse(p: int, q: int) -> None:
        """Reverse the cyclic segment of positions p..q (inclusive), the shorter way."""
        length = (q - p) % m + 1
        if 2 * length > m:  # reversing the complement gives the same cycle
            p, q = (q + 1) % m, (p - 1) % m
            length = m - length
        if p <= q:
            seg = tour[p : q + 1]
            seg.reverse()
            tour[p : q + 1] = seg
            for k, v in enumerate(seg, p):
                pos[v] = k
        else:
            i, j = p, q
            for _ in range(length // 2):
                a, b = tour[i], tour[j]
                tour[i], tour[j] = b, a
                pos[b], pos[a] = i, j
                i = (i + 1) % m
                j = (j - 1) % m

    def two_opt(a: int) -> bool:
        i = pos[a]
        for forward in (True, False):
            b = tour[(i + 1) % m] if forward else tour[i - 1]
            d_ab = dist(a, b)
            for c, d_ac in neigh[a]:
                if d_ac >= d_ab - _EPS:
                    break
                j = pos[c]
                e = tour[(j + 1) % m] if forward else tour[j - 1]
                if c == b or e == a:
                    continue
                delta = d_ac + dist(b, e) - d_ab - dist(c, e)
                if delta < -_EPS:
                    if forward:
                        reverse((i + 1) % m, j)
                    else:
                        reverse(j, (i - 1) % m)
                    push(a, b, c, e)
                    return True
        return False

    def or_opt(a: int) -> bool:
        i = pos[a]
        for length in (1, 2, 3):
            if i + length > m - 1 or length >= m - 2:
                break
            seg = tour[i : i + length]
            if dummy in seg:  # the dummy only marks the path's ends; it has no candidates
                continue
            first, last = seg[0], seg[-1]
            prev = tour[i - 1]
            nxt = tour[(i + length) % m]
            gain = dist(prev, first) + dist(last, nxt) - dist(prev, nxt)
            if gain <= _EPS:
                continue
            inside = set(seg)
            for end, other in ((first, last), (last, first)):
                for c, d_ec in neigh[end]:
                    if d_ec >= gain - _EPS:
                        break
                    if c in inside:
                        continue
                    j = pos[c]
                    for after in (True, False):
                        e = tour[(j + 1) % m] if after else tour[j - 1]
                        if e in inside:
                            continue
                        # c - end ... other - e, with the segment oriented to fit.
                        add = d_ec + dist(other, e) - dist(c, e)
                        if add - gain < -_EPS:
                            _move_segment(i, length, c, after, end == first)
                            push(prev, nxt, first, last, c, e)
                            return True
        return False

    def _move_segment(i: int, length: int, c: int, after: bool, end_is_first: bool) -> None:
        seg = tour[i : i + length]
        del tour[i : i + length]
        j = pos[c] - length if pos[c] > i else pos[c]
        # after: c, seg..., e with c next to `end`; before: e, seg..., c.
        if after:
            ins = seg if end_is_first else seg[::-1]
            at = j + 1
        else:
            ins = seg[::-1] if end_is_first else seg
            at = j
        tour[at:at] = ins
        lo = min(i, at)
        hi = max(i + length, at + length)
        for k in range(lo, min(hi, m)):
            pos[tour[k]] = k

    moves = 0
    while queue and moves < budget:
        a = queue.popleft()
        queued[a] = 0
        if two_opt(a) or or_opt(a):
            moves += 1
            push(a)
    k = pos[dummy]
    return tour[k + 1 :] + tour[:k]


def improve(x: ArrayLike, metric: Metric, path: Sequence[int], *, neighbours: int = 8) -> list[int]:
    """2-opt and Or-opt from a given open path (see :func:`order`); never longer."""
    x = np.asarray(x, dtype=np.float64)
    path = [int(v) for v in path]
    if len(x) <= 2:
        return path
    cand, cand_t = _candidates(x, metric, neighbours)
    better = _improve(x, metric, path, cand, cand_t)
    return better if metric.path(x[better]) <= metric.path(x[path]) else path


def order(x: ArrayLike, metric: Metric, *, neighbours: int = 8, start: int = 0) -> list[int]:
    """A short open path through the points: nearest neighbour, then 2-opt and Or-opt.

    Parameters
    ----------
    x : array_like, shape (n, J)
        Points in scaled coordinates (s).
    metric:
        The move-time model.
    neighbours:
        Candidate list length.
    start:
        Where the nearest-neighbour construction starts (the local search may
        move the path's ends).

    Returns
    -------
    list of int
        A permutation of ``range(n)``, the visiting order.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n <= 2:
        return list(range(n))
    cand, cand_t = _candidates(x, metric, neighbours)
    path = _nearest_neighbour(x, metric, cand, start)
    return _improve(x, metric, path, cand, cand_t)


# --------------------------------------------------------------------------- branches


def choose_configurations(
    configs: ArrayLike, valid: ArrayLike, metric: Metric
) -> tuple[IntArray, float]:
    """The configuration of each pose that minimises a fixed order's total time.

    Parameters
    ----------
    configs : array_like, shape (n, S, J)
        Candidate points (scaled coordinates) of each pose, in visiting order.
    valid : array_like of bool, shape (n, S)
        Which candidates exist; each pose needs at least one.
    metric:
        The move-time model.

    Returns
    -------
    choice : ndarray of int, shape (n,)
        Index along S of the chosen candidate of every pose.
    cost : float
        The path's total time with those choices, s.
    """
    cfg = np.asarray(configs, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    n, s = ok.shape
    if n == 0:
        return np.zeros(0, dtype=np.intp), 0.0
    cfg = np.where(ok[..., None], cfg, 0.0)
    trans = metric.times(cfg[:-1, :, None, :], cfg[1:, None, :, :])  # (n-1, S, S)
    trans = np.where(ok[:-1, :, None] & ok[1:, None, :], trans, np.inf)
    cost = np.where(ok[0], 0.0, np.inf)
    back = np.zeros((max(n - 1, 0), s), dtype=np.intp)
    for k in range(n - 1):
        total = cost[:, None] + trans[k]
        back[k] = np.argmin(total, axis=0)
        cost = total[back[k], np.arange(s)]
    choice = np.zeros(n, dtype=np.intp)
    choice[-1] = int(np.argmin(cost))
    best = float(cost[choice[-1]])
    for k in range(n - 2, -1, -1):
        choice[k] = back[k][choice[k + 1]]
    return choice, best


# --------------------------------------------------------------------------- bounds


@dataclass(frozen=True)
class Bound:
    """A lower bound on the shortest open path's total time.

    Attributes
    ----------
    value:
        Seconds; no order of the poses takes less.
    method:
        ``"held-karp"`` (1-tree, subgradient-tightened), ``"nearest-neighbour"``
        (the cheaper degree bound, above :data:`HELD_KARP_MAX` poses) or
        ``"trivial"`` (fewer than two poses).
    iterations:
        Subgradient iterations run (Held-Karp only).
    """

    value: float
    method: str
    iterations: int = 0


def _one_tree(xt: FloatArray, metric: Metric, pi: FloatArray) -> tuple[float, NDArray[np.int64]]:
    """Cost and degrees of the minimum 1-tree with node penalties ``pi``.

    ``xt`` is (J, n).  The dummy (special node) attaches to the two poses of
    lowest penalty; the rest is Prim's MST with ``w_ij + pi_i + pi_j``.
    """
    n = xt.shape[1]
    ramp = metric.ramp[:, None]
    kk = 2.0 * np.sqrt(ramp)
    deg = np.zeros(n, dtype=np.int64)
    rest = np.arange(1, n)
    xr = xt[:, 1:].copy()
    pr = pi[1:].copy()
    key = np.full(n - 1, np.inf)
    parent = np.zeros(n - 1, dtype=np.intp)
    total = 0.0
    u = 0
    m = n - 1
    settle = metric.settle
    for _ in range(n - 1):
        d = np.abs(xr[:, :m] - xt[:, u : u + 1])
        g = np.where(d >= ramp, d + ramp, kk * np.sqrt(d))
        t = g.max(axis=0)
        t += pr[:m]
        t += pi[u] + settle
        kv = key[:m]
        better = t < kv
        kv[better] = t[better]
        parent[:m][better] = u
        b = int(np.argmin(kv))
        v = int(rest[b])
        total += float(kv[b])
        deg[v] += 1
        deg[parent[b]] += 1
        last = m - 1
        rest[b] = rest[last]
        xr[:, b] = xr[:, last]
        pr[b] = pr[last]
        key[b] = key[last]
        parent[b] = parent[last]
        m -= 1
        u = v
    two = np.argpartition(pi, 1)[:2] if n > 2 else np.arange(n)
    deg[two] += 1
    total += float(pi[two].sum())
    return total - 2.0 * float(pi.sum()), deg


def _held_karp(
    x: FloatArray, metric: Metric, upper: float | None, iterations: int, tol: float
) -> Bound:
    n = len(x)
    xt = np.ascontiguousarray(x.T)
    pi = np.zeros(n)
    best = -math.inf
    lam = 2.0
    stall = 0
    done = 0
    for it in range(max(iterations, 1)):
        value, deg = _one_tree(xt, metric, pi)
        done = it + 1
        if best == -math.inf or value > best + 1e-12 * max(1.0, abs(best)):
            best = value
            stall = 0
        else:
            stall += 1
            if stall >= 5:
                lam *= 0.5
                stall = 0
        g = (deg - 2).astype(np.float64)
        norm = float(g @ g)
        if norm == 0.0:  # the 1-tree is a path: the bound is the optimum
            break
        # Polyak step toward a known path's cost (or, without one, 5 % above the bound).
        known = upper is not None and math.isfinite(upper)
        target = float(upper) if known else best * 1.05 + metric.settle  # type: ignore[arg-type]
        gap = target - value
        if target - best <= tol * max(abs(target), 1e-300) or lam < 1e-4:
            break
        pi = pi + lam * gap / norm * g
    return Bound(max(best, 0.0), "held-karp", done)


def _degree_bound(x: FloatArray, metric: Metric) -> Bound:
    """Half the sum of each pose's two nearest move times, less the two largest seconds.

    A valid lower bound on the open path: every pose but the two ends has two
    path edges, at least its nearest and second nearest move times; an end has
    one, at least its nearest.  Nearest times are bounded from below through
    the k-d tree (Chebyshev distance + ramp-free lower bound) and refined
    exactly where the tree's candidates are checked.
    """
    n = len(x)
    k = min(n - 1, 16)
    tree = cKDTree(x)
    cheb, idx = tree.query(x, k=k + 1, p=np.inf)
    cheb = cheb[:, 1:]
    idx = idx[:, 1:]
    exact = metric.times(x[:, None, :], x[idx])  # (n, k)
    exact.sort(axis=1)
    # Any pose beyond the k checked is at least cheb[:, -1] (+ settle) away.
    beyond = cheb[:, -1] + metric.settle
    nn1 = np.minimum(exact[:, 0], beyond)
    nn2 = np.minimum(exact[:, 1], beyond) if k >= 2 else nn1
    value = 0.5 * (float(np.sum(nn1 + nn2)) - float(np.sort(nn2)[-2:].sum()))
    return Bound(max(value, 0.0), "nearest-neighbour")


def lower_bound(
    x: ArrayLike,
    metric: Metric,
    *,
    upper: float | None = None,
    iterations: int = 40,
    tol: float = 1e-3,
) -> Bound:
    """A lower bound on the shortest open path through the points.

    Parameters
    ----------
    x : array_like, shape (n, J)
        Points in scaled coordinates (s).
    metric:
        The move-time model.
    upper:
        The cost of a known path (s), the target of the subgradient steps.
    iterations:
        Most subgradient iterations (each one is an O(n^2) spanning tree).
    tol:
        Stop once the bound is within this fraction of ``upper`` (it cannot
        usefully get closer than the known path).

    Returns
    -------
    Bound
        Held-Karp for up to :data:`HELD_KARP_MAX` points, else the degree bound.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 2:
        return Bound(0.0, "trivial")
    if n == 2:
        return Bound(float(metric.times(x[0], x[1])), "held-karp", 0)
    if n > HELD_KARP_MAX:
        return _degree_bound(x, metric)
    return _held_karp(x, metric, upper, iterations, tol)


def path_order_cost(x: ArrayLike, metric: Metric, visit: Sequence[int]) -> float:
    """Total time of visiting the points ``x`` in the order ``visit``, s."""
    x = np.asarray(x, dtype=np.float64)
    return metric.path(x[np.asarray(visit, dtype=np.intp)])
