"""Model comparison: fit several models to the same samples and rank them.

``compare(samples, ["ggx", "beckmann", "lambert+ggx"])`` fits each under one
objective and ranks them by BIC (lowest first), so a user sees whether the
extra parameters of ``lambert+ggx`` buy a better fit or only a smaller error.

Decisions
---------
* Every model is fitted under the *same* objective (``auto`` is resolved once
  for the samples): BIC and errors of fits under different objectives are not
  comparable.
* The rank is by BIC; ties (equal to 1e-9 relative) fall back to the
  objective's value. ``delta_bic`` is each model's BIC minus the best one's; a
  difference above about 10 is conventionally decisive. Each entry also carries
  its rank by error alone, so a model that fits slightly better but not by
  enough to pay for its parameters is visible as such.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gonio import brdf
from gonio.brdf.base import Model
from gonio.errors import ModelError
from gonio.fit.fitter import FitResult, fit, resolve_objective
from gonio.samples import BRDFSamples

__all__ = ["Comparison", "Ranked", "compare"]


@dataclass(frozen=True)
class Ranked:
    """One model's place in a comparison.

    Attributes
    ----------
    rank:
        1 for the lowest BIC.
    rank_by_error:
        1 for the lowest objective value.
    delta_bic:
        BIC minus the best model's BIC (>= 0).
    result:
        The fit.
    """

    rank: int
    rank_by_error: int
    delta_bic: float
    result: FitResult

    def as_dict(self) -> dict[str, Any]:
        return {
            "rank": self.rank,
            "rank_by_error": self.rank_by_error,
            "delta_bic": self.delta_bic,
            **self.result.as_dict(),
        }


@dataclass(frozen=True)
class Comparison:
    """Fits of several models to the same samples, best (lowest BIC) first."""

    objective: str
    entries: tuple[Ranked, ...]

    @property
    def best(self) -> FitResult:
        return self.entries[0].result

    def as_dict(self) -> dict[str, Any]:
        return {
            "objective": self.objective,
            "best": self.best.model,
            "ranking": [e.as_dict() for e in self.entries],
        }


def compare(samples: BRDFSamples, models: Sequence[Model | str], **fit_options: Any) -> Comparison:
    """Fit each model and rank them by BIC.

    Parameters
    ----------
    samples:
        The samples every model is fitted to.
    models:
        Models, or registry names (``"lambert+ggx"``), at least one; names are
        built with :func:`gonio.brdf.get` and no options.
    **fit_options:
        Passed to :func:`gonio.fit.fit` for every model (``objective``,
        ``algorithm``, ``starts``, ...); ``start`` and ``fixed`` name one
        model's parameters and are not accepted here.
    """
    if not models:
        raise ModelError("compare: name at least one model")
    for key in ("start", "fixed"):
        if key in fit_options:
            raise ModelError(f"compare: {key!r} names one model's parameters; fit models singly")
    built = [brdf.get(m) if isinstance(m, str) else m for m in models]
    objective = resolve_objective(fit_options.pop("objective", "auto"), samples)
    results = [fit(samples, model, objective=objective, **fit_options) for model in built]
    by_bic = sorted(
        range(len(results)), key=lambda k: (results[k].bic, results[k].errors["objective"])
    )
    by_error = sorted(range(len(results)), key=lambda k: results[k].errors["objective"])
    error_rank = {k: r + 1 for r, k in enumerate(by_error)}
    best_bic = results[by_bic[0]].bic
    entries = tuple(
        Ranked(
            rank=r + 1,
            rank_by_error=error_rank[k],
            delta_bic=results[k].bic - best_bic,
            result=results[k],
        )
        for r, k in enumerate(by_bic)
    )
    return Comparison(objective, entries)
