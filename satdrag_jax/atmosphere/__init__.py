"""The atmosphere: density laws, the NRLMSIS 2.1 tables and the space weather that drives them.

- [`satdrag_jax.atmosphere.laws`][satdrag_jax.atmosphere.laws]: the density laws as pytrees (exponential (1.3),
  piecewise exponential, tabulated log-spline, a law scaled by a factor of time);
- [`satdrag_jax.atmosphere.msis`][satdrag_jax.atmosphere.msis]: the global-mean NRLMSIS 2.1 profile tabulated once
  per activity, and the law driven by the solar-flux history;
- [`satdrag_jax.atmosphere.space_weather`][satdrag_jax.atmosphere.space_weather]: the daily F10.7 and Ap read from the
  space-weather file.
"""

from .laws import (
    Exponential,
    FactorHistory,
    LogDensityTable,
    PiecewiseExponential,
    Scaled,
    TabulatedLogSpline,
)
from .msis import ActivityLogSpline, msis_table

__all__ = [
    "ActivityLogSpline",
    "Exponential",
    "FactorHistory",
    "LogDensityTable",
    "PiecewiseExponential",
    "Scaled",
    "TabulatedLogSpline",
    "msis_table",
]
