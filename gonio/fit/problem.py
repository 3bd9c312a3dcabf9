"""One fitting problem: a model, fixed samples and an objective, evaluated fast.

:class:`Problem` turns a vector theta of free scalars (see
:mod:`gonio.fit.transforms`) into the objective's value, its gradient and its
Gauss-Newton matrix, using the model's analytic derivatives.

Decisions
---------
* The direction pairs' geometry (a :class:`~gonio.brdf.base.Pair`, with its
  cached cosines, half vectors and logarithms) is built once per problem; an
  evaluation then only runs the parameter-dependent part of the formula.
* Gradients are assembled without forming the (N C) x P Jacobian: for each
  model parameter the adjoint-weighted sum over samples gives one number per
  channel, which is either summed (a shared parameter) or kept per channel.
  The Gauss-Newton matrix is built the same way, from one weighted product
  per pair of parameter names.
* Every model evaluation is counted (``evaluations``), with or without a
  gradient, on whatever number of samples the problem holds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gonio.brdf.base import Model, Pair
from gonio.fit.objectives import Residuals, prepare
from gonio.fit.transforms import Layout
from gonio.samples import BRDFSamples

__all__ = ["Problem"]


def _channel_sums(a: np.ndarray, g: np.ndarray) -> np.ndarray:
    """sum over samples of a * g per channel: (C,) from a (C, N) and g (C, N) or (1, N)."""
    if g.shape[0] == 1:
        return a @ g[0]
    return np.einsum("cn,cn->c", a, g)


class Problem:
    """A model fitted to fixed samples under one objective.

    Parameters
    ----------
    model:
        The model.
    samples:
        The samples (their channels fix C).
    objective:
        An objective name from :data:`gonio.fit.objectives.OBJECTIVES`.
    layout:
        The free scalars (built for the same channels).
    """

    def __init__(self, model: Model, samples: BRDFSamples, objective: str, layout: Layout) -> None:
        self.model = model
        self.samples = samples
        self.layout = layout
        self.residuals: Residuals = prepare(objective, samples)
        self.pair = Pair(samples.wi, samples.wo)
        self.n_channels = samples.n_channels
        self.evaluations = 0
        frees = layout.frees
        self._index = {
            name: [k for k, f in enumerate(frees) if f.name == name] for name in layout.names
        }

    def __len__(self) -> int:
        return len(self.samples)

    # ------------------------------------------------------------------ evaluation
    def _resolve(self, theta: np.ndarray) -> tuple[dict[str, Any], int]:
        return self.model.resolve(self.layout.params(theta), self.n_channels)

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Model values f, channel-major (C, N), 1/sr."""
        p, c = self._resolve(theta)
        self.evaluations += 1
        return self.model.eval_resolved(self.pair, p, c)

    def value(self, theta: np.ndarray) -> float:
        """The objective at theta."""
        return self.residuals.value(self.values(theta))

    def _model_grads(self, theta: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        p, c = self._resolve(theta)
        self.evaluations += 1
        f, grads = self.model.eval_grad_resolved(self.pair, p, c)
        if f.shape[0] != c:
            f = np.broadcast_to(f, (c, f.shape[1]))
        return f, grads

    def _assemble(self, per_name: dict[str, np.ndarray]) -> np.ndarray:
        """The theta vector from per-name, per-channel numbers (C,)."""
        out = np.empty(len(self.layout))
        for name, idx in self._index.items():
            sums = per_name[name]
            if len(idx) == 1 and self.layout.frees[idx[0]].channel is None:
                out[idx[0]] = sums.sum()
            else:
                for k in idx:
                    out[k] = sums[self.layout.frees[k].channel]
        return out

    def value_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """(objective, d objective / d theta)."""
        f, grads = self._model_grads(theta)
        m, a = self.residuals.value_adjoint(f)
        per_name = {name: _channel_sums(a, grads[name]) for name in self._index}
        return m, self._assemble(per_name)

    def gauss_newton(self, theta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(objective, gradient, Gauss-Newton matrix H, model values f (C, N)) at theta.

        H_jk = sum w g'(f)^2 df/dtheta_j df/dtheta_k / norm: half the Hessian
        of the objective where the residuals are small, and (J^T W J) / norm
        for the covariance.
        """
        f, grads = self._model_grads(theta)
        m, a = self.residuals.value_adjoint(f)
        per_name = {name: _channel_sums(a, grads[name]) for name in self._index}
        h = self._matrix(grads, self.residuals.gn_weight(f))
        return m, self._assemble(per_name), h, f

    def covariance_parts(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, f): A = J^T W J and B = sum (w e g')^2 J_k J_k^T, unnormalised.

        A^-1 B A^-1 is the sandwich (Huber-White) covariance, right whatever
        the residuals' variances are, as long as they are independent.
        """
        f, grads = self._model_grads(theta)
        omega = self.residuals.gn_weight(f) * self.residuals.norm
        score = self.residuals.score_weight(f)
        return self._matrix(grads, omega), self._matrix(grads, score), f

    def _matrix(self, grads: dict[str, np.ndarray], omega: np.ndarray) -> np.ndarray:
        """sum over residuals of omega * df/dtheta_j * df/dtheta_k, (P, P)."""
        names = list(self._index)
        size = len(self.layout)
        h = np.zeros((size, size))
        frees = self.layout.frees
        shape = (self.n_channels, len(self))
        weighted = {name: np.broadcast_to(omega * grads[name], shape) for name in names}
        for i, name_i in enumerate(names):
            for name_j in names[i:]:
                sums = _channel_sums(weighted[name_i], grads[name_j])
                for ki in self._index[name_i]:
                    for kj in self._index[name_j]:
                        ci, cj = frees[ki].channel, frees[kj].channel
                        if ci is None and cj is None:
                            v = sums.sum()
                        elif ci is None:
                            v = sums[cj]
                        elif cj is None or ci == cj:
                            v = sums[ci]
                        else:
                            v = 0.0
                        h[ki, kj] = h[kj, ki] = v
        return h

    def jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(residual vector, its Jacobian d r / d theta of shape (C N, P)).

        For peers that want residuals (scipy's least_squares); ``sum r^2`` is
        the objective.
        """
        f, grads = self._model_grads(theta)
        r = self.residuals.residuals(f)
        factor = self.residuals.jacobian_factor(f)
        c, n = factor.shape
        jac = np.zeros((len(self.layout), c, n))  # column-major (C N, P) once transposed
        for k, free in enumerate(self.layout.frees):
            g = grads[free.name]
            if free.channel is None:
                np.multiply(factor, g, out=jac[k])
            else:
                ch = free.channel
                np.multiply(factor[ch], g[ch if g.shape[0] > 1 else 0], out=jac[k, ch])
        return r, jac.reshape(len(self.layout), c * n).T

    def residual_vector(self, theta: np.ndarray) -> np.ndarray:
        """The residual vector alone (one model evaluation, no derivatives)."""
        return self.residuals.residuals(self.values(theta))

    def subset(self, index: np.ndarray) -> Problem:
        """The same problem on the samples at ``index`` (its own evaluation count)."""
        return Problem(self.model, self.samples.filter(index), self.residuals.name, self.layout)
