"""Fitting analytic BRDFs to samples: objectives, transforms, the nlopt driver, live fits.

``fit(samples, model, ...) -> FitResult`` fits one model (:mod:`gonio.fit.fitter`);
``compare(samples, models)`` ranks several by error and BIC
(:mod:`gonio.fit.compare`); ``LiveFitter`` refits while an acquisition runs
(:mod:`gonio.fit.live`). The objectives are defined in
:mod:`gonio.fit.objectives`, the parameter maps in :mod:`gonio.fit.transforms`,
the algorithms in :mod:`gonio.fit.driver`.
"""

from gonio.fit.compare import Comparison, Ranked, compare
from gonio.fit.driver import ALGORITHMS, DEFAULT_ALGORITHM
from gonio.fit.fitter import FitResult, fit
from gonio.fit.live import LiveFitter, LiveSnapshot
from gonio.fit.objectives import OBJECTIVES

__all__ = [
    "ALGORITHMS",
    "DEFAULT_ALGORITHM",
    "OBJECTIVES",
    "Comparison",
    "FitResult",
    "LiveFitter",
    "LiveSnapshot",
    "Ranked",
    "compare",
    "fit",
]
