"""gonio's models against an independent renderer: Mitsuba 3's own BSDF evaluations.

Mitsuba's ``eval`` returns f_r times the cosine of the outgoing direction, in single
precision; gonio's ``eval`` returns f_r in double precision. Over random pairs,
including grazing ones, the two must agree to single precision. This pins down
the conventions that a formula test cannot: the meaning of alpha, of eta and k,
which Smith term, and where the cosine goes.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from gonio import brdf

mi.set_variant("scalar_rgb")

ETA_GOLD = [0.18, 0.42, 1.37]
K_GOLD = [3.42, 2.35, 1.77]


def pairs(n: int = 300, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)

    def dirs(k):
        t = np.arccos(rng.uniform(1e-3, 1.0, k))
        p = rng.uniform(0, 2 * math.pi, k)
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=1)

    wi, wo = dirs(n), dirs(n)
    g = np.radians([80.0, 88.0, 89.5])
    grazing_i = np.stack([np.sin(g), 0 * g, np.cos(g)], axis=1)
    grazing_o = np.stack([-0.6 * np.sin(g), 0.8 * np.sin(g), np.cos(g)], axis=1)
    return np.concatenate([wi, grazing_i]), np.concatenate([wo, grazing_o])


def mitsuba_f(bsdf_dict: dict, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    bsdf = mi.load_dict(bsdf_dict)
    ctx = mi.BSDFContext()
    out = np.empty((len(wi), 3))
    for k, (a, b) in enumerate(zip(wi, wo, strict=True)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*a)
        si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
        value = bsdf.eval(ctx, si, mi.Vector3f(*b))
        out[k] = [value[0] / b[2], value[1] / b[2], value[2] / b[2]]
    return out


def rgb(values):
    return {"type": "rgb", "value": values}


CASES = [
    ("diffuse", {"type": "diffuse", "reflectance": rgb([0.2, 0.5, 0.8])}, "lambert", {},
     {"rho": [0.2, 0.5, 0.8]}),
] + [
    (
        f"roughconductor-{dist}-{alpha}",
        {"type": "roughconductor", "distribution": dist, "alpha": alpha,
         "sample_visible": False, "eta": rgb(ETA_GOLD), "k": rgb(K_GOLD)},
        dist, {"fresnel": "conductor"}, {"alpha": alpha, "eta": ETA_GOLD, "k": K_GOLD},
    )
    for dist in ("ggx", "beckmann")
    for alpha in (0.02, 0.2, 0.7)
] + [
    (
        f"roughdielectric-{dist}-{alpha}",
        {"type": "roughdielectric", "distribution": dist, "alpha": alpha,
         "sample_visible": False, "int_ior": 1.5, "ext_ior": 1.0},
        dist, {"fresnel": "dielectric"}, {"alpha": alpha, "eta": 1.5},
    )
    for dist in ("ggx", "beckmann")
    for alpha in (0.05, 0.4)
]  # fmt: skip


@pytest.mark.parametrize(
    ("mitsuba_dict", "name", "options", "params"),
    [case[1:] for case in CASES],
    ids=[case[0] for case in CASES],
)
def test_models_agree_with_mitsuba_to_single_precision(mitsuba_dict, name, options, params):
    wi, wo = pairs()
    ref = mitsuba_f(mitsuba_dict, wi, wo)
    ours = brdf.get(name, **options).eval(wi, wo, params)
    ours = np.broadcast_to(ours, ref.shape)
    # Relative to the value, with an absolute floor far below any visible lobe.
    scale = np.maximum(np.abs(ref), 1e-4 * np.max(np.abs(ref)))
    assert np.max(np.abs(ours - ref) / scale) < 5e-5
