"""Shared fixtures for the fitter's tests: strict floating point and simulated samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gonio.brdf.base import Model
from gonio.samples import BRDFSamples


@pytest.fixture(autouse=True)
def strict_floating_point():
    """Overflow, division by zero and invalid operations are errors; underflow to 0 is fine.

    The fit runs its objective inside nlopt: an error there is re-raised by the
    driver, so a NaN or an overflow anywhere in a fit fails the test.
    """
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        yield


def directions(rng: np.random.Generator, n: int, max_theta: float = 1.45) -> np.ndarray:
    """n unit vectors with theta uniform in cos over [0, max_theta] and random phi."""
    cos_t = rng.uniform(math.cos(max_theta), 1.0, n)
    sin_t = np.sqrt(1.0 - cos_t * cos_t)
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)


def near_mirror(rng: np.random.Generator, wi: np.ndarray, width: float) -> np.ndarray:
    """Directions within a few ``width`` (rad) of the mirror direction of each wi."""
    m = wi * np.array([-1.0, -1.0, 1.0])
    jitter = rng.normal(0.0, 2.0 * width, (len(wi), 3))
    jitter -= np.sum(jitter * m, axis=1, keepdims=True) * m  # tangent to the sphere at m
    w = m + jitter
    w[:, 2] = np.abs(w[:, 2])
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def simulate(
    model: Model,
    truth: dict,
    n: int = 3000,
    seed: int = 0,
    noise: float = 0.0,
    width: float | None = None,
    floor: float = 1e-3,
) -> BRDFSamples:
    """Samples of ``model`` at ``truth``: relative noise ``noise`` plus ``floor`` 1/sr.

    sigma = noise * f + floor is the true standard deviation of the noise added
    (none when noise = 0: then sigma is the 1 % model a benchmark uses). With
    ``width``, half of the views are concentrated around the mirror direction.
    """
    rng = np.random.default_rng(seed)
    wi = directions(rng, n)
    wo = directions(rng, n)
    if width is not None:
        wo[: n // 2] = near_mirror(rng, wi[: n // 2], width)
    f = model.eval(wi, wo, truth)
    if noise == 0.0:
        return BRDFSamples(wi, wo, f, sigma=0.01 * f + floor)
    sigma = noise * f + floor
    return BRDFSamples(wi, wo, f + rng.normal(size=f.shape) * sigma, sigma=sigma)


def relative_error(result_params: dict, truth: dict) -> float:
    """max over every parameter and channel of |fitted - true| / |true|."""
    worst = 0.0
    for name, value in truth.items():
        got = np.atleast_1d(np.asarray(result_params[name], dtype=np.float64))
        want = np.atleast_1d(np.asarray(value, dtype=np.float64))
        worst = max(worst, float(np.max(np.abs(got - want) / np.abs(want))))
    return worst


@pytest.fixture
def sim():
    return simulate


@pytest.fixture
def relerr():
    return relative_error


@pytest.fixture
def dirs():
    return directions
