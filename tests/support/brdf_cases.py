"""Model configurations and direction helpers shared by the BRDF tests."""

from __future__ import annotations

import math

import numpy as np

from gonio import brdf

# One representative configuration of every registered model and option value, with
# per-channel parameters where the model has them.
CONFIGS: list[tuple[str, dict[str, str], dict[str, object]]] = [
    ("lambert", {}, {"rho": [0.2, 0.5, 0.8]}),
    ("phong-original", {}, {"k_d": [0.05, 0.1, 0.15], "k_s": 2.0, "n": 30.0}),
    ("phong-reciprocal", {}, {"k_d": [0.05, 0.1, 0.15], "k_s": 2.0, "n": 30.0}),
    ("phong", {}, {"rho_d": [0.2, 0.3, 0.4], "rho_s": 0.4, "n": 30.0}),
    ("blinn-phong", {}, {"rho_d": [0.2, 0.3, 0.4], "rho_s": 0.4, "n": 30.0}),
    ("beckmann", {}, {"alpha": 0.3, "f0": [0.9, 0.6, 0.3]}),
    ("beckmann", {"g1": "exact"}, {"alpha": 0.3, "f0": [0.9, 0.6, 0.3]}),
    ("beckmann", {"fresnel": "dielectric"}, {"alpha": 0.3, "eta": 1.5}),
    ("ggx", {}, {"alpha": 0.3, "f0": [0.9, 0.6, 0.3]}),
    (
        "ggx",
        {"fresnel": "conductor"},
        {"alpha": 0.3, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
    ),
    ("ggx", {"fresnel": "dielectric"}, {"alpha": 0.3, "eta": 1.5}),
    ("cook-torrance", {}, {"m": 0.3, "f0": [0.9, 0.6, 0.3]}),
    ("ward", {}, {"rho_s": [0.1, 0.2, 0.3], "alpha_x": 0.2}),
    ("ward", {}, {"rho_s": [0.1, 0.2, 0.3], "alpha_x": 0.1, "alpha_y": 0.4}),
    ("oren-nayar", {}, {"rho": [0.2, 0.5, 0.8], "roughness": 0.5}),
    ("retro", {}, {"rho_r": [0.2, 0.3, 0.4], "n": 30.0}),
    ("lambert+ggx", {"fresnel": "schlick"}, {"rho": 0.3, "alpha": 0.2, "f0": 0.04}),
    ("lambert+retro", {}, {"rho": 0.3, "rho_r": 0.4, "n": 50.0}),
]


def config_id(config: tuple[str, dict[str, str], dict[str, object]]) -> str:
    name, options, params = config
    opts = ",".join(f"{k}={v}" for k, v in options.items())
    aniso = "-aniso" if "alpha_y" in params else ""
    return f"{name}({opts}){aniso}" if opts else f"{name}{aniso}"


def build(config):
    name, options, params = config
    return brdf.get(name, **options), params


def direction(theta: float, phi: float) -> np.ndarray:
    """A unit vector from spherical angles in radians (test-side reference)."""
    return np.array(
        [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
    )


def hemisphere(n: int, seed: int = 1, lower: bool = False) -> np.ndarray:
    """n unit vectors uniform on the upper (or lower) hemisphere."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = np.abs(v[:, 2]) * (-1.0 if lower else 1.0)
    return v
