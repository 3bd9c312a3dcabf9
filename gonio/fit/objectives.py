"""What a fit minimises: three objectives, each a weighted mean of squared residuals.

For N samples in C channels, with measured f_ref (``samples.value``, 1/sr),
model f (1/sr) and the samples' one-sigma uncertainty sigma (1/sr):

``wls`` (weighted least squares)
    (1/n) sum over samples and channels of ((f - f_ref) / sigma)^2, the mean
    chi-square per residual (about 1 at a good fit with honest sigma). Without
    sigma every weight is 1 and this is the mean squared error in 1/sr^2.
``log`` (the cosine-weighted log metric common in BRDF fitting)
    sum of sin theta_i (ln(1 + f cos theta_i) - ln(1 + f_ref cos theta_i))^2,
    divided by the sum of the weights sin theta_i. The log compresses the
    dynamic range of a specular peak; the cosine makes the residual one of
    reflected radiance per unit irradiance; the weight sin theta_i makes a sum
    over a uniform (theta, phi) grid approximate an integral over the
    hemisphere (on such a grid the samples at normal incidence have weight 0).
``relative``
    (1/n) sum of ((f - f_ref) / max(|f_ref|, eps_c))^2 with
    eps_c = 1e-3 times the mean |f_ref| of channel c, so a sample that is 0
    within noise does not dominate.

n counts the residuals with a positive weight.

Decisions
---------
* Every objective has the form m = sum w (g(f) - g(f_ref))^2 / norm with an
  elementwise g (identity, or ln(1 + f cos theta_i)). One :class:`Residuals`
  class then gives the value, its gradient through the model's analytic
  derivatives (dm/dp = sum a df/dp with the adjoint a = 2 w (g(f) - g(f_ref))
  g'(f) / norm), the Gauss-Newton matrix (sum w g'(f)^2 df/dp_j df/dp_k / norm)
  and the residual vector scipy's least_squares wants. The optimiser, the
  uncertainty estimate and the benchmark's peers all use the same numbers.
* ``sigma`` is the uncertainty of ``wls`` only. The others are defined on the
  values alone; with them, uncertainties come from the scatter of the
  residuals (see :mod:`gonio.fit.fitter`).
* Bad inputs are rejected with a count, never skipped: ``wls`` with a sigma
  that is NaN or <= 0, ``log`` where 1 + f_ref cos theta_i <= 0 (f_ref below
  -1/cos theta_i, which no noise explains).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gonio.errors import DataError
from gonio.samples import BRDFSamples

__all__ = ["OBJECTIVES", "Residuals", "describe", "prepare"]

#: The objectives by name, each with its one-line definition.
OBJECTIVES: dict[str, str] = {
    "wls": "mean of ((f - f_ref) / sigma)^2 (sigma = 1 when unknown)",
    "log": "sum sin(theta_i) (ln(1 + f cos theta_i) - ln(1 + f_ref cos theta_i))^2 "
    "/ sum sin(theta_i)",
    "relative": "mean of ((f - f_ref) / max(|f_ref|, 1e-3 mean|f_ref|))^2",
}

#: The relative objective's floor, as a fraction of each channel's mean |f_ref|.
RELATIVE_FLOOR = 1e-3


def describe(name: str) -> str:
    """The definition of objective ``name`` (DataError listing the names if unknown)."""
    _check_name(name)
    return OBJECTIVES[name]


def _check_name(name: str) -> None:
    if name not in OBJECTIVES:
        raise DataError(f"unknown objective {name!r}; accepted: {', '.join(OBJECTIVES)}")


@dataclass(frozen=True, eq=False)
class Residuals:
    """A prepared objective on fixed samples: m(f) = sum w (g(f) - t)^2 / norm.

    All arrays are channel-major, shape (C, N) (``weight`` may be (1, N)).

    Attributes
    ----------
    name:
        The objective's name.
    weight:
        w >= 0.
    target:
        t = g(f_ref).
    cos_i:
        cos theta_i as (1, N) when g is the log map, None when g is the identity.
    norm:
        The normaliser: n (residuals with w > 0) or the sum of the weights.
    n_used:
        Residuals with w > 0.
    known_sigma:
        True for ``wls`` with the samples' sigma (weights 1/sigma^2).
    """

    name: str
    weight: np.ndarray
    target: np.ndarray
    cos_i: np.ndarray | None
    norm: float
    n_used: int
    known_sigma: bool

    def _g(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(g(f) - t, g'(f)); g'(f) None for the identity."""
        if self.cos_i is None:
            return f - self.target, None
        fc = f * self.cos_i
        e = np.log1p(fc)
        e -= self.target
        fc += 1.0
        return e, self.cos_i / fc

    def value(self, f: np.ndarray) -> float:
        """m(f) for model values f, (C, N) in 1/sr."""
        e, _ = self._g(f)
        return float(np.einsum("cn,cn->", e * self.weight, e)) / self.norm

    def value_adjoint(self, f: np.ndarray) -> tuple[float, np.ndarray]:
        """(m(f), a) with dm/dp = sum over (c, n) of a * df/dp."""
        e, gp = self._g(f)
        we = e * self.weight
        m = float(np.einsum("cn,cn->", we, e)) / self.norm
        a = we if gp is None else we * gp
        a *= 2.0 / self.norm
        return m, a

    def gn_weight(self, f: np.ndarray) -> np.ndarray:
        """w g'(f)^2 / norm: the Gauss-Newton matrix is sum of this * df/dp_j * df/dp_k."""
        _, gp = self._g(f)
        if gp is None:
            return self.weight / self.norm
        return self.weight * gp * gp / self.norm

    def score_weight(self, f: np.ndarray) -> np.ndarray:
        """(w e g'(f))^2, e = g(f) - t: the middle of the sandwich covariance."""
        e, gp = self._g(f)
        s = self.weight * e
        if gp is not None:
            s *= gp
        return s * s

    def residuals(self, f: np.ndarray) -> np.ndarray:
        """sqrt(w / norm) (g(f) - t), flattened: sum of squares = m(f)."""
        e, _ = self._g(f)
        return (e * np.sqrt(self.weight / self.norm)).reshape(-1)

    def jacobian_factor(self, f: np.ndarray) -> np.ndarray:
        """sqrt(w / norm) g'(f), (C, N): d residual / dp = this * df/dp."""
        _, gp = self._g(f)
        root = np.sqrt(self.weight / self.norm)
        return np.broadcast_to(root if gp is None else root * gp, f.shape)

    def sum_squares(self, f: np.ndarray) -> float:
        """sum w (g(f) - t)^2 (no normaliser): chi-square for ``wls`` with known sigma."""
        return self.value(f) * self.norm


def _count_line(what: str, bad: np.ndarray, channels: tuple[str, ...]) -> str:
    rows, cols = np.nonzero(bad.T)  # bad is (C, N): report sample-major
    first = f"sample {int(rows[0])}, channel {channels[int(cols[0])]}"
    return f"{int(bad.sum())} of {bad.size} {what} (first at {first})"


def prepare(name: str, samples: BRDFSamples) -> Residuals:
    """The objective ``name`` on ``samples``.

    Raises
    ------
    DataError
        An unknown name; for ``wls`` a sigma that is NaN or <= 0; for ``log``
        a value with 1 + f_ref cos theta_i <= 0. Each names the count and the
        first offender.
    """
    _check_name(name)
    y = np.ascontiguousarray(samples.value.T)  # (C, N)
    c, n = y.shape
    channels = samples.channels
    if name == "wls":
        if samples.sigma is None:
            return Residuals(name, np.ones((1, n)), y, None, float(c * n), c * n, False)
        sigma = np.ascontiguousarray(samples.sigma.T)
        bad = ~(sigma > 0.0)  # NaN included
        if bad.any():
            raise DataError(
                _count_line("uncertainties are NaN or <= 0", bad, channels)
                + "; weighted least squares needs every sigma > 0 (drop those samples, "
                "or use --objective log or relative, which ignore sigma)"
            )
        return Residuals(name, 1.0 / (sigma * sigma), y, None, float(c * n), c * n, True)
    if name == "relative":
        floor = RELATIVE_FLOOR * np.mean(np.abs(y), axis=1, keepdims=True)
        scale = np.maximum(np.abs(y), np.maximum(floor, 1e-300))
        return Residuals(name, 1.0 / (scale * scale), y, None, float(c * n), c * n, False)
    # log
    cos_i = np.clip(samples.wi[:, 2], 0.0, 1.0)[None, :]
    sin_i = np.hypot(samples.wi[:, 0], samples.wi[:, 1])[None, :]
    yc = y * cos_i
    bad = ~(yc > -1.0)
    if bad.any():
        raise DataError(
            _count_line("values have 1 + f cos(theta_i) <= 0", bad, channels)
            + "; the log objective needs f > -1/cos(theta_i) sr^-1"
        )
    weight = np.clip(sin_i, 0.0, 1.0)
    n_used = int(np.count_nonzero(weight)) * c
    norm = float(weight.sum()) * c
    return Residuals(name, weight, np.log1p(yc), cos_i, max(norm, 1e-300), n_used, False)
