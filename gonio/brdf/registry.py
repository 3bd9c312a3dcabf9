"""The model registry: ``get("lambert+ggx", fresnel="conductor") -> Model``.

Decisions
---------
* A name is one registered model or several joined by ``+`` (a sum). Options are
  routed to every term that accepts them; an option no term accepts, or a value
  outside an option's accepted set, is a ModelError listing what is accepted.
* Each registered name knows its options and their accepted values, so the CLI
  and error messages can list them without building a model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from gonio.brdf.base import Model, Sum
from gonio.brdf.lambert import Lambert
from gonio.brdf.microfacet import FRESNEL_OPTIONS, G1_OPTIONS, GGX, Beckmann, CookTorrance
from gonio.brdf.oren_nayar import OrenNayar
from gonio.brdf.phong import BlinnPhong, Phong, PhongOriginal, PhongReciprocal
from gonio.brdf.retro import Retro
from gonio.brdf.ward import Ward
from gonio.errors import ModelError

__all__ = ["MODELS", "get", "names"]


@dataclass(frozen=True)
class Entry:
    factory: Callable[..., Model]
    options: dict[str, tuple[str, ...]]


MODELS: dict[str, Entry] = {
    "lambert": Entry(Lambert, {}),
    "phong-original": Entry(PhongOriginal, {}),
    "phong-reciprocal": Entry(PhongReciprocal, {}),
    "phong": Entry(Phong, {}),
    "blinn-phong": Entry(BlinnPhong, {}),
    "beckmann": Entry(Beckmann, {"fresnel": FRESNEL_OPTIONS, "g1": G1_OPTIONS}),
    "ggx": Entry(GGX, {"fresnel": FRESNEL_OPTIONS}),
    "cook-torrance": Entry(CookTorrance, {}),
    "ward": Entry(Ward, {}),
    "oren-nayar": Entry(OrenNayar, {}),
    "retro": Entry(Retro, {}),
}


def names() -> tuple[str, ...]:
    """Every registered model name."""
    return tuple(MODELS)


def get(name: str, **options: str) -> Model:
    """Build a model (or a sum of models) by name.

    Parameters
    ----------
    name:
        A registered name (``"ggx"``) or a sum (``"lambert+ggx"``).
    **options:
        Model options, e.g. ``fresnel="conductor"``; each goes to every term that
        accepts it.
    """
    if not isinstance(name, str) or not name.strip():
        raise ModelError(f"a model name is required; accepted: {', '.join(MODELS)}")
    parts = [part.strip() for part in name.split("+")]
    for part in parts:
        if part not in MODELS:
            raise ModelError(
                f"unknown BRDF model {part!r}; accepted: {', '.join(MODELS)} "
                "(or a sum such as 'lambert+ggx')"
            )
    accepted = {opt for part in parts for opt in MODELS[part].options}
    for opt in options:
        if opt not in accepted:
            listed = ", ".join(sorted(accepted)) or "none"
            raise ModelError(f"model {name!r} takes no option {opt!r}; accepted: {listed}")
    terms = []
    for part in parts:
        entry = MODELS[part]
        mine = {k: v for k, v in options.items() if k in entry.options}
        for opt, value in mine.items():
            if value not in entry.options[opt]:
                raise ModelError(
                    f"option {opt}={value!r} of {part!r} is not one of "
                    f"{', '.join(entry.options[opt])}"
                )
        terms.append(entry.factory(**mine))
    return terms[0] if len(terms) == 1 else Sum(terms)
