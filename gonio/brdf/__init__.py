"""Analytic BRDF models: ``get(name, **options) -> Model`` and ``albedo``.

See :mod:`gonio.brdf.base` for the interface and each family's module for its
formulas and numerical decisions. Registered names: ``lambert``,
``phong-original``, ``phong-reciprocal``, ``phong``, ``blinn-phong``,
``beckmann``, ``ggx``, ``cook-torrance``, ``ward``, ``oren-nayar``, ``retro``,
and sums such as ``lambert+ggx``.
"""

from gonio.brdf import fresnel
from gonio.brdf.albedo import albedo
from gonio.brdf.base import Lobe, Model, Pair, ParamSpec, Sum
from gonio.brdf.registry import MODELS, get, names

__all__ = [
    "MODELS",
    "Lobe",
    "Model",
    "Pair",
    "ParamSpec",
    "Sum",
    "albedo",
    "fresnel",
    "get",
    "names",
]
